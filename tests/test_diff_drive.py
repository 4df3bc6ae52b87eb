"""The differential-drive model: exact arcs, turns on the spot, its Jacobians against finite
differences, its kernels against its reference form, and noise that does not depend on the
odometry's rate."""

import math

import numpy as np
import pytest

from pcsa_link.motion.diff_drive import DiffDriveModel
from pcsa_link.motion.vehicle_model import BicycleModel

QC = np.diag([0.01**2, 0.02**2])  # (m/s)²·s, (rad/s)²·s


def drive(model, pose, speed, turn, dt, steps):
    poses = np.asarray(pose, dtype=float)[None]
    for _ in range(steps):
        poses = model.step(poses, speed, turn, dt)
    return poses[0]


def test_a_full_circle_comes_back_to_its_start_at_any_step():
    model = DiffDriveModel(QC)
    start = np.array([1.0, -2.0, 0.3])
    for steps in (1, 7, 100):  # one step of a whole turn is exact too
        end = drive(model, start, 0.5, 2 * math.pi / 10.0, 10.0 / steps, steps)
        np.testing.assert_allclose(end, start, atol=1e-9)


def test_one_long_step_equals_many_short_ones():
    model = DiffDriveModel(QC)
    start = np.array([0.0, 0.0, -1.0])
    one = drive(model, start, 0.3, 0.7, 2.0, 1)
    many = drive(model, start, 0.3, 0.7, 2.0 / 1000, 1000)
    np.testing.assert_allclose(one, many, atol=1e-9)
    radius = 0.3 / 0.7  # the arc's chord from the circle's geometry
    centre = start[:2] + radius * np.array([-math.sin(start[2]), math.cos(start[2])])
    assert math.hypot(*(one[:2] - centre)) == pytest.approx(radius, abs=1e-12)


def test_it_turns_on_the_spot_and_drives_straight():
    model = DiffDriveModel(QC)
    spun = drive(model, [2.0, 3.0, 0.0], 0.0, 1.0, 0.1, 10)
    np.testing.assert_allclose(spun, [2.0, 3.0, 1.0], atol=1e-12)
    straight = drive(model, [0.0, 0.0, math.pi / 2], 1.0, 0.0, 0.5, 4)
    np.testing.assert_allclose(straight, [0.0, 2.0, math.pi / 2], atol=1e-12)


@pytest.mark.parametrize("turn", [0.0, 1e-6, 0.4, -3.0])
def test_the_jacobians_are_the_derivatives(turn):
    model = DiffDriveModel(QC)
    pose = np.array([[0.5, -0.2, 0.9]])
    speed, dt, h = 0.4, 0.25, 1e-6
    gv, gu = (m[0] for m in model.jacobians(pose, speed, turn, dt))
    numeric_v = np.empty((3, 3))
    for j in range(3):
        bump = np.zeros(3)
        bump[j] = h
        plus = model.step(pose + bump, speed, turn, dt)[0]
        minus = model.step(pose - bump, speed, turn, dt)[0]
        numeric_v[:, j] = (plus - minus) / (2 * h)
    controls = [(speed + h, turn, speed - h, turn), (speed, turn + h, speed, turn - h)]
    numeric_u = np.empty((3, 2))
    for j, (v1, w1, v2, w2) in enumerate(controls):
        numeric_u[:, j] = (model.step(pose, v1, w1, dt)[0] - model.step(pose, v2, w2, dt)[0]) / (
            2 * h
        )
    np.testing.assert_allclose(gv, numeric_v, atol=1e-7)
    np.testing.assert_allclose(gu, numeric_u, atol=1e-7)


