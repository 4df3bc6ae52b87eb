"""The range-bearing sensor model of Bailey's simulator, with Gaussian noise R, a range and a
field of view. It owns its reference form (NumPy, ``pcsa_link.motion.vehicle``) and its compiled
kernels (below: the scan likelihood, FastSLAM 2.0's refinement of a pose Gaussian by the
scan, and the landmark EKF updates); ``tests/test_kernels.py`` checks that they agree.

Observation (eq. 18) of landmark m from pose (x, y, φ):
    r = ‖m − (x, y)‖,  b = wrap(atan2(m_y − y, m_x − x) − φ)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.motion.jit import kernel
from pcsa_link.motion.kernels import wrap
from pcsa_link.motion.vehicle import inverse_observation, observation_jacobians, observe

__all__ = [
    "RangeBearingSensor",
    "refine_proposal",
    "scan_log_likelihood",
    "update_landmarks",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class RangeBearingSensor:
    observation_covariance: FloatArray  # R (2, 2): range, bearing
    max_range: float | None = None  # None: unlimited
    half_fov: float = math.pi

    def __post_init__(self) -> None:
        r = np.asarray(self.observation_covariance, dtype=np.float64)
        object.__setattr__(self, "observation_covariance", r)

    # -- reference forms --------------------------------------------------------------------
    def observe(self, poses: FloatArray, landmarks: FloatArray) -> FloatArray:
        """Predicted (range, bearing) (..., 2) of landmarks (..., 2) from poses (..., 3)."""
        return observe(poses, landmarks)

    def jacobians(
        self, poses: FloatArray, landmarks: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted z (N, 2), Hv = ∂z/∂pose (N, 2, 3), Hf = ∂z/∂landmark (N, 2, 2)."""
        return observation_jacobians(poses, landmarks)

    def inverse(self, poses: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Landmark mean and covariance initialised from z at poses (Bailey's add_feature)."""
        return inverse_observation(poses, z, self.observation_covariance)

    def innovations(
        self,
        poses: FloatArray,
        pose_covariances: FloatArray,
        landmarks: FloatArray,
        landmark_covariances: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Predicted z (N, 2) and the inverse of S = Hf·P·Hfᵀ + Hv·Pv·Hvᵀ + R (N, 2, 2)."""
        zp, hv, hf = self.jacobians(poses, landmarks)
        s = (
            hf @ landmark_covariances @ np.swapaxes(hf, 1, 2)
            + hv @ pose_covariances @ np.swapaxes(hv, 1, 2)
            + self.observation_covariance
        )
        return zp, _inv2(s)

    def visible(
        self, poses: FloatArray, landmarks: FloatArray, range_margin: float, bearing_margin: float
    ) -> BoolArray:
        """Landmarks (N, C, 2) predicted inside the field of view from poses (N, 3), the range
        and half-angle shrunk by the margins (all False without a range)."""
        if self.max_range is None:
            return np.zeros(landmarks.shape[:-1], dtype=bool)
        z = self.observe(poses[:, None, :], landmarks)
        inside: BoolArray = (z[..., 0] < self.max_range - range_margin) & (
            np.abs(z[..., 1]) < self.half_fov - bearing_margin
        )
        return inside

    # -- kernels ----------------------------------------------------------------------------
    def scan_log_likelihood(
        self,
        poses: FloatArray,
        z: FloatArray,
        slots: IntArray,
        use: BoolArray,
        means: FloatArray,
        covariances: FloatArray,
    ) -> FloatArray:
        result: FloatArray = scan_log_likelihood(
            poses, z, slots, use, means, covariances, self.observation_covariance
        )
        return result

    def refine(
        self,
        pose_means: FloatArray,
        pose_covariances: FloatArray,
        z: FloatArray,
        slots: IntArray,
        use: BoolArray,
        means: FloatArray,
        covariances: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        refined: tuple[FloatArray, FloatArray] = refine_proposal(
            pose_means,
            pose_covariances,
            z,
            slots,
            use,
            means,
            covariances,
            self.observation_covariance,
        )
        return refined

    def update_landmarks(
        self,
        poses: FloatArray,
        z: FloatArray,
        slots: IntArray,
        matched: BoolArray,
        new: BoolArray,
        means: FloatArray,
        covariances: FloatArray,
        valid: BoolArray,
    ) -> None:
        update_landmarks(
            poses, z, slots, matched, new, means, covariances, valid, self.observation_covariance
        )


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


@kernel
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
    v1 = wrap(bearing - wrap(math.atan2(dy, dx) - x2))
    return v0, v1, dx / d, dy / d, -dy / d2, dx / d2


@kernel
def _feature_innovation_covariance(
    a: float, b: float, c: float, e: float, p: FloatArray, r: FloatArray
) -> tuple[float, float, float]:
    """S = Hf·P·Hfᵀ + R for Hf = [[a, b], [c, e]] and symmetric P, R (2×2): (s00, s01, s11)."""
    p00, p01, p11 = p[0, 0], p[0, 1], p[1, 1]
    s00 = a * a * p00 + 2 * a * b * p01 + b * b * p11 + r[0, 0]
    s01 = a * c * p00 + (a * e + b * c) * p01 + b * e * p11 + r[0, 1]
    s11 = c * c * p00 + 2 * c * e * p01 + e * e * p11 + r[1, 1]
    return s00, s01, s11


@kernel
def _observed(
    x0: float,
    x1: float,
    x2: float,
    landmark_means: FloatArray,
    landmark_covariances: FloatArray,
    i: int,
    m: int,
    z: FloatArray,
    j: int,
    r: FloatArray,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Observation j of landmark m of particle i seen from pose (x0, x1, x2): the innovation
    ν and Hf of ``_innovation``, then S = Hf·Pf·Hfᵀ + R: (v0, v1, a, b, c, e, s00, s01, s11)."""
    v0, v1, a, b, c, e = _innovation(
        x0, x1, x2, landmark_means[i, m, 0], landmark_means[i, m, 1], z[j, 0], z[j, 1]
    )
    s00, s01, s11 = _feature_innovation_covariance(a, b, c, e, landmark_covariances[i, m], r)
    return v0, v1, a, b, c, e, s00, s01, s11


@kernel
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
            v0, v1, _, _, _, _, s00, s01, s11 = _observed(
                poses[i, 0], poses[i, 1], poses[i, 2], landmark_means, landmark_covariances,
                i, slots[i, j], z, j, r,
            )  # fmt: skip
            det = s00 * s11 - s01 * s01
            maha = (v0 * v0 * s11 - 2 * v0 * v1 * s01 + v1 * v1 * s00) / det
            total += -0.5 * (maha + math.log(det)) - _LOG_2PI
        out[i] = total
    return out


@kernel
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
            v0, v1, a, b, c, e, sf00, sf01, sf11 = _observed(
                x0, x1, x2, landmark_means, landmark_covariances, i, slots[i, j], z, j, r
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
            x2 = wrap(x2 + gain[2, 0] * v0 + gain[2, 1] * v1)
        out_mean[i, 0], out_mean[i, 1], out_mean[i, 2] = x0, x1, x2
        for row in range(3):
            for col in range(3):
                out_cov[i, row, col] = p[row, col]
    return out_mean, out_cov


@kernel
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
                v0, v1, a, b, c, e, s00, s01, s11 = _observed(
                    x0, x1, x2, landmark_means, landmark_covariances, i, m, z, j, r
                )
                f00 = landmark_covariances[i, m, 0, 0]
                f01 = landmark_covariances[i, m, 0, 1]
                f10 = landmark_covariances[i, m, 1, 0]
                f11 = landmark_covariances[i, m, 1, 1]
                # P·Hfᵀ
                g00, g01 = f00 * a + f01 * b, f00 * c + f01 * e
                g10, g11 = f10 * a + f11 * b, f10 * c + f11 * e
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
                landmark_means[i, m, 0] = landmark_means[i, m, 0] + w00 * u0 + w01 * u1
                landmark_means[i, m, 1] = landmark_means[i, m, 1] + w10 * u0 + w11 * u1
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
