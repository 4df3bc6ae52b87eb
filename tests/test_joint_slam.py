"""EKF-SLAM, the iSAM2 smoother and dead reckoning: properties round-off cannot change."""

import pickle

import numpy as np
import pytest

from pcsa_link.algorithms import SLAM_ALGORITHMS, SLAMAlgorithm, make_slam
from pcsa_link.io import load_scenario
from pcsa_link.metrics import position_errors
from pcsa_link.motion.vehicle import observe
from pcsa_link.runs import Estimates, ScanNEES, drive
from pcsa_link.seeding import rng_for
from pcsa_link.slam.ekf_slam import EKFSLAM, nearest_neighbour
from pcsa_link.slam.interface import JointSLAMConfig
from pcsa_link.world.simulation import simulate_run

JOINT = ["ekf-slam", "isam2", "dead-reckoning"]
Q = np.diag([0.3**2, np.radians(3.0) ** 2])
R = np.diag([0.1**2, np.radians(1.0) ** 2])


@pytest.fixture(scope="module")
def yard():
    return load_scenario("yard-loop")


def _mean_error(slam, run):
    collected = Estimates(run.steps)
    drive(slam, run, collected)
    return float(position_errors(collected.poses, run.true_poses[1:]).mean())


@pytest.mark.parametrize("name", JOINT)
def test_without_noise_every_estimator_follows_the_true_path(yard, name):
    run = simulate_run(yard, rng_for(3, 0, 0), control_noise=False, observation_noise=False)
    slam = make_slam(name, yard, 1, rng_for(3, 0, 1))
    assert _mean_error(slam, run) < 1e-6


def test_the_joint_estimators_beat_dead_reckoning(yard):
    errors = {name: [] for name in JOINT}
    for seed in range(3):
        run = simulate_run(yard, rng_for(11, seed, 0))
        for name in JOINT:
            errors[name].append(_mean_error(make_slam(name, yard, 1, rng_for(11, seed, 1)), run))
    dead = np.array(errors["dead-reckoning"])
    assert np.all(np.array(errors["ekf-slam"]) < dead)
    assert np.all(np.array(errors["isam2"]) < dead)


def test_the_smoothed_trajectory_is_better_than_the_online_estimates_it_revises(yard):
    online, smoothed = [], []
    for seed in range(6):
        run = simulate_run(yard, rng_for(11, seed, 0))
        slam = make_slam("isam2", yard, 1, rng_for(11, seed, 1))
        collected = Estimates(run.steps)
        drive(slam, run, collected)
        trajectory = slam.smoothed_trajectory()
        steps = np.rint(trajectory.times / run.dt).astype(int)
        assert np.allclose(steps * run.dt, trajectory.times) and steps[0] == 0  # keyframes
        assert np.all(np.diff(steps) > 0) and trajectory.poses.shape == (steps.size, 3)
        truth = run.true_poses[steps[1:], :2]
        smoothed.append(np.hypot(*(trajectory.poses[1:, :2] - truth).T).mean())
        online.append(np.hypot(*(collected.poses[steps[1:] - 1, :2] - truth).T).mean())
    # every scan, the later ones too, against what was known at each scan: better on average
    assert np.mean(smoothed) < np.mean(online)


def test_the_ekf_covariance_stays_symmetric_positive_definite_over_a_long_run():
    scenario = load_scenario("bailey-webmap")
    run = simulate_run(scenario, rng_for(5, 0, 0))
    slam = make_slam("ekf-slam", scenario, 1, rng_for(5, 0, 1))
    drive(slam, run, steps=3000)
    assert np.array_equal(slam.P, slam.P.T)
    assert np.linalg.eigvalsh(slam.P).min() > 0.0
    assert slam.P.shape == (3 + 2 * slam.n_landmarks,) * 2


