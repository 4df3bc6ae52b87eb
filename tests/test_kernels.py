"""Each compiled kernel against the NumPy matrix form of the formula it states."""

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from pcsa_link.geometry import wrap_angle
from pcsa_link.motion import kernels, sensor_model, vehicle_model
from pcsa_link.motion.vehicle import (
    inverse_observation,
    motion_jacobians,
    observation_jacobians,
    vehicle_step,
)

R = np.array([[0.1**2, 1e-4], [1e-4, math.radians(1) ** 2]])  # correlated, to test every term
N = 40


def spd(rng, n, d, scale=1.0):
    a = rng.normal(size=(n, d, d))
    return scale * (a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d))


def landmark_setup(rng, n=N, k=4, capacity=6):
    poses = np.column_stack([rng.normal(0, 2, n), rng.normal(0, 2, n), rng.uniform(-3, 3, n)])
    means = rng.uniform(-20, 20, size=(n, capacity, 2))
    covs = spd(rng, n * capacity, 2, 0.05).reshape(n, capacity, 2, 2)
    slots = np.stack([rng.permutation(capacity)[:k] for _ in range(n)]).astype(np.intp)
    use = rng.random((n, k)) < 0.7
    z = np.column_stack([rng.uniform(5, 20, k), rng.uniform(-1.5, 1.5, k)])
    return poses, means, covs, slots, use, z


def test_cholesky3_factors_and_jitters_only_the_matrix_that_needs_it():
    rng = np.random.default_rng(0)
    covs = spd(rng, N, 3)
    chol, failed = kernels.cholesky3(covs)
    assert failed == -1
    np.testing.assert_allclose(chol, np.linalg.cholesky(covs), rtol=1e-12, atol=1e-12)

    covs[5] = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # rank one: needs a jitter
    chol, failed = kernels.cholesky3(covs)
    assert failed == -1
    np.testing.assert_allclose(chol[5] @ chol[5].T, covs[5], atol=1e-5)
    np.testing.assert_allclose(chol[4], np.linalg.cholesky(covs[4]), rtol=1e-12)

    covs[7] = -np.eye(3)
    _, failed = kernels.cholesky3(covs)
    assert failed == 7


def test_gaussian_log_pdf_is_the_multivariate_normal_with_a_wrapped_heading():
    rng = np.random.default_rng(1)
    means = rng.normal(size=(N, 3))
    covs = spd(rng, N, 3, 0.1)
    poses = means + rng.normal(size=(N, 3))
    poses[:3, 2] += 2 * math.pi  # a whole turn is no difference
    chol, _ = kernels.cholesky3(covs)
    got = kernels.gaussian_log_pdf(poses, means, chol)
    delta = poses - means
    delta[:, 2] = wrap_angle(delta[:, 2])
    pairs = zip(delta, covs, strict=True)
    expected = [multivariate_normal(np.zeros(3), c).logpdf(d) for d, c in pairs]
    np.testing.assert_allclose(got, expected, rtol=1e-10)


def test_sample_gaussian_is_mean_plus_cholesky_times_noise():
    rng = np.random.default_rng(2)
    means, covs, eps = rng.normal(size=(N, 3)), spd(rng, N, 3), rng.normal(size=(N, 3))
    chol, _ = kernels.cholesky3(covs)
    expected = means + np.einsum("nij,nj->ni", np.linalg.cholesky(covs), eps)
    expected[:, 2] = wrap_angle(expected[:, 2])
    np.testing.assert_allclose(kernels.sample_gaussian(means, chol, eps), expected, atol=1e-12)


def test_move_poses_is_the_vehicle_model():
    rng = np.random.default_rng(3)
    poses = rng.normal(size=(N, 3))
    moved = vehicle_model.move_poses(poses, 3.0 * 0.025, 0.2, 4.0)
    expected = vehicle_step(poses, 3.0, 0.2, 0.025, 4.0)
    np.testing.assert_allclose(moved[:, :2], expected[:, :2], atol=1e-14)
    np.testing.assert_allclose(wrap_angle(moved[:, 2]), expected[:, 2], atol=1e-14)


def test_propagate_covariances_is_the_ekf_recursion_with_a_full_q():
    rng = np.random.default_rng(4)
    q = np.array([[0.09, 0.004], [0.004, 0.003]])
    p = spd(rng, N, 3, 0.01)
    poses = rng.normal(size=(N, 3))
    speeds, steers = 3 + rng.normal(size=9), 0.3 * rng.normal(size=9)
    dts = 0.025 * (1 + np.arange(9) % 3)
    headings = []
    expected = p.copy()
    for v, g, dt in zip(speeds, steers, dts, strict=True):
        headings.append(poses[:, 2].copy())
        gv, gu = motion_jacobians(poses, v, g, dt, 4.0)
        expected = gv @ expected @ gv.transpose(0, 2, 1) + gu @ q @ gu.transpose(0, 2, 1)
        poses = vehicle_step(poses, v, g, dt, 4.0)
    got = vehicle_model.propagate_covariances(p, speeds, steers, dts, np.stack(headings), q, 4.0)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(got, got.transpose(0, 2, 1))


def test_scan_log_likelihood_sums_the_innovation_densities_of_the_used_landmarks():
    rng = np.random.default_rng(5)
    poses, means, covs, slots, use, z = landmark_setup(rng)
    got = sensor_model.scan_log_likelihood(poses, z, slots, use, means, covs, R)
    for i in range(N):
        expected = 0.0
        for j in np.flatnonzero(use[i]):
            m = slots[i, j]
            zp, _, hf = observation_jacobians(poses[i : i + 1], means[i, m][None])
            s = hf[0] @ covs[i, m] @ hf[0].T + R
            v = z[j] - zp[0]
            v[1] = wrap_angle(v[1])
            expected += multivariate_normal(np.zeros(2), s).logpdf(v)
        assert got[i] == pytest.approx(expected, rel=1e-10, abs=1e-10)


