"""Time across the link: what one side can know of the other's clock, and of a message's age.

Two machines' wall clocks differ by an offset θ (ours minus theirs) that neither knows. Every
message that crosses with its sender's stamp bounds it, because no message arrives before it
was sent (NTP's argument; MAVLink's TIMESYNC is the same exchange):

- one *they* sent at their ``t_sent`` and *we* received at our ``t_received`` took a delay
  d ≥ 0, so θ ≤ t_received − t_sent (an **upper** bound);
- one *we* sent at our ``t_sent`` and they received at their ``t_received`` (they echo both
  stamps back to us) gives θ ≥ t_sent − t_received (a **lower** bound).

``ClockSync`` keeps the tightest of each. The truth lies in [lower, upper] whatever the
delays; the estimate is the midpoint, whose error is half the difference between the
smallest one-way delay seen each way (zero when the two paths are alike, at most half the
width). A message's age then lies in ``[now − sent − upper, now − sent − lower]`` (``Age``).

Clocks drift: a bound learnt Δ seconds ago is widened by ``drift_bound`` · Δ (500 ppm; a real
crystal is within 100 ppm), so a drifting clock stays inside. A sample that would leave the
interval empty cannot come from any delay: it is an implausible jump of the clock, refused and
counted (``Sample.IMPLAUSIBLE``). Only when nothing but such samples has arrived for
``resync_after`` seconds does the sync believe the clocks stepped and start afresh from them
(``Sample.RESYNCED``).

An attacker who can delay messages but not forge them (the stamps are signed) only ever
loosens a bound: a delayed message gives an upper bound above the truth, a delayed echo a
lower one below it. So the bounds, and the offset the robot holds, move by at most
``drift_bound`` per second of elapsed time beyond what honest messages taught: at 500 ppm a
command delayed on purpose gains at most 0.5 ms of hidden age per second (30 ms a minute).

Pure: every time is an argument (our clock's seconds).
"""

from __future__ import annotations

import enum
import math
import statistics
from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DRIFT_BOUND", "Age", "ClockSync", "Sample"]

DRIFT_BOUND = 500e-6  # s/s: a clock drifting faster than this is not a crystal's
_ROUND_OFF = 1e-9  # s: bounds crossing by less are round-off, not a contradiction


class Sample(enum.StrEnum):
    ACCEPTED = "accepted"  # consistent with the bounds (it may have tightened them)
    IMPLAUSIBLE = "implausible"  # contradicts the bounds: refused
    RESYNCED = "resynced"  # contradictions for resync_after seconds: started afresh from it


@dataclass(frozen=True)
class Age:
    """What a receiver knows of a message's age: ``low`` ≤ age ≤ ``high``, provably (``high``
    is infinite before the first echo), and ``estimate``, exact when the two one-way delays
    are equal."""

    low: float
    estimate: float
    high: float

    @classmethod
    def exact(cls, age: float) -> Age:
        """A message whose sender's clock is ours."""
        return cls(age, age, age)

    def later(self, elapsed: float) -> Age:
        """The same message ``elapsed`` seconds later."""
        return Age(self.low + elapsed, self.estimate + elapsed, self.high + elapsed)