def test_dead_reckoning_uses_no_scan_and_its_covariance_is_honest(yard):
    inside = []
    for seed in range(4):
        run = simulate_run(yard, rng_for(13, seed, 0))
        slam = make_slam("dead-reckoning", yard, 1, rng_for(13, seed, 1))
        nees = ScanNEES(run.true_poses)
        drive(slam, run, nees)
        values = np.array(nees.values)
        inside.append(np.mean((values > 0.0717) & (values < 12.84)))  # χ²(3) 99% band
        assert slam.landmark_estimates() == []
    assert np.median(inside) > 0.8


def test_gated_nearest_neighbour_matches_starts_and_leaves_the_ambiguous():
    config = JointSLAMConfig(Q, R, 4.0, association="unknown")
    x = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 10.0])
    p = np.eye(7) * 1e-4
    exact = observe(x[None, :3], x[None, 3:5])[0]
    sigma = np.sqrt(np.diag(R))
    z = np.array(
        [
            exact,  # on landmark 0: NIS ≈ 0
            exact + np.array([0.0, 3.0 * sigma[1]]),  # NIS ≈ 9: between the gates
            [10.0, -1.2],  # far from both
        ]
    )
    slots, matched, new = nearest_neighbour(x, p, z, config)
    assert matched.tolist() == [True, False, False] and slots[0] == 0
    assert new.tolist() == [False, False, True]


@pytest.mark.parametrize("name", ["ekf-slam", "isam2"])
def test_unknown_association_maps_the_landmarks_seen(yard, name):
    counts = []
    for seed in range(3):
        run = simulate_run(yard, rng_for(17, seed, 0))
        slam = make_slam(name, yard, 1, rng_for(17, seed, 1), "unknown")
        drive(slam, run)
        counts.append(len(slam.landmark_estimates()) - run.landmarks_seen())
    assert all(abs(c) <= 1 for c in counts), counts


def test_a_checkpointed_smoother_resumes_from_its_graph(yard):
    run = simulate_run(yard, rng_for(19, 0, 0))
    slam = make_slam("isam2", yard, 1, rng_for(19, 0, 1))
    drive(slam, run, steps=run.steps // 2)
    restored = pickle.loads(pickle.dumps(slam))
    assert restored.keyframes == slam.keyframes
    assert np.allclose(restored.pose_mean(), slam.pose_mean(), atol=1e-3)
    assert restored.landmark_ids == slam.landmark_ids
    scans = run.scans_by_step()
    for k in range(run.steps // 2, run.steps):  # both go on with the second half
        for estimator in (slam, restored):
            estimator.predict(float(run.measured_speeds[k]), float(run.measured_steers[k]), run.dt)
            scan = scans.get(k + 1)
            if scan is not None:
                estimator.update(scan.measurements, scan.landmark_ids)
    assert np.hypot(*(restored.pose_mean()[:2] - slam.pose_mean()[:2])) < 0.05


def test_the_registry_builds_every_estimator_under_one_interface(yard):
    for algorithm, spec in SLAM_ALGORITHMS.items():
        slam = make_slam(algorithm, yard, 10, rng_for(1))
        assert (slam.n_particles == 10) == spec.particles
        assert (slam.smoothed_trajectory() is not None) == (algorithm is SLAMAlgorithm.ISAM2)
        slam.predict(1.0, 0.0, 0.1)
        report = slam.update(np.array([[5.0, 0.1]]), np.array([3]))
        assert report.dropped == 0
        estimate = slam.pose_estimate()
        assert estimate.mean.shape == (3,) and estimate.covariance.shape == (3, 3)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="gate_new"):
        JointSLAMConfig(Q, R, 4.0, gate_accept=9.0, gate_new=4.0)
    with pytest.raises(ValueError, match="wheelbase"):
        JointSLAMConfig(Q, R, -1.0)
    with pytest.raises(ValueError, match="control must be finite"):
        EKFSLAM(JointSLAMConfig(Q, R, 4.0)).predict(float("nan"), 0.0, 0.1)
