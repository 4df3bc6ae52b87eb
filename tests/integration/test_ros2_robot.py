"""The simulated robot in ROS 2 mode, driven by a plain Zenoh script as a ROS 2 node would
drive it over ``rmw_zenoh``: a ``Twist`` serialised by ``rosbags`` with the attachment made by
``zenoh.ext.z_serialize``, on the key ``rmw_zenoh`` uses; what the robot publishes read back
with ``rosbags`` and ``zenoh.ext.z_deserialize``. No ROS 2 runs here (none on these machines):
these are the two libraries a ROS 2 peer's bytes are checked against."""

from __future__ import annotations

import math
import threading
import time

import httpx2
import pytest
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from pcsa_link.io import load_scenario
from protocols.codec import decode
from protocols.keys import truth_key
from protocols.messages import GroundTruth
from protocols.ros2 import HUMBLE_HASH, ROS_TYPES, TOPICS, subscription_key, topic_key
from tests.integration.conftest import Service, wait_for

pytestmark = pytest.mark.integration

STORE = get_typestore(Stores.ROS2_JAZZY)
TWIST = ROS_TYPES["geometry_msgs/msg/Twist"]
FIELDS = tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes]


class Operator:
    """A ROS 2 publisher as rmw_zenoh makes one: CDR, an attachment with its sequence number,
    its clock's time in ns and its GID, at 20 Hz on a thread."""

    def __init__(self, session, key, gid=b"\x07" * 16):
        self.session, self.key, self.gid = session, key, gid
        self.seq = 0
        self.speed, self.turn = 0.0, 0.0
        self.attach = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def twist(self):
        vector = STORE.types["geometry_msgs/msg/Vector3"]
        message = STORE.types[TWIST.name](
            linear=vector(x=self.speed, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=self.turn)
        )
        return bytes(STORE.serialize_cdr(message, TWIST.name))

    def put(self, key, payload):
        self.seq += 1
        stamp = zenoh.ext.Int64(time.time_ns())
        attachment = zenoh.ext.z_serialize((zenoh.ext.Int64(self.seq), stamp, self.gid))
        self.session.put(key, payload, attachment=attachment if self.attach else None)

    def _run(self):
        while not self._stop.wait(0.05):
            self.put(self.key, self.twist())

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)


@pytest.fixture
def ros_robot(robot_hub, robot_client):
    robot = Service(["robot", "--protocol", "ros2", "--insecure", "--clock-offset-bound", "0.1",
                     "--scenario", "yard-loop", "--zenoh-connect", robot_hub], None)  # fmt: skip
    truths, odometry, diagnostics = [], [], []
    subscribers = [
        robot_client.declare_subscriber(truth_key("r1"), lambda s: truths.append(
            decode(s.payload.to_bytes(), GroundTruth))),
        robot_client.declare_subscriber(subscription_key(0, "r1", "odom", TOPICS["odom"].type),
                                        odometry.append),
        robot_client.declare_subscriber(
            subscription_key(0, "r1", "diagnostics", TOPICS["status"].type), diagnostics.append),
    ]  # fmt: skip
    try:
        wait_for(lambda: len(truths) > 5 and diagnostics, 30.0, "the robot to run")
        yield robot, truths, odometry, diagnostics
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        assert robot.stop() in (0, -15), robot.output()[-3000:]


def _state(diagnostics):
    message = STORE.deserialize_cdr(diagnostics[-1].payload.to_bytes(), TOPICS["status"].type.name)
    (entry,) = message.status
    return entry.level, entry.message, {kv.key: kv.value for kv in entry.values}


