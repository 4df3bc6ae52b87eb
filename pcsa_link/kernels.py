"""Compiled per-particle kernels of the FastSLAM update (numba).

The filter holds its particles in arrays (``pcsa_link.fastslam``); these kernels walk them in
compiled loops, one particle at a time, with the 2×2 and 3×3 algebra written out in closed
form. At N = 100 and a few landmarks per scan, the NumPy form of the same work spent its time
in the fixed cost of some hundred small array calls per update; here one call does a whole
stage. Each kernel states the formula it computes; ``tests/test_kernels.py`` checks every one
against the NumPy (matrix) form of that formula.

The kernels are pure functions of their arguments (the landmark update writes into the arrays
it is given, and says so). They are compiled on first use and cached on disk next to this file
(or in ``NUMBA_CACHE_DIR``); ``NUMBA_DISABLE_JIT=1`` runs them as plain Python for debugging.
numba itself is imported at the first call of any kernel, not with this module, so that a
command that only parses its options (``--help``) does not pay for it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "cholesky3",
    "compile_all",
    "gaussian_log_pdf",
    "move_poses",
    "propagate_covariances",
    "refine_proposal",
    "sample_gaussian",
    "scan_log_likelihood",
    "update_landmarks",
    "weighted_pose_mean",
]

FloatArray = NDArray[np.float64]
F = TypeVar("F", bound=Callable[..., Any])

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_LOG_2PI = math.log(2.0 * math.pi)
_JITTERS = (1e-12, 1e-9, 1e-6, 1e-3)


_KERNELS: list[Callable[..., Any]] = []  # the Python functions, in definition order
_COMPILE_LOCK = threading.Lock()


def _jit(function: F) -> F:
    """Mark ``function`` as a kernel. Until the first call of any kernel the module's name for
    it is a stand-in; that call imports numba and puts every kernel's dispatcher in place of
    its stand-in (a kernel that calls another finds the dispatcher among the module's
    globals when numba compiles it)."""
    _KERNELS.append(function)

    def first_call(*args: Any) -> Any:
        _install_dispatchers()
        return globals()[function.__name__](*args)

    first_call.__name__ = function.__name__
    first_call.__doc__ = function.__doc__
    return cast(F, first_call)


def _install_dispatchers() -> None:
    with _COMPILE_LOCK:
        if not _KERNELS:
            return
        import numba

        for function in _KERNELS:
            # error_model="numpy": a division by zero gives inf/NaN as in NumPy, not an error
            jitted = numba.njit(cache=True, nogil=True, error_model="numpy")(function)
            globals()[function.__name__] = jitted
        _KERNELS.clear()


@_jit
def _wrap(angle: float) -> float:
    """One angle into (−π, π], as ``geometry.wrap_angle``: π − mod(π − a, 2π)."""
    return _PI - (_PI - angle) % _TWO_PI


@_jit
def _innovation(
    x0: float, x1: float, x2: float, mx: float, my: float, range_: float, bearing: float
) -> tuple[float, float, float, float, float, float]:
    """ν = z − h(x, m) for z = (range, bearing) of landmark (mx, my) seen from pose
    (x0, x1, x2), the bearing wrapped, and Hf = ∂h/∂m = [[a, b], [c, e]]
    = [[dx/d, dy/d], [−dy/d², dx/d²]] (ranges floored at 1e-9 m); Hv = [−Hf | (0, −1)ᵀ]."""
    dx = mx - x0
    dy = my - x1
    d2 = max(dx * dx + dy * dy, 1e-18)
    d = math.sqrt(d2)
    v0 = range_ - d
    v1 = _wrap(bearing - _wrap(math.atan2(dy, dx) - x2))
    return v0, v1, dx / d, dy / d, -dy / d2, dx / d2


@_jit
def _feature_innovation_covariance(
    a: float, b: float, c: float, e: float, p: FloatArray, r: FloatArray
) -> tuple[float, float, float]:
    """S = Hf·P·Hfᵀ + R for Hf = [[a, b], [c, e]] and symmetric P, R (2×2): (s00, s01, s11)."""
    p00, p01, p11 = p[0, 0], p[0, 1], p[1, 1]
    s00 = a * a * p00 + 2 * a * b * p01 + b * b * p11 + r[0, 0]
    s01 = a * c * p00 + (a * e + b * c) * p01 + b * e * p11 + r[0, 1]
    s11 = c * c * p00 + 2 * c * e * p01 + e * e * p11 + r[1, 1]
    return s00, s01, s11


@_jit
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


@_jit
def cholesky3(covariances: FloatArray) -> tuple[FloatArray, int]:
    """Lower Cholesky factors (N, 3, 3) of symmetrised covariances, each jittered only if it
    needs it; and the index of the first matrix that could not be factored, or −1."""
    n = covariances.shape[0]
    out = np.zeros((n, 3, 3))
    for i in range(n):
        if not _cholesky3_into(covariances, i, out):
            return out, i
    return out, -1


@_jit
def gaussian_log_pdf(poses: FloatArray, means: FloatArray, chol: FloatArray) -> FloatArray:
    """log N(pose_i; mean_i, L_i·L_iᵀ) (N,), the heading difference wrapped:
    −½·|L⁻¹·δ|² − log det L − (3/2)·log 2π, L⁻¹·δ by forward substitution."""
    n = poses.shape[0]
    out = np.empty(n)
    for i in range(n):
        d0 = poses[i, 0] - means[i, 0]
        d1 = poses[i, 1] - means[i, 1]
        d2 = _wrap(poses[i, 2] - means[i, 2])
        y0 = d0 / chol[i, 0, 0]
        y1 = (d1 - chol[i, 1, 0] * y0) / chol[i, 1, 1]
        y2 = (d2 - chol[i, 2, 0] * y0 - chol[i, 2, 1] * y1) / chol[i, 2, 2]
        log_det = math.log(chol[i, 0, 0]) + math.log(chol[i, 1, 1]) + math.log(chol[i, 2, 2])
        out[i] = -0.5 * (y0 * y0 + y1 * y1 + y2 * y2) - log_det - 1.5 * _LOG_2PI
    return out


@_jit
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
        out[i, 2] = _wrap(heading)
    return out


@_jit
def move_poses(poses: FloatArray, travel: float, steer: float, wheelbase: float) -> FloatArray:
    """Every pose moved by one control (eq. 17): x += v·dt·cos(φ+G), y += v·dt·sin(φ+G),
    φ += v·dt·sin(G)/B; the heading is left unwrapped (the caller wraps it later)."""
    n = poses.shape[0]
    out = np.empty((n, 3))
    turn = travel * math.sin(steer) / wheelbase
    for i in range(n):
        angle = poses[i, 2] + steer
        out[i, 0] = poses[i, 0] + travel * math.cos(angle)
        out[i, 1] = poses[i, 1] + travel * math.sin(angle)
        out[i, 2] = poses[i, 2] + turn
    return out


@_jit
def propagate_covariances(
    covariances: FloatArray,
    speeds: FloatArray,
    steers: FloatArray,
    dts: FloatArray,
    headings: FloatArray,
    q: FloatArray,
    wheelbase: float,
) -> FloatArray:
    """Pv ← Gv·Pv·Gvᵀ + Gu·Q·Guᵀ for K control steps (speeds, steers, dts (K,), headings (K, N)
    before each step) and every particle: Bailey's predict, step by step. Gv = I + e·e₃ᵀ with
    e = (−v·dt·sin(φ+G), v·dt·cos(φ+G), 0); Gu = [[dt·c, −v·dt·s], [dt·s, v·dt·c],
    [dt·sin G / B, v·dt·cos G / B]]. The result is symmetric."""
    n = covariances.shape[0]
    k = speeds.shape[0]
    out = np.empty((n, 3, 3))
    q00, q01, q10, q11 = q[0, 0], q[0, 1], q[1, 0], q[1, 1]
    for i in range(n):
        p00 = covariances[i, 0, 0]
        p01 = 0.5 * (covariances[i, 0, 1] + covariances[i, 1, 0])
        p02 = 0.5 * (covariances[i, 0, 2] + covariances[i, 2, 0])
        p11 = covariances[i, 1, 1]
        p12 = 0.5 * (covariances[i, 1, 2] + covariances[i, 2, 1])
        p22 = covariances[i, 2, 2]
        for step in range(k):
            dt = dts[step]
            vdt = speeds[step] * dt
            g = steers[step]
            angle = headings[step, i] + g
            s = math.sin(angle)
            c = math.cos(angle)
            ex = -vdt * s
            ey = vdt * c
            # Gv·P·Gvᵀ = P + e·p₃ᵀ + p₃·eᵀ + P₂₂·e·eᵀ, p₃ the heading row of P
            n00 = p00 + 2.0 * ex * p02 + p22 * ex * ex
            n01 = p01 + ex * p12 + p02 * ey + p22 * ex * ey
            n11 = p11 + 2.0 * ey * p12 + p22 * ey * ey
            n02 = p02 + ex * p22
            n12 = p12 + ey * p22
            # Gu·Q·Guᵀ with the rows u_r = Gu[r]
            u00, u01 = dt * c, ex
            u10, u11 = dt * s, ey
            u20, u21 = dt * math.sin(g) / wheelbase, vdt * math.cos(g) / wheelbase
            a00, a01 = u00 * q00 + u01 * q10, u00 * q01 + u01 * q11  # u_0·Q
            a10, a11 = u10 * q00 + u11 * q10, u10 * q01 + u11 * q11
            a20, a21 = u20 * q00 + u21 * q10, u20 * q01 + u21 * q11
            p00 = n00 + a00 * u00 + a01 * u01
            p01 = n01 + a00 * u10 + a01 * u11
            p02 = n02 + a00 * u20 + a01 * u21
            p11 = n11 + a10 * u10 + a11 * u11
            p12 = n12 + a10 * u20 + a11 * u21
            p22 = p22 + a20 * u20 + a21 * u21
        out[i, 0, 0] = p00
        out[i, 0, 1] = out[i, 1, 0] = p01
        out[i, 0, 2] = out[i, 2, 0] = p02
        out[i, 1, 1] = p11
        out[i, 1, 2] = out[i, 2, 1] = p12
        out[i, 2, 2] = p22
    return out


@_jit
def scan_log_likelihood(
    poses: FloatArray,
    z: FloatArray,
    slots: NDArray[np.intp],
    use: NDArray[np.bool_],
    landmark_means: FloatArray,
    landmark_covariances: FloatArray,
    r: FloatArray,
) -> FloatArray:
    """log p(z | x_i, map_i) (N,) of one scan: Σ over the re-observed landmarks (use[i, j]) of
    log N(ν; 0, S), ν = z_j − h(x_i, m), bearing wrapped, S = Hf·Pf·Hfᵀ + R,
    Hf = [[dx/d, dy/d], [−dy/d², dx/d²]]."""
    n = poses.shape[0]
    k = z.shape[0]
    out = np.zeros(n)
    for i in range(n):
        total = 0.0
        for j in range(k):
            if not use[i, j]:
                continue
            m = slots[i, j]
            v0, v1, a, b, c, e = _innovation(
                poses[i, 0],
                poses[i, 1],
                poses[i, 2],
                landmark_means[i, m, 0],
                landmark_means[i, m, 1],
                z[j, 0],
                z[j, 1],
            )
            s00, s01, s11 = _feature_innovation_covariance(
                a, b, c, e, landmark_covariances[i, m], r
            )
            det = s00 * s11 - s01 * s01
            maha = (v0 * v0 * s11 - 2 * v0 * v1 * s01 + v1 * v1 * s00) / det
            total += -0.5 * (maha + math.log(det)) - _LOG_2PI
        out[i] = total
    return out


@_jit
def refine_proposal(
    means: FloatArray,
    covariances: FloatArray,
    z: FloatArray,
    slots: NDArray[np.intp],
    use: NDArray[np.bool_],
    landmark_means: FloatArray,
    landmark_covariances: FloatArray,
    r: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Bailey's sample_proposal: each particle's pose Gaussian refined by its re-observed
    landmarks one at a time, relinearised at the refined mean each time:
    K = Pv·Hvᵀ·(Hv·Pv·Hvᵀ + Sf)⁻¹, xv ← xv + K·ν, Pv ← Pv − K·Hv·Pv (= (Hvᵀ·Sf⁻¹·Hv + Pv⁻¹)⁻¹
    by the matrix inversion lemma), Sf = Hf·Pf·Hfᵀ + R, Hv = [−Hf | (0, −1)ᵀ]."""
    n = means.shape[0]
    k = z.shape[0]
    out_mean = means.copy()
    out_cov = covariances.copy()
    p = np.empty((3, 3))
    pht = np.empty((3, 2))
    gain = np.empty((3, 2))
    refined = np.empty((3, 3))
    for i in range(n):
        x0, x1, x2 = means[i, 0], means[i, 1], means[i, 2]
        for row in range(3):
            for col in range(3):
                p[row, col] = covariances[i, row, col]
        for j in range(k):
            if not use[i, j]:
                continue
            m = slots[i, j]
            v0, v1, a, b, c, e = _innovation(
                x0, x1, x2, landmark_means[i, m, 0], landmark_means[i, m, 1], z[j, 0], z[j, 1]
            )
            sf00, sf01, sf11 = _feature_innovation_covariance(
                a, b, c, e, landmark_covariances[i, m], r
            )
            # Pv·Hvᵀ, Hv rows (−a, −b, 0) and (−c, −e, −1)
            for row in range(3):
                pht[row, 0] = -a * p[row, 0] - b * p[row, 1]
                pht[row, 1] = -c * p[row, 0] - e * p[row, 1] - p[row, 2]
            h00 = -a * pht[0, 0] - b * pht[1, 0]
            h01 = -a * pht[0, 1] - b * pht[1, 1]
            h10 = -c * pht[0, 0] - e * pht[1, 0] - pht[2, 0]
            h11 = -c * pht[0, 1] - e * pht[1, 1] - pht[2, 1]
            s00 = h00 + sf00  # the innovation covariance Hv·Pv·Hvᵀ + Sf, symmetric
            s01 = 0.5 * (h01 + h10) + sf01
            s11 = h11 + sf11
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            for row in range(3):
                gain[row, 0] = pht[row, 0] * i00 + pht[row, 1] * i01
                gain[row, 1] = pht[row, 0] * i01 + pht[row, 1] * i11
            for row in range(3):
                for col in range(3):
                    refined[row, col] = p[row, col] - (
                        gain[row, 0] * pht[col, 0] + gain[row, 1] * pht[col, 1]
                    )
            for row in range(3):
                for col in range(3):
                    p[row, col] = 0.5 * (refined[row, col] + refined[col, row])
            x0 += gain[0, 0] * v0 + gain[0, 1] * v1
            x1 += gain[1, 0] * v0 + gain[1, 1] * v1
            x2 = _wrap(x2 + gain[2, 0] * v0 + gain[2, 1] * v1)
        out_mean[i, 0], out_mean[i, 1], out_mean[i, 2] = x0, x1, x2
        for row in range(3):
            for col in range(3):
                out_cov[i, row, col] = p[row, col]
    return out_mean, out_cov


