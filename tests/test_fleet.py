"""The fleet's layout: ids, each robot's start on the course, and shard ownership."""

import itertools
import math

import numpy as np
import pytest

from pcsa_link.io import load_scenario
from pcsa_link.seeding import rng_for
from pcsa_link.world.fleet import fleet_ids, owner, robot_index, robot_scenario
from pcsa_link.world.simulation import simulate_run


def _distance_to_loop(point, waypoints):
    best = math.inf
    for a, b in itertools.pairwise([*waypoints, waypoints[0]]):
        a, b = np.asarray(a), np.asarray(b)
        t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(point - (a + t * (b - a)))))
    return best


def test_ids_and_indices():
    assert fleet_ids(3) == ["r1", "r2", "r3"]
    assert [robot_index(r) for r in ("r1", "r2", "r32", "rover", "r0", "x7")] == [0, 1, 31, 0, 0, 0]
    with pytest.raises(ValueError, match="robots"):
        fleet_ids(0)


@pytest.mark.parametrize("name", ["bailey-webmap", "yard-loop"])
def test_every_robot_starts_somewhere_else_on_the_loop_heading_along_it(name):
    base = load_scenario(name)
    assert robot_scenario(base, "r1") is base  # the single-robot stack is unchanged
    starts = []
    for rid in fleet_ids(32)[1:]:
        scenario = robot_scenario(base, rid)
        start = scenario.start
        assert _distance_to_loop(start[:2], base.waypoints) < 1e-9
        # its waypoints are the scenario's, in the same cyclic order, from the next one on
        first = base.waypoints.index(scenario.waypoints[0])
        assert scenario.waypoints == base.waypoints[first:] + base.waypoints[:first]
        # it heads for the first of them
        dx, dy = np.asarray(scenario.waypoints[0]) - start[:2]
        assert abs(math.remainder(math.atan2(dy, dx) - start[2], math.tau)) < 1e-6
        starts.append(start[:2])
    gaps = [np.linalg.norm(a - b) for a, b in itertools.combinations(starts, 2)]
    assert min(gaps) > 1.0  # 31 distinct starts on the loop


def test_a_robot_drives_its_course_from_its_own_start():
    base = load_scenario("yard-loop")
    for rid in ("r2", "r5", "r8"):
        scenario = robot_scenario(base, rid)
        run = simulate_run(scenario, rng_for(0, robot_index(rid)))
        assert run.completed
        # a whole course: about as long as the scenario's own
        assert run.duration == pytest.approx(simulate_run(base, rng_for(0)).duration, rel=0.25)
        # it ends at its last waypoint, the start of the segment it started on
        assert np.linalg.norm(run.true_poses[-1, :2] - scenario.waypoints[-1]) < 2.0


def test_rendezvous_ownership_moves_only_a_departed_shards_robots():
    robots = fleet_ids(64)
    shards = ["estimator-1", "estimator-2", "estimator-3"]
    before = {r: owner(r, shards) for r in robots}
    assert set(before.values()) == set(shards)  # every shard serves some
    assert all(owner(r, reversed(shards)) == before[r] for r in robots)  # order does not matter
    after = {r: owner(r, shards[:2]) for r in robots}
    moved = {r for r in robots if after[r] != before[r]}
    assert moved == {r for r in robots if before[r] == "estimator-3"}
    assert owner("r1", []) is None
