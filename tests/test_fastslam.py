import math
import pickle
from dataclasses import replace

import numpy as np
import pytest

from pcsa_link.algorithms import SLAMAlgorithm, make_slam
from pcsa_link.bench.consistency import pose_anees
from pcsa_link.bench.slam import filter_run
from pcsa_link.io import load_scenario
from pcsa_link.motion.vehicle import motion_jacobians, observation_jacobians, vehicle_step
from pcsa_link.pf.moves import PCSAMove
from pcsa_link.slam.fastslam import FastSLAM, FastSLAMConfig
from pcsa_link.world.simulation import simulate_run

Q = np.diag([0.3**2, math.radians(3) ** 2])
R = np.diag([0.1**2, math.radians(1) ** 2])


def clock():
    return 0.0


@pytest.mark.parametrize("q", [Q, np.array([[0.09, 0.004], [0.004, 0.003]])], ids=["diag", "full"])
def test_batched_covariance_propagation_equals_the_per_step_recursion(q):
    rng = np.random.default_rng(1)
    slam = FastSLAM(FastSLAMConfig(q, R, 4.0, n_particles=7), rng)
    slam.poses = rng.normal(size=(7, 3))
    expected = np.tile(np.diag([0.1, 0.2, 0.05]), (7, 1, 1))
    slam.pose_covariances = expected.copy()
    poses = slam.poses.copy()
    for k in range(11):
        v, g, dt = 3 + rng.normal(), 0.3 * rng.normal(), 0.025 * (1 + k % 3)
        gv, gu = motion_jacobians(poses, v, g, dt, 4.0)
        expected = gv @ expected @ gv.transpose(0, 2, 1) + gu @ q @ gu.transpose(0, 2, 1)
        poses = vehicle_step(poses, v, g, dt, 4.0)
        slam.predict(v, g, dt)
    slam.flush_prediction()
    np.testing.assert_allclose(slam.pose_covariances, expected, atol=1e-14)
    np.testing.assert_allclose(slam.poses, poses)


def planted_filter(proposal, n):
    """A filter that knows landmark 7 at (10, 3) almost exactly, after 8 control steps."""
    config = FastSLAMConfig(Q, R, 4.0, n_particles=n, proposal=proposal, initial_capacity=4)
    config = replace(config, resampling=replace(config.resampling, policy="never"))
    slam = FastSLAM(config, np.random.default_rng(0))
    slam.known_slots[7] = 0
    slam.landmark_means[:, 0] = [10.0, 3.0]
    slam.landmark_covariances[:, 0] = np.eye(2) * 1e-6
    slam.landmark_valid[:, 0] = True
    for _ in range(8):
        slam.predict(3.0, 0.1, 0.025)
    return slam


LANDMARK = np.array([200.0, 5.0])  # far: the observation is nearly linear over the prior
R_FINE = np.diag([0.02**2, 0.0002**2])  # range 2 cm, bearing 0.2 mrad (4 cm across at 200 m)
PRIOR_MEAN = np.zeros(3)
PRIOR_COV = np.diag([0.3**2, 0.3**2, 0.0002**2])  # 0.3 m: ten times the sensor's noise


def prior_filter(proposal, n, seed=0):
    """A filter whose pose prior is N(PRIOR_MEAN, PRIOR_COV) (FastSLAM 2.0: every particle
    carries it; 1.0: the particles are drawn from it) and that knows landmark 7 exactly."""
    config = FastSLAMConfig(
        Q, R_FINE, 4.0, n_particles=n, proposal=proposal, initial_capacity=4, sensor_range=1e3
    )
    config = replace(config, resampling=replace(config.resampling, policy="never"))
    slam = FastSLAM(config, np.random.default_rng(seed))
    slam.known_slots[7] = 0
    slam.landmark_means[:, 0] = LANDMARK
    slam.landmark_covariances[:, 0] = np.eye(2) * 1e-10
    slam.landmark_valid[:, 0] = True
    if proposal == "fastslam2":
        slam.poses = np.tile(PRIOR_MEAN, (n, 1))
        slam.pose_covariances = np.tile(PRIOR_COV, (n, 1, 1))
    else:
        draws = np.random.default_rng(seed + 1).multivariate_normal(PRIOR_MEAN, PRIOR_COV, n)
        slam.poses = draws
    return slam


