"""Dead reckoning: the measured controls integrated through the vehicle model, the scans
ignored. The floor every estimator must beat; its covariance grows as the control noise
propagated (Gv·P·Gvᵀ + Gu·Q·Guᵀ), so its NEES says whether that growth is honest."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pcsa_link.landmarks import LandmarkEstimate
from pcsa_link.slam_api import (
    JointSLAMConfig,
    PoseEstimate,
    UpdateReport,
    check_control,
    usable_observations,
)
from pcsa_link.vehicle import predict_gaussian

__all__ = ["DeadReckoning"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class DeadReckoning:
    def __init__(self, config: JointSLAMConfig, initial_pose: FloatArray | None = None) -> None:
        self.config = config
        self.pose: FloatArray = np.zeros(3)
        if initial_pose is not None:
            self.pose[:] = np.asarray(initial_pose, dtype=float)
        self.covariance: FloatArray = np.zeros((3, 3))

    association = property(lambda self: self.config.association)
    n_particles = property(lambda self: 1)
    known_slots = property(lambda self: {})  # it maps nothing

    def predict(self, speed: float, steer: float, dt: float) -> None:
        check_control(speed, steer, dt)
        if dt == 0.0:
            return
        cfg = self.config
        self.pose, self.covariance, _ = predict_gaussian(
            self.pose, self.covariance, speed, steer, dt, cfg.wheelbase, cfg.control_covariance
        )

    def flush_prediction(self) -> None:
        """Nothing deferred."""

    def update(
        self, measurements: FloatArray, landmark_ids: IntArray | None = None
    ) -> UpdateReport:
        """Checks the scan as every estimator does, and uses none of it."""
        cfg = self.config
        z, _, dropped = usable_observations(
            measurements, landmark_ids, cfg.association, cfg.min_range
        )
        return UpdateReport(0, 0, int(z.shape[0]), dropped, 1.0, False)

    def pose_mean(self) -> FloatArray:
        return self.pose.copy()

    def pose_estimate(self) -> PoseEstimate:
        return PoseEstimate(self.pose.copy(), self.covariance.copy())

    def landmark_estimates(self) -> list[LandmarkEstimate]:
        return []

    def effective_sample_size(self) -> float:
        return 1.0

    def particles(self) -> None:
        """None: one Gaussian, no particles."""
        return None

    def smoothed_trajectory(self) -> None:
        return None
