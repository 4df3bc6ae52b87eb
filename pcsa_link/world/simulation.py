"""The simulated world: a true vehicle driving the course, noisy odometry and scans.

Pure: ``simulate_run(scenario, rng)`` returns every control and observation of one run. The
true vehicle uses the noiseless (V, G); the filter receives V and G plus noise drawn with
Q = diag(σV², σG²), as in Bailey's simulator.

Observation timing: Bailey accumulates Δt until it reaches the sensor period, and in floating
point eight additions of 0.025 give 0.19999999999999998 < 0.2, so his loop actually observes
every 9th control step. We count control steps instead and observe after every
``observe_every``-th step (every 8th by default: exactly 0.2 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion.vehicle import WaypointFollower, observe, vehicle_step, visible_landmarks
from pcsa_link.world.scenario import Scenario

__all__ = ["Scan", "SimulatedRun", "simulate_run"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Scan:
    """Range-bearing observations taken after control step ``step`` (1-based)."""

    step: int
    landmark_ids: IntArray  # (k,)
    measurements: FloatArray  # (k, 2): range m, bearing rad


@dataclass(frozen=True)
class SimulatedRun:
    dt: float
    true_poses: FloatArray  # (K + 1, 3), the start and after each control step
    true_speeds: FloatArray  # (K,)
    true_steers: FloatArray  # (K,)
    measured_speeds: FloatArray  # (K,) what the odometry reports: V + noise
    measured_steers: FloatArray  # (K,) G + noise
    scans: tuple[Scan, ...]
    completed: bool  # the course was driven to the end within max_duration

    @property
    def steps(self) -> int:
        return int(self.true_speeds.shape[0])

    @property
    def duration(self) -> float:
        return self.steps * self.dt

    def scans_by_step(self) -> dict[int, Scan]:
        return {scan.step: scan for scan in self.scans}

    def landmarks_seen(self) -> int:
        """Distinct landmarks in at least one scan of the run."""
        return len({int(i) for scan in self.scans for i in scan.landmark_ids})


def simulate_run(
    scenario: Scenario,
    rng: np.random.Generator,
    *,
    control_noise: bool = True,
    observation_noise: bool = True,
) -> SimulatedRun:
    dt = scenario.control_period
    follower = WaypointFollower(
        scenario.waypoint_array,
        scenario.max_steer,
        scenario.max_steer_rate,
        scenario.waypoint_reach,
        scenario.loops,
    )
    landmarks = scenario.landmark_array
    max_steps = math.ceil(scenario.max_duration / dt)
    pose = scenario.start
    steer = 0.0
    poses, steers = [pose], []
    scan_steps: list[int] = []
    scan_ids: list[IntArray] = []
    for step in range(1, max_steps + 1):
        steer = follower.steer(pose, steer, dt)
        if follower.finished:
            break
        pose = vehicle_step(pose, scenario.speed, steer, dt, scenario.wheelbase)
        poses.append(pose)
        steers.append(steer)
        if step % scenario.observe_every == 0:
            scan_steps.append(step)
            scan_ids.append(
                visible_landmarks(pose, landmarks, scenario.sensor_range, scenario.sensor_half_fov)
            )
    true_poses = np.array(poses)
    true_steers = np.array(steers)
    k = true_steers.shape[0]
    true_speeds = np.full(k, scenario.speed)
    q = scenario.control_covariance
    noise = rng.standard_normal((k, 2)) * np.sqrt(np.diag(q)) if control_noise else np.zeros((k, 2))
    r_sd = np.sqrt(np.diag(scenario.observation_covariance))
    scans = []
    for step, ids in zip(scan_steps, scan_ids, strict=True):
        z = observe(true_poses[step][None, :], landmarks[ids])
        if observation_noise:
            z = z + rng.standard_normal(z.shape) * r_sd
            z[:, 1] = wrap_angle(z[:, 1])
        scans.append(Scan(step, ids, z))
    return SimulatedRun(
        dt=dt,
        true_poses=true_poses,
        true_speeds=true_speeds,
        true_steers=true_steers,
        measured_speeds=true_speeds + noise[:, 0],
        measured_steers=true_steers + noise[:, 1],
        scans=tuple(scans),
        completed=follower.finished,
    )
