"""The one run loop (pcsa_link/runs.py) and the pure metrics (pcsa_link/metrics.py)."""

import math

import numpy as np
import pytest

from pcsa_link.algorithms import make_slam
from pcsa_link.io import load_scenario
from pcsa_link.metrics import (
    landmark_rmse_by_id,
    landmark_rmse_nearest,
    pose_nees,
    position_errors,
    rmse,
)
from pcsa_link.runs import step_through
from pcsa_link.world.simulation import simulate_run


@pytest.fixture(scope="module")
def short_run():
    scenario = load_scenario("paper-table4").model_copy(update={"max_duration": 5.0})
    return scenario, simulate_run(scenario, np.random.default_rng(2))


def test_one_step_per_control_step_and_an_update_exactly_at_each_scan(short_run):
    scenario, run = short_run
    slam = make_slam("fastslam2", scenario, 10, np.random.default_rng(0))
    steps = list(step_through(slam, run))
    assert [s.index for s in steps] == list(range(run.steps))
    scan_steps = {scan.step for scan in run.scans}
    assert {s.index + 1 for s in steps if s.scan is not None} == scan_steps
    assert all((s.report is None) == (s.scan is None) for s in steps)
    assert all(math.isclose(s.time, (s.index + 1) * run.dt) for s in steps)


def test_a_step_limit_and_a_clock(short_run):
    scenario, run = short_run
    ticks = iter(range(10_000))
    slam = make_slam("fastslam2", scenario, 10, np.random.default_rng(0))
    steps = list(step_through(slam, run, steps=20, clock=lambda: float(next(ticks))))
    assert len(steps) == 20
    # three clock readings a step: the prediction and the update each take one tick
    assert all(s.predict_seconds == 1.0 and s.update_seconds == 1.0 for s in steps)


def test_the_loop_leaves_the_filter_as_a_hand_written_loop_does(short_run):
    scenario, run = short_run
    driven = make_slam("pcsa-fastslam2", scenario, 10, np.random.default_rng(5))
    for _ in step_through(driven, run):
        pass
    by_hand = make_slam("pcsa-fastslam2", scenario, 10, np.random.default_rng(5))
    scans = run.scans_by_step()
    for k in range(run.steps):
        by_hand.predict(float(run.measured_speeds[k]), float(run.measured_steers[k]), run.dt)
        if k + 1 in scans:
            by_hand.update(scans[k + 1].measurements, scans[k + 1].landmark_ids)
    np.testing.assert_array_equal(driven.poses, by_hand.poses)


def test_position_errors_and_rmse():
    truth = np.zeros((3, 3))
    estimates = np.array([[3.0, 4.0, 1.0], [0.0, 0.0, 0.0], [-3.0, -4.0, 0.0]])
    np.testing.assert_allclose(position_errors(estimates, truth), [5.0, 0.0, 5.0])
    assert rmse(estimates, truth, 0) == pytest.approx(math.sqrt(6.0))
    assert rmse(estimates, truth, 1) == pytest.approx(math.sqrt(32.0 / 3.0))


def test_landmark_rmse_with_and_without_ids():
    landmarks = np.array([[0.0, 0.0], [10.0, 0.0]])
    means = np.array([[10.0, 1.0], [0.0, 1.0]])
    assert landmark_rmse_by_id(means, np.array([1, 0]), landmarks) == pytest.approx(1.0)
    assert landmark_rmse_nearest(means, landmarks) == pytest.approx(1.0)
    assert math.isnan(landmark_rmse_by_id(np.zeros((0, 2)), np.zeros(0, dtype=np.intp), landmarks))
    assert math.isnan(landmark_rmse_nearest(np.zeros((0, 2)), landmarks))


def test_pose_nees_is_the_squared_error_in_standard_deviations_heading_wrapped():
    covariance = np.diag([4.0, 1.0, 0.01])
    assert pose_nees(np.zeros(3), covariance, np.array([2.0, 0.0, 0.0])) == pytest.approx(1.0)
    wrapped = pose_nees(
        np.array([0.0, 0.0, math.pi - 0.05]), covariance, np.array([0, 0, -math.pi + 0.05])
    )
    assert wrapped == pytest.approx(1.0)


def test_drive_hands_every_step_to_each_collector():
    import time as clock_module

    from pcsa_link.algorithms import make_slam
    from pcsa_link.io import load_scenario
    from pcsa_link.runs import Costs, Estimates, ScanNEES, drive, step_through
    from pcsa_link.world.simulation import simulate_run

    scenario = load_scenario("yard-loop")
    run = simulate_run(scenario, np.random.default_rng(0))
    by_hand = make_slam("fastslam2", scenario, 20, np.random.default_rng(1))
    poses = np.array([by_hand.pose_mean() for _ in step_through(by_hand, run, 300)])
    slam = make_slam("fastslam2", scenario, 20, np.random.default_rng(1))
    estimates, nees = Estimates(300), ScanNEES(run.true_poses)
    costs = Costs(clock_module.perf_counter)
    drive(slam, run, estimates, nees, costs, steps=300, clock=clock_module.perf_counter)
    np.testing.assert_array_equal(estimates.poses, poses)
    scans = sum(1 for k in run.scans_by_step() if 1 <= k <= 300)
    assert len(nees.values) == len(nees.times) == scans == costs.updates
    assert all(v >= 0 for v in nees.values) and costs.update_seconds > 0
