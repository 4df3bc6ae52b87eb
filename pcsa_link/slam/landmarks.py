"""Every particle's landmark map, held as arrays, and the data association against it.

    means (N, C, 2), covariances (N, C, 2, 2), valid (N, C), log_odds (N, C), count (N,)

C is the capacity; it grows by doubling as landmarks are added. Known association keeps one
slot per landmark id, shared by all particles (``known_slots``). Unknown association gives
each observation, per particle, the landmark of least Mahalanobis distance d², gated
(re-observed below ``gate``, new above ``new_landmark``, ambiguous between), and keeps
Montemerlo's existence log-odds per landmark (``FastSLAMConfig`` states the rule).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion.sensor_model import RangeBearingSensor
from pcsa_link.slam.config import FastSLAMConfig

__all__ = ["LandmarkEstimate", "ParticleMaps", "ScanAssociation"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class LandmarkEstimate:
    landmark_id: int
    mean: FloatArray  # (2,)
    covariance: FloatArray  # (2, 2)


@dataclass(frozen=True)
class ScanAssociation:
    """One scan's observations (k) against every particle's map (N, k)."""

    slots: IntArray  # the landmark each observation updates or initialises
    matched: BoolArray  # a re-observation
    new: BoolArray  # a new landmark
    nearest: IntArray  # unknown association: the nearest landmark within new_landmark, or −1

    def take(self, ancestors: IntArray) -> ScanAssociation:
        return ScanAssociation(
            self.slots[ancestors],
            self.matched[ancestors],
            self.new[ancestors],
            self.nearest[ancestors],
        )


_SLOTTED = ("means", "covariances", "valid", "log_odds")  # the (N, C, …) arrays
_WIDTH = "_pickled_capacity"


def _initial_fill(n: int, slots: int) -> dict[str, NDArray[np.generic]]:
    """What ``ParticleMaps`` puts in slots no landmark has used yet."""
    return {
        "means": np.zeros((n, slots, 2)),
        "covariances": np.tile(np.eye(2), (n, slots, 1, 1)),
        "valid": np.zeros((n, slots), dtype=bool),
        "log_odds": np.zeros((n, slots)),
    }


@dataclass
class ParticleMaps:
    n: int
    capacity: int
    means: FloatArray = field(init=False)
    covariances: FloatArray = field(init=False)
    valid: BoolArray = field(init=False)
    log_odds: FloatArray = field(init=False)
    count: IntArray = field(init=False)
    known_slots: dict[int, int] = field(default_factory=dict)  # id → slot (known association)

    def __post_init__(self) -> None:
        for name, initial in _initial_fill(self.n, self.capacity).items():
            setattr(self, name, initial)
        self.count = np.zeros(self.n, dtype=np.intp)

    # -- pickling (a checkpoint): slots no particle has touched are left out -----------------
    def __getstate__(self) -> dict[str, object]:
        """The state without the trailing slots that still hold the initial fill in every
        particle (most of the capacity, after it doubled); ``__setstate__`` puts them back,
        so the arrays come back bit for bit."""
        state = dict(self.__dict__)
        width, kept = self.means.shape[1], self._touched()
        for name in _SLOTTED:
            state[name] = np.ascontiguousarray(state[name][:, :kept])
        state[_WIDTH] = width
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        state = dict(state)
        width = state.pop(_WIDTH, None)  # absent: pickled whole (a checkpoint from before)
        self.__dict__.update(state)
        if width is None:
            return
        rows, kept = self.means.shape[:2]
        shapes = {name: getattr(self, name).shape[:2] for name in _SLOTTED}
        if (
            not isinstance(width, int)
            or not kept <= width
            or set(shapes.values()) != {(rows, kept)}
        ):
            raise ValueError(f"a landmark map pickled inconsistently: {width!r} slots, {shapes}")
        self._widen(width - kept)

    def _touched(self) -> int:
        """One past the last slot any particle has written (exactly: by the bits, so −0.0 is
        not taken for the fill's 0.0)."""
        fill = _initial_fill(1, 1)
        untouched = (
            ~self.means.view(np.uint64).any(axis=(0, 2))
            & (self.covariances.view(np.uint64) == fill["covariances"].view(np.uint64)).all(
                axis=(0, 2, 3)
            )
            & ~self.valid.any(axis=0)
            & ~self.log_odds.view(np.uint64).any(axis=0)
        )
        written = np.flatnonzero(~untouched)
        return int(written[-1]) + 1 if written.size else 0

    def ensure_capacity(self, needed: int) -> None:
        capacity = self.means.shape[1]
        if needed <= capacity:
            return
        self._widen(max(needed, 2 * capacity) - capacity)

    def _widen(self, extra: int) -> None:
        """``extra`` more slots at the end of every particle's map, holding the initial fill."""
        fill = _initial_fill(self.means.shape[0], extra)
        for name in _SLOTTED:
            setattr(self, name, np.concatenate([getattr(self, name), fill[name]], 1))

    def resample(self, ancestors: IntArray) -> None:
        self.means = self.means[ancestors]
        self.covariances = self.covariances[ancestors]
        self.valid = self.valid[ancestors]
        self.log_odds = self.log_odds[ancestors]
        self.count = self.count[ancestors]

    # -- association ------------------------------------------------------------------------
    def associate_known(self, ids: IntArray) -> ScanAssociation:
        k = ids.shape[0]
        slots = np.empty(k, dtype=np.intp)
        is_new = np.zeros(k, dtype=bool)
        for j, landmark_id in enumerate(ids.tolist()):
            if landmark_id not in self.known_slots:
                self.known_slots[landmark_id] = len(self.known_slots)
                is_new[j] = True
            slots[j] = self.known_slots[landmark_id]
        self.ensure_capacity(len(self.known_slots))
        shape = (self.n, k)
        every = np.broadcast_to(slots, shape).copy()
        return ScanAssociation(
            every,
            np.broadcast_to(~is_new, shape).copy(),
            np.broadcast_to(is_new, shape).copy(),
            every,
        )

    def associate_unknown(
        self,
        z: FloatArray,
        poses: FloatArray,
        pose_covariances: FloatArray,
        sensor: RangeBearingSensor,
        config: FastSLAMConfig,
    ) -> ScanAssociation:
        """Per particle and observation: the landmark of least Mahalanobis distance, gated;
        ``nearest`` keeps every observation's nearest landmark within ``new_landmark``,
        matched or not: the landmarks this scan may have seen, not counted as missed."""
        n, k = self.n, z.shape[0]
        slots = np.full((n, k), -1, dtype=np.intp)
        nearest = np.full((n, k), -1, dtype=np.intp)
        matched = np.zeros((n, k), dtype=bool)
        new = np.zeros((n, k), dtype=bool)
        counts = self.count.copy()
        used = int(counts.max(initial=0))  # landmarks added during this scan are not matched
        rows = np.arange(n)
        if used:
            zp, s_inv = sensor.innovations(
                np.repeat(poses, used, axis=0),
                np.repeat(pose_covariances, used, axis=0),
                self.means[:, :used].reshape(-1, 2),
                self.covariances[:, :used].reshape(-1, 2, 2),
            )
            zp, s_inv = zp.reshape(n, used, 2), s_inv.reshape(n, used, 2, 2)
        for j in range(k):
            if used:
                v = z[j] - zp
                v[..., 1] = wrap_angle(v[..., 1])
                d2 = np.einsum("nci,ncij,ncj->nc", v, s_inv, v)
                d2 = np.where(self.valid[:, :used], d2, np.inf)
                best = np.argmin(d2, axis=1)
                best_d2 = d2[rows, best]
            else:
                best, best_d2 = np.zeros(n, dtype=np.intp), np.full(n, np.inf)
            matched[:, j] = best_d2 < config.gate
            slots[matched[:, j], j] = best[matched[:, j]]
            near = best_d2 <= config.new_landmark
            nearest[near, j] = best[near]
            new[:, j] = best_d2 > config.new_landmark
            if config.max_landmarks is not None:  # a full map takes no more landmarks
                new[:, j] &= counts < config.max_landmarks
            slots[new[:, j], j] = counts[new[:, j]]
            counts = counts + new[:, j]
        self.ensure_capacity(int(counts.max(initial=0)))
        return ScanAssociation(slots, matched, new, nearest)

    # -- updates ----------------------------------------------------------------------------
    def update(
        self, poses: FloatArray, z: FloatArray, a: ScanAssociation, sensor: RangeBearingSensor
    ) -> None:
        """EKF update of re-observed landmarks (Bailey's KF_cholesky_update) and
        initialisation of new ones at the final poses (the sensor's kernel)."""
        sensor.update_landmarks(
            poses, z, a.slots, a.matched, a.new, self.means, self.covariances, self.valid
        )

    def update_existence(
        self,
        poses: FloatArray,
        a: ScanAssociation,
        sensor: RangeBearingSensor,
        config: FastSLAMConfig,
    ) -> None:
        """Montemerlo's existence log-odds, one scan: re-observed landmarks gain, landmarks
        predicted visible from the final pose that no observation came near lose, new ones
        start provisional, those below zero are removed."""
        self.count = self.count + a.new.sum(axis=1)
        used = int(self.count.max(initial=0))
        if used == 0:
            return
        rows = np.broadcast_to(np.arange(self.n)[:, None], a.slots.shape)
        hit = np.zeros((self.n, used), dtype=bool)
        hit[rows[a.matched], a.slots[a.matched]] = True
        born = np.zeros((self.n, used), dtype=bool)
        born[rows[a.new], a.slots[a.new]] = True
        near = a.nearest >= 0
        explained = hit | born
        explained[rows[near], a.nearest[near]] = True
        valid = self.valid[:, :used]
        log_odds = self.log_odds[:, :used]
        visible = valid & sensor.visible(
            poses,
            self.means[:, :used],
            config.visibility_margin_range,
            config.visibility_margin_bearing,
        )
        log_odds -= config.existence_miss * (visible & ~explained)
        log_odds += config.existence_hit * (hit & ~born)
        np.minimum(log_odds, config.existence_max, out=log_odds)
        log_odds[born] = config.existence_initial
        valid &= log_odds >= 0.0

    # -- the map ----------------------------------------------------------------------------
    def known_estimates(self, weights: FloatArray) -> list[LandmarkEstimate]:
        """The particles' mixture per landmark id, moment-matched."""
        if not self.known_slots:
            return []
        ids, slots = zip(*sorted(self.known_slots.items()), strict=True)
        means = self.means[:, list(slots)]  # (N, L, 2): every landmark at once
        mean = np.einsum("n,nlk->lk", weights, means)
        delta = means - mean
        cov = np.einsum("n,nlij->lij", weights, self.covariances[:, list(slots)])
        cov = cov + np.einsum("n,nli,nlj->lij", weights, delta, delta)
        cov = 0.5 * (cov + cov.transpose(0, 2, 1))
        return [LandmarkEstimate(landmark_id, mean[k], cov[k]) for k, landmark_id in enumerate(ids)]

    def confirmed_estimates(self, particle: int, confirm: float) -> list[LandmarkEstimate]:
        """The landmarks of one particle with existence log-odds ≥ ``confirm``, ids by slot."""
        confirmed = self.valid[particle] & (self.log_odds[particle] >= confirm)
        return [
            LandmarkEstimate(
                slot, self.means[particle, slot].copy(), self.covariances[particle, slot].copy()
            )
            for slot in np.flatnonzero(confirmed).tolist()
        ]