def test_refine_proposal_is_the_sequential_information_form_update():
    rng = np.random.default_rng(6)
    poses, means, covs, slots, use, z = landmark_setup(rng)
    pose_covs = spd(rng, N, 3, 0.01)
    mean_in, cov_in = poses.copy(), pose_covs.copy()
    got_mean, got_cov = sensor_model.refine_proposal(
        poses, pose_covs, z, slots, use, means, covs, R
    )
    np.testing.assert_array_equal(poses, mean_in)  # inputs untouched
    np.testing.assert_array_equal(pose_covs, cov_in)
    for i in range(N):
        x, p = poses[i].copy(), pose_covs[i].copy()
        for j in np.flatnonzero(use[i]):
            m = slots[i, j]
            zp, hv, hf = observation_jacobians(x[None], means[i, m][None])
            sf_inv = np.linalg.inv(hf[0] @ covs[i, m] @ hf[0].T + R)
            p_new = np.linalg.inv(hv[0].T @ sf_inv @ hv[0] + np.linalg.inv(p))
            v = z[j] - zp[0]
            v[1] = wrap_angle(v[1])
            x = x + p_new @ hv[0].T @ sf_inv @ v
            x[2] = wrap_angle(x[2])
            p = p_new
        np.testing.assert_allclose(got_mean[i], x, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(got_cov[i], p, rtol=1e-7, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(got_cov[i]) > 0)


def test_update_landmarks_is_the_textbook_ekf_and_bailey_add_feature():
    rng = np.random.default_rng(7)
    poses, means, covs, slots, matched, z = landmark_setup(rng)
    new = ~matched & (rng.random(matched.shape) < 0.5)
    valid = np.zeros(means.shape[:2], dtype=bool)
    got_means, got_covs, got_valid = means.copy(), covs.copy(), valid.copy()
    sensor_model.update_landmarks(poses, z, slots, matched, new, got_means, got_covs, got_valid, R)
    for i in range(N):
        for j in range(z.shape[0]):
            m = slots[i, j]
            if matched[i, j]:
                zp, _, hf = observation_jacobians(poses[i : i + 1], means[i, m][None])
                s = hf[0] @ covs[i, m] @ hf[0].T + R
                gain = covs[i, m] @ hf[0].T @ np.linalg.inv(s)
                v = z[j] - zp[0]
                v[1] = wrap_angle(v[1])
                np.testing.assert_allclose(got_means[i, m], means[i, m] + gain @ v, atol=1e-12)
                expected_cov = covs[i, m] - gain @ s @ gain.T
                np.testing.assert_allclose(got_covs[i, m], expected_cov, atol=1e-12)
            elif new[i, j]:
                mean, cov = inverse_observation(poses[i : i + 1], z[j : j + 1], R)
                np.testing.assert_allclose(got_means[i, m], mean[0], atol=1e-12)
                np.testing.assert_allclose(got_covs[i, m], cov[0], atol=1e-15)
            else:
                np.testing.assert_array_equal(got_means[i, m], means[i, m])
    np.testing.assert_array_equal(got_valid, _marked(slots, new, valid))


def _marked(slots, new, valid):
    expected = valid.copy()
    for i, j in zip(*np.nonzero(new), strict=True):
        expected[i, slots[i, j]] = True
    return expected


def test_weighted_pose_mean_is_the_weighted_mean_with_a_circular_heading():
    rng = np.random.default_rng(8)
    poses = rng.normal(size=(N, 3))
    poses[:, 2] = math.pi + 0.1 * rng.normal(size=N)  # across the ±π seam
    log_w = np.log(rng.dirichlet(np.ones(N)))
    w = np.exp(log_w)
    got = kernels.weighted_pose_mean(poses, log_w)
    np.testing.assert_allclose(got[:2], w @ poses[:, :2], rtol=1e-12)
    expected_heading = math.atan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2]))
    assert got[2] == pytest.approx(expected_heading, abs=1e-12)


COVERAGE_CHECK = """
import sys
import numpy as np
from pcsa_link.motion import jit, warmup
from pcsa_link.algorithms import SLAMAlgorithm, make_slam
from pcsa_link.io import load_scenario
from pcsa_link.world.simulation import simulate_run

warmup.compile_all()
compiled = {name: list(d.signatures) for name, d in jit.public_kernels().items()}
assert len(compiled) >= 9, sorted(compiled)
scenario = load_scenario("bailey-webmap").model_copy(update={"max_duration": 20.0})
run = simulate_run(scenario, np.random.default_rng(0))
scans = run.scans_by_step()
for association in ("known", "unknown"):
    for algorithm in SLAMAlgorithm:
        slam = make_slam(algorithm, scenario, 10, np.random.default_rng(1), association)
        for k in range(run.steps):
            slam.predict(float(run.measured_speeds[k]), float(run.measured_steers[k]), run.dt)
            scan = scans.get(k + 1)
            if scan is not None:
                slam.update(scan.measurements, scan.landmark_ids)
            slam.pose_mean()
now = jit.public_kernels()
added = [n for n in now if list(now[n].signatures) != compiled.get(n)]
print("compiled after start-up:", added)
sys.exit(1 if added else 0)
"""


def test_compile_all_covers_every_array_type_the_filters_pass():
    """A service compiles at start-up (compile_all); no filter may need another signature
    later, or its first scan would stall for the seconds a compilation takes. In a fresh
    interpreter, so that no other test has compiled anything first."""
    result = subprocess.run(
        [sys.executable, "-c", COVERAGE_CHECK], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "compiled after start-up: []" in result.stdout
