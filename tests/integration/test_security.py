"""Only the operator drives the robot: forged, replayed, re-stamped and corrupted commands and
forged telemetry against a running stack with signatures on (the stack's default here)."""

import time

import pytest

from protocols.codec import encode
from protocols.envelope import split
from protocols.keys import robot_key
from protocols.messages import MotionCommand, Odometry
from services.link.client import LinkControl
from services.security.provisioning import init_keys
from services.security.signing import Signer
from tests.integration.conftest import KEYS, wait_for

pytestmark = pytest.mark.integration


def test_forged_replayed_restamped_and_corrupted_commands_are_refused_and_counted(
    stack, zenoh_client, tmp_path
):
    s = stack()
    s.drive()
    captured = []
    spy = zenoh_client.declare_subscriber(
        robot_key("r1", "cmd"), lambda sample: captured.append(sample.payload.to_bytes())
    )
    # the teleop's command key crossed the hubs and the link, the robot's status listed it,
    # and the commands are now tagged under it (signed before)
    wait_for(lambda: len(captured) > 5 and split(captured[-1]).mac, 10.0, "a real tagged command")
    spy.undeclare()
    real = captured[-1]
    stranger_dir = tmp_path / "stranger"
    init_keys(stranger_dir, ["r1"])
    stranger = Signer.load(stranger_dir, "operator")
    now = time.time()
    takeover = MotionCommand(robot_id="r1", session=2**62, seq=0, stamp=now, speed=-3.0, steer=0.5)
    to_robot = zenoh_client.declare_publisher(robot_key("r1", "cmd"))
    wait_for(lambda: to_robot.matching_status.matching, 10.0, "the robot listening")
    before = s.observer.last(robot_key("r1", "status"))
    for _ in range(20):
        to_robot.put(encode(takeover))  # unsigned, a newer session: it used to take over
        to_robot.put(stranger.seal(encode(takeover)))  # signed by a key not trusted here
        to_robot.put(real)  # replayed as captured
        to_robot.put(real.replace(b'"seq":', b'"seq":1'))  # re-numbered after signing
    # the link corrupts every command for a moment: none of them may be obeyed
    with LinkControl(s.link_url, token=None) as link:
        link.patch("uplink", corrupt=1.0)
        time.sleep(0.3)
        link.reset()
    applied = s.observer.last(robot_key("r1", "status")).commands_applied
    wait_for(
        lambda: s.observer.last(robot_key("r1", "status")).commands_applied > applied + 40,
        10.0,
        "the real operator's commands obeyed again",
    )
    status = s.observer.last(robot_key("r1", "status"))
    assert status.state == "driving" and status.operator == "operator" and status.command_keys
    assert status.dropped_unauthenticated >= before.dropped_unauthenticated + 60 + 5
    assert status.dropped_duplicate >= 20  # the replays
    assert s.speed() > 0.5  # forward, as the autopilot drives: the takeover never happened


def test_forged_odometry_never_reaches_the_filter_and_a_forged_rearm_never_releases_an_estop(
    stack, zenoh_client
):
    s = stack()
    s.drive()
    wait_for(lambda: s.get("/readyz").status_code == 200, 20.0, "the estimator ready")
    odom = zenoh_client.declare_publisher(robot_key("r1", "odom"))
    wait_for(lambda: odom.matching_status.matching, 10.0, "the estimator listening")
    applied = s.get("/robots/r1/stats").json()["messages"]["odom"]["applied"]
    forged = Odometry(robot_id="r1", session=1, seq=10**6, stamp=1.0, speed=50.0, steer=1.0, dt=1.0)
    for _ in range(30):
        odom.put(encode(forged))
    wait_for(
        lambda: s.get("/stats").json()["unauthenticated"].get("unsigned", 0) >= 30,
        10.0,
        "the forged odometry refused",
    )
    stats = s.get("/robots/r1/stats").json()
    assert stats["messages"]["odom"]["implausible"] == 0  # never even looked at
    assert stats["messages"]["odom"]["applied"] > applied
    # an e-stop from the operator latches; a forged re-arm does not release it
    operator = Signer.load(KEYS, "operator")
    cmd = zenoh_client.declare_publisher(robot_key("r1", "cmd"))
    wait_for(lambda: cmd.matching_status.matching, 10.0, "the robot listening")
    now = time.time()
    cmd.put(
        operator.seal(
            encode(
                MotionCommand(
                    robot_id="r1", session=3, seq=0, stamp=now, speed=0.0, steer=0.0, estop=True
                )
            )
        )
    )
    wait_for(lambda: s.observer.last(robot_key("r1", "status")).state == "estop", 5.0, "e-stop")
    rearm = MotionCommand(
        robot_id="r1", session=1, seq=10**5, stamp=time.time(), speed=3.0, steer=0.0, rearm=True
    )
    for _ in range(10):
        cmd.put(encode(rearm))
    seq = s.observer.last(robot_key("r1", "status")).seq
    wait_for(lambda: s.observer.last(robot_key("r1", "status")).seq > seq + 5, 5.0, "1 s more")
    assert s.observer.last(robot_key("r1", "status")).state == "estop"
