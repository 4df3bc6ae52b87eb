"""Scenarios as data: the map, the course and every vehicle, sensor and noise parameter.

Validated by pydantic; a bad field stops at load time with the field named. Reading the file
(and resolving a referenced map) is done by ``pcsa_link.io.load_scenario``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["Scenario"]

FloatArray = NDArray[np.float64]
Point = tuple[float, float]


class Scenario(BaseModel):
    """A simulated world and vehicle. Angles in degrees in the file, radians in properties."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1)
    description: str = ""
    landmarks: list[Point] = Field(min_length=1)
    waypoints: list[Point] = Field(min_length=1)
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y in m; heading in degrees
    speed: float = Field(3.0, gt=0, description="m/s")
    wheelbase: float = Field(4.0, gt=0, description="m")
    max_steer_deg: float = Field(30.0, gt=0, lt=90)
    max_steer_rate_deg: float = Field(20.0, gt=0, description="degrees per second")
    control_period: float = Field(0.025, gt=0, description="s")
    speed_noise: float = Field(0.3, ge=0, description="σV, m/s")
    steer_noise_deg: float = Field(3.0, ge=0, description="σG, degrees")
    range_noise: float = Field(0.1, ge=0, description="σr, m")
    bearing_noise_deg: float = Field(1.0, ge=0, description="σb, degrees")
    sensor_range: float = Field(30.0, gt=0, description="m")
    sensor_half_fov_deg: float = Field(90.0, gt=0, le=180)
    observe_every: int = Field(8, ge=1, description="control periods between scans")
    waypoint_reach: float = Field(1.0, gt=0, description="m")
    loops: int = Field(2, ge=1)
    max_duration: float = Field(3600.0, gt=0, description="s; a course not done by then stops")

    @field_validator("landmarks", "waypoints")
    @classmethod
    def _finite(cls, points: list[Point]) -> list[Point]:
        for i, (x, y) in enumerate(points):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"point {i} is not finite: ({x}, {y})")
        return points

    @property
    def landmark_array(self) -> FloatArray:
        return np.asarray(self.landmarks, dtype=np.float64)

    @property
    def waypoint_array(self) -> FloatArray:
        return np.asarray(self.waypoints, dtype=np.float64)

    @property
    def start(self) -> FloatArray:
        x, y, heading = self.start_pose
        return np.array([x, y, math.radians(heading)])

    @property
    def max_steer(self) -> float:
        return math.radians(self.max_steer_deg)

    @property
    def max_steer_rate(self) -> float:
        return math.radians(self.max_steer_rate_deg)

    @property
    def control_covariance(self) -> FloatArray:
        """Q = diag(σV², σG²)."""
        return np.diag([self.speed_noise**2, math.radians(self.steer_noise_deg) ** 2])

    @property
    def observation_covariance(self) -> FloatArray:
        """R = diag(σr², σb²)."""
        return np.diag([self.range_noise**2, math.radians(self.bearing_noise_deg) ** 2])

    @property
    def sensor_half_fov(self) -> float:
        return math.radians(self.sensor_half_fov_deg)

    @property
    def observation_period(self) -> float:
        return self.observe_every * self.control_period
