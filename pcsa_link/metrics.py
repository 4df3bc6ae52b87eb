"""Accuracy metrics as pure functions of arrays (as ``evo``'s are): pose error (eq. 19), RMSE
per axis, landmark RMSE with known or unknown ids, pose NEES."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle

__all__ = [
    "landmark_rmse_by_id",
    "landmark_rmse_nearest",
    "pose_nees",
    "position_errors",
    "rmse",
]

FloatArray = NDArray[np.float64]


def position_errors(estimates: FloatArray, truth: FloatArray) -> FloatArray:
    """ρ_k = ‖p̂_k − p_k‖ (eq. 19) for poses (K, ≥2) against true poses (K, ≥2): (K,)."""
    delta = estimates[:, :2] - truth[:, :2]
    result: FloatArray = np.hypot(delta[:, 0], delta[:, 1])
    return result


def rmse(estimates: FloatArray, truth: FloatArray, axis: int) -> float:
    """Root mean square error of one coordinate (0: x, 1: y) over (K, ≥2) poses."""
    return float(np.sqrt(np.mean((estimates[:, axis] - truth[:, axis]) ** 2)))


def landmark_rmse_by_id(means: FloatArray, ids: NDArray[np.intp], landmarks: FloatArray) -> float:
    """RMSE of estimated landmark means (M', 2) against the true landmarks (M, 2) they are
    ids of; NaN when nothing was mapped."""
    if ids.size == 0:
        return math.nan
    gaps = means - landmarks[ids]
    return float(np.sqrt(np.mean(np.sum(gaps**2, axis=1))))


def landmark_rmse_nearest(means: FloatArray, landmarks: FloatArray) -> float:
    """Unknown association: RMSE of each estimate (M', 2) against its nearest true landmark;
    NaN when nothing was mapped."""
    if means.shape[0] == 0:
        return math.nan
    d = np.linalg.norm(means[:, None, :] - landmarks[None], axis=2)
    return float(np.sqrt(np.mean(d.min(axis=1) ** 2)))


def pose_nees(mean: FloatArray, covariance: FloatArray, truth: FloatArray) -> float:
    """Normalised estimation error squared of a pose (x, y, heading; heading error wrapped):
    eᵀ·P⁻¹·e, P regularised by 1e-12·I."""
    error = truth - mean
    error[2] = float(wrap_angle(np.array(error[2])))
    return float(error @ np.linalg.solve(covariance + np.eye(3) * 1e-12, error))
