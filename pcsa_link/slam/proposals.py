"""FastSLAM's pose proposals: where each particle's pose is drawn from, given a control and a
scan. A proposal predicts (with the control) and draws (with the scan); FastSLAM's update
weights the drawn poses by likelihood·prior/proposal when the proposal is not the prior.

- ``MotionProposal`` (FastSLAM 1.0): each particle moved by its own noisy control, drawn from
  N(u, Q); the scan does not shape the draw, so the weight is the likelihood alone.
- ``RefinedGaussianProposal`` (FastSLAM 2.0, Bailey's form): every particle moved by the
  measured control, its pose covariance carried along (Pv ← Gv·Pv·Gvᵀ + Gu·Q·Guᵀ, deferred to
  the next scan); at a scan the Gaussian is refined over the re-observed landmarks one at a
  time (Bailey's sample_proposal) and the pose drawn from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion import kernels
from pcsa_link.slam.config import Proposal

if TYPE_CHECKING:
    from pcsa_link.slam.fastslam import FastSLAM
    from pcsa_link.slam.landmarks import ScanAssociation

__all__ = [
    "MotionProposal",
    "PoseDraw",
    "PoseGaussian",
    "PoseProposal",
    "RefinedGaussianProposal",
    "cholesky3",
    "make_proposal",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class PoseDraw:
    """The poses drawn for one scan and the Gaussian they were drawn from."""

    sampled: FloatArray  # (N, 3)
    mean: FloatArray  # (N, 3)
    covariance: FloatArray  # (N, 3, 3)


class PoseProposal(Protocol):
    kind: Proposal
    weighs_by_ratio: bool  # the weight carries prior/proposal (the draw is not the prior)

    def predict(self, slam: FastSLAM, speed: float, steer: float, dt: float) -> None: ...

    def flush(self, slam: FastSLAM) -> None: ...

    def draw(self, slam: FastSLAM, z: FloatArray, association: ScanAssociation) -> PoseDraw: ...

    def redraw(self, draw: PoseDraw, chosen: IntArray, rng: np.random.Generator) -> FloatArray:
        """Fresh poses for the particles ``chosen`` (a move's dead cells), from the draw's
        Gaussian."""
        ...


class MotionProposal:
    kind = Proposal.FASTSLAM1
    weighs_by_ratio = False

    def predict(self, slam: FastSLAM, speed: float, steer: float, dt: float) -> None:
        speeds, steers = slam.vehicle.sample_controls(speed, steer, slam.n_particles, slam.rng)
        slam.poses = slam.vehicle.step(slam.poses, speeds, steers, dt)

    def flush(self, slam: FastSLAM) -> None:
        return None

    def draw(self, slam: FastSLAM, z: FloatArray, association: ScanAssociation) -> PoseDraw:
        return PoseDraw(slam.poses, slam.poses, slam.pose_covariances)

    def redraw(self, draw: PoseDraw, chosen: IntArray, rng: np.random.Generator) -> FloatArray:
        return sample_gaussian(draw.mean[chosen], draw.covariance[chosen], rng)


class RefinedGaussianProposal:
    kind = Proposal.FASTSLAM2
    weighs_by_ratio = True
    MAX_PENDING = 256  # control steps held before their covariance steps are applied

    def __init__(self) -> None:
        # control steps (speed, steer, dt, headings before) whose covariance step is pending
        self.pending: list[tuple[float, float, float, FloatArray]] = []

    def predict(self, slam: FastSLAM, speed: float, steer: float, dt: float) -> None:
        # one control for every particle; the heading is wrapped when the pending covariance
        # steps are applied (at the next scan, or after MAX_PENDING steps)
        self.pending.append((speed, steer, dt, slam.poses[:, 2].copy()))
        slam.poses = slam.vehicle.move(slam.poses, speed, steer, dt)
        if len(self.pending) >= self.MAX_PENDING:  # bound the memory of a long silence
            self.flush(slam)

    def flush(self, slam: FastSLAM) -> None:
        """Apply the pending control steps to the pose covariances, the headings wrapped."""
        if not self.pending:
            return
        speeds = np.array([p[0] for p in self.pending])
        steers = np.array([p[1] for p in self.pending])
        dts = np.array([p[2] for p in self.pending])
        headings = np.stack([p[3] for p in self.pending])  # (K, N), before each step
        self.pending.clear()
        slam.poses[:, 2] = wrap_angle(slam.poses[:, 2])
        slam.pose_covariances = slam.vehicle.propagate(
            slam.pose_covariances, speeds, steers, dts, headings
        )

    def draw(self, slam: FastSLAM, z: FloatArray, association: ScanAssociation) -> PoseDraw:
        maps = slam.maps
        mean, cov = slam.sensor.refine(
            slam.poses,
            slam.pose_covariances,
            z,
            association.slots,
            association.matched,
            maps.means,
            maps.covariances,
        )
        return PoseDraw(sample_gaussian(mean, cov, slam.rng), mean, cov)

    def redraw(self, draw: PoseDraw, chosen: IntArray, rng: np.random.Generator) -> FloatArray:
        return sample_gaussian(draw.mean[chosen], draw.covariance[chosen], rng)


def make_proposal(kind: Proposal) -> PoseProposal:
    return RefinedGaussianProposal() if kind is Proposal.FASTSLAM2 else MotionProposal()


def cholesky3(covariances: FloatArray) -> FloatArray:
    """Lower Cholesky factors of stacked 3×3 covariances, jittered one by one where round-off
    broke them (``kernels.cholesky3``); ``LinAlgError`` naming the particle otherwise."""
    chol, failed = kernels.cholesky3(covariances)
    if failed >= 0:
        raise np.linalg.LinAlgError(
            f"pose covariance of particle {failed} is not positive definite: "
            f"{covariances[failed].tolist()}"
        )
    result: FloatArray = chol
    return result


def sample_gaussian(mean: FloatArray, cov: FloatArray, rng: np.random.Generator) -> FloatArray:
    """One pose from N(mean_i, cov_i) for each row, heading wrapped."""
    eps = rng.standard_normal(mean.shape)
    sample: FloatArray = kernels.sample_gaussian(mean, cholesky3(cov), eps)
    return sample


class PoseGaussian:
    """N(mean_i, cov_i) over poses, one per particle, factored once for repeated evaluation."""

    def __init__(self, mean: FloatArray, cov: FloatArray) -> None:
        self.mean = mean
        self.chol = cholesky3(cov)

    def log_pdf(self, poses: FloatArray) -> FloatArray:
        result: FloatArray = kernels.gaussian_log_pdf(poses, self.mean, self.chol)
        return result
