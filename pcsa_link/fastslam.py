"""FastSLAM 1.0, FastSLAM 2.0 (Bailey's form) and their PCSA, GFA and resample-move variants.

Everything is held as arrays over particles; the per-particle work of each stage runs in one
compiled kernel (``pcsa_link.kernels``), and no Python loop runs over particles:

    poses (N, 3), pose_covariances (N, 3, 3), landmark_means (N, C, 2),
    landmark_covariances (N, C, 2, 2), landmark_valid (N, C), log_weights (N,)

C is the landmark capacity; it grows by doubling as landmarks are added.

FastSLAM 2.0 as Bailey implements it (fastslam2_sim.m): ``predict`` moves each particle with
the measured control and propagates its pose covariance Pv ← Gv·Pv·Gvᵀ + Gu·Q·Guᵀ; ``update``
refines each particle's pose proposal over the re-observed landmarks one at a time
(Pv ← (Hvᵀ·Sf⁻¹·Hv + Pv⁻¹)⁻¹, xv ← xv + Pv·Hvᵀ·Sf⁻¹·ν, Sf = Hf·Pf·Hfᵀ + R), samples the pose
from N(xv, Pv), weights by likelihood·prior/proposal, updates each landmark EKF at the sampled
pose, initialises new landmarks, and resamples (stratified when N_eff < 0.75·N). FastSLAM 1.0
samples noisy controls in ``predict`` and weights by the likelihood alone.

PCSA-FastSLAM (and GFA): the move step acts on the sampled poses; the weight at a moved pose
is the FastSLAM 2.0 weight evaluated there against the particle's map (``move_weight=
"importance"``: likelihood·prior/proposal; ``"likelihood"``: the likelihood alone); the
landmark updates use the final pose. Resample-move: after resampling, Metropolis–Hastings on
the pose targeting p(z | x, map)·N(x; predicted mean, predicted covariance), then the landmark
updates.

Observations closer than ``min_range`` are dropped (a landmark at zero range has no bearing)
and counted in the update report.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcsa_link import kernels
from pcsa_link.geometry import PoseSpace, circular_mean, wrap_angle
from pcsa_link.moves import MoveContext, MoveStage, MoveStep
from pcsa_link.resampling import ResamplingPolicy, ResamplingRule, ResamplingScheme
from pcsa_link.validation import parse_enum, require_at_least, require_positive
from pcsa_link.vehicle import observation_jacobians
from pcsa_link.weights import ess_of_weights, normalise

__all__ = [
    "Association",
    "FastSLAM",
    "FastSLAMConfig",
    "LandmarkEstimate",
    "PoseEstimate",
    "Proposal",
    "UpdateReport",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

_POSE_FLOOR = 1e-12  # Bailey resets Pv to eps·I after sampling; we floor at this
POSE_SPACE = PoseSpace()


class Proposal(enum.StrEnum):
    FASTSLAM1 = "fastslam1"  # sample from the motion model
    FASTSLAM2 = "fastslam2"  # sample from the observation-refined Gaussian


class Association(enum.StrEnum):
    KNOWN = "known"  # landmark ids given (the paper's setting)
    UNKNOWN = "unknown"  # per-particle maximum likelihood with a gate


class MoveWeight(enum.StrEnum):
    IMPORTANCE = "importance"  # likelihood·prior/proposal at the moved pose
    LIKELIHOOD = "likelihood"  # likelihood alone at the moved pose


@dataclass(frozen=True)
class FastSLAMConfig:
    control_covariance: FloatArray  # Q (2, 2): speed, steering
    observation_covariance: FloatArray  # R (2, 2): range, bearing
    wheelbase: float
    n_particles: int = 100
    proposal: Proposal = Proposal.FASTSLAM2
    resampling: ResamplingRule = field(
        default_factory=lambda: ResamplingRule(
            ResamplingPolicy.ESS, 0.75, ResamplingScheme.STRATIFIED
        )
    )
    move: MoveStep | None = None
    move_weight: MoveWeight = MoveWeight.IMPORTANCE
    association: Association = Association.KNOWN
    # Unknown association: a re-observation when the Mahalanobis distance² d² to the nearest
    # landmark is below ``gate``, a new landmark above ``new_landmark`` (its weight factor is
    # the Gaussian density at d² = new_landmark), dropped in between (ambiguous). Wider than
    # χ²(2) quantiles on purpose: each particle's pose covariance is reset after every scan, so
    # at loop closure its drift against its own map exceeds what S says, and the χ²(2) pair
    # 9.21 / 13.82 turned such re-observations into duplicates (docs/algorithms.md).
    gate: float = 60.0
    new_landmark: float = 2000.0
    # Unknown association, landmark existence (Montemerlo's log-odds): a new landmark starts
    # provisional at ``existence_initial``; each scan it is re-observed adds
    # ``existence_hit``; each scan it is predicted inside the sensor's field of view (range and
    # bearing shrunk by the margins) and no observation fell within ``new_landmark`` of it
    # subtracts ``existence_miss``. It is confirmed (in the served map) from
    # ``existence_confirm`` and removed below zero; the log-odds are capped at
    # ``existence_max`` so a landmark a drifted particle has duplicated is removed within a few
    # scans. A scan with no observation counts. Without ``sensor_range`` no landmark is ever
    # predicted visible, so none is removed.
    sensor_range: float | None = None
    sensor_half_fov: float = math.pi
    visibility_margin_range: float = 2.0  # m
    visibility_margin_bearing: float = math.radians(10.0)
    existence_initial: float = 1.0
    existence_hit: float = 1.0
    existence_miss: float = 1.0
    existence_confirm: float = 3.0
    existence_max: float = 8.0
    min_range: float = 1e-3
    initial_capacity: int = 64

    def __post_init__(self) -> None:
        require_at_least(self.n_particles, 1, "n_particles")
        require_positive(self.wheelbase, "wheelbase")
        require_positive(self.min_range, "min_range")
        require_positive(self.gate, "gate")
        if not self.new_landmark >= self.gate:
            raise ValueError(f"new_landmark must be ≥ gate ({self.gate}), got {self.new_landmark}")
        if self.sensor_range is not None:
            require_positive(self.sensor_range, "sensor_range")
        if not 0.0 < self.sensor_half_fov <= math.pi:
            raise ValueError(f"sensor_half_fov must be in (0, π], got {self.sensor_half_fov}")
        for name in ("visibility_margin_range", "visibility_margin_bearing"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and ≥ 0, got {value}")
        for name in ("existence_initial", "existence_hit", "existence_miss"):
            require_positive(getattr(self, name), name)
        if not self.existence_initial <= self.existence_confirm <= self.existence_max:
            raise ValueError(
                "existence log-odds must satisfy existence_initial ≤ existence_confirm ≤ "
                f"existence_max, got {self.existence_initial}, {self.existence_confirm}, "
                f"{self.existence_max}"
            )
        for name in ("control_covariance", "observation_covariance"):
            matrix = np.asarray(getattr(self, name), dtype=np.float64)
            if matrix.shape != (2, 2) or not np.allclose(matrix, matrix.T):
                raise ValueError(f"{name} must be a symmetric 2×2 matrix")
            if np.any(np.linalg.eigvalsh(matrix) < 0):
                raise ValueError(f"{name} must be positive semi-definite")
        if np.any(np.linalg.eigvalsh(self.observation_covariance) <= 0):
            raise ValueError("observation_covariance must be positive definite")
        object.__setattr__(self, "proposal", parse_enum(Proposal, self.proposal, "proposal"))
        object.__setattr__(
            self, "association", parse_enum(Association, self.association, "association")
        )
        object.__setattr__(
            self, "move_weight", parse_enum(MoveWeight, self.move_weight, "move_weight")
        )


@dataclass(frozen=True)
class PoseEstimate:
    mean: FloatArray  # (3,) x, y, heading
    covariance: FloatArray  # (3, 3)


@dataclass(frozen=True)
class LandmarkEstimate:
    landmark_id: int
    mean: FloatArray  # (2,)
    covariance: FloatArray  # (2, 2)


@dataclass(frozen=True)
class UpdateReport:
    matched: int  # observation-particle pairs used as re-observations (summed over particles)
    new: int  # landmarks initialised (summed over particles)
    ambiguous: int  # pairs neither matched nor new (unknown association only)
    dropped: int  # observations rejected before association (range < min_range, not finite)
    ess: float  # after weighting and any move, before resampling
    resampled: bool
    moves_accepted: int = 0  # move-step proposals kept (PCSA, GFA, resample-move)
    moves_proposed: int = 0


def _inv2(m: FloatArray) -> FloatArray:
    """Inverse of stacked 2×2 matrices (…, 2, 2)."""
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    det = a * d - b * c
    inv = np.empty_like(m)
    inv[..., 0, 0] = d / det
    inv[..., 0, 1] = -b / det
    inv[..., 1, 0] = -c / det
    inv[..., 1, 1] = a / det
    return inv


def _symmetric(m: FloatArray) -> FloatArray:
    result: FloatArray = 0.5 * (m + np.swapaxes(m, -1, -2))
    return result


class _ScanLikelihood:
    """log p(z | x, map) of one scan for candidate poses, against the map as it is now
    (``kernels.scan_log_likelihood``: every re-observed feature, S in closed form)."""

    def __init__(self, slam: FastSLAM, z: FloatArray, slots: IntArray, matched: BoolArray):
        self.args = (z, slots, matched, slam.landmark_means, slam.landmark_covariances, slam._r)
        self.any = bool(matched.any())

    def __call__(self, poses: FloatArray) -> FloatArray:
        if not self.any:
            return np.zeros(poses.shape[0])
        result: FloatArray = kernels.scan_log_likelihood(poses, *self.args)
        return result


class _PoseGaussian:
    """N(mean_i, cov_i) over poses, one per particle, factored once for repeated evaluation."""

    def __init__(self, mean: FloatArray, cov: FloatArray) -> None:
        self.mean = mean
        self.chol = _cholesky3(cov)

    def log_pdf(self, poses: FloatArray) -> FloatArray:
        result: FloatArray = kernels.gaussian_log_pdf(poses, self.mean, self.chol)
        return result


def _cholesky3(covariances: FloatArray) -> FloatArray:
    """Lower Cholesky factors of stacked 3×3 covariances, jittered one by one where round-off
    broke them (``kernels.cholesky3``)."""
    chol, failed = kernels.cholesky3(covariances)
    if failed >= 0:
        raise np.linalg.LinAlgError(
            f"pose covariance of particle {failed} is not positive definite: "
            f"{covariances[failed].tolist()}"
        )
    result: FloatArray = chol
    return result


def _safe_cholesky(covariance: FloatArray) -> FloatArray:
    """Cholesky factors of stacked SPD matrices, adding jitter where round-off broke them."""
    sym = _symmetric(covariance)
    try:
        chol: FloatArray = np.asarray(np.linalg.cholesky(sym), dtype=np.float64)
        return chol
    except np.linalg.LinAlgError:
        d = sym.shape[-1]
        scale = np.maximum(np.abs(np.diagonal(sym, axis1=-2, axis2=-1)).max(axis=-1), 1e-12)
        for jitter in (1e-12, 1e-9, 1e-6, 1e-3):
            try:
                eye = np.eye(d) * (jitter * scale)[..., None, None]
                chol = np.linalg.cholesky(sym + eye)
                return chol
            except np.linalg.LinAlgError:
                continue
        raise


class FastSLAM:
    """One robot's particle filter over poses and landmark maps."""

    def __init__(
        self,
        config: FastSLAMConfig,
        rng: np.random.Generator,
        initial_pose: FloatArray | None = None,
    ) -> None:
        self.config = config
        self.rng = rng
        n = config.n_particles
        start = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=float)
        self.poses: FloatArray = np.tile(start, (n, 1))
        self.pose_covariances: FloatArray = np.tile(np.eye(3) * _POSE_FLOOR, (n, 1, 1))
        capacity = require_at_least(config.initial_capacity, 1, "initial_capacity")
        self.landmark_means: FloatArray = np.zeros((n, capacity, 2))
        self.landmark_covariances: FloatArray = np.tile(np.eye(2), (n, capacity, 1, 1))
        self.landmark_valid: BoolArray = np.zeros((n, capacity), dtype=bool)
        # existence log-odds per landmark (unknown association; see FastSLAMConfig)
        self.landmark_log_odds: FloatArray = np.zeros((n, capacity))
        self.landmark_count: IntArray = np.zeros(n, dtype=np.intp)
        self.log_weights: FloatArray = np.full(n, -math.log(n))
        self.known_slots: dict[int, int] = {}  # landmark id → slot (known association)
        # FastSLAM 2.0 control steps whose covariance propagation is still to be applied
        self._pending: list[tuple[float, float, float, FloatArray]] = []
        self._rows = np.arange(n)
        self._r = np.asarray(config.observation_covariance, dtype=np.float64)
        self._q = np.asarray(config.control_covariance, dtype=np.float64)
        self._q_chol = _safe_cholesky(self._q + np.eye(2) * 1e-300)
        self._log_new = -0.5 * (config.new_landmark + math.log(np.linalg.det(2 * np.pi * self._r)))

    @property
    def n_particles(self) -> int:
        return self.config.n_particles

    # -- prediction -----------------------------------------------------------------------
    def predict(self, speed: float, steer: float, dt: float) -> None:
        """Move every particle by one control period with the measured (speed, steer)."""
        if not (math.isfinite(speed) and math.isfinite(steer) and math.isfinite(dt)) or dt < 0:
            raise ValueError(f"control must be finite with dt ≥ 0, got {speed}, {steer}, {dt}")
        if dt == 0.0:
            return
        wb = self.config.wheelbase
        poses = self.poses
        if self.config.proposal is Proposal.FASTSLAM2:
            # one control for every particle; the heading is wrapped when the pending
            # covariance steps are applied (at the next scan, or after 256 steps)
            self._pending.append((speed, steer, dt, poses[:, 2].copy()))
            self.poses = kernels.move_poses(poses, speed * dt, steer, wb)
            if len(self._pending) >= 256:  # bound the memory of a long silence
                self._flush_covariance()
            return
        noise = self.rng.standard_normal((self.n_particles, 2)) @ self._q_chol.T
        travel = (speed + noise[:, 0]) * dt
        steers = steer + noise[:, 1]
        angle = steers + poses[:, 2]
        moved = np.empty_like(poses)
        moved[:, 0] = poses[:, 0] + travel * np.cos(angle)
        moved[:, 1] = poses[:, 1] + travel * np.sin(angle)
        moved[:, 2] = wrap_angle(poses[:, 2] + travel * np.sin(steers) / wb)
        self.poses = moved

    def _flush_covariance(self) -> None:
        """Apply the pending control steps to the pose covariances, all at once:
        Pv ← Gv·Pv·Gvᵀ + Gu·Q·Guᵀ per step (``kernels.propagate_covariances``), the headings
        wrapped."""
        if not self._pending:
            return
        speeds = np.array([p[0] for p in self._pending])
        steers = np.array([p[1] for p in self._pending])
        dts = np.array([p[2] for p in self._pending])
        headings = np.stack([p[3] for p in self._pending])  # (K, N), before each step
        self._pending.clear()
        self.poses[:, 2] = wrap_angle(self.poses[:, 2])
        self.pose_covariances = kernels.propagate_covariances(
            self.pose_covariances, speeds, steers, dts, headings, self._q, self.config.wheelbase
        )

    # -- update ---------------------------------------------------------------------------
    def update(
        self, measurements: FloatArray, landmark_ids: IntArray | None = None
    ) -> UpdateReport:
        """Incorporate one scan: measurements (k, 2) of range and bearing, ids (k,) if known."""
        z = np.asarray(measurements, dtype=np.float64).reshape(-1, 2)
        keep = np.isfinite(z).all(axis=1) & (z[:, 0] >= self.config.min_range)
        ids = None
        if self.config.association is Association.KNOWN:
            if landmark_ids is None:
                raise ValueError("known data association needs landmark ids")
            ids = np.asarray(landmark_ids).reshape(-1)
            if ids.shape[0] != z.shape[0]:
                raise ValueError("landmark_ids and measurements differ in length")
            keep &= ids >= 0
            # one observation per landmark and scan: a repeated id is dropped, not used
            # against a landmark that this very scan would initialise
            first = np.zeros(ids.shape[0], dtype=bool)
            first[np.unique(ids, return_index=True)[1]] = True
            keep &= first
            ids = ids[keep]
        dropped = int((~keep).sum())
        z = z[keep].copy()
        z[:, 1] = wrap_angle(z[:, 1])
        k = z.shape[0]
        n = self.n_particles
        if k == 0:
            if self.config.association is Association.UNKNOWN:  # nothing seen is evidence too
                none = np.zeros((n, 0), dtype=np.intp)
                self._update_existence(none, none.astype(bool), none.astype(bool), none)
            ess = ess_of_weights(normalise(self.log_weights)[1])
            return UpdateReport(0, 0, 0, dropped, ess, False)

        self._flush_covariance()
        predicted, predicted_cov = self.poses, self.pose_covariances
        if ids is not None:
            slots, matched, new = self._associate_known(ids)
            nearest = slots
        else:
            slots, matched, new, nearest = self._associate_unknown(z, predicted, predicted_cov)

        prior_log_weights = self.log_weights
        fastslam2 = self.config.proposal is Proposal.FASTSLAM2
        if fastslam2:
            mean, cov = self._refine_proposal(z, slots, matched, predicted, predicted_cov)
            sampled = self._sample_gaussian(mean, cov, self.rng)
        else:
            mean, cov, sampled = predicted, predicted_cov, predicted
        log_new = self._log_new * new.sum(axis=1)  # unknown association: new-landmark likelihood
        move = self.config.move
        # the weight of a pose: likelihood·prior/proposal (eq. 2), or, for a move step
        # configured so, the likelihood against the particle's map alone
        with_ratio = fastslam2 and (
            move is None
            or move.stage is MoveStage.AFTER_RESAMPLING
            or self.config.move_weight is MoveWeight.IMPORTANCE
        )

        if with_ratio:  # factored once per update, evaluated at every candidate pose
            prior_density = _PoseGaussian(predicted, predicted_cov)
            proposal_density = _PoseGaussian(mean, cov)

        likelihood = _ScanLikelihood(self, z, slots, matched)  # the map is fixed until the update

        def weight_at(poses: FloatArray) -> FloatArray:
            score: FloatArray = prior_log_weights + log_new + likelihood(poses)
            if with_ratio:
                score = score + prior_density.log_pdf(poses) - proposal_density.log_pdf(poses)
            return score

        poses, log_weights = sampled, weight_at(sampled)
        accepted = proposed = 0
        if move is not None and move.stage is MoveStage.BEFORE_RESAMPLING:

            def redraw(chosen: IntArray, generator: np.random.Generator) -> FloatArray:
                return self._sample_gaussian(mean[chosen], cov[chosen], generator)

            context = MoveContext(weight_at, redraw, POSE_SPACE)
            result = move(poses, log_weights, context, self.rng)
            poses, log_weights = result.states, result.log_weights
            accepted, proposed = result.accepted, result.proposed

        self.log_weights, weights = normalise(log_weights)
        ess = ess_of_weights(weights)
        self.poses = poses
        self.pose_covariances = np.tile(np.eye(3) * _POSE_FLOOR, (n, 1, 1))
        if move is not None and move.stage is MoveStage.AFTER_RESAMPLING:
            ancestors = self._resample_if_needed(weights, ess)
            if ancestors is not None:
                predicted, predicted_cov = predicted[ancestors], predicted_cov[ancestors]
                slots, matched, new = slots[ancestors], matched[ancestors], new[ancestors]
                nearest = nearest[ancestors]

            prior_density = _PoseGaussian(predicted, predicted_cov)
            resampled_likelihood = _ScanLikelihood(self, z, slots, matched)

            def posterior(candidates: FloatArray) -> FloatArray:
                return resampled_likelihood(candidates) + prior_density.log_pdf(candidates)

            context = MoveContext(posterior, None, POSE_SPACE)
            result = move(self.poses, self.log_weights, context, self.rng)
            self.poses = result.states
            accepted, proposed = result.accepted, result.proposed
            self._update_landmarks(z, slots, matched, new, nearest)
        else:
            self._update_landmarks(z, slots, matched, new, nearest)
            ancestors = self._resample_if_needed(weights, ess)
        return UpdateReport(
            matched=int(matched.sum()),
            new=int(new.sum()),
            ambiguous=int((~matched & ~new).sum()),
            dropped=dropped,
            ess=ess,
            resampled=ancestors is not None,
            moves_accepted=accepted,
            moves_proposed=proposed,
        )

    @staticmethod
    def _sample_gaussian(mean: FloatArray, cov: FloatArray, rng: np.random.Generator) -> FloatArray:
        """One pose from N(mean_i, cov_i) for each row, heading wrapped."""
        eps = rng.standard_normal(mean.shape)
        sample: FloatArray = kernels.sample_gaussian(mean, _cholesky3(cov), eps)
        return sample

    # -- association ----------------------------------------------------------------------
    def _associate_known(self, ids: IntArray) -> tuple[IntArray, BoolArray, BoolArray]:
        n, k = self.n_particles, ids.shape[0]
        slots = np.empty(k, dtype=np.intp)
        is_new = np.zeros(k, dtype=bool)
        for j, landmark_id in enumerate(ids.tolist()):
            if landmark_id in self.known_slots:
                slots[j] = self.known_slots[landmark_id]
            else:
                slot = len(self.known_slots)
                self.known_slots[landmark_id] = slot
                slots[j] = slot
                is_new[j] = True
        self._ensure_capacity(len(self.known_slots))
        return (
            np.broadcast_to(slots, (n, k)).copy(),
            np.broadcast_to(~is_new, (n, k)).copy(),
            np.broadcast_to(is_new, (n, k)).copy(),
        )

    def _associate_unknown(
        self, z: FloatArray, poses: FloatArray, pose_covs: FloatArray
    ) -> tuple[IntArray, BoolArray, BoolArray, IntArray]:
        """Per particle and observation: the landmark of least Mahalanobis distance, gated.

        Returns slots, matched and new (N, k), and the nearest landmark's slot of every
        observation within ``new_landmark`` of it, matched or not (−1 elsewhere): the
        landmarks this scan may have seen, which the existence update does not count as
        missed."""
        n, k = self.n_particles, z.shape[0]
        slots = np.full((n, k), -1, dtype=np.intp)
        nearest = np.full((n, k), -1, dtype=np.intp)
        matched = np.zeros((n, k), dtype=bool)
        new = np.zeros((n, k), dtype=bool)
        counts = self.landmark_count.copy()
        have_map = counts.max(initial=0) > 0  # landmarks added during this scan are not matched
        if have_map:
            used = int(counts.max())
            lm = self.landmark_means[:, :used].reshape(-1, 2)
            lm_cov = self.landmark_covariances[:, :used].reshape(-1, 2, 2)
            rep_poses = np.repeat(poses, used, axis=0)
            zp, hv, hf = observation_jacobians(rep_poses, lm)
            s = (
                hf @ lm_cov @ np.swapaxes(hf, 1, 2)
                + hv @ np.repeat(pose_covs, used, axis=0) @ np.swapaxes(hv, 1, 2)
                + self._r
            )
            s_inv = _inv2(s).reshape(n, used, 2, 2)
            zp = zp.reshape(n, used, 2)
            valid = self.landmark_valid[:, :used]
        for j in range(k):
            if have_map:
                v = z[j] - zp
                v[..., 1] = wrap_angle(v[..., 1])
                d2 = np.einsum("nci,ncij,ncj->nc", v, s_inv, v)
                d2 = np.where(valid, d2, np.inf)
                best = np.argmin(d2, axis=1)
                best_d2 = d2[self._rows, best]
            else:
                best = np.zeros(n, dtype=np.intp)
                best_d2 = np.full(n, np.inf)
            matched[:, j] = best_d2 < self.config.gate
            slots[matched[:, j], j] = best[matched[:, j]]
            near = best_d2 <= self.config.new_landmark
            nearest[near, j] = best[near]
            new[:, j] = best_d2 > self.config.new_landmark
            slots[new[:, j], j] = counts[new[:, j]]
            counts = counts + new[:, j]
        self._ensure_capacity(int(counts.max(initial=0)))
        return slots, matched, new, nearest

    def _ensure_capacity(self, needed: int) -> None:
        capacity = self.landmark_means.shape[1]
        if needed <= capacity:
            return
        new_capacity = max(needed, 2 * capacity)
        n = self.n_particles
        extra = new_capacity - capacity
        self.landmark_means = np.concatenate([self.landmark_means, np.zeros((n, extra, 2))], 1)
        self.landmark_covariances = np.concatenate(
            [self.landmark_covariances, np.tile(np.eye(2), (n, extra, 1, 1))], 1
        )
        self.landmark_valid = np.concatenate(
            [self.landmark_valid, np.zeros((n, extra), dtype=bool)], 1
        )
        self.landmark_log_odds = np.concatenate([self.landmark_log_odds, np.zeros((n, extra))], 1)

    # -- the pieces of an update ----------------------------------------------------------
    def _refine_proposal(
        self,
        z: FloatArray,
        slots: IntArray,
        matched: BoolArray,
        mean: FloatArray,
        cov: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Bailey's sample_proposal: sequential EKF refinement of each particle's pose
        (``kernels.refine_proposal``); the inputs are left as they are."""
        refined: tuple[FloatArray, FloatArray] = kernels.refine_proposal(
            mean, cov, z, slots, matched, self.landmark_means, self.landmark_covariances, self._r
        )
        return refined

    def _update_landmarks(
        self,
        z: FloatArray,
        slots: IntArray,
        matched: BoolArray,
        new: BoolArray,
        nearest: IntArray,
    ) -> None:
        """EKF update of re-observed landmarks (Bailey's KF_cholesky_update) and
        initialisation of new ones at the final poses (``kernels.update_landmarks``); with
        unknown association, the existence log-odds after them."""
        kernels.update_landmarks(
            self.poses,
            z,
            slots,
            matched,
            new,
            self.landmark_means,
            self.landmark_covariances,
            self.landmark_valid,
            self._r,
        )
        if self.config.association is Association.UNKNOWN:
            self.landmark_count = self.landmark_count + new.sum(axis=1)
            self._update_existence(slots, matched, new, nearest)

    def _update_existence(
        self, slots: IntArray, matched: BoolArray, new: BoolArray, nearest: IntArray
    ) -> None:
        """Montemerlo's landmark existence log-odds, one scan (see ``FastSLAMConfig``):
        re-observed landmarks gain, landmarks predicted visible from the final pose that no
        observation came near lose, new ones start provisional, those below zero are removed."""
        cfg = self.config
        used = int(self.landmark_count.max(initial=0))
        if used == 0:
            return
        n = self.n_particles
        rows = np.broadcast_to(self._rows[:, None], slots.shape)
        hit = np.zeros((n, used), dtype=bool)
        hit[rows[matched], slots[matched]] = True
        born = np.zeros((n, used), dtype=bool)
        born[rows[new], slots[new]] = True
        near = nearest >= 0
        explained = hit | born
        explained[rows[near], nearest[near]] = True
        valid = self.landmark_valid[:, :used]
        log_odds = self.landmark_log_odds[:, :used]
        if cfg.sensor_range is not None:
            delta = self.landmark_means[:, :used] - self.poses[:, None, :2]
            distance = np.hypot(delta[..., 0], delta[..., 1])
            bearing = wrap_angle(np.arctan2(delta[..., 1], delta[..., 0]) - self.poses[:, None, 2])
            visible = (
                valid
                & (distance < cfg.sensor_range - cfg.visibility_margin_range)
                & (np.abs(bearing) < cfg.sensor_half_fov - cfg.visibility_margin_bearing)
            )
            log_odds -= cfg.existence_miss * (visible & ~explained)
        log_odds += cfg.existence_hit * (hit & ~born)
        np.minimum(log_odds, cfg.existence_max, out=log_odds)
        log_odds[born] = cfg.existence_initial
        valid &= log_odds >= 0.0

    def _resample_if_needed(self, weights: FloatArray, ess: float) -> IntArray | None:
        """Resample every per-particle array if the rule says so; the ancestors, or None."""
        rule = self.config.resampling
        if not rule.should_resample(ess, self.n_particles):
            return None
        ancestors = rule.resampler(weights, self.n_particles, self.rng)
        self.poses = self.poses[ancestors]
        self.pose_covariances = self.pose_covariances[ancestors]
        self.landmark_means = self.landmark_means[ancestors]
        self.landmark_covariances = self.landmark_covariances[ancestors]
        self.landmark_valid = self.landmark_valid[ancestors]
        self.landmark_log_odds = self.landmark_log_odds[ancestors]
        self.landmark_count = self.landmark_count[ancestors]
        self.log_weights = np.full(self.n_particles, -math.log(self.n_particles))
        return ancestors

    # -- estimates ------------------------------------------------------------------------
    def weights(self) -> FloatArray:
        return normalise(self.log_weights)[1]

    def effective_sample_size(self) -> float:
        return ess_of_weights(self.weights())

    def pose_estimate(self) -> PoseEstimate:
        """Weighted mean pose (circular mean heading) and the particles' covariance about it."""
        w = self.weights()
        mean = np.empty(3)
        mean[:2] = w @ self.poses[:, :2]
        mean[2] = circular_mean(self.poses[:, 2], w)
        delta = POSE_SPACE.difference(self.poses, mean)
        cov = _symmetric(np.einsum("n,ni,nj->ij", w, delta, delta))
        return PoseEstimate(mean, cov)

    def pose_mean(self) -> FloatArray:
        """The estimated pose (3,), cheaply: Σ w·p for x, y (eq. 5), circular mean heading."""
        mean: FloatArray = kernels.weighted_pose_mean(self.poses, self.log_weights)
        return mean  # log-weights are kept normalised

    def position_diversity(self) -> float:
        """Fraction of distinct particle positions (1: all differ; 1/N: one survivor)."""
        return float(np.unique(self.poses[:, :2], axis=0).shape[0] / self.n_particles)

    def landmark_estimates(self) -> list[LandmarkEstimate]:
        """The map. Known association: the particles' mixture per landmark id (moment-matched).
        Unknown association: the confirmed landmarks of the highest-weight particle (existence
        log-odds ≥ ``existence_confirm``), ids by slot."""
        w = self.weights()
        result = []
        if self.config.association is Association.KNOWN:
            for landmark_id, slot in sorted(self.known_slots.items()):
                means = self.landmark_means[:, slot]
                mean = w @ means
                delta = means - mean
                cov = np.einsum("n,nij->ij", w, self.landmark_covariances[:, slot])
                cov = _symmetric(cov + np.einsum("n,ni,nj->ij", w, delta, delta))
                result.append(LandmarkEstimate(landmark_id, mean, cov))
            return result
        best = int(np.argmax(w))
        confirmed = self.landmark_valid[best] & (
            self.landmark_log_odds[best] >= self.config.existence_confirm
        )
        for slot in np.flatnonzero(confirmed).tolist():
            result.append(
                LandmarkEstimate(
                    slot,
                    self.landmark_means[best, slot].copy(),
                    self.landmark_covariances[best, slot].copy(),
                )
            )
        return result
