"""Robot profiles on the simulator: a profile replaces the estimators' models in every bench
and in ``up``; the scenario's own models as a profile change nothing; a differential-drive
profile, which our simulator's bicycle odometry cannot feed, is refused before any work."""

import json
import math
import time

import numpy as np
import pytest

from pcsa_link.algorithms import SLAMAlgorithm, estimator_models, make_slam
from pcsa_link.bench.consistency import pose_anees
from pcsa_link.bench.slam import SLAMBenchConfig, run_slam_seed
from pcsa_link.io import load_profile, load_scenario
from pcsa_link.runs import Estimates, drive
from pcsa_link.seeding import rng_for
from pcsa_link.world.fleet import robot_scenario
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.simulation import simulate_run

# a short course: Bailey's map, 40 s of it
SCENARIO = load_scenario("bailey-webmap").model_copy(update={"max_duration": 40.0})
ALGORITHMS = [SLAMAlgorithm.FASTSLAM2, SLAMAlgorithm.EKF, SLAMAlgorithm.ISAM2,
              SLAMAlgorithm.DEAD_RECKONING]  # fmt: skip


@pytest.mark.parametrize("algorithm", ALGORITHMS, ids=lambda a: a.value)
def test_the_scenario_s_own_models_as_a_profile_give_the_same_estimates(algorithm):
    """Bit for bit: the same operations on the same numbers, on any CPU."""
    run = simulate_run(SCENARIO, rng_for(3, 0))
    poses = []
    for models in (SCENARIO, RobotProfile.from_scenario(SCENARIO)):
        collected = Estimates(run.steps)
        drive(make_slam(algorithm, models, 20, rng_for(3, 1)), run, collected)
        poses.append(collected.poses)
    np.testing.assert_array_equal(poses[0], poses[1])


def test_bench_slam_builds_its_estimators_from_the_profile():
    config = SLAMBenchConfig(
        scenarios=(SCENARIO.name,), seeds=2, sweep_seeds=0, particles=20,
        algorithms=(SLAMAlgorithm.FASTSLAM2, SLAMAlgorithm.EKF),
    )  # fmt: skip
    plain = run_slam_seed(config, SCENARIO, 0, time.perf_counter)
    same = run_slam_seed(
        config, SCENARIO, 0, time.perf_counter, RobotProfile.from_scenario(SCENARIO)
    )
    noisier = RobotProfile.from_scenario(SCENARIO).model_copy(update={"bearing_noise": 0.2})
    other = run_slam_seed(config, SCENARIO, 0, time.perf_counter, noisier)
    for key, metrics in plain.metrics.items():
        assert same.metrics[key].mean_error == metrics.mean_error
        assert other.metrics[key].mean_error != metrics.mean_error  # the profile is used
    assert config.to_dict()["robot_profile"] is None


def test_a_profile_s_gate_counts_rejections_on_the_simulator():
    run = simulate_run(SCENARIO, rng_for(4, 0))
    gated = load_profile("bailey-gated")
    slam = make_slam(SLAMAlgorithm.EKF, estimator_models(SCENARIO, gated), 1, rng_for(4, 1))
    drive(slam, run)
    gate = slam.known_gate
    assert gate is not None and gate.threshold == 13.8
    assert sum(gate.tested.values()) > 100  # every re-observation is judged
    # the model is exact: at 0.999 about one in a thousand fails, far fewer than 5 %
    assert sum(gate.rejected.values()) < 0.05 * sum(gate.tested.values())


def test_a_profile_on_the_course_starts_each_robot_where_the_course_does():
    profile = load_profile("bailey-gated")  # sets no start pose
    for robot in ("r1", "r3"):
        course = robot_scenario(SCENARIO, robot).start
        models = estimator_models(SCENARIO, profile, robot)
        np.testing.assert_array_equal(models.start, course)
    placed = profile.model_copy(update={"start_pose": (1.0, 2.0, 0.5)})
    assert estimator_models(SCENARIO, placed, "r3").start_pose == (1.0, 2.0, 0.5)
    own = placed.model_copy(update={"starts": {"r3": (4.0, 5.0, 0.0)}})
    assert estimator_models(SCENARIO, own, "r3").start_pose == (4.0, 5.0, 0.0)
    assert estimator_models(SCENARIO, own, "r2").start_pose == (1.0, 2.0, 0.5)