def test_a_twist_from_a_plain_zenoh_script_drives_the_robot(ros_robot, robot_client):
    _, truths, odometry, diagnostics = ros_robot
    operator = Operator(robot_client, topic_key(0, "r1", "cmd_vel", TWIST))
    try:
        operator.speed, operator.turn = 2.0, 0.1
        wait_for(lambda: truths[-1].speed > 1.9, 15.0, "the robot to drive at 2 m/s")
        wait_for(lambda: _state(diagnostics)[:2] == (0, "driving"), 5.0, "status: driving")
        sample = odometry[-1]
        odom = STORE.deserialize_cdr(sample.payload.to_bytes(), TOPICS["odom"].type.name)
        assert odom.header.frame_id == "r1/odom" and odom.child_frame_id == "r1/base_link"
        assert abs(odom.twist.twist.linear.x - 2.0) < 1.5  # measured: 2 m/s with σ = 0.3 m/s
        # the robot steers so that it turns at the Twist's rate, ω = V·sin(G)/B (steering
        # at its rate limit, it gets there within a second)
        wheelbase = load_scenario("yard-loop").wheelbase
        wait_for(lambda: abs(truths[-1].speed * math.sin(truths[-1].steer) / wheelbase - 0.1)
                 < 0.005, 5.0, "the robot to turn at 0.1 rad/s")  # fmt: skip
        assert odom.pose.covariance.reshape(6, 6)[0, 0] > 0.0  # dead reckoning grows uncertain
        seqs = [zenoh.ext.z_deserialize(FIELDS, s.attachment)[0] for s in odometry[-20:]]
        assert seqs == list(range(seqs[0], seqs[0] + 20))  # rmw_zenoh's attachment, in order
        assert str(sample.key_expr) == topic_key(0, "r1", "odom", TOPICS["odom"].type)
        operator.speed = 0.0  # the robot obeys the stop too
        wait_for(lambda: truths[-1].speed < 0.05, 10.0, "the robot to stop")
    finally:
        operator.stop()


def test_the_robot_is_in_the_ros_graph(ros_robot, robot_client):
    tokens = {str(reply.ok.key_expr) for reply in robot_client.liveliness().get("@ros2_lv/0/**")}
    kinds = {token.split("/")[5]: token for token in tokens}
    assert set(kinds) == {"NN", "MP", "MS"}
    assert any(t.endswith("/NN/%/%r1/robot") for t in tokens)
    published = {t.split("/")[9] for t in tokens if t.split("/")[5] == "MP"}
    assert published == {"%r1%odom", "%r1%landmarks", "%r1%diagnostics"}
    subscribed = {t.split("/")[9] for t in tokens if t.split("/")[5] == "MS"}
    assert subscribed == {"%r1%cmd_vel", "%r1%estop"}


def test_a_humble_peer_s_twist_drives_it_and_one_without_an_attachment_is_dropped(
    ros_robot, robot_client
):
    _, truths, _, diagnostics = ros_robot
    humble = f"0/r1/cmd_vel/{TWIST.dds_name}/{HUMBLE_HASH}"
    operator = Operator(robot_client, humble)
    operator.attach = False
    try:
        operator.speed = 1.5
        wait_for(lambda: int(_state(diagnostics)[2]["malformed"]) > 10, 10.0,
                 "attachment-less Twists to be counted and dropped")  # fmt: skip
        assert truths[-1].speed == 0.0  # none of them was obeyed
        operator.attach = True
        wait_for(lambda: truths[-1].speed > 1.4, 15.0, "the Humble peer's Twist to drive it")
    finally:
        operator.stop()


