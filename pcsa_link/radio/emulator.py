"""The wireless link's impairment model: per message, per direction, time given as an argument.

The profile (what impairments, how much) is ``pcsa_link.radio.profile``; this module applies
one. A message entering the link at time t leaves it at zero, one or more later times, possibly
altered. ``LinkEmulator.submit(t, payload, distance)`` returns those deliveries; the service
shell schedules them on a real clock. Every random draw comes from the emulator's own
generator, seeded by the profile, so the same seed and inputs give every message the same fate.

The stages, in the order a message meets them (netem's order where netem has the stage):
1. outage: a scheduled blackout window or a manual ``down`` drops the message;
2. radio: log-distance path loss with log-normal shadowing gives the received power at the
   robot's distance from the base station; SNR → bit error rate (BPSK, Q(√(2·SNR))) →
   message loss 1 − (1 − BER)^bits; beyond ``max_range`` nothing arrives;
3. loss: random (with netem's correlation), Gilbert–Elliott (netem ``gemodel p r 1-h 1-k``)
   or the 4-state Markov model (netem ``loss state p13 p31 p32 p23 p14``);
4. corruption: one random bit flipped;
5. duplication: a second copy;
6. delay and jitter (uniform, normal, pareto, paretonormal, with correlation), or, for a
   reorder candidate, no delay at all (netem ``reorder p gap g``);
7. rate limit: serialisation at ``bits_per_second`` with per-message overhead, tail drop past
   ``queue_limit`` waiting messages;
8. slotting: messages released in bursts at slot boundaries (netem ``slot``).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcsa_link.radio.profile import (
    DelayDistribution,
    GilbertElliottLoss,
    LinkProfile,
    NoLoss,
    Radio,
    RandomLoss,
)

__all__ = ["Delivery", "DropCause", "LinkEmulator", "LinkStats"]


class DropCause(enum.StrEnum):
    OUTAGE = "outage"
    RADIO = "radio"
    LOSS = "loss"
    QUEUE = "queue"


@dataclass(frozen=True)
class Delivery:
    time: float  # when the message leaves the link, s
    payload: bytes
    duplicate: bool = False
    corrupted: bool = False
    reordered: bool = False


@dataclass
class LinkStats:
    sent: int = 0
    delivered: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: {c.value: 0 for c in DropCause})
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))

    def percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else math.nan

    def to_dict(self, queue_depth: int) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": dict(self.dropped),
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "corrupted": self.corrupted,
            "queue_depth": queue_depth,
            "latency_ms": {f"p{q}": self.percentile_ms(q) for q in (50, 90, 99)},
        }


def _pareto_unit(rng: np.random.Generator) -> float:
    """A Pareto (shape 3) draw shifted and scaled to zero mean and unit variance."""
    shape = 3.0
    mean = shape / (shape - 1.0)
    sd = math.sqrt(shape / ((shape - 1.0) ** 2 * (shape - 2.0)))
    return (float(rng.pareto(shape)) + 1.0 - mean) / sd


class LinkEmulator:
    """One direction of the link. Not thread-safe: the shell serialises calls."""

    def __init__(self, profile: LinkProfile | None = None) -> None:
        self.stats = LinkStats()
        self._profile = LinkProfile()
        self.set_profile(profile if profile is not None else LinkProfile())

    @property
    def profile(self) -> LinkProfile:
        return self._profile

    def set_profile(self, profile: LinkProfile) -> None:
        """Takes effect on the next message; a new seed restarts the random stream."""
        if profile.seed != self._profile.seed or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(profile.seed)
        self._profile = profile
        self._loss_state = 1  # Gilbert–Elliott: 1 good, 2 bad; 4-state: 1..4
        self._last_loss_draw = float(self.rng.random())
        self._last_jitter = 0.0
        self._since_reorder = 0
        self._link_free_at = -math.inf
        self._queue: deque[float] = deque()  # departure times of messages in the rate queue
        self._next_slot: float | None = None
        self._slot_count = 0

    def reset(self) -> None:
        self.stats = LinkStats()
        self._profile = self._profile.model_copy()
        self.rng = np.random.default_rng(self._profile.seed)
        self.set_profile(self._profile)

    def queue_depth(self, now: float) -> int:
        while self._queue and self._queue[0] <= now:
            self._queue.popleft()
        return len(self._queue)

    # -- the stages ------------------------------------------------------------------------
    def submit(self, t: float, payload: bytes, distance: float | None = None) -> list[Delivery]:
        """The fate of a message entering at ``t`` (s), robot ``distance`` m from the base."""
        profile, stats = self._profile, self.stats
        stats.sent += 1
        if profile.down or any(start <= t < end for start, end in profile.outages):
            stats.dropped[DropCause.OUTAGE] += 1
            return []
        if (
            profile.radio is not None
            and distance is not None
            and self._radio_drops(profile.radio, distance, len(payload))
        ):
            stats.dropped[DropCause.RADIO] += 1
            return []
        if self._lost(profile):
            stats.dropped[DropCause.LOSS] += 1
            return []
        corrupted = profile.corrupt > 0 and self.rng.random() < profile.corrupt
        if corrupted:
            payload = self._flip_bit(payload)
            stats.corrupted += 1
        copies = 2 if profile.duplicate > 0 and self.rng.random() < profile.duplicate else 1
        deliveries = []
        for copy in range(copies):
            reordered, delay = self._delay(profile)
            leave = self._rate_limit(profile, t + delay, len(payload))
            if leave is None:
                stats.dropped[DropCause.QUEUE] += 1
                continue
            leave = self._slot(profile, leave)
            deliveries.append(Delivery(leave, payload, copy == 1, corrupted, reordered))
            stats.delivered += 1
            stats.latencies_ms.append(1e3 * (leave - t))
            stats.reordered += reordered
        stats.duplicated += max(0, len(deliveries) - 1)
        return deliveries

    def _radio_drops(self, radio: Radio, distance: float, size: int) -> bool:
        if distance > radio.max_range_m:
            return True
        snr_db = radio.mean_snr_db(distance) + radio.shadowing_sd_db * float(
            self.rng.standard_normal()
        )
        snr = 10.0 ** (snr_db / 10.0)
        ber = 0.5 * math.erfc(math.sqrt(snr))  # BPSK: Q(√(2·SNR))
        bits = 8 * size
        delivery = math.exp(bits * math.log1p(-min(ber, 1.0 - 1e-16)))
        return bool(self.rng.random() >= delivery)

    def _lost(self, profile: LinkProfile) -> bool:
        model = profile.loss
        if isinstance(model, NoLoss):
            return False
        u = float(self.rng.random())
        if isinstance(model, RandomLoss):
            # netem's correlated generator: u' = c·u_last + (1 − c)·u
            u = model.correlation * self._last_loss_draw + (1.0 - model.correlation) * u
            self._last_loss_draw = u
            return u < model.probability
        if isinstance(model, GilbertElliottLoss):
            bad = self._loss_state == 2
            lost = float(self.rng.random()) < (model.loss_bad if bad else model.loss_good)
            if bad and u < model.recovery:
                self._loss_state = 1
            elif not bad and u < model.p:
                self._loss_state = 2
            return lost
        # the 4-state model: the fate is decided by the transition (netem's loss_4state)
        state = self._loss_state
        if state == 1:
            if u < model.p14:
                self._loss_state = 4
                return True
            if u < model.p14 + model.p13:
                self._loss_state = 3
                return True
            return False
        if state == 2:
            if u < model.p23:
                self._loss_state = 3
                return True
            return False
        if state == 3:
            if u < model.p32:
                self._loss_state = 2
                return False
            if u < model.p32 + model.p31:
                self._loss_state = 1
                return False
            return True
        self._loss_state = 1  # state 4: an isolated loss is followed by a success
        return False

    def _flip_bit(self, payload: bytes) -> bytes:
        if not payload:
            return payload
        data = bytearray(payload)
        bit = int(self.rng.integers(8 * len(data)))
        data[bit // 8] ^= 1 << (bit % 8)
        return bytes(data)

    def _delay(self, profile: LinkProfile) -> tuple[bool, float]:
        """(reordered, delay in s)."""
        reorder = profile.reorder
        self._since_reorder += 1
        candidate = reorder.probability > 0 and self._since_reorder >= reorder.gap
        if candidate and self.rng.random() < reorder.probability:
            self._since_reorder = 0
            return True, 0.0
        delay = profile.delay
        if delay.jitter_ms == 0.0:
            return False, delay.mean_ms / 1e3
        kind = delay.distribution
        if kind is DelayDistribution.UNIFORM:
            unit = float(self.rng.uniform(-1.0, 1.0))
        elif kind is DelayDistribution.NORMAL:
            unit = float(self.rng.standard_normal())
        elif kind is DelayDistribution.PARETO:
            unit = _pareto_unit(self.rng)
        else:
            unit = (
                float(self.rng.standard_normal())
                if self.rng.random() < 0.25
                else _pareto_unit(self.rng)
            )
        jitter = delay.jitter_ms * unit
        jitter = delay.correlation * self._last_jitter + (1.0 - delay.correlation) * jitter
        self._last_jitter = jitter
        return False, max(0.0, delay.mean_ms + jitter) / 1e3

    def _rate_limit(self, profile: LinkProfile, ready: float, size: int) -> float | None:
        rate = profile.rate
        if rate is None:
            return ready
        if self.queue_depth(ready) >= rate.queue_limit:
            return None
        start = max(ready, self._link_free_at)
        leave = start + 8.0 * (size + rate.overhead_bytes) / rate.bits_per_second
        self._link_free_at = leave
        self._queue.append(leave)
        return leave

    def _slot(self, profile: LinkProfile, ready: float) -> float:
        slot = profile.slot
        if slot is None:
            return ready
        if self._next_slot is None:
            self._next_slot = ready + float(self.rng.uniform(slot.min_ms, slot.max_ms)) / 1e3
        while self._next_slot < ready or self._slot_count >= slot.packets:
            self._next_slot += float(self.rng.uniform(slot.min_ms, slot.max_ms)) / 1e3
            self._slot_count = 0
        self._slot_count += 1
        return self._next_slot
