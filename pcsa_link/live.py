"""Live estimation: one robot's filter fed by telemetry as it arrives, lost, late or doubled.

Pure and deterministic: the same messages in the same order give the same estimates (replay
relies on it). The shell decodes messages and calls ``on_odometry`` / ``on_scan``.

Sequence numbers, per stream (odometry, scans) and per robot session:
- the next expected number: applied;
- a jump ahead: the missing ones are counted ``lost``; for odometry the gap is *bridged*: the
  filter predicts once per missing message with the control of the message that ends the gap
  (the best guess of what the robot did meanwhile), then once with that message;
- a number already seen: ``duplicate``, dropped; an older unseen one: ``late``, dropped (the
  filter has moved past it);
- sessions and far jumps are the guard's (``pcsa_link.guard``, the robot's command gate's
  too): a new robot session (the robot restarted) starts the filter again from the start
  pose once a second message of that session follows the first with none of the current
  session between (the first is dropped and counted ``implausible``); a jump ahead of more
  than ``max_jump`` messages is held, not obeyed: it is applied (with the gap bridged as
  above) only when the next message of the stream continues from it; a held message that
  nothing confirms is dropped and counted ``implausible``, so one forged or corrupted number
  can neither move the estimate nor make every real message after it late;
- an odometry ``dt`` outside [0, ``max_dt``] s is dropped, counted ``implausible``.
Scans are applied at their own time: a scan stamped ahead of the odometry waits (up to
``max_pending_scans``) until the odometry reaches it, and one that falls inside an odometry
message's period is applied after the filter is predicted to its stamp (the rest of the
period follows), at any odometry rate; one more than ``scan_tolerance`` seconds behind the
filter is late and dropped.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pcsa_link.guard import Admission, SessionGuard
from pcsa_link.slam.interface import SLAMFilter, UpdateReport

__all__ = ["RobotEstimator", "StreamCounts"]

FloatArray = NDArray[np.float64]


@dataclass
class StreamCounts:
    received: int = 0
    applied: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    implausible: int = 0  # unconfirmed far jumps, unconfirmed sessions, dt out of bounds

    def to_dict(self) -> dict[str, int]:
        return {
            "received": self.received,
            "applied": self.applied,
            "lost": self.lost,
            "late": self.late,
            "duplicate": self.duplicate,
            "implausible": self.implausible,
        }


@dataclass
class _Sequence:
    """Which sequence numbers of one stream have been seen."""

    counts: StreamCounts = field(default_factory=StreamCounts)
    last: int | None = None
    seen: deque[int] = field(default_factory=lambda: deque(maxlen=1024))

    def jump(self, seq: int) -> int:
        """How far ahead of the last applied number ``seq`` is (0 for the next one or the
        first; ≤ 0 for a duplicate or a late one)."""
        return 0 if self.last is None else seq - self.last - 1

    def classify(self, seq: int) -> int | None:
        """The number of messages missing before ``seq`` if it is to be applied, else None."""
        self.counts.received += 1
        # a number past the last applied cannot have been seen (every one seen is at most
        # the last): only the others are looked for, at a cost that grows with the window
        if (self.last is None or seq <= self.last) and seq in self.seen:
            self.counts.duplicate += 1
            return None
        self.seen.append(seq)
        if self.last is not None and seq < self.last:
            self.counts.late += 1
            self.counts.lost = max(0, self.counts.lost - 1)  # it was counted lost; it came late
            return None
        gap = 0 if self.last is None else seq - self.last - 1
        self.counts.lost += gap
        self.last = seq
        self.counts.applied += 1
        return gap


@dataclass(frozen=True)
class _PendingScan:
    stamp: float
    ids: NDArray[np.intp]
    measurements: FloatArray


class RobotEstimator:
    """One robot's filter and the bookkeeping of its telemetry streams."""

    start_stamp: float | None = None  # stamp of the filter's time zero (a checkpoint may lack it)

    def __init__(
        self,
        make_filter: Callable[[], SLAMFilter],
        *,
        scan_tolerance: float = 0.1,
        max_pending_scans: int = 16,
        max_bridge: int = 400,
        max_jump: int = 400,
        max_dt: float = 1.0,
    ) -> None:
        self._make_filter = make_filter
        self.scan_tolerance = scan_tolerance
        self.max_pending_scans = max_pending_scans
        self.max_bridge = max_bridge
        self.max_jump = max_jump
        self.max_dt = max_dt
        self.guard = SessionGuard(max_jump)  # sessions and far jumps (pcsa_link.guard)
        self.restarts = 0
        self.odometry = _Sequence()
        self.scans = _Sequence()
        self.bridged_steps = 0
        self.first_odometry_seq: int | None = None  # > 0: joined a robot already under way
        self.slam = make_filter()
        self.stamp: float | None = None  # the telemetry time the filter has reached
        self.last_report: UpdateReport | None = None
        self.updates = 0  # scans applied to the filter
        self._pending: list[_PendingScan] = []
        self._split = 0.0  # of the odometry period being applied, the part already predicted

    @property
    def session(self) -> int | None:
        """The robot session whose telemetry is believed."""
        return self.guard.session

    def _restart(self) -> None:
        """A new robot session: the filter and every stream start afresh."""
        self.restarts += 1
        self.slam = self._make_filter()
        self.stamp = None
        self.first_odometry_seq = None
        self.start_stamp = None
        self.last_report = None
        self._pending.clear()
        self.odometry.last = self.scans.last = None
        self.odometry.seen.clear()
        self.scans.seen.clear()

    def on_odometry(
        self, session: int, seq: int, stamp: float, speed: float, steer: float, dt: float
    ) -> list[UpdateReport]:
        """Predict with one odometry message; returns the reports of any scans it released."""
        counts = self.odometry.counts
        if not (0.0 <= dt <= self.max_dt):  # NaN fails too
            counts.received += 1
            counts.implausible += 1
            return []
        return self._admitted("odom", session, (seq, stamp, speed, steer, dt))

    def _admitted(self, stream: str, session: int, args: tuple[Any, ...]) -> list[UpdateReport]:
        """Apply the message if the guard believes it (after the held one it confirms);
        nothing if it is of an older session (late) or held."""
        sequence, apply = (
            (self.odometry, self._predict) if stream == "odom" else (self.scans, self._take_scan)
        )
        seq = int(args[0])
        admission, held = self.guard.admit(
            stream, session, seq, sequence.last, sequence.counts, args
        )
        if admission is Admission.OLDER:
            sequence.counts.received += 1
            sequence.counts.late += 1
            return []
        if admission is Admission.HELD:
            sequence.counts.received += 1
            return []
        if admission is Admission.RESTART:
            self._restart()
        if admission is Admission.CONFIRMED:  # the jump is confirmed
            sequence.counts.received -= 1  # counted when it was held; classify counts it again
            return apply(*held) + apply(*args)
        return apply(*args)

    def _predict(
        self, seq: int, stamp: float, speed: float, steer: float, dt: float
    ) -> list[UpdateReport]:
        gap = self.odometry.classify(seq)
        if gap is None:
            return []
        if self.first_odometry_seq is None:
            self.first_odometry_seq = seq
            self.start_stamp = stamp - dt  # the filter's time zero on the telemetry's clock
        bridge = min(gap, self.max_bridge)
        if bridge:
            # the last bridging step also covers any missing messages beyond max_bridge
            for i in range(bridge):
                extra = (gap - bridge) * dt if i == bridge - 1 else 0.0
                self.slam.predict(speed, steer, dt + extra)
            self.bridged_steps += bridge
        reports = self._apply_within(stamp, speed, steer, dt)
        self.slam.predict(speed, steer, dt - self._split)
        self.stamp = stamp
        return reports + self._release_scans()

    def _apply_within(
        self, stamp: float, speed: float, steer: float, dt: float
    ) -> list[UpdateReport]:
        """The waiting scans stamped strictly inside this odometry's period (stamp − dt,
        stamp), each applied at its own time: the filter is predicted to the scan's stamp
        first. ``_split`` is how much of the period that took (a scan at the period's end is
        applied after the whole of it, as before, so fixed-step runs are unchanged)."""
        self._split = 0.0
        reports = []
        begin = stamp - dt
        while self._pending and self._pending[0].stamp < stamp - 1e-9:
            scan = self._pending.pop(0)
            into = min(max(scan.stamp - begin, self._split), dt)
            if into > self._split:
                self.slam.predict(speed, steer, into - self._split)
                self._split = into
            reports.append(self._apply(scan))
        return reports

    def on_scan(
        self,
        session: int,
        seq: int,
        stamp: float,
        landmark_ids: Sequence[int | None],
        measurements: FloatArray,
    ) -> UpdateReport | None:
        """Apply (or hold, or drop) one scan; the report when it was applied now."""
        reports = self._admitted("scan", session, (seq, stamp, list(landmark_ids), measurements))
        return reports[-1] if reports else None

    def _take_scan(
        self,
        seq: int,
        stamp: float,
        landmark_ids: Sequence[int | None],
        measurements: FloatArray,
    ) -> list[UpdateReport]:
        if self.scans.classify(seq) is None:
            return []
        ids = np.array([-1 if i is None else i for i in landmark_ids], dtype=np.intp)
        scan = _PendingScan(stamp, ids, np.asarray(measurements, dtype=np.float64).reshape(-1, 2))
        filter_time = -np.inf if self.stamp is None else self.stamp
        if stamp < filter_time - self.scan_tolerance:
            self.scans.counts.applied -= 1
            self.scans.counts.late += 1
            return []
        if stamp > filter_time + 1e-9:
            self._pending.append(scan)
            self._pending.sort(key=lambda s: s.stamp)
            if len(self._pending) > self.max_pending_scans:
                self._pending.pop(0)
                self.scans.counts.applied -= 1
                self.scans.counts.late += 1
            return []
        return [self._apply(scan)]

    def _apply(self, scan: _PendingScan) -> UpdateReport:
        report = self.slam.update(scan.measurements, scan.ids)
        self.last_report = report
        self.updates += 1
        return report

    def _release_scans(self) -> list[UpdateReport]:
        assert self.stamp is not None
        reports = []
        while self._pending and self._pending[0].stamp <= self.stamp + 1e-9:
            reports.append(self._apply(self._pending.pop(0)))
        return reports

    def __getstate__(self) -> dict[str, object]:
        """For a checkpoint: everything but the filter factory (a closure), which the owner
        gives back with ``reattach`` after loading."""
        state = self.__dict__.copy()
        state["_make_filter"] = None
        return state

    def reattach(self, make_filter: Callable[[], SLAMFilter]) -> None:
        self._make_filter = make_filter

    @property
    def joined_mid_run(self) -> bool:
        """True when the first odometry seen was not the robot's first: the filter started
        from the scenario's start pose while the robot was elsewhere, so its estimate is
        relative to where it joined, not to the start."""
        return self.first_odometry_seq is not None and self.first_odometry_seq > 0

    @property
    def pending_scans(self) -> int:
        return len(self._pending)