def test_an_estop_on_the_estop_topic_latches_and_a_false_re_arms(ros_robot, robot_client):
    _, truths, _, diagnostics = ros_robot
    operator = Operator(robot_client, topic_key(0, "r1", "cmd_vel", TWIST))
    stop = Operator.__new__(Operator)  # a second publisher: the e-stop button
    stop.session, stop.gid, stop.seq, stop.attach = robot_client, b"\x09" * 16, 0, True
    estop_key = topic_key(0, "r1", "estop", TOPICS["estop"].type)

    def press(value):
        flag = STORE.types["std_msgs/msg/Bool"](data=value)
        stop.put(estop_key, bytes(STORE.serialize_cdr(flag, "std_msgs/msg/Bool")))

    try:
        operator.speed = 2.0
        wait_for(lambda: truths[-1].speed > 1.9, 15.0, "the robot to drive")
        press(True)
        wait_for(lambda: _state(diagnostics)[:2] == (2, "estop"), 5.0, "the e-stop latch")
        wait_for(lambda: truths[-1].speed == 0.0, 5.0, "the robot to stop")
        received = int(_state(diagnostics)[2]["commands_received"])
        # the Twists keep coming: the latch holds against 20 more of them
        wait_for(lambda: int(_state(diagnostics)[2]["commands_received"]) >= received + 20, 10.0,
                 "20 more Twists to arrive")  # fmt: skip
        assert truths[-1].speed == 0.0 and _state(diagnostics)[1] == "estop"
        press(False)  # re-armed: the robot holds, and the Twists drive it again
        wait_for(lambda: truths[-1].speed > 1.9, 15.0, "the re-armed robot to drive again")
    finally:
        operator.stop()


def test_the_estimator_in_ros2_mode_estimates_the_ros2_robot_and_publishes_ros2(
    ros_robot, robot_hub, robot_client
):
    from services.common.processes import free_port

    _, truths, _, _ = ros_robot
    port = free_port()
    args = ["estimator", "--protocol", "ros2", "--insecure", "--scenario", "yard-loop",
            "--algorithm", "ekf-slam", "--port", str(port),
            "--zenoh-connect", robot_hub]  # fmt: skip
    estimator = Service(args, f"http://127.0.0.1:{port}/healthz")
    seen = {role: [] for role in ("pose", "map", "path")}
    subscribers = [
        robot_client.declare_subscriber(
            subscription_key(0, "r1", TOPICS[role].name, TOPICS[role].type), seen[role].append)
        for role in seen
    ]  # fmt: skip
    operator = Operator(robot_client, topic_key(0, "r1", "cmd_vel", TWIST))
    try:
        operator.speed, operator.turn = 2.0, 0.1
        wait_for(lambda: all(seen.values()) and len(seen["pose"]) > 20, 30.0,
                 "the estimate, the map and the path in ROS 2")  # fmt: skip
        pose = STORE.deserialize_cdr(seen["pose"][-1].payload.to_bytes(), TOPICS["pose"].type.name)
        truth = truths[-1]
        assert pose.header.frame_id == "map"
        assert math.hypot(pose.pose.pose.position.x - truth.x,
                          pose.pose.pose.position.y - truth.y) < 2.0  # fmt: skip
        markers = STORE.deserialize_cdr(seen["map"][-1].payload.to_bytes(),
                                        TOPICS["map"].type.name).markers  # fmt: skip
        assert markers and {m.ns for m in markers} == {"landmarks"}
        path = STORE.deserialize_cdr(seen["path"][-1].payload.to_bytes(), TOPICS["path"].type.name)
        assert len(path.poses) > 10
        seqs = [zenoh.ext.z_deserialize(FIELDS, p.attachment)[0] for p in seen["pose"]]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # none lost, in order

        def odometry_counts():
            stats = httpx2.get(f"http://127.0.0.1:{port}/robots/r1/stats", timeout=5.0).json()
            return stats["messages"]["odom"]

        wait_for(lambda: odometry_counts()["applied"] > 100, 10.0, "100 odometry messages")
        assert odometry_counts()["lost"] == 0  # every rmw_zenoh sequence number in turn
        tokens = {str(r.ok.key_expr) for r in robot_client.liveliness().get("@ros2_lv/0/**")}
        assert any(t.endswith("/NN/%/%r1/estimator") for t in tokens)
    finally:
        operator.stop()
        for subscriber in subscribers:
            subscriber.undeclare()
        assert estimator.stop() in (0, -15), estimator.output()[-3000:]