def ekf_posterior(prior_mean, prior_cov):
    """The EKF's update of the prior with a scan one innovation sd off in range and bearing:
    the scan, the posterior mean and its sd."""
    zp, hv, hf = observation_jacobians(prior_mean[None], LANDMARK[None])
    s = hv[0] @ prior_cov @ hv[0].T + hf[0] @ (np.eye(2) * 1e-10) @ hf[0].T + R_FINE
    z = zp[0] + np.sqrt(np.diag(s))
    gain = prior_cov @ hv[0].T @ np.linalg.inv(s)
    return z, prior_mean + gain @ (z - zp[0]), np.sqrt(np.diag(prior_cov - gain @ s @ gain.T))


def assert_matches(slam, ekf_mean, ekf_sd, sd_tolerance):
    """The weighted particles' mean within 4.5 of its Monte Carlo standard errors of the
    EKF's (Σ w² (x − mean)²)^½, their spread within ``sd_tolerance`` of the EKF's sd."""
    w = slam.weights()
    mean = w @ slam.poses
    standard_error = np.sqrt(w**2 @ (slam.poses - mean) ** 2)
    np.testing.assert_array_less(np.abs(mean - ekf_mean), 4.5 * standard_error)
    sd = np.sqrt(w @ (slam.poses - mean) ** 2)
    np.testing.assert_allclose(sd, ekf_sd, rtol=sd_tolerance)
    return standard_error


@pytest.mark.parametrize(
    ("proposal", "n", "sd_tolerance"), [("fastslam2", 1000, 0.1), ("fastslam1", 20_000, 0.25)]
)
def test_one_update_matches_the_exact_ekf_posterior(proposal, n, sd_tolerance):
    """The weighted particles after one scan have the EKF's posterior mean (within a few
    Monte Carlo standard errors) and spread; the scan moves the mean by many of those
    errors, so a filter that ignored it fails (shown: the update removed)."""
    slam = prior_filter(proposal, n)
    prior_mean, prior_cov = (
        (PRIOR_MEAN, PRIOR_COV)
        if proposal == "fastslam2"
        else (slam.poses.mean(axis=0), np.cov(slam.poses.T))
    )
    z, ekf_mean, ekf_sd = ekf_posterior(prior_mean, prior_cov)
    slam.update(z[None], np.array([7]))
    standard_error = assert_matches(slam, ekf_mean, ekf_sd, sd_tolerance)
    assert (np.abs(ekf_mean - prior_mean)[:2] > 30 * standard_error[:2]).all()
    ignored = prior_filter(proposal, n)  # the same filter, the scan never applied
    with pytest.raises(AssertionError):
        assert_matches(ignored, ekf_mean, ekf_sd, sd_tolerance)


def test_with_zero_noise_the_filter_recovers_the_true_path_and_map():
    scenario = load_scenario("paper-table4")
    run = simulate_run(
        scenario, np.random.default_rng(0), control_noise=False, observation_noise=False
    )
    tiny = np.diag([1e-10, 1e-10])
    config = FastSLAMConfig(tiny, tiny, scenario.wheelbase, n_particles=20)
    slam = FastSLAM(config, np.random.default_rng(1), scenario.start)
    metrics, trace = filter_run(slam, run, scenario, clock)
    assert metrics.final_error < 1e-3 and metrics.mean_error < 1e-3
    assert metrics.landmark_rmse < 1e-3
    assert set(trace.landmark_ids.tolist()) == set(
        np.concatenate([s.landmark_ids for s in run.scans]).tolist()
    )


@pytest.mark.slow
def test_fastslam2_is_consistent_over_the_first_twenty_seconds():
    """ANEES of the pose inside the two-sided 99% χ² interval at ≥ 90% of scans (N = 1000,
    20 seeds). Later in the run FastSLAM becomes optimistic, as Bailey et al. 2006 showed;
    `pcsa-link bench nees` measures how soon."""
    result = pose_anees(load_scenario("bailey-webmap"), "fastslam2", 1000, seeds=20, horizon=20.0)
    assert result.anees.size == 100
    assert result.fraction_within() >= 0.9, (result.anees, result.low, result.high)