def test_the_kernels_agree_with_the_reference_form():
    model = DiffDriveModel(QC)
    rng = np.random.default_rng(4)
    poses = rng.normal(size=(5, 3))
    moved = model.move(poses, 0.3, -0.8, 0.05)
    reference = model.step(poses, 0.3, -0.8, 0.05)
    np.testing.assert_allclose(moved[:, :2], reference[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(moved[:, 2] - reference[:, 2]), 1.0, atol=1e-12)
    controls = [(0.3, -0.8, 0.05), (0.0, 1.2, 0.02), (0.5, 0.0, 0.1)]
    headings, covariances, current = [], np.tile(np.eye(3) * 1e-3, (5, 1, 1)), poses.copy()
    expected = covariances.copy()
    for speed, turn, dt in controls:
        headings.append(current[:, 2].copy())
        for i in range(5):
            _, expected[i], _ = model.predict_gaussian(current[i], expected[i], speed, turn, dt)
        current = model.move(current, speed, turn, dt)
    speeds, turns, dts = (np.array(c) for c in zip(*controls, strict=True))
    out = model.propagate(covariances, speeds, turns, dts, np.stack(headings))
    np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-15)


@pytest.mark.parametrize("turn", [0.0, 1e-7, 0.4, -3.0])
def test_the_scalar_gaussian_step_is_the_reference_form(turn):
    """``predict_gaussian`` (one pose, scalar arithmetic) against ``step`` and ``jacobians``
    (arrays): the same operations, so equal up to libm's last bit on any CPU."""
    model = DiffDriveModel(QC)
    rng = np.random.default_rng(9)
    for _ in range(50):
        pose = rng.uniform([-5.0, -5.0, -4.0], [5.0, 5.0, 4.0])
        a = rng.normal(size=(3, 3))
        cov = a @ a.T
        speed, dt = rng.uniform(-1.0, 1.0), rng.uniform(0.001, 1.0)
        moved, p, gv = model.predict_gaussian(pose, cov, speed, turn, dt)
        gv0, gu0 = (m[0] for m in model.jacobians(pose[None], speed, turn, dt))
        p0 = gv0 @ cov @ gv0.T + gu0 @ model.step_covariance(dt) @ gu0.T
        np.testing.assert_allclose(moved, model.step(pose[None], speed, turn, dt)[0],
                                   rtol=1e-14, atol=1e-14)  # fmt: skip
        np.testing.assert_allclose(gv, gv0, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(p, 0.5 * (p0 + p0.T), rtol=1e-12, atol=1e-14)
        assert -math.pi < moved[2] <= math.pi


def pose_covariance_after(model, seconds, rate):
    pose, cov = np.zeros(3), np.zeros((3, 3))
    for _ in range(round(seconds * rate)):
        pose, cov, _ = model.predict_gaussian(pose, cov, 0.4, 0.3, 1.0 / rate)
    return cov


def test_the_same_noise_gives_the_same_drift_at_any_odometry_rate():
    diff = DiffDriveModel(QC)
    slow, fast = pose_covariance_after(diff, 4.0, 10), pose_covariance_after(diff, 4.0, 100)
    np.testing.assert_allclose(np.diag(fast), np.diag(slow), rtol=0.02)
    # what a per-step noise does instead: ten times the rate, about a tenth of the variance
    bicycle = BicycleModel(0.5, QC)
    b_slow, b_fast = (
        pose_covariance_after(bicycle, 4.0, 10),
        pose_covariance_after(bicycle, 4.0, 100),
    )
    assert b_fast[2, 2] < 0.2 * b_slow[2, 2]


def test_sampled_controls_spread_as_the_density_over_the_step():
    model = DiffDriveModel(QC)
    for dt in (0.01, 0.1):
        speeds, turns = model.sample_controls(0.2, 0.1, 20_000, np.random.default_rng(1), dt)
        assert np.std(speeds) == pytest.approx(0.01 / math.sqrt(dt), rel=0.03)
        assert np.std(turns) == pytest.approx(0.02 / math.sqrt(dt), rel=0.03)


def test_a_bad_noise_density_is_refused_by_name():
    with pytest.raises(ValueError, match="noise_density"):
        DiffDriveModel(np.array([[1.0, 2.0], [2.0, 1.0]]))
