"""The whole stack in ROS 2 mode (``up --protocol ros2 --teleop none``), secure as always: a
plain Zenoh script with the operator's certificate publishes a ``Twist`` made by ``rosbags``
with ``rmw_zenoh``'s attachment (``zenoh.ext``) on the ground network, the link carries it to
the robot's, the robot drives, and the estimator's pose comes back as a ROS 2 message."""

from __future__ import annotations

import math

import httpx2
import pytest
import zenoh

from protocols.codec import decode
from protocols.keys import truth_key
from protocols.messages import GroundTruth
from protocols.ros2 import TOPICS, subscription_key, topic_key
from services.bench.stack import running_up
from tests.integration.conftest import wait_for
from tests.integration.test_ros2_robot import STORE, TWIST, Operator

pytestmark = pytest.mark.integration


def test_a_plain_zenoh_twist_drives_the_robot_across_the_link_in_ros2_mode():
    args = ["--scenario", "yard-loop", "--protocol", "ros2", "--teleop", "none"]
    with running_up(args) as stack:
        config = zenoh.Config.from_json5(stack.zenoh_config("operator"))
        with zenoh.open(config) as session:
            truths, poses = [], []
            watched = [
                session.declare_subscriber(
                    truth_key("r1"), lambda s: truths.append(decode(s.payload.to_bytes(),
                                                                    GroundTruth))),
                session.declare_subscriber(
                    subscription_key(0, "r1", "estimate/pose", TOPICS["pose"].type),
                    poses.append),
            ]  # fmt: skip
            wait_for(lambda: truths, 30.0, "the simulator's truth across the link")
            assert truths[-1].speed == 0.0  # nobody drives it yet
            operator = Operator(session, topic_key(0, "r1", "cmd_vel", TWIST))
            try:
                operator.speed = 2.0
                wait_for(lambda: truths[-1].speed > 1.9, 20.0, "the robot to drive at 2 m/s")
                wait_for(lambda: len(poses) > 10, 20.0, "the estimate as a ROS 2 message")
                pose = STORE.deserialize_cdr(poses[-1].payload.to_bytes(), TOPICS["pose"].type.name)
                truth = truths[-1]
                assert math.hypot(pose.pose.pose.position.x - truth.x,
                                  pose.pose.pose.position.y - truth.y) < 3.0  # fmt: skip
                served = httpx2.get(f"{stack.base}/robots/r1/pose", timeout=5.0).json()
                assert served["stamp"] > 0 and served["algorithm"]
                # the e-stop across the link, from the operator's certificate: it latches
                # against the Twists that keep coming, and a false re-arms
                button = Operator.__new__(Operator)
                button.session, button.gid, button.seq, button.attach = (
                    session,
                    b"\x09" * 16,
                    0,
                    True,
                )
                estop = topic_key(0, "r1", "estop", TOPICS["estop"].type)
                flag = STORE.types["std_msgs/msg/Bool"]
                button.put(estop, bytes(STORE.serialize_cdr(flag(data=True), "std_msgs/msg/Bool")))
                wait_for(lambda: truths[-1].speed == 0.0, 5.0, "the e-stopped robot to stop")
                stopped = len(truths)
                wait_for(lambda: len(truths) > stopped + 40, 10.0, "a second of the latch")
                assert max(t.speed for t in truths[stopped:]) == 0.0
                button.put(estop, bytes(STORE.serialize_cdr(flag(data=False), "std_msgs/msg/Bool")))
                wait_for(lambda: truths[-1].speed > 1.9, 15.0, "the re-armed robot to drive")
            finally:
                operator.stop()
                for subscriber in watched:
                    subscriber.undeclare()
    assert stack.returncode in (0, -15), stack.log[-3000:]
    assert "ROS 2 mode (domain 0)" in stack.log
    assert not [line for line in stack.log.splitlines() if line.startswith("teleop")]  # none


def test_the_teleop_in_ros2_mode_drives_the_course_and_hears_the_robot_s_diagnostics(tmp_path):
    """… and the run is recorded as a rosbag2 bag, which rosbags' own reader opens and reads
    whole, and which ``replay`` runs through the estimator again."""
    from protocols.keys import teleop_key
    from protocols.messages import TeleopStatus

    record = tmp_path / "bags"
    args = ["--scenario", "yard-loop", "--protocol", "ros2", "--record", str(record)]
    with running_up(args) as stack:
        config = zenoh.Config.from_json5(stack.zenoh_config("observer"))
        with zenoh.open(config) as session:
            truths, progress = [], []
            watched = [
                session.declare_subscriber(truth_key("r1"), lambda s: truths.append(
                    decode(s.payload.to_bytes(), GroundTruth))),
                session.declare_subscriber(teleop_key("r1"), lambda s: progress.append(
                    decode(s.payload.to_bytes(), TeleopStatus))),
            ]  # fmt: skip
            wait_for(lambda: truths and truths[-1].speed > 1.0, 30.0, "the autopilot to drive")
            # the robot's DiagnosticArray reaches the teleop across the link as its status
            wait_for(lambda: progress and progress[-1].robot_state is not None
                     and progress[-1].commands_sent > 20, 10.0,
                     "the teleop to hear the robot's state")  # fmt: skip
            assert progress[-1].robot_state.value == "driving"
            # enough for the estimator to publish poses, maps and paths into the bag
            wait_for(lambda: truths[-1].stamp > 15.0, 30.0, "15 s of the course")
            live = httpx2.get(f"{stack.base}/robots/r1/stats", timeout=5.0).json()["messages"]
            for subscriber in watched:
                subscriber.undeclare()
    assert stack.returncode in (0, -15), stack.log[-3000:]
    assert live["odom"]["lost"] == 0 and live["odom"]["received"] > 100
    _check_bag(record)