@_jit
def update_landmarks(
    poses: FloatArray,
    z: FloatArray,
    slots: NDArray[np.intp],
    matched: NDArray[np.bool_],
    new: NDArray[np.bool_],
    landmark_means: FloatArray,
    landmark_covariances: FloatArray,
    landmark_valid: NDArray[np.bool_],
    r: FloatArray,
) -> None:
    """In place, observation by observation: the EKF update of each re-observed landmark at the
    particle's pose (Bailey's KF_cholesky_update: S = Hf·P·Hfᵀ + R = L·Lᵀ, W₁ = P·Hfᵀ·L⁻ᵀ,
    m ← m + W₁·L⁻¹·ν, P ← P − W₁·W₁ᵀ), and the initialisation of each new one (Bailey's
    add_feature: m = x + r·(cos(φ+b), sin(φ+b)), P = Gz·R·Gzᵀ)."""
    n = poses.shape[0]
    k = z.shape[0]
    r00, r01, r10, r11 = r[0, 0], r[0, 1], r[1, 0], r[1, 1]
    for i in range(n):
        x0, x1, x2 = poses[i, 0], poses[i, 1], poses[i, 2]
        for j in range(k):
            m = slots[i, j]
            if matched[i, j]:
                mx, my = landmark_means[i, m, 0], landmark_means[i, m, 1]
                v0, v1, a, b, c, e = _innovation(x0, x1, x2, mx, my, z[j, 0], z[j, 1])
                f00 = landmark_covariances[i, m, 0, 0]
                f01 = landmark_covariances[i, m, 0, 1]
                f10 = landmark_covariances[i, m, 1, 0]
                f11 = landmark_covariances[i, m, 1, 1]
                # P·Hfᵀ
                g00, g01 = f00 * a + f01 * b, f00 * c + f01 * e
                g10, g11 = f10 * a + f11 * b, f10 * c + f11 * e
                s00, s01, s11 = _feature_innovation_covariance(
                    a, b, c, e, landmark_covariances[i, m], r
                )
                # L⁻¹ of S = L·Lᵀ in closed form
                l00 = math.sqrt(s00)
                l10 = s01 / l00
                l11 = math.sqrt(s11 - l10 * l10)
                i00, i10, i11 = 1.0 / l00, -l10 / (l00 * l11), 1.0 / l11
                # W₁ = P·Hfᵀ·L⁻ᵀ (L⁻ᵀ upper triangular: [[i00, i10], [0, i11]])
                w00, w01 = g00 * i00, g00 * i10 + g01 * i11
                w10, w11 = g10 * i00, g10 * i10 + g11 * i11
                # L⁻¹·ν
                u0 = i00 * v0
                u1 = i10 * v0 + i11 * v1
                landmark_means[i, m, 0] = mx + w00 * u0 + w01 * u1
                landmark_means[i, m, 1] = my + w10 * u0 + w11 * u1
                c00 = f00 - (w00 * w00 + w01 * w01)
                c01 = f01 - (w00 * w10 + w01 * w11)
                c10 = f10 - (w10 * w00 + w11 * w01)
                c11 = f11 - (w10 * w10 + w11 * w11)
                landmark_covariances[i, m, 0, 0] = c00
                landmark_covariances[i, m, 0, 1] = 0.5 * (c01 + c10)
                landmark_covariances[i, m, 1, 0] = 0.5 * (c01 + c10)
                landmark_covariances[i, m, 1, 1] = c11
            if new[i, j]:
                rng_ = z[j, 0]
                angle = x2 + z[j, 1]
                s = math.sin(angle)
                c = math.cos(angle)
                landmark_means[i, m, 0] = x0 + rng_ * c
                landmark_means[i, m, 1] = x1 + rng_ * s
                # Gz = [[c, −r·s], [s, r·c]], P = Gz·R·Gzᵀ
                z00, z01, z10, z11 = c, -rng_ * s, s, rng_ * c
                t00, t01 = z00 * r00 + z01 * r10, z00 * r01 + z01 * r11
                t10, t11 = z10 * r00 + z11 * r10, z10 * r01 + z11 * r11
                c00 = t00 * z00 + t01 * z01
                c01 = t00 * z10 + t01 * z11
                c10 = t10 * z00 + t11 * z01
                c11 = t10 * z10 + t11 * z11
                landmark_covariances[i, m, 0, 0] = c00
                landmark_covariances[i, m, 0, 1] = 0.5 * (c01 + c10)
                landmark_covariances[i, m, 1, 0] = 0.5 * (c01 + c10)
                landmark_covariances[i, m, 1, 1] = c11
                landmark_valid[i, m] = True


