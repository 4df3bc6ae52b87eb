"""Vehicle, steering and range-bearing sensor models of Bailey's FastSLAM simulator.

Motion (eq. 17 in Bailey's form, REFERENCE.md), wheelbase B, speed V, steering angle G:
    x' = x + V·Δt·cos(G + φ),  y' = y + V·Δt·sin(G + φ),  φ' = wrap(φ + V·Δt·sin(G)/B)
Observation (eq. 18): range r = ‖m − p‖, bearing b = wrap(atan2(m_y − y, m_x − x) − φ).
All functions are vectorised over leading dimensions and pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle, wrap_scalar

__all__ = [
    "WaypointFollower",
    "inverse_observation",
    "motion_jacobians",
    "observation_jacobians",
    "observe",
    "vehicle_step",
    "visible_landmarks",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def vehicle_step(
    poses: FloatArray,
    speed: FloatArray | float,
    steer: FloatArray | float,
    dt: float,
    wheelbase: float,
) -> FloatArray:
    """Poses (..., 3) after one control period; speed and steer broadcast against poses[..., 0]."""
    heading = poses[..., 2]
    travel = np.asarray(speed) * dt
    angle = np.asarray(steer) + heading
    moved = np.empty(np.broadcast_shapes(poses.shape, (*np.shape(travel), 3)))
    moved[..., 0] = poses[..., 0] + travel * np.cos(angle)
    moved[..., 1] = poses[..., 1] + travel * np.sin(angle)
    moved[..., 2] = wrap_angle(heading + travel * np.sin(steer) / wheelbase)
    return moved


def motion_jacobians(
    poses: FloatArray, speed: float, steer: float, dt: float, wheelbase: float
) -> tuple[FloatArray, FloatArray]:
    """∂f/∂pose (N, 3, 3) and ∂f/∂(V, G) (N, 3, 2) of ``vehicle_step`` at each pose."""
    n = poses.shape[0]
    angle = steer + poses[:, 2]
    s, c = np.sin(angle), np.cos(angle)
    vdt = speed * dt
    gv = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    gv[:, 0, 2] = -vdt * s
    gv[:, 1, 2] = vdt * c
    gu = np.zeros((n, 3, 2))
    gu[:, 0, 0] = dt * c
    gu[:, 1, 0] = dt * s
    gu[:, 2, 0] = dt * math.sin(steer) / wheelbase
    gu[:, 0, 1] = -vdt * s
    gu[:, 1, 1] = vdt * c
    gu[:, 2, 1] = vdt * math.cos(steer) / wheelbase
    return gv, gu


def predict_gaussian(
    pose: FloatArray,
    covariance: FloatArray,
    speed: float,
    steer: float,
    dt: float,
    wheelbase: float,
    control_covariance: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One control period for a Gaussian pose (3,), (3, 3): the moved pose, its covariance
    Gv·P·Gvᵀ + Gu·Q·Guᵀ (made symmetric), and Gv (for cross-covariances)."""
    gv, gu = (m[0] for m in motion_jacobians(pose[None], speed, steer, dt, wheelbase))
    moved = vehicle_step(pose[None], speed, steer, dt, wheelbase)[0]
    p = gv @ covariance @ gv.T + gu @ control_covariance @ gu.T
    return moved, 0.5 * (p + p.T), gv


def observe(poses: FloatArray, landmarks: FloatArray) -> FloatArray:
    """Predicted (range, bearing) (..., 2) of landmarks (..., 2) from poses (..., 3)."""
    dx = landmarks[..., 0] - poses[..., 0]
    dy = landmarks[..., 1] - poses[..., 1]
    z = np.empty((*dx.shape, 2))
    z[..., 0] = np.hypot(dx, dy)
    z[..., 1] = wrap_angle(np.arctan2(dy, dx) - poses[..., 2])
    return z