def _check_bag(record):
    """The bag as ROS 2 tools would see it: rosbags' reader, not ours."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from services.estimator.settings import EstimatorSettings
    from services.recording.replay import live_settings, replay_recording

    (bag,) = [p for p in record.iterdir() if p.is_dir()]
    assert (bag / "metadata.yaml").exists() and len(list(bag.glob("*.mcap"))) == 1
    expected = {
        "/r1/odom": "nav_msgs/msg/Odometry",
        "/r1/landmarks": "pcsa_link_msgs/msg/LandmarkScan",
        "/r1/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
        "/r1/cmd_vel": "geometry_msgs/msg/Twist",
        "/r1/estimate/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/r1/estimate/map": "visualization_msgs/msg/MarkerArray",
        "/r1/estimate/path": "nav_msgs/msg/Path",
        "/r1/truth/pose": "geometry_msgs/msg/PoseStamped",
    }
    for opened in (bag, next(bag.glob("*.mcap"))):  # the directory, and the file alone
        with Reader(opened) as plain:
            assert all(c.ext.serialization_format == "cdr" for c in plain.connections)
            assert {c.msgdef.format.name for c in plain.connections} == {"MSG"}  # ros2msg
        # rosbags' AnyReader starts from Jazzy's types and learns ours from the bag's schemas
        with AnyReader([opened], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            assert expected.items() <= topics.items(), topics
            read = 0
            for connection, _, data in reader.messages():
                reader.deserialize(data, connection.msgtype)  # every message, whole
                read += 1
            assert read == reader.message_count > 100
            counts = {c.topic: c.msgcount for c in reader.connections}
            assert counts["/r1/odom"] > 100 and counts["/r1/estimate/pose"] > 10
    assert live_settings(bag)["algorithm"]  # the estimator's settings ride in custom_data
    recorded = live_settings(bag)
    settings = EstimatorSettings(
        **{k: recorded[k] for k in EstimatorSettings.IDENTITY_FIELDS if k in recorded},
        protocol="ros2", publish_estimates=False, insecure=True,
    )  # fmt: skip
    result = replay_recording(bag, settings).summary()["robots"]["r1"]
    assert result["estimates"] > 100 and result["compared_with_truth"] > 100
    assert result["mean_error"] < 3.0
    # the live estimates, found again among the replay's (x and y, bit for bit): the first
    # ones at least, before any scan. All of them only when the live estimator heard the
    # robot's order, which the replay restores but cannot know: a scan heard a period late
    # is applied where it arrives (within scan_tolerance, not counted late), so on a loaded
    # machine the two part there (docs/ros2.md). On an idle one every estimate is found.
    assert result["live_estimates"] > 10
    assert result["live_reproduced"] > 0, result


def test_a_fleet_in_ros2_mode_is_two_namespaces_and_the_graph_crosses_the_link():
    """Two robots, each its own namespace and its own identity: the autopilot drives both over
    ROS 2, the estimator publishes each one's pose under its namespace, and the robots' nodes
    (declared on the robot network) are in the ground network's ROS graph: what `ros2 node
    list` there would read."""
    from protocols.ros2 import graph_key

    with running_up(["--scenario", "yard-loop", "--protocol", "ros2", "--robots", "2"],
                    robots=2) as stack:  # fmt: skip
        config = zenoh.Config.from_json5(stack.zenoh_config("observer"))
        with zenoh.open(config) as session:
            truths = {"r1": [], "r2": []}
            poses = {"r1": [], "r2": []}
            watched = [
                *(session.declare_subscriber(truth_key(r), lambda s, r=r: truths[r].append(
                    decode(s.payload.to_bytes(), GroundTruth))) for r in truths),
                *(session.declare_subscriber(
                    subscription_key(0, r, "estimate/pose", TOPICS["pose"].type),
                    poses[r].append) for r in poses),
            ]  # fmt: skip
            wait_for(lambda: all(t and t[-1].speed > 1.0 for t in truths.values()), 30.0,
                     "the autopilot to drive both robots")  # fmt: skip
            wait_for(lambda: all(len(p) > 5 for p in poses.values()), 20.0, "both estimates")
            for robot in poses:  # each estimate under its own namespace, near its own robot
                pose = STORE.deserialize_cdr(poses[robot][-1].payload.to_bytes(),
                                             TOPICS["pose"].type.name).pose.pose  # fmt: skip
                truth = truths[robot][-1]
                assert math.hypot(pose.position.x - truth.x, pose.position.y - truth.y) < 3.0

            def nodes():
                """namespace/name of each node token: @ros2_lv/<domain>/<zid>/<node id>/
                <entity id>/NN/<enclave>/<namespace>/<name>"""
                replies = session.liveliness().get(graph_key(0), timeout=5.0)
                parts = [str(r.ok.key_expr).split("/") for r in replies if r.ok is not None]
                return {f"{p[7]}/{p[8]}" for p in parts if len(p) >= 9 and p[5] == "NN"}

            wait_for(lambda: {"%r1/robot", "%r2/robot", "%r1/estimator"} <= nodes(), 10.0,
                     "the robots' nodes in the ground network's graph")  # fmt: skip
            for subscriber in watched:
                subscriber.undeclare()
    assert stack.returncode in (0, -15), stack.log[-3000:]
