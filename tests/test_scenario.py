import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from pcsa_link.io import builtin_scenarios, load_scenario
from pcsa_link.world.simulation import simulate_run


def test_builtin_scenarios_load_with_the_documented_parameters():
    assert {"bailey-webmap", "paper-table4"} <= set(builtin_scenarios())
    bailey = load_scenario("bailey-webmap")
    assert len(bailey.landmarks) == 35 and len(bailey.waypoints) == 17
    assert (bailey.speed, bailey.wheelbase, bailey.max_steer_deg, bailey.max_steer_rate_deg) == (
        3,
        4,
        30,
        20,
    )
    assert (bailey.speed_noise, bailey.steer_noise_deg, bailey.sensor_range, bailey.loops) == (
        0.3,
        3,
        30,
        2,
    )
    np.testing.assert_allclose(np.diag(bailey.observation_covariance), [0.01, math.radians(1) ** 2])


def test_paper_scenario_is_scaled_to_100_by_80_metres_and_drivable():
    paper = load_scenario("paper-table4")
    points = np.vstack([paper.landmark_array, paper.waypoint_array, [[0.0, 0.0]]])
    extent = points.max(axis=0) - points.min(axis=0)
    np.testing.assert_allclose(extent, [100.0, 80.0], atol=0.05)
    assert (paper.steer_noise_deg, paper.speed_noise) == (1.5, 0.3)
    assert simulate_run(paper, np.random.default_rng(0)).completed


def test_the_paper_steering_limits_cannot_drive_the_course():
    """Why paper-table4 keeps Bailey's steering limits (its description says so)."""
    paper = load_scenario("paper-table4")
    limited = paper.model_copy(
        update={"max_steer_deg": 10.0, "max_steer_rate_deg": 15.0, "max_duration": 600.0}
    )
    assert not simulate_run(limited, np.random.default_rng(0)).completed


def test_a_users_scenario_file_with_inline_map(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(
        json.dumps(
            {
                "name": "mine",
                "landmarks": [[10, 0], [0, 10]],
                "waypoints": [[20, 0], [0, 0]],
                "loops": 1,
            }
        )
    )
    scenario = load_scenario(path)
    assert scenario.name == "mine" and scenario.speed == 3.0


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"speed": -1}, "speed"),
        ({"max_steer_deg": 120}, "max_steer_deg"),
        ({"loops": 0}, "loops"),
        ({"landmarks": []}, "landmarks"),
        ({"observe_every": 0}, "observe_every"),
        ({"warp_drive": True}, "warp_drive"),
        ({"landmarks": [[1.0, "nan"]]}, "landmarks"),
    ],
)
def test_a_bad_field_is_named_in_the_error(tmp_path, change, field):
    data = {"name": "bad", "landmarks": [[10, 0]], "waypoints": [[20, 0]], **change}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValidationError, match=field):
        load_scenario(path)


def test_unknown_scenario_name_lists_the_builtin_ones():
    with pytest.raises(ValueError, match="bailey-webmap"):
        load_scenario("atlantis")


def test_unreadable_scenario_file_gives_a_clear_error(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read scenario file"):
        load_scenario(path)


def test_simulation_is_deterministic_and_observes_every_eighth_step():
    scenario = load_scenario("paper-table4")
    first = simulate_run(scenario, np.random.default_rng(3))
    second = simulate_run(scenario, np.random.default_rng(3))
    np.testing.assert_array_equal(first.measured_steers, second.measured_steers)
    assert [s.step for s in first.scans][:3] == [8, 16, 24]
    assert all(s.step % 8 == 0 for s in first.scans)
    noise = first.measured_speeds - first.true_speeds
    assert abs(noise.std() - 0.3) < 0.02