@pytest.mark.parametrize("algorithm", list(SLAMAlgorithm))
def test_same_seed_gives_the_same_numbers(algorithm):
    scenario = load_scenario("paper-table4")
    run = simulate_run(scenario.model_copy(update={"max_duration": 20.0}), np.random.default_rng(4))
    results = [
        filter_run(
            make_slam(algorithm, scenario, 30, np.random.default_rng(9)), run, scenario, clock
        )[1]
        for _ in range(2)
    ]
    np.testing.assert_array_equal(results[0].estimates, results[1].estimates)
    np.testing.assert_array_equal(results[0].landmark_means, results[1].landmark_means)


def landmark_count_errors(scenario_name, seeds):
    """Mapped − seen landmarks at the end of each seed's run, FastSLAM 2.0, unknown ids."""
    scenario = load_scenario(scenario_name)
    errors = []
    for seed in range(seeds):
        run = simulate_run(scenario, np.random.default_rng([seed, 0]))
        slam = make_slam("fastslam2", scenario, 100, np.random.default_rng([seed, 1]), "unknown")
        metrics, _ = filter_run(slam, run, scenario, clock)
        errors.append(metrics.landmark_count_error)
    return np.array(errors)


@pytest.mark.slow
def test_unknown_association_maps_the_landmarks_seen_over_seeds():
    """A property of the distribution over seeds, not of one seed's trajectory (round-off on
    another CPU sends single runs elsewhere): on paper-table4 nearly every run maps exactly
    the landmarks it saw; on bailey-webmap, where a lost filter can duplicate the landmarks
    of its first loop out of its own view (docs/algorithms.md), the typical run does."""
    table4 = landmark_count_errors("paper-table4", 10)
    assert np.sum(np.abs(table4) <= 1) >= 9, table4
    bailey = landmark_count_errors("bailey-webmap", 12)
    assert abs(float(np.median(bailey))) <= 1.0, bailey


@pytest.mark.slow
def test_no_nan_or_inf_over_100000_steps():
    scenario = load_scenario("bailey-webmap").model_copy(
        update={"loops": 12, "max_duration": 4000.0}
    )
    run = simulate_run(scenario, np.random.default_rng(5))
    assert run.steps >= 100_000
    slam = make_slam("pcsa-fastslam2", scenario, 10, np.random.default_rng(6))
    metrics, trace = filter_run(slam, run, scenario, clock)
    assert np.all(np.isfinite(trace.estimates)) and math.isfinite(metrics.mean_error)
    assert np.all(np.isfinite(slam.log_weights)) and math.isclose(slam.weights().sum(), 1.0)
    valid = slam.landmark_valid
    assert np.all(np.linalg.eigvalsh(slam.landmark_covariances[valid]) > 0)
    assert np.all(np.abs(trace.estimates[:, 2]) <= math.pi)


def test_empty_scans_zero_range_nan_and_long_gaps_are_handled():
    scenario = load_scenario("bailey-webmap")
    slam = make_slam("fastslam2", scenario, 50, np.random.default_rng(0))
    weights_before = slam.log_weights.copy()
    report = slam.update(np.empty((0, 2)), np.empty(0, dtype=int))
    assert report.matched == report.new == 0
    np.testing.assert_array_equal(slam.log_weights, weights_before)
    report = slam.update(np.array([[0.0, 0.3], [np.nan, 0.1], [10.0, 0.2]]), np.array([1, 2, 3]))
    assert report.dropped == 2 and report.new == 50
    slam.predict(3.0, 0.05, 120.0)  # two minutes without a control message
    report = slam.update(np.array([[12.0, 0.1]]), np.array([3]))
    assert np.all(np.isfinite(slam.poses)) and np.all(np.isfinite(slam.log_weights))
    assert np.all(np.isfinite(slam.pose_estimate().covariance))