def test_a_diff_drive_profile_is_refused_on_the_simulator_only():
    mrclam = load_profile("mrclam")
    with pytest.raises(ValueError, match="robot_profile: 'mrclam' is a differential-drive"):
        estimator_models(SCENARIO, mrclam)
    with pytest.raises(ValueError, match="differential-drive"):
        pose_anees(SCENARIO, SLAMAlgorithm.EKF, 1, 1, 5.0, profile=mrclam)
    # recorded odometry carries turn rates: the estimator service builds it
    assert estimator_models(SCENARIO, mrclam, "r1", turn_rates=True).takes_turn_rate


@pytest.mark.parametrize(
    "bench", ["slam", "nees", "scale", "live", "fleet", "record", "chaos", "view"]
)
def test_every_simulated_bench_takes_a_profile_and_refuses_one_it_cannot_feed(bench, capsys):
    from services.common.cli import build_parser, main

    argv = ["bench", bench, "--robot-profile", "bailey-gated"]
    assert build_parser(argv).parse_args(argv).robot_profile == "bailey-gated"
    with pytest.raises(SystemExit) as stopped:
        main(["bench", bench, "--robot-profile", "mrclam"])
    assert stopped.value.code == 2
    assert "'mrclam' is a differential-drive robot's" in capsys.readouterr().err


def test_bench_fleet_and_its_offline_core_pass_the_profile_on():
    import argparse

    from services.bench.fleet import _fleet_args

    args = argparse.Namespace(shards=2, scenario="bailey-webmap", particles=10,
                              algorithm="ekf-slam", robot_profile="bailey-gated",
                              batch=False)  # fmt: skip
    given = _fleet_args(args, 4)
    assert given[given.index("--robot-profile") + 1] == "bailey-gated"
    assert "--robot-profile" not in _fleet_args(
        argparse.Namespace(**{**vars(args), "robot_profile": None}), 4
    )
    assert "--batch" not in given and _fleet_args(args, 4, ("--batch",)).count("--batch") == 1
    batched = argparse.Namespace(**{**vars(args), "batch": True})
    assert _fleet_args(batched, 4, ("--batch",)).count("--batch") == 1  # said once
    assert "--signed-commands" in _fleet_args(args, 4, ("--signed-commands",))


def test_up_passes_a_bicycle_profile_to_its_estimators_and_refuses_a_diff_drive_one(tmp_path):
    from pydantic import ValidationError

    from services.bringup.commands import children
    from services.bringup.settings import UpSettings

    made = children(UpSettings(robot_profile="bailey-gated", robots=2, shards=2),
                    state_dir=tmp_path)  # fmt: skip
    estimators = [child for name, _, child in made if name.startswith("estimator")]
    assert len(estimators) == 2
    assert all(e.robot_profile == "bailey-gated" for e in estimators)
    plain = children(UpSettings(), state_dir=tmp_path)
    assert next(c for n, _, c in plain if n == "estimator").robot_profile is None
    with pytest.raises(ValidationError, match="'mrclam' is a differential-drive robot's"):
        UpSettings(robot_profile="mrclam")
    with pytest.raises(ValidationError, match="robot_profile"):
        UpSettings(robot_profile='{"name": "x", "gate": -1}')


def test_the_estimator_service_runs_a_profile_on_simulated_telemetry():
    from services.estimator.core import EstimatorCore
    from tests.services.test_estimator_api import SCENARIO as YARD
    from tests.services.test_estimator_api import settings, telemetry

    run, messages = telemetry(400)
    own = RobotProfile.from_scenario(load_scenario(YARD)).model_dump_json()
    gated = json.loads(own) | {"gate": 13.8}
    poses = []
    for profile in (None, own, json.dumps(gated)):
        core = EstimatorCore(settings(algorithm="ekf-slam", robot_profile=profile))
        for key, payload in messages:
            core.process(key, payload)
        assert core.malformed.counts == {}
        gate = core.robots["r1"].estimator.slam.known_gate
        assert (gate is None) == (profile != json.dumps(gated))  # only the gated one judges
        snapshot = core.snapshots["r1"]
        poses.append(np.array([snapshot.pose.x, snapshot.pose.y, snapshot.pose.heading]))
    np.testing.assert_array_equal(poses[0], poses[1])  # the scenario's own models: the same
    assert math.dist(poses[2][:2], run.true_poses[400][:2]) < 2.0  # the gated one tracks