@_jit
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


def compile_all() -> None:
    """Compile (or load from the disk cache) every kernel for the array types the filter
    passes, so that a service pays for it at start-up rather than at its first scan."""
    n, k, c = 2, 1, 2
    poses = np.zeros((n, 3))
    covariances = np.tile(np.eye(3), (n, 1, 1))
    chol, _ = cholesky3(covariances)
    gaussian_log_pdf(poses, poses, chol)
    sample_gaussian(poses, chol, poses)
    move_poses(poses, 1.0, 0.1, 4.0)
    steps = np.ones(1)
    propagate_covariances(covariances, steps, steps, steps, np.zeros((1, n)), np.eye(2), 4.0)
    z = np.ones((k, 2))
    slots = np.zeros((n, k), dtype=np.intp)
    use = np.ones((n, k), dtype=np.bool_)
    means = np.ones((n, c, 2))
    landmark_covariances = np.tile(np.eye(2), (n, c, 1, 1))
    r = np.eye(2)
    scan_log_likelihood(poses, z, slots, use, means, landmark_covariances, r)
    refine_proposal(poses, covariances, z, slots, use, means, landmark_covariances, r)
    valid = np.zeros((n, c), dtype=np.bool_)
    update_landmarks(poses, z, slots, use, ~use, means, landmark_covariances, valid, r)
    weighted_pose_mean(poses, np.zeros(n))