def test_pcsa_move_acts_on_sampled_poses_and_reports_its_moves():
    """At a scan, PCSA-FastSLAM 2.0 draws the same poses as FastSLAM 2.0 (same generator),
    then moves some of them: only moved particles differ, no more than the moves it reports
    accepted, and each moved particle's weight rose against the unmoved ones' (a move is kept
    only when it raises the weight), which is what the weights relative to plain FastSLAM
    2.0's show."""
    scenario = load_scenario("paper-table4")
    run = simulate_run(scenario.model_copy(update={"max_duration": 30.0}), np.random.default_rng(2))
    base = make_slam("fastslam2", scenario, 50, np.random.default_rng(3)).config
    base = replace(base, resampling=replace(base.resampling, policy="never"))
    moving = FastSLAM(
        replace(base, move=PCSAMove(growth_rate=0.2)), np.random.default_rng(3), scenario.start
    )
    plain = FastSLAM(base, np.random.default_rng(3), scenario.start)
    scans = run.scans_by_step()
    for k in range(run.steps):  # until the first scan at which a move is kept
        for slam in (moving, plain):
            slam.predict(float(run.measured_speeds[k]), float(run.measured_steers[k]), run.dt)
        if (k + 1) in scans:
            scan = scans[k + 1]
            report = moving.update(scan.measurements, scan.landmark_ids)
            plain.update(scan.measurements, scan.landmark_ids)
            if report.moves_accepted:
                break
            np.testing.assert_array_equal(moving.poses, plain.poses)  # no move: no change
    moved = np.any(moving.poses != plain.poses, axis=1)
    assert 0 < moved.sum() <= report.moves_accepted <= report.moves_proposed
    assert moved.sum() < moving.n_particles  # the best one, at least, stays
    ratio = moving.weights() / plain.weights()
    unmoved = ratio[~moved]
    np.testing.assert_allclose(unmoved, unmoved[0], rtol=1e-9)  # one normaliser apart
    assert np.all(ratio[moved] > unmoved[0] * (1 + 1e-9))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"n_particles": 0}, "n_particles"),
        ({"wheelbase": -4.0}, "wheelbase"),
        ({"observation_covariance": np.zeros((2, 2))}, "observation_covariance"),
        ({"control_covariance": np.array([[1.0, 2.0], [0.0, 1.0]])}, "control_covariance"),
        ({"association": "psychic"}, "association"),
        ({"gate": 10.0, "new_landmark": 5.0}, "new_landmark"),
    ],
)
def test_invalid_filter_configuration_names_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        FastSLAMConfig(
            **{"control_covariance": Q, "observation_covariance": R, "wheelbase": 4.0, **change}
        )


def test_known_association_requires_ids():
    slam = make_slam("fastslam2", load_scenario("bailey-webmap"), 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="landmark ids"):
        slam.update(np.array([[5.0, 0.1]]))


def test_cholesky_landmark_update_equals_the_kalman_update():
    """Bailey's KF_cholesky_update gives the textbook EKF posterior, covariance still SPD."""
    slam = planted_filter("fastslam2", 30)
    slam.landmark_covariances[:, 0] = np.diag([0.5, 0.2])
    slam.flush_prediction()
    z = np.array([[9.0, 0.3]])
    slam.update(z, np.array([7]))
    # recompute the textbook update at the final poses from the prior landmark
    _, _, hf = observation_jacobians(slam.poses, np.tile([10.0, 3.0], (30, 1)))
    prior = np.diag([0.5, 0.2])
    innovation = hf @ prior @ hf.transpose(0, 2, 1) + R
    gain = prior @ hf.transpose(0, 2, 1) @ np.linalg.inv(innovation)
    expected_cov = prior - gain @ innovation @ gain.transpose(0, 2, 1)
    np.testing.assert_allclose(slam.landmark_covariances[:, 0], expected_cov, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(slam.landmark_covariances[:, 0]) > 0)


def test_a_landmark_id_repeated_in_one_scan_is_dropped_not_used_uninitialised():
    slam = make_slam("fastslam2", load_scenario("bailey-webmap"), 20, np.random.default_rng(0))
    slam.predict(3.0, 0.0, 0.2)
    report = slam.update(np.array([[10.0, 0.1], [10.2, 0.1]]), np.array([4, 4]))
    assert report.new == 20 and report.matched == 0 and report.dropped == 1
    assert np.all(np.isfinite(slam.log_weights))
    x, y, heading = slam.pose_mean()
    expected = np.array([x + 10.0 * np.cos(heading + 0.1), y + 10.0 * np.sin(heading + 0.1)])
    np.testing.assert_allclose(slam.landmark_estimates()[0].mean, expected, atol=0.05)