@dataclass
class ClockSync:
    """Bounds on θ = our clock − the peer's, learnt from the stamps of messages both ways.

    ``prior``: the two clocks are known to agree within this many seconds (both on NTP, say),
    a bound that never widens; None: nothing known until the first samples."""

    drift_bound: float = DRIFT_BOUND
    resync_after: float = 5.0
    prior: float | None = None
    window: float = 10.0  # s of one-way delay estimates kept for the percentiles
    implausible: int = 0  # samples refused as contradicting the bounds
    resyncs: int = 0
    _lower: float = -math.inf
    _lower_at: float = 0.0
    _upper: float = math.inf
    _upper_at: float = 0.0
    _contradicted_since: float | None = None
    _delay_times: deque[float] = field(default_factory=deque)  # when each delay was noted
    _delays: deque[float] = field(default_factory=deque)  # the one-way delays, in that order
    _history: deque[tuple[float, float]] = field(default_factory=deque)  # (t, offset), 1 Hz
    # drift() of the history as it was: it changes once a second, drift() is asked per message
    _drift: tuple[tuple[int, float, float], float | None] | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.drift_bound < 0.1:
            raise ValueError(f"drift_bound must be in [0, 0.1), got {self.drift_bound}")
        for name in ("resync_after", "window"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.prior is not None and not self.prior >= 0.0:
            raise ValueError(f"prior must be ≥ 0 s, got {self.prior}")

    # the bounds

    @property
    def widening(self) -> float:
        """How fast the bounds widen, per second of *our* clock: ρ/(1 − ρ). The drift bound ρ
        is per true second, and a clock running slow by ρ counts only (1 − ρ) s of ours for
        each true one, so widening by ρ per second of ours would fall short by ρ² per second
        (1.5 µs in 6 s at 500 ppm; found by the property test in tests/test_clock.py)."""
        return self.drift_bound / (1.0 - self.drift_bound)

    def bounds(self, now: float) -> tuple[float, float]:
        """(lower, upper) on θ at our time ``now``, widened for drift since they were learnt."""
        rho = self.widening
        lower = self._lower - rho * max(0.0, now - self._lower_at)
        upper = self._upper + rho * max(0.0, now - self._upper_at)
        if self.prior is not None:
            lower, upper = max(lower, -self.prior), min(upper, self.prior)
        return lower, upper

    def synchronised(self, now: float) -> bool:
        """Both bounds known: an age can be bounded both ways."""
        lower, upper = self.bounds(now)
        return math.isfinite(lower) and math.isfinite(upper)

    def offset(self, now: float) -> float | None:
        """The estimate of θ (the midpoint), or None before both bounds are known."""
        lower, upper = self.bounds(now)
        return (lower + upper) / 2.0 if math.isfinite(lower + upper) else None

    def uncertainty(self, now: float) -> float | None:
        """Half the width of the bounds: the estimate is never further than this from θ."""
        lower, upper = self.bounds(now)
        return (upper - lower) / 2.0 if math.isfinite(upper - lower) else None

    # learning

    def offer(
        self,
        now: float,
        *,
        received: tuple[float, float] | None = None,
        echoed: tuple[float, float] | None = None,
    ) -> Sample:
        """Learn from one arrival at our time ``now``: ``received`` = (their send stamp, our
        receive time) of the message itself, ``echoed`` = (our send stamp, their receive time)
        of one of ours they echo in it."""
        rho = self.widening
        upper = lower = None  # what each sample says of θ now, widened for drift since
        if received is not None:
            upper = received[1] - received[0] + rho * max(0.0, now - received[1])
        if echoed is not None:
            lower = echoed[0] - echoed[1] - rho * max(0.0, now - echoed[0])
        new_lower, new_upper = self.bounds(now)
        if upper is not None:
            new_upper = min(new_upper, upper)
        if lower is not None:
            new_lower = max(new_lower, lower)
        if new_lower > new_upper and new_lower - new_upper <= _ROUND_OFF:
            # bounds that met exactly (no delay either way) cross only by round-off
            new_lower = new_upper = (new_lower + new_upper) / 2.0
        if new_lower > new_upper:
            self.implausible += 1
            if self._contradicted_since is None:
                self._contradicted_since = now
            if now - self._contradicted_since < self.resync_after:
                return Sample.IMPLAUSIBLE
            self._restart()
            self.resyncs += 1
            new_lower = -math.inf if lower is None else lower
            new_upper = math.inf if upper is None else upper
            outcome = Sample.RESYNCED
        else:
            self._contradicted_since = None
            outcome = Sample.ACCEPTED
        # both bounds as they stand now: widening on from here is the same line
        self._lower, self._lower_at = new_lower, now
        self._upper, self._upper_at = new_upper, now
        if received is not None:
            self._note_delay(now, received[1] - received[0])
        return outcome

    def _restart(self) -> None:
        self._lower, self._lower_at = -math.inf, 0.0
        self._upper, self._upper_at = math.inf, 0.0
        self._contradicted_since = None
        self._delay_times.clear()
        self._delays.clear()
        self._history.clear()

    def _note_delay(self, now: float, transit: float) -> None:
        offset = self.offset(now)
        if offset is None:
            return
        times, delays = self._delay_times, self._delays
        times.append(now)
        delays.append(max(0.0, transit - offset))
        while times and (times[0] < now - self.window or len(times) > 4096):
            times.popleft()
            delays.popleft()
        if not self._history or now - self._history[-1][0] >= 1.0:
            self._history.append((now, offset))
            while self._history and self._history[0][0] < now - 60.0:
                self._history.popleft()

    # what a message's stamp says

    def age(self, sent: float, now: float) -> Age:
        """A message the peer stamped ``sent`` (its clock), here at our time ``now``."""
        lower, upper = self.bounds(now)
        transit = now - sent
        low = max(0.0, transit - upper) if math.isfinite(upper) else 0.0
        high = transit - lower if math.isfinite(lower) else math.inf
        estimate = transit - (lower + upper) / 2.0 if math.isfinite(lower + upper) else math.inf
        return Age(low, estimate, high)

    def delays(self) -> tuple[float, float] | None:
        """(p50, p99) of the one-way delays (estimated) of the last ``window`` s of arrivals."""
        if len(self._delays) < 2:
            return None if not self._delays else (self._delays[0], self._delays[0])
        # numpy's default (linear) percentiles, at half numpy's cost for a few hundred delays
        cuts = statistics.quantiles(self._delays, n=100, method="inclusive")
        return cuts[49], cuts[98]

    def drift(self) -> float | None:
        """The offset's drift (s/s, a least-squares slope over up to a minute of once-a-second
        estimates), or None with less than 20 s of them."""
        history = self._history
        if len(history) < 3 or history[-1][0] - history[0][0] < 20.0:
            return None
        key = (len(history), history[0][0], history[-1][0])
        if self._drift is None or self._drift[0] != key:
            t, offset = np.array(history).T
            self._drift = key, float(np.polyfit(t - t[0], offset, 1)[0])
        return self._drift[1]
