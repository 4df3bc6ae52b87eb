import math

import numpy as np
import pytest

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion.vehicle import (
    WaypointFollower,
    inverse_observation,
    motion_jacobians,
    observation_jacobians,
    observe,
    vehicle_step,
    visible_landmarks,
)

RNG = np.random.default_rng(0)


def numeric_jacobian(function, x, eps=1e-6):
    columns = []
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = eps
        columns.append((function(x + step) - function(x - step)) / (2 * eps))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("trial", range(5))
def test_motion_jacobians_match_finite_differences(trial):
    pose = RNG.normal(size=3) * np.array([10, 10, 2])
    speed, steer, dt, wb = 3.0 + RNG.normal(), 0.4 * RNG.normal(), 0.025, 4.0
    gv, gu = motion_jacobians(pose[None], speed, steer, dt, wb)

    def f_pose(p):
        out = vehicle_step(p, speed, steer, dt, wb)
        out[2] = pose[2] + wrap_angle(np.array(out[2] - pose[2]))
        return out

    def f_control(u):
        out = vehicle_step(pose, u[0], u[1], dt, wb)
        out[2] = pose[2] + wrap_angle(np.array(out[2] - pose[2]))
        return out

    np.testing.assert_allclose(gv[0], numeric_jacobian(f_pose, pose), atol=1e-7)
    np.testing.assert_allclose(
        gu[0], numeric_jacobian(f_control, np.array([speed, steer])), atol=1e-7
    )


@pytest.mark.parametrize("trial", range(5))
def test_observation_jacobians_match_finite_differences(trial):
    pose = RNG.normal(size=3) * np.array([5, 5, 2])
    landmark = pose[:2] + RNG.normal(size=2) * 10
    z, hv, hf = observation_jacobians(pose[None], landmark[None])
    np.testing.assert_allclose(z[0], observe(pose, landmark))

    def h_pose(p):
        out = observe(p, landmark)
        out[1] = z[0, 1] + wrap_angle(np.array(out[1] - z[0, 1]))
        return out

    def h_landmark(m):
        out = observe(pose, m)
        out[1] = z[0, 1] + wrap_angle(np.array(out[1] - z[0, 1]))
        return out

    np.testing.assert_allclose(hv[0], numeric_jacobian(h_pose, pose), atol=1e-6)
    np.testing.assert_allclose(hf[0], numeric_jacobian(h_landmark, landmark), atol=1e-6)


def test_inverse_observation_inverts_observe():
    poses = RNG.normal(size=(20, 3))
    landmarks = RNG.normal(size=(20, 2)) * 20
    z = observe(poses, landmarks)
    means, covs = inverse_observation(poses, z, np.diag([0.01, 0.0003]))
    np.testing.assert_allclose(means, landmarks, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(covs) > 0)


def test_sensor_sees_only_the_front_half_plane_within_range():
    pose = np.array([0.0, 0.0, 0.0])
    landmarks = np.array([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0], [40.0, 0.0], [5.0, -5.0]])
    assert visible_landmarks(pose, landmarks, 30.0, math.pi / 2).tolist() == [0, 4]
    assert visible_landmarks(pose, landmarks, 30.0, math.radians(30)).tolist() == [0]


def test_waypoint_follower_respects_steering_limits_and_finishes_loops():
    follower = WaypointFollower(
        np.array([[20.0, 0.0], [20.0, 20.0], [0.0, 20.0], [0.0, 0.0]]),
        max_steer=math.radians(30),
        max_rate=math.radians(20),
        loops=2,
    )
    pose, steer, dt = np.array([0.0, 0.0, 0.0]), 0.0, 0.025
    for _ in range(40_000):
        new_steer = follower.steer(pose, steer, dt)
        if follower.finished:
            break
        assert abs(new_steer - steer) <= math.radians(20) * dt + 1e-12
        assert abs(new_steer) <= math.radians(30) + 1e-12
        steer = new_steer
        pose = vehicle_step(pose, 3.0, steer, dt, 4.0)
    assert follower.finished and follower.loops_done == 2
