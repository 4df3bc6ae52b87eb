"""One simulated run filtered and scored: ``filter_run`` steps an estimator through a run
(the one run loop, ``pcsa_link.runs``) and returns its ``RunMetrics`` (online error, smoothed
error where there is one, error after rigid alignment, the NEES band share, landmarks,
timing) and its ``TrajectoryTrace`` for the figures and TUM export."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.metrics import (
    aligned_position_errors,
    fraction_in_band,
    landmark_rmse_by_id,
    landmark_rmse_nearest,
    position_errors,
    rmse,
)
from pcsa_link.runs import Estimates, ScanNEES, drive
from pcsa_link.slam.fastslam import Association
from pcsa_link.slam.interface import SLAMFilter
from pcsa_link.world.scenario import Scenario
from pcsa_link.world.simulation import SimulatedRun

__all__ = ["RunMetrics", "TrajectoryTrace", "filter_run"]

FloatArray = NDArray[np.float64]
Clock = Callable[[], float]


@dataclass(frozen=True)
class TrajectoryTrace:
    """What a filter estimated over a run, for figures and TUM export."""

    estimates: FloatArray  # (K, 3) pose estimate after each control step
    landmark_ids: NDArray[np.intp]  # (M',)
    landmark_means: FloatArray  # (M', 2)


@dataclass(frozen=True)
class RunMetrics:
    mean_error: float  # mean of eq. 19 over the run
    error_variance: float
    rmse_x: float
    rmse_y: float
    landmark_rmse: float
    final_error: float
    seconds: float  # wall time of the filter alone
    steps: int
    duration: float  # simulated seconds
    landmarks_mapped: int = 0  # in the filter's map at the end
    landmarks_seen: int = 0  # distinct true landmarks the sensor saw during the run
    smoothed_error: float = math.nan  # mean of eq. 19 over the smoothed trajectory (if one)
    aligned_error: float = math.nan  # mean of eq. 19 after the best rigid alignment
    nees_inside: float = math.nan  # fraction of scans with pose NEES in the χ²(3) 99% band

    @property
    def landmark_count_error(self) -> int:
        """Landmarks mapped − landmarks seen (unknown association: > 0 is an invented one)."""
        return self.landmarks_mapped - self.landmarks_seen

    @property
    def real_time_factor(self) -> float:
        return self.duration / self.seconds if self.seconds > 0 else math.inf

    @property
    def ms_per_step(self) -> float:
        return 1e3 * self.seconds / self.steps

    def to_dict(self) -> dict[str, float | None]:
        return {
            "mean_error": self.mean_error,
            "error_variance": self.error_variance,
            "rmse_x": self.rmse_x,
            "rmse_y": self.rmse_y,
            "landmark_rmse": self.landmark_rmse,
            "final_error": self.final_error,
            "seconds": self.seconds,
            "steps": self.steps,
            "duration": self.duration,
            "real_time_factor": self.real_time_factor,
            "landmarks_mapped": self.landmarks_mapped,
            "landmarks_seen": self.landmarks_seen,
            "smoothed_error": _finite_or_none(self.smoothed_error),
            "aligned_error": self.aligned_error,
            "nees_inside": _finite_or_none(self.nees_inside),
        }


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def filter_run(
    slam: SLAMFilter, run: SimulatedRun, scenario: Scenario, clock: Clock
) -> tuple[RunMetrics, TrajectoryTrace]:
    """Step ``slam`` through a simulated run; time the filter, then score it: the online
    estimates after every step, the smoothed trajectory where the algorithm has one (at its
    poses' times), the pose NEES after every scan."""
    collected, nees = Estimates(run.steps), ScanNEES(run.true_poses)
    start = clock()
    drive(slam, run, collected, nees)
    seconds = clock() - start
    estimates = collected.poses
    truth = run.true_poses[1:]
    errors = position_errors(estimates, truth)
    landmarks = slam.landmark_estimates()
    ids = np.array([lm.landmark_id for lm in landmarks], dtype=np.intp)
    means = np.array([lm.mean for lm in landmarks]).reshape(-1, 2)
    if slam.association is Association.KNOWN:
        landmark_rmse = landmark_rmse_by_id(means, ids, scenario.landmark_array)
    else:
        landmark_rmse = landmark_rmse_nearest(means, scenario.landmark_array)
    smoothed = slam.smoothed_trajectory()
    smoothed_error = math.nan
    if smoothed is not None:
        steps = np.rint(smoothed.times / run.dt).astype(np.intp)
        smoothed_error = float(position_errors(smoothed.poses, run.true_poses[steps]).mean())
    metrics = RunMetrics(
        mean_error=float(errors.mean()),
        error_variance=float(errors.var(ddof=1)) if errors.size > 1 else 0.0,
        rmse_x=rmse(estimates, truth, 0),
        rmse_y=rmse(estimates, truth, 1),
        landmark_rmse=landmark_rmse,
        final_error=float(errors[-1]),
        seconds=seconds,
        steps=run.steps,
        duration=run.duration,
        landmarks_mapped=int(ids.size),
        landmarks_seen=run.landmarks_seen(),
        smoothed_error=smoothed_error,
        aligned_error=float(aligned_position_errors(estimates, truth).mean()),
        nees_inside=fraction_in_band(np.array(nees.values)),
    )
    return metrics, TrajectoryTrace(estimates, ids, means)
