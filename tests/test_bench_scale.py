import itertools
import json

import numpy as np
import pytest

from pcsa_link.algorithms import SLAMAlgorithm, make_slam
from pcsa_link.bench.scale import ScaleConfig, generated_map, profile_run, run_scale_benchmark
from pcsa_link.io import load_scenario, to_jsonable
from pcsa_link.world.simulation import simulate_run
from services.common.cli import main

SCENARIO = load_scenario("paper-table4").model_copy(update={"max_duration": 6.0})


def counting_clock():
    ticks = itertools.count()
    return lambda: float(next(ticks))


def test_profile_run_splits_the_time_by_kind_of_work():
    run = simulate_run(SCENARIO, np.random.default_rng(0))
    cost = profile_run(
        make_slam("fastslam2", SCENARIO, 10, np.random.default_rng(1)), run, counting_clock()
    )
    # four clock reads per control step, one tick apart: each share is one tick per step
    assert cost.predict_s == cost.update_s == cost.estimate_s == run.steps
    assert cost.updates == len(run.scans)
    assert cost.real_time_factor == pytest.approx(run.duration / (3 * run.steps))


def test_generated_map_keeps_the_course_and_changes_only_the_landmarks():
    world = generated_map(SCENARIO, 250, np.random.default_rng(2))
    assert len(world.landmarks) == 250
    assert world.waypoints == SCENARIO.waypoints and world.speed == SCENARIO.speed
    course = np.array(SCENARIO.waypoints)
    margin = SCENARIO.sensor_range + 1e-9
    points = world.landmark_array
    assert np.all(points >= np.minimum(course.min(axis=0), 0) - margin)
    assert np.all(points <= np.maximum(course.max(axis=0), 0) + margin)


def test_scale_benchmark_measures_every_point_with_the_injected_probe():
    calls = []

    def probe(work):
        calls.append(work())
        return 1234

    config = ScaleConfig(
        algorithms=(SLAMAlgorithm.FASTSLAM2,),
        particles=8,
        repeats=2,
        n_sweep=(4, 8),
        m_sweep=(20, 40),
        sweep_algorithms=(SLAMAlgorithm.PCSA,),
        sweep_duration=3.0,
    )
    result = run_scale_benchmark(config, SCENARIO, counting_clock(), probe)
    assert len(result.real_time[SLAMAlgorithm.FASTSLAM2]) == 2
    assert set(result.n_growth) == {(SLAMAlgorithm.PCSA, 4), (SLAMAlgorithm.PCSA, 8)}
    assert {m for (_, m) in result.m_growth} == {20, 40}
    assert len(calls) == 4 and all(peak == 1234 for _, peak in result.n_growth.values())
    data = json.loads(json.dumps(to_jsonable(result.to_dict()), allow_nan=False))
    assert data["m_growth"]["pcsa-fastslam2/40"]["peak_bytes"] == 1234


def test_bench_scale_and_nees_commands_print_and_write(tmp_path, capsys):
    code = main(
        [
            "bench",
            "scale",
            "--scenario",
            "paper-table4",
            "--algorithms",
            "fastslam2,ekf-slam,isam2",
            "--repeats",
            "1",
            "--n-sweep",
            "5",
            "--m-sweep",
            "30",
            "--sweep-duration",
            "2",
            "--sweep-algorithms",
            "fastslam2",
            "--particles",
            "5",
            "--no-progress",
            "--json",
            str(tmp_path / "s.json"),
            "--plot",
            str(tmp_path / "fig"),
            "--report",
            str(tmp_path / "speed.md"),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "Real-time factor on paper-table4" in out and "M=30" in out
    assert (tmp_path / "fig" / "slam_scale.png").read_bytes().startswith(b"\x89PNG")
    speed = (tmp_path / "speed.md").read_text()
    assert all(f"| {name} |" in speed for name in ("fastslam2", "ekf-slam", "isam2"))

    code = main(
        [
            "bench",
            "nees",
            "--scenario",
            "paper-table4",
            "--algorithm",
            "fastslam2,ekf-slam",
            "--particles",
            "20,30",
            "--seeds",
            "2",
            "--horizon",
            "3",
            "--plot",
            str(tmp_path / "nees.png"),
            "--report",
            str(tmp_path / "nees.md"),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "fastslam2 N=20: 2 seeds" in out and "fastslam2 N=30: 2 seeds" in out
    assert out.count("ekf-slam: 2 seeds") == 1  # no particle count: once
    assert (tmp_path / "nees.png").exists()
    assert "inside at" in (tmp_path / "nees.md").read_text()


def test_invalid_scale_configuration_is_rejected():
    with pytest.raises(ValueError, match="repeats"):
        ScaleConfig(repeats=0)
    with pytest.raises(ValueError, match="sweep_duration"):
        ScaleConfig(sweep_duration=0.0)