def test_position_diversity_counts_distinct_particle_positions():
    scenario = load_scenario("bailey-webmap")
    slam = make_slam("fastslam1", scenario, 40, np.random.default_rng(0))
    assert slam.position_diversity() == 1 / 40  # every particle starts at the known pose
    slam.predict(3.0, 0.1, 0.025)  # FastSLAM 1.0 samples a control per particle
    assert slam.position_diversity() == 1.0


def test_the_map_is_each_landmarks_moment_matched_mixture_in_id_order():
    """known_estimates takes every landmark at once: each must still be its own mixture."""
    from pcsa_link.slam.landmarks import ParticleMaps

    rng = np.random.default_rng(7)
    maps = ParticleMaps(n=50, capacity=12)
    maps.means[:] = rng.normal(size=maps.means.shape) * 10.0
    roots = rng.normal(size=maps.covariances.shape)
    maps.covariances[:] = roots @ roots.transpose(0, 1, 3, 2)
    maps.known_slots = {31: 4, 2: 9, 17: 0}
    weights = rng.random(50)
    weights /= weights.sum()
    estimates = maps.known_estimates(weights)
    assert [e.landmark_id for e in estimates] == [2, 17, 31]
    for estimate, slot in zip(estimates, (9, 0, 4), strict=True):
        points = maps.means[:, slot]
        mean = (weights[:, None] * points).sum(axis=0)
        spread = sum(
            w * (np.outer(p - mean, p - mean) + c)
            for w, p, c in zip(weights, points, maps.covariances[:, slot], strict=True)
        )
        assert np.allclose(estimate.mean, mean, rtol=1e-12, atol=1e-12)
        assert np.allclose(estimate.covariance, spread, rtol=1e-12, atol=1e-12)
        assert np.array_equal(estimate.covariance, estimate.covariance.T)
    assert ParticleMaps(n=3, capacity=2).known_estimates(np.full(3, 1 / 3)) == []


@pytest.mark.parametrize("association", ["known", "unknown"])
def test_a_pickled_map_leaves_out_the_slots_never_touched_and_comes_back_bit_for_bit(association):
    """A checkpoint pickles the filter: the capacity's trailing slots still at their initial
    fill are left out (most of it: 64 slots are allocated at once) and put back on loading,
    so the resumed filter's arrays equal the original's, bit for bit."""
    scenario = load_scenario("paper-table4")
    run = simulate_run(scenario.model_copy(update={"max_duration": 20.0}), np.random.default_rng(4))
    slam = make_slam("fastslam2", scenario, 30, np.random.default_rng(9), association)
    filter_run(slam, run, scenario, clock)
    maps = slam.maps
    maps.means[3, maps._touched(), 1] = -0.0  # a sign bit alone is a touched slot too
    used = maps._touched()
    assert 0 < used < maps.means.shape[1]
    whole = sum(getattr(maps, name).nbytes for name in ("means", "covariances", "log_odds"))
    data = pickle.dumps(slam)
    assert len(data) < whole * used / maps.means.shape[1] + 50_000  # the slots used, about
    back = pickle.loads(data)
    for name in ("means", "covariances", "valid", "log_odds", "count"):
        ours, theirs = getattr(maps, name), getattr(back.maps, name)
        assert ours.shape == theirs.shape and ours.tobytes() == theirs.tobytes(), name
    assert back.maps.known_slots == maps.known_slots
    # one whose slots do not add up is refused, not padded to what it claims
    for width, means in ((1, maps.means[:, :used]), (used + 5, maps.means[:, : used - 1])):
        bad = maps.__getstate__() | {"_pickled_capacity": width, "means": means}
        with pytest.raises(ValueError, match="inconsistently"):
            object.__new__(type(maps)).__setstate__(bad)
    # a pickle of the whole arrays (a checkpoint written before this) still loads as it was
    state = dict(maps.__dict__)
    old = object.__new__(type(maps))
    old.__setstate__(state)
    assert old.means.tobytes() == maps.means.tobytes()
