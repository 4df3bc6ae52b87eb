"""Compiled kernels of pose Gaussians (numba, through ``pcsa_link.motion.jit``).

The filter holds its particles in arrays (``pcsa_link.slam.fastslam``); the kernels walk them in
compiled loops, one particle at a time, with the 2×2 and 3×3 algebra written out in closed
form. At N = 100 and a few landmarks per scan, the NumPy form of the same work spent its time
in the fixed cost of some hundred small array calls per update; here one call does a whole
stage. Each kernel states the formula it computes; ``tests/test_kernels.py`` checks every one
against the NumPy (matrix) form of that formula.

Here: Cholesky factors, densities, samples and the weighted mean of poses (x, y, heading).
The motion kernels are the vehicle model's (``vehicle_model``), the observation kernels the
sensor model's (``sensor_model``); ``warmup.compile_all`` compiles them all.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pcsa_link.motion.jit import kernel

__all__ = [
    "cholesky3",
    "gaussian_log_pdf",
    "sample_gaussian",
    "weighted_pose_mean",
    "wrap",
]

FloatArray = NDArray[np.float64]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_LOG_2PI = math.log(2.0 * math.pi)
_JITTERS = (1e-12, 1e-9, 1e-6, 1e-3)


@kernel
def wrap(angle: float) -> float:
    """One angle into (−π, π], as ``geometry.wrap_angle``: π − mod(π − a, 2π)."""
    return _PI - (_PI - angle) % _TWO_PI


@kernel
def _cholesky3_into(a: FloatArray, i: int, out: FloatArray) -> bool:
    """Lower Cholesky factor of the symmetric part of a[i] (3×3) into out[i]; False if a
    jitter of up to 1e-3 of the largest diagonal entry does not make it positive definite."""
    s00 = a[i, 0, 0]
    s11 = a[i, 1, 1]
    s22 = a[i, 2, 2]
    s10 = 0.5 * (a[i, 1, 0] + a[i, 0, 1])
    s20 = 0.5 * (a[i, 2, 0] + a[i, 0, 2])
    s21 = 0.5 * (a[i, 2, 1] + a[i, 1, 2])
    scale = max(max(abs(s00), abs(s11)), max(abs(s22), 1e-12))
    for attempt in range(len(_JITTERS) + 1):
        jitter = 0.0 if attempt == 0 else _JITTERS[attempt - 1] * scale
        d0 = s00 + jitter
        if not d0 > 0.0:
            continue
        l00 = math.sqrt(d0)
        l10 = s10 / l00
        l20 = s20 / l00
        d1 = s11 + jitter - l10 * l10
        if not d1 > 0.0:
            continue
        l11 = math.sqrt(d1)
        l21 = (s21 - l20 * l10) / l11
        d2 = s22 + jitter - l20 * l20 - l21 * l21
        if not d2 > 0.0:
            continue
        out[i, 0, 0] = l00
        out[i, 1, 0] = l10
        out[i, 1, 1] = l11
        out[i, 2, 0] = l20
        out[i, 2, 1] = l21
        out[i, 2, 2] = math.sqrt(d2)
        out[i, 0, 1] = 0.0
        out[i, 0, 2] = 0.0
        out[i, 1, 2] = 0.0
        return True
    return False


@kernel
def cholesky3(covariances: FloatArray) -> tuple[FloatArray, int]:
    """Lower Cholesky factors (N, 3, 3) of symmetrised covariances, each jittered only if it
    needs it; and the index of the first matrix that could not be factored, or −1."""
    n = covariances.shape[0]
    out = np.zeros((n, 3, 3))
    for i in range(n):
        if not _cholesky3_into(covariances, i, out):
            return out, i
    return out, -1


@kernel
def gaussian_log_pdf(poses: FloatArray, means: FloatArray, chol: FloatArray) -> FloatArray:
    """log N(pose_i; mean_i, L_i·L_iᵀ) (N,), the heading difference wrapped:
    −½·|L⁻¹·δ|² − log det L − (3/2)·log 2π, L⁻¹·δ by forward substitution."""
    n = poses.shape[0]
    out = np.empty(n)
    for i in range(n):
        d0 = poses[i, 0] - means[i, 0]
        d1 = poses[i, 1] - means[i, 1]
        d2 = wrap(poses[i, 2] - means[i, 2])
        y0 = d0 / chol[i, 0, 0]
        y1 = (d1 - chol[i, 1, 0] * y0) / chol[i, 1, 1]
        y2 = (d2 - chol[i, 2, 0] * y0 - chol[i, 2, 1] * y1) / chol[i, 2, 2]
        log_det = math.log(chol[i, 0, 0]) + math.log(chol[i, 1, 1]) + math.log(chol[i, 2, 2])
        out[i] = -0.5 * (y0 * y0 + y1 * y1 + y2 * y2) - log_det - 1.5 * _LOG_2PI
    return out


@kernel
def sample_gaussian(means: FloatArray, chol: FloatArray, eps: FloatArray) -> FloatArray:
    """mean_i + L_i·ε_i (N, 3), heading wrapped: one draw of N(mean_i, L_i·L_iᵀ) per row from
    standard normal ε (N, 3)."""
    n = means.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        e0, e1, e2 = eps[i, 0], eps[i, 1], eps[i, 2]
        out[i, 0] = means[i, 0] + chol[i, 0, 0] * e0
        out[i, 1] = means[i, 1] + chol[i, 1, 0] * e0 + chol[i, 1, 1] * e1
        heading = means[i, 2] + chol[i, 2, 0] * e0 + chol[i, 2, 1] * e1 + chol[i, 2, 2] * e2
        out[i, 2] = wrap(heading)
    return out


@kernel
def weighted_pose_mean(poses: FloatArray, log_weights: FloatArray) -> FloatArray:
    """Σ w·(x, y) and the circular mean heading atan2(Σ w·sin φ, Σ w·cos φ), w = exp(log w)
    for log-weights already normalised."""
    sx = sy = ss = sc = 0.0
    for i in range(poses.shape[0]):
        w = math.exp(log_weights[i])
        sx += w * poses[i, 0]
        sy += w * poses[i, 1]
        ss += w * math.sin(poses[i, 2])
        sc += w * math.cos(poses[i, 2])
    out = np.empty(3)
    out[0], out[1], out[2] = sx, sy, math.atan2(ss, sc)
    return out