def observation_jacobians(
    poses: FloatArray, landmarks: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Predicted z (N, 2), ∂z/∂pose Hv (N, 2, 3) and ∂z/∂landmark Hf (N, 2, 2).

    Ranges below 1e-9 m are floored there to keep the Jacobians finite; callers drop such
    observations before they get here (a landmark at zero range has no bearing).
    """
    dx = landmarks[:, 0] - poses[:, 0]
    dy = landmarks[:, 1] - poses[:, 1]
    d2 = np.maximum(dx * dx + dy * dy, 1e-18)
    d = np.sqrt(d2)
    n = poses.shape[0]
    z = np.empty((n, 2))
    z[:, 0] = d
    z[:, 1] = wrap_angle(np.arctan2(dy, dx) - poses[:, 2])
    hf = np.empty((n, 2, 2))
    hf[:, 0, 0] = dx / d
    hf[:, 0, 1] = dy / d
    hf[:, 1, 0] = -dy / d2
    hf[:, 1, 1] = dx / d2
    hv = np.empty((n, 2, 3))
    hv[:, :, :2] = -hf
    hv[:, 0, 2] = 0.0
    hv[:, 1, 2] = -1.0
    return z, hv, hf


def inverse_observation(
    poses: FloatArray, z: FloatArray, observation_covariance: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Landmark mean (N, 2) and covariance (N, 2, 2) initialised from z (N, 2) at poses (N, 3).

    Bailey's add_feature: m = p + r·(cos(φ+b), sin(φ+b)), P = Gz·R·Gzᵀ.
    """
    angle = poses[:, 2] + z[:, 1]
    s, c = np.sin(angle), np.cos(angle)
    r = z[:, 0]
    means = np.stack([poses[:, 0] + r * c, poses[:, 1] + r * s], axis=1)
    gz = np.empty((poses.shape[0], 2, 2))
    gz[:, 0, 0] = c
    gz[:, 0, 1] = -r * s
    gz[:, 1, 0] = s
    gz[:, 1, 1] = r * c
    covs = gz @ observation_covariance @ np.swapaxes(gz, 1, 2)
    return means, 0.5 * (covs + np.swapaxes(covs, 1, 2))


def visible_landmarks(
    pose: FloatArray, landmarks: FloatArray, max_range: float, half_fov: float
) -> IntArray:
    """Indices of landmarks within ``max_range`` and ``half_fov`` of the heading, sorted.

    Bailey's sensor sees the front half-plane (half_fov = π/2): dx·cos φ + dy·sin φ > 0.
    """
    dx = landmarks[:, 0] - pose[0]
    dy = landmarks[:, 1] - pose[1]
    in_range = dx * dx + dy * dy < max_range * max_range
    if half_fov >= math.pi / 2 - 1e-12 and half_fov <= math.pi / 2 + 1e-12:
        in_view = dx * math.cos(pose[2]) + dy * math.sin(pose[2]) > 0
    else:
        in_view = np.abs(wrap_angle(np.arctan2(dy, dx) - pose[2])) <= half_fov
    return np.flatnonzero(in_range & in_view).astype(np.intp)


@dataclass
class WaypointFollower:
    """Bailey's compute_steering: turn toward the current waypoint at a limited rate.

    ΔG = wrap(atan2(w_y − y, w_x − x) − φ − G), clipped to ±max_rate·Δt; G clipped to ±max_steer;
    the next waypoint when within ``reach`` metres; after the last, start over until ``loops``
    loops are done.
    """

    waypoints: FloatArray  # (W, 2)
    max_steer: float
    max_rate: float
    reach: float = 1.0
    loops: int = 1
    index: int = 0
    loops_done: int = 0

    @property
    def finished(self) -> bool:
        return self.loops_done >= self.loops

    def steer(self, pose: FloatArray, steer: float, dt: float) -> float:
        """The new steering angle; advances the waypoint when it is reached."""
        wx, wy = self.waypoints[self.index]
        if (wx - pose[0]) ** 2 + (wy - pose[1]) ** 2 < self.reach**2:
            self.index += 1
            if self.index >= len(self.waypoints):
                self.index = 0
                self.loops_done += 1
                if self.finished:
                    return steer
            wx, wy = self.waypoints[self.index]
        delta = wrap_scalar(math.atan2(wy - pose[1], wx - pose[0]) - pose[2] - steer)
        limit = self.max_rate * dt
        delta = max(-limit, min(limit, delta))
        return max(-self.max_steer, min(self.max_steer, steer + delta))
