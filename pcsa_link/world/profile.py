"""A robot profile: what an estimator must know about a real robot, apart from any simulation.

Its motion model and noise, its sensor's noise and range, its start pose and how sure that
is, which observed ids are landmarks, and the χ² gate each observation of a known landmark
must pass. Radians and SI units throughout, full covariance matrices. Validated by pydantic
(a bad field stops at load time with the field named); ``pcsa_link.io.load_profile`` reads it
from a TOML or JSON file (``--robot-profile``), and ``make_slam`` builds any estimator from it.

A diff-drive robot's noise is given as densities: ``speed_density`` σ_v in m/s·√s and
``turn_density`` σ_ω in rad/s·√s, so a step of Δt has control noise σ²/Δt and the assumed
drift does not depend on the odometry's rate (``pcsa_link.motion.diff_drive``).
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pcsa_link.motion.diff_drive import DiffDriveModel
from pcsa_link.motion.vehicle_model import BicycleModel, MotionModel
from pcsa_link.world.scenario import Scenario

__all__ = ["MotionKind", "RobotProfile"]

FloatArray = NDArray[np.float64]


class MotionKind(enum.StrEnum):
    DIFF_DRIVE = "diff-drive"  # controls: forward speed, turn rate
    BICYCLE = "bicycle"  # controls: speed, steering angle (Bailey's simulator)


class RobotProfile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1)
    description: str = ""
    motion: MotionKind = MotionKind.DIFF_DRIVE
    speed_density: float = Field(0.05, ge=0, description="σ_v, m/s·√s (diff-drive)")
    turn_density: float = Field(0.1, ge=0, description="σ_ω, rad/s·√s (diff-drive)")
    wheelbase: float = Field(1.0, gt=0, description="m (bicycle)")
    speed_noise: float = Field(0.3, ge=0, description="σV per step, m/s (bicycle)")
    steer_noise: float = Field(0.05, ge=0, description="σG per step, rad (bicycle)")
    range_noise: float = Field(0.1, gt=0, description="σr, m")
    bearing_noise: float = Field(0.05, gt=0, description="σb, rad")
    sensor_range: float | None = Field(None, gt=0, description="m; None: unlimited")
    sensor_half_fov: float = Field(math.pi, gt=0, le=math.pi, description="rad")
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y in m, heading in rad
    start_covariance: list[list[float]] = Field(
        default_factory=lambda: [[0.0] * 3 for _ in range(3)], description="3×3, m², rad²"
    )
    landmark_ids: list[int] | None = Field(None, description="observed ids that are landmarks")
    starts: dict[str, tuple[float, float, float]] = Field(
        default_factory=dict, description="robot id → its start pose, where robots differ"
    )
    huber: float | None = Field(
        1.345, gt=0, description="iSAM2's Huber k on range-bearing factors; None: Gaussian"
    )
    gate: float | None = Field(
        13.8, gt=0, description="χ²(2) on a known landmark's innovation; None: no gate"
    )

    @field_validator("start_pose")
    @classmethod
    def _finite_pose(cls, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"must be finite, got {pose}")
        return pose

    @field_validator("start_covariance")
    @classmethod
    def _covariance(cls, rows: list[list[float]]) -> list[list[float]]:
        matrix = np.asarray(rows, dtype=np.float64)
        if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
            raise ValueError("must be a finite 3×3 matrix")
        if not np.allclose(matrix, matrix.T) or np.any(np.linalg.eigvalsh(matrix) < -1e-15):
            raise ValueError("must be symmetric positive semi-definite")
        return rows

    @property
    def start(self) -> FloatArray:
        return np.asarray(self.start_pose, dtype=np.float64)

    @property
    def start_cov(self) -> FloatArray:
        return np.asarray(self.start_covariance, dtype=np.float64)

    @property
    def control_covariance(self) -> FloatArray:
        """Diff-drive: the densities diag(σ_v², σ_ω²); bicycle: Q = diag(σV², σG²)."""
        if self.motion is MotionKind.DIFF_DRIVE:
            return np.diag([self.speed_density**2, self.turn_density**2])
        return np.diag([self.speed_noise**2, self.steer_noise**2])

    @property
    def observation_covariance(self) -> FloatArray:
        return np.diag([self.range_noise**2, self.bearing_noise**2])

    @property
    def takes_turn_rate(self) -> bool:
        """Its odometry's second control is a turn rate (diff-drive), not a steering angle."""
        return self.motion is MotionKind.DIFF_DRIVE

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> RobotProfile:
        """The simulated scenario's own models as a profile: the bicycle and its noise per
        step, the sensor, the start (certain), no gate, Gaussian noise in iSAM2. Every
        estimator built from it is the one ``make_slam`` builds from the scenario."""
        return cls(
            name=scenario.name,
            description=f"the models of the simulated scenario {scenario.name}",
            motion=MotionKind.BICYCLE,
            wheelbase=scenario.wheelbase,
            speed_noise=scenario.speed_noise,
            steer_noise=math.radians(scenario.steer_noise_deg),
            range_noise=scenario.range_noise,
            bearing_noise=math.radians(scenario.bearing_noise_deg),
            sensor_range=scenario.sensor_range,
            sensor_half_fov=scenario.sensor_half_fov,
            start_pose=tuple(float(v) for v in scenario.start),
            huber=None,
            gate=None,
        )

    def start_for(self, robot_id: str, course_start: FloatArray) -> RobotProfile:
        """The profile for robot ``robot_id`` where the scenario starts it at ``course_start``
        (x, y, heading in rad): its own entry in ``starts`` if it has one, else the profile's
        ``start_pose`` if the profile sets one, else the course's start (a profile used on the
        simulator, whose robots start where the course puts them)."""
        if robot_id in self.starts or "start_pose" in self.model_fields_set:
            return self.for_robot(robot_id)
        pose = tuple(float(v) for v in course_start)
        return self.model_copy(update={"start_pose": pose})

    def motion_model(self) -> MotionModel:
        if self.motion is MotionKind.DIFF_DRIVE:
            return DiffDriveModel(self.control_covariance)
        return BicycleModel(self.wheelbase, self.control_covariance)

    def for_robot(self, robot_id: str) -> RobotProfile:
        """The profile with ``robot_id``'s own start pose, if ``starts`` gives one."""
        if robot_id not in self.starts:
            return self
        return self.model_copy(update={"start_pose": self.starts[robot_id]})

    def is_landmark(self, ident: int) -> bool:
        return self.landmark_ids is None or ident in self.landmark_ids
