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
        n, c = self.n, self.capacity
        self.means = np.zeros((n, c, 2))
        self.covariances = np.tile(np.eye(2), (n, c, 1, 1))
        self.valid = np.zeros((n, c), dtype=bool)
        self.log_odds = np.zeros((n, c))
        self.count = np.zeros(n, dtype=np.intp)

    def ensure_capacity(self, needed: int) -> None:
        capacity = self.means.shape[1]
        if needed <= capacity:
            return
        n, extra = self.n, max(needed, 2 * capacity) - capacity
        self.means = np.concatenate([self.means, np.zeros((n, extra, 2))], 1)
        self.covariances = np.concatenate(
            [self.covariances, np.tile(np.eye(2), (n, extra, 1, 1))], 1
        )
        self.valid = np.concatenate([self.valid, np.zeros((n, extra), dtype=bool)], 1)
        self.log_odds = np.concatenate([self.log_odds, np.zeros((n, extra))], 1)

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
