"""A differential-drive robot: driven by its forward speed v and turn rate ω, as a real robot's
odometry reports them (MRCLAM's robots, ROS's ``Twist``). It turns on the spot (v = 0).

Motion, integrated exactly along the arc over Δt (θ = ω·Δt, D = v·Δt, k = sinc(θ/2)):
    x' = x + D·k·cos(φ + θ/2),  y' = y + D·k·sin(φ + θ/2),  φ' = φ + θ
(the chord of the arc; k → 1 as ω → 0, so one formula holds straight and turning).

Noise as continuous-time densities. The measured (v, ω) differ from the true ones by white
noise of spectral density Q_c (units (m/s)²·s and (rad/s)²·s): over a step Δt that is a
control error of covariance Q_c/Δt, which the step turns into a pose error of covariance
G_u·Q_c·G_uᵀ/Δt ∝ Δt. So the drift a filter assumes after one second is the same whether the
odometry arrives at 10 Hz or 100 Hz (``tests/test_diff_drive.py``), where a per-step Q would
make it shrink with the rate.

The same interface as ``BicycleModel`` (``step``, ``jacobians``, ``move``, ``propagate``,
``sample_controls``, ``predict_gaussian``), so every estimator takes either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion.jit import kernel

__all__ = ["DiffDriveModel", "arc_move_poses", "arc_propagate_covariances"]

FloatArray = NDArray[np.float64]

_SERIES = 1e-4  # |θ/2| below which sinc and its derivative come from their series


def _sinc_half(theta: float) -> tuple[float, float]:
    """k = sin(h)/h with h = θ/2, and dk/dθ."""
    h = 0.5 * theta
    if abs(h) < _SERIES:
        return 1.0 - h * h / 6.0, -h / 6.0
    s, c = math.sin(h), math.cos(h)
    return s / h, 0.5 * (c * h - s) / (h * h)


@dataclass(frozen=True)
class DiffDriveModel:
    """``noise_density``: Q_c (2, 2) over (v, ω), in (m/s)²·s, (rad/s)²·s."""

    noise_density: FloatArray
    _factor: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = np.asarray(self.noise_density, dtype=np.float64)
        if q.shape != (2, 2) or not np.allclose(q, q.T) or np.any(np.linalg.eigvalsh(q) < 0):
            raise ValueError("noise_density must be a symmetric positive semi-definite 2×2 matrix")
        object.__setattr__(self, "noise_density", q)
        object.__setattr__(self, "_factor", np.linalg.cholesky(q + np.eye(2) * 1e-300))

    @property
    def control_covariance(self) -> FloatArray:
        """Q_c, the noise density (what a config's ``control_covariance`` carries)."""
        return self.noise_density

    def step_covariance(self, dt: float) -> FloatArray:
        """The control error's covariance over one step of ``dt`` seconds: Q_c/Δt."""
        out: FloatArray = self.noise_density / dt
        return out

    def step(
        self, poses: FloatArray, speed: FloatArray | float, turn: FloatArray | float, dt: float
    ) -> FloatArray:
        """Reference form: poses (..., 3) after one control each (broadcast), heading wrapped."""
        theta = np.asarray(turn, dtype=np.float64) * dt
        half = 0.5 * theta
        safe = np.where(np.abs(half) < _SERIES, 1.0, half)
        k = np.where(np.abs(half) < _SERIES, 1.0 - half * half / 6.0, np.sin(safe) / safe)
        chord = np.asarray(speed) * dt * k
        angle = poses[..., 2] + half
        moved = np.empty(np.broadcast_shapes(poses.shape, (*np.shape(chord), 3)))
        moved[..., 0] = poses[..., 0] + chord * np.cos(angle)
        moved[..., 1] = poses[..., 1] + chord * np.sin(angle)
        moved[..., 2] = wrap_angle(poses[..., 2] + theta)
        return moved

    def jacobians(
        self, poses: FloatArray, speed: float, turn: float, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Reference form: Gv = ∂f/∂pose (N, 3, 3) and Gu = ∂f/∂(v, ω) (N, 3, 2)."""
        n = poses.shape[0]
        k, dk = _sinc_half(turn * dt)
        angle = poses[:, 2] + 0.5 * turn * dt
        s, c = np.sin(angle), np.cos(angle)
        chord = speed * dt * k
        gv = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        gv[:, 0, 2] = -chord * s
        gv[:, 1, 2] = chord * c
        gu = np.zeros((n, 3, 2))
        gu[:, 0, 0] = dt * k * c
        gu[:, 1, 0] = dt * k * s
        # ∂/∂ω = Δt·∂/∂θ: the chord's length changes (dk) and its direction turns by θ/2
        travel = speed * dt
        gu[:, 0, 1] = dt * travel * (dk * c - 0.5 * k * s)
        gu[:, 1, 1] = dt * travel * (dk * s + 0.5 * k * c)
        gu[:, 2, 1] = dt
        return gv, gu

    def predict_gaussian(
        self, pose: FloatArray, covariance: FloatArray, speed: float, turn: float, dt: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """One step for a Gaussian pose: moved pose, Gv·P·Gvᵀ + Gu·(Q_c/Δt)·Guᵀ, and Gv.

        The Gaussian estimators call it once per odometry message (67 Hz on MRCLAM), so it
        is written for one pose in scalar arithmetic: the same operations as ``step`` and
        ``jacobians`` in the same order, without their arrays (tests/test_diff_drive.py)."""
        x, y, phi = float(pose[0]), float(pose[1]), float(pose[2])
        theta = turn * dt
        half = 0.5 * theta
        k, dk = _sinc_half(theta)
        chord = speed * dt * k
        moved = np.array([x + chord * math.cos(phi + half), y + chord * math.sin(phi + half),
                          math.pi - (math.pi - (phi + theta)) % (2.0 * math.pi)])  # fmt: skip
        angle = phi + 0.5 * turn * dt  # as ``jacobians`` rounds it
        s, c = math.sin(angle), math.cos(angle)
        travel = speed * dt
        gv = np.array([[1.0, 0.0, -chord * s], [0.0, 1.0, chord * c], [0.0, 0.0, 1.0]])
        gu = np.array([
            [dt * k * c, dt * travel * (dk * c - 0.5 * k * s)],
            [dt * k * s, dt * travel * (dk * s + 0.5 * k * c)],
            [0.0, dt],
        ])  # fmt: skip
        p = gv @ covariance @ gv.T + gu @ self.step_covariance(dt) @ gu.T
        return moved, 0.5 * (p + p.T), gv

    def move(self, poses: FloatArray, speed: float, turn: float, dt: float) -> FloatArray:
        """Kernel: every pose moved by one shared control, the heading left unwrapped."""
        moved: FloatArray = arc_move_poses(poses, speed, turn, dt)
        return moved

    def propagate(
        self,
        covariances: FloatArray,
        speeds: FloatArray,
        turns: FloatArray,
        dts: FloatArray,
        headings: FloatArray,
    ) -> FloatArray:
        """Kernel: pose covariances carried through the control steps (headings before each)."""
        out: FloatArray = arc_propagate_covariances(
            covariances, speeds, turns, dts, headings, self.noise_density
        )
        return out

    def sample_controls(
        self, speed: float, turn: float, n: int, rng: np.random.Generator, dt: float = 1.0
    ) -> tuple[FloatArray, FloatArray]:
        """n noisy controls drawn from N((v, ω), Q_c/Δt)."""
        noise = rng.standard_normal((n, 2)) @ self._factor.T / math.sqrt(dt)
        return speed + noise[:, 0], turn + noise[:, 1]


@kernel
def arc_move_poses(poses: FloatArray, speed: float, turn: float, dt: float) -> FloatArray:
    """Every pose moved along one arc (v, ω over dt); the heading left unwrapped."""
    n = poses.shape[0]
    out = np.empty((n, 3))
    theta = turn * dt
    half = 0.5 * theta
    k = 1.0 - half * half / 6.0 if abs(half) < _SERIES else math.sin(half) / half
    chord = speed * dt * k
    for i in range(n):
        angle = poses[i, 2] + half
        out[i, 0] = poses[i, 0] + chord * math.cos(angle)
        out[i, 1] = poses[i, 1] + chord * math.sin(angle)
        out[i, 2] = poses[i, 2] + theta
    return out


@kernel
def arc_propagate_covariances(
    covariances: FloatArray,
    speeds: FloatArray,
    turns: FloatArray,
    dts: FloatArray,
    headings: FloatArray,
    qc: FloatArray,
) -> FloatArray:
    """Pv ← Gv·Pv·Gvᵀ + Gu·(Q_c/Δt)·Guᵀ for K arc steps and every particle (the Jacobians of
    ``DiffDriveModel.jacobians``); the result is symmetric."""
    n = covariances.shape[0]
    out = np.empty((n, 3, 3))
    for i in range(n):
        p = np.empty((3, 3))
        for row in range(3):
            for col in range(3):
                p[row, col] = 0.5 * (covariances[i, row, col] + covariances[i, col, row])
        for step in range(speeds.shape[0]):
            dt = dts[step]
            theta = turns[step] * dt
            half = 0.5 * theta
            if abs(half) < _SERIES:
                k, dk = 1.0 - half * half / 6.0, -half / 6.0
            else:
                k = math.sin(half) / half
                dk = 0.5 * (math.cos(half) * half - math.sin(half)) / (half * half)
            angle = headings[step, i] + half
            s, c = math.sin(angle), math.cos(angle)
            chord = speeds[step] * dt * k
            travel = speeds[step] * dt
            gv = np.eye(3)
            gv[0, 2] = -chord * s
            gv[1, 2] = chord * c
            gu = np.zeros((3, 2))
            gu[0, 0] = dt * k * c
            gu[1, 0] = dt * k * s
            gu[0, 1] = dt * travel * (dk * c - 0.5 * k * s)
            gu[1, 1] = dt * travel * (dk * s + 0.5 * k * c)
            gu[2, 1] = dt
            p = gv @ p @ gv.T + gu @ (qc / dt) @ gu.T
            p = 0.5 * (p + p.T)
        out[i] = p
    return out
