"""Garbage and hostile-but-valid messages on every Zenoh key of a running stack."""

import math
import time

import httpx2
import pytest

from protocols.keys import robot_key, truth_key
from services.bench.chaos_cases import fuzz_keys, zenoh_cases
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.integration


def pose_error(stack):
    """A served pose against the true pose of the same simulated instant, m: the first pose
    served whose instant's truth the observer has (that truth may come after the estimate,
    or not at all: under the fuzz's flood the hub may drop a sample to the observer)."""
    found = []

    def matched():
        pose = stack.get("/robots/r1/pose").json()
        truths = {round(m.stamp, 6): m for _, m in stack.observer.get(truth_key("r1"))}
        truth = truths.get(round(pose["stamp"], 6))
        if truth is not None:
            found.append(math.hypot(pose["x"] - truth.x, pose["y"] - truth.y))
        return bool(found)

    wait_for(matched, 10.0, "a served pose whose instant's truth has been received")
    return found[0]


def test_every_key_fuzzed_leaves_every_service_alive_truthful_and_obeying_the_real_teleop(
    stack, zenoh_client, robot_client
):
    s = stack()
    s.drive()
    wait_for(lambda: s.get("/readyz").status_code == 200, 20.0, "the estimator ready")
    # every key on both networks: the ground's and the robot's
    sessions = {"ground": zenoh_client, "robot": robot_client}
    publishers = {
        (n, k): session.declare_publisher(k)
        for n, session in sessions.items()
        for k in fuzz_keys("r1")
    }
    subscribed = [("ground", k) for k in fuzz_keys("r1")[:5]] + [("robot", fuzz_keys("r1")[0])]
    wait_for(
        lambda: all(publishers[p].matching_status.matching for p in subscribed),
        10.0,
        "subscribers",
    )
    cases = zenoh_cases("r1", time.time())
    for _ in range(2):
        for _, key, payload in cases:
            for network in sessions:
                publishers[(network, key)].put(payload)
    status_before = s.observer.last(robot_key("r1", "status"))
    truths = len(s.observer.get(truth_key("r1")))
    wait_for(lambda: len(s.observer.get(truth_key("r1"))) > truths + 120, 15.0, "3 s of driving")
    # every process alive, every health check green and true
    assert all(s.alive().values()), s.alive()
    assert s.get("/healthz").json()["status"] == "ok"
    assert s.get("/readyz").status_code == 200
    assert httpx2.get(f"{s.link_url}/healthz").json()["status"] == "ok"
    # the robot obeys the real teleop: it drives, applying its commands, the forged ones held
    status = s.observer.last(robot_key("r1", "status"))
    assert status.state == "driving", status
    assert status.commands_applied > status_before.commands_applied + 40
    assert status.dropped_unauthenticated > 0 and status.malformed > 0  # unsigned: refused
    # the estimate was neither moved nor blinded: it is within its normal error of the truth
    assert pose_error(s) <= 1.5
    stats = s.get("/robots/r1/stats").json()
    assert stats["messages"]["odom"]["lost"] == 0  # no real telemetry was lost to the fuzz
    assert stats["messages"]["odom"]["implausible"] == 0  # nothing forged got that far
    service = s.get("/stats").json()
    assert service["worker_errors"] == 0
    assert service["unauthenticated"]["unsigned"] > 0  # forged telemetry: never filtered
