"""ROS 2 on ``rmw_zenoh``'s wire, checked against implementations we did not write: the type
hashes ``rosbags`` computes (ours registered from the ``.msg`` files by ``rosbags``' own
parser), CDR that a fresh ``rosbags`` type store reads back, the attachment as
``zenoh.ext.z_serialize`` makes it, and key expressions as Zenoh matches them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zenoh
import zenoh.ext

from protocols.messages import (
    Landmark,
    LandmarkMap,
    LandmarkScan,
    Observation,
    PoseEstimate,
    RobotState,
    RobotStatus,
    SuspectLandmark,
)
from protocols.ros2 import (
    HUMBLE_HASH,
    ROS_TYPES,
    TOPICS,
    Entity,
    QoS,
    fully_qualified,
    liveliness_token,
    parse_topic_key,
    subscription_key,
    topic_key,
)
from services.ros2 import convert
from services.ros2.wire import Attachment, decode_ros, encode_ros, entity_gid


@pytest.mark.parametrize("name", sorted(ROS_TYPES))
def test_every_type_hash_is_the_one_rosbags_computes(theirs, name):
    assert ROS_TYPES[name].hash == theirs.hash_rihs01(name)


def test_the_key_expressions_are_rmw_zenoh_s():
    twist = ROS_TYPES["geometry_msgs/msg/Twist"]
    assert topic_key(0, "r1", "cmd_vel", twist) == (
        "0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    )
    assert topic_key(
        7, "/r2/", "estimate/pose", ROS_TYPES["geometry_msgs/msg/PoseWithCovarianceStamped"]
    ).startswith("7/r2/estimate/pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_")
    wanted = zenoh.KeyExpr(subscription_key(0, "r1", "cmd_vel", twist))
    jazzy = zenoh.KeyExpr(topic_key(0, "r1", "cmd_vel", twist))
    humble = zenoh.KeyExpr(f"0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{HUMBLE_HASH}")
    assert wanted.includes(jazzy) and wanted.includes(humble)
    assert not wanted.intersects(zenoh.KeyExpr(topic_key(0, "r2", "cmd_vel", twist)))
    assert not wanted.intersects(zenoh.KeyExpr(topic_key(1, "r1", "cmd_vel", twist)))
    assert parse_topic_key(str(jazzy)) == (0, "/r1/cmd_vel", twist.dds_name, twist.hash)
    assert parse_topic_key("pcsa/r1/robot/odom") is None
    with pytest.raises(ValueError, match="not a ROS 2 name"):
        fully_qualified("r1", "cmd vel")


def test_liveliness_tokens_follow_rmw_zenoh_s_layout_and_are_key_expressions():
    odom = TOPICS["odom"]
    token = liveliness_token(
        0, "a1b2", 3, 5, Entity.PUBLISHER, "r1", "robot", (fully_qualified("r1", odom.name), odom)
    )
    assert token == (
        "@ros2_lv/0/a1b2/3/5/MP/%/%r1/robot/%r1%odom/nav_msgs::msg::dds_::Odometry_/"
        f"{odom.type.hash}/::,:,:,:,,"
    )
    node = liveliness_token(0, "a1b2", 3, 3, Entity.NODE, "", "estimator")
    assert node == "@ros2_lv/0/a1b2/3/3/NN/%/%/estimator"
    for made in (token, node):
        zenoh.KeyExpr(made)  # a valid key expression (raises if not)
    assert QoS(depth=5).keyexpr() == "::,5:,:,:,,"
    assert len(entity_gid(token)) == 16 and entity_gid(token) != entity_gid(node)


def test_the_attachment_is_zenoh_ext_s_serialisation_of_rmw_zenoh_s_three_fields():
    gid = bytes(range(16))
    made = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    theirs = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(7), zenoh.ext.Int64(1_700_000_000_123_456_789), gid)
    )
    assert made == theirs.to_bytes() and len(made) == 33
    fields = tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes]
    assert zenoh.ext.z_deserialize(fields, zenoh.ZBytes(made)) == (
        7,
        1_700_000_000_123_456_789,
        gid,
    )
    assert Attachment.decode(theirs.to_bytes()) == Attachment(7, 1_700_000_000_123_456_789, gid)
    for bad in (
        b"",
        b"\x01\x02",
        zenoh.ext.z_serialize((zenoh.ext.Int64(1), zenoh.ext.Int64(2), b"short")).to_bytes(),
    ):
        with pytest.raises(ValueError, match="not an rmw_zenoh attachment"):
            Attachment.decode(bad)


def _read(theirs, topic, message):
    payload = encode_ros(message, TOPICS[topic].type)
    assert payload[:4] == b"\x00\x01\x00\x00"  # CDR, little endian
    return theirs.deserialize_cdr(payload, TOPICS[topic].type.name)


def test_what_we_publish_reads_back_in_rosbags_as_the_values_we_meant(theirs):
    odom = _read(
        theirs,
        "odom",
        convert.odometry_message(
            12.25,
            ("r1/odom", "r1/base_link"),
            (1.0, -2.0, 0.5),
            [[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.0025]],
            3.0,
            -0.2,
            (0.09, 0.0027),
        ),
    )
    assert (odom.header.stamp.sec, odom.header.stamp.nanosec) == (12, 250_000_000)
    assert (odom.header.frame_id, odom.child_frame_id) == ("r1/odom", "r1/base_link")
    assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) == (3.0, -0.2)
    q = odom.pose.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(0.5)
    cov = odom.pose.covariance.reshape(6, 6)
    assert (cov[0, 0], cov[0, 1], cov[5, 5], cov[2, 2]) == (0.04, 0.01, 0.0025, 1e6)
    assert odom.twist.covariance.reshape(6, 6)[5, 5] == 0.0027

    pose = PoseEstimate(
        robot_id="r1",
        stamp=4.0,
        wall_time=1.7e9,
        x=1.5,
        y=2.5,
        heading=-1.0,
        covariance=[[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.3]],
        algorithm="isam2",
        n_particles=1,
        effective_sample_size=1.0,
    )
    read = _read(theirs, "pose", convert.pose_message(pose, "map"))
    assert (read.pose.pose.position.x, read.pose.pose.position.y) == (1.5, 2.5)
    assert read.pose.covariance.reshape(6, 6)[5, 5] == 0.3 and read.header.frame_id == "map"

    landmarks = LandmarkMap(
        robot_id="r1",
        stamp=4.0,
        wall_time=1.7e9,
        landmarks=[
            Landmark(id=6, x=1.0, y=2.0, covariance=[[0.01, 0.0], [0.0, 0.04]]),
            Landmark(id=9, x=-3.0, y=0.5, covariance=[[0.0, 0.0], [0.0, 0.0]]),
        ],
        suspect_landmarks=[
            SuspectLandmark(
                landmark_id=9, tested=12, rejected=6, rejected_share=0.5, mean_rejected_nis=40.0
            )
        ],
    )
    markers = _read(theirs, "map", convert.markers_from_map(landmarks, "map")).markers
    assert [m.id for m in markers] == [6, 9] and {m.ns for m in markers} == {"landmarks"}
    assert (markers[0].scale.x, markers[0].scale.y) == pytest.approx((0.4, 0.8))  # 2σ across
    assert markers[1].color.g == pytest.approx(0.5) and markers[0].color.g < 0.2  # the suspect

    path = _read(
        theirs,
        "path",
        convert.path_message([(0.5, 0.0, 0.0, 0.0), (1.0, 1.0, 0.5, 0.1)], 1.0, "map"),
    )
    assert [p.pose.position.x for p in path.poses] == [0.0, 1.0]
    assert path.poses[1].header.stamp.sec == 1

    status = RobotStatus(
        robot_id="r1",
        session=1,
        seq=3,
        stamp=9.0,
        wall_time=1.7e9,
        state=RobotState.COMMS_LOST,
        link_quality=0.25,
        commands_received=40,
    )
    array = _read(theirs, "status", convert.diagnostics_from_status(status, 9.0))
    (entry,) = array.status
    assert (entry.level, entry.name, entry.message) == (2, "r1/safety", "comms_lost")
    assert {kv.key: kv.value for kv in entry.values}["commands_received"] == "40"


def test_what_rosbags_publishes_is_what_we_read(theirs):
    twist_type = theirs.types["geometry_msgs/msg/Twist"]
    vector = theirs.types["geometry_msgs/msg/Vector3"]
    twist = twist_type(linear=vector(x=0.8, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=-0.4))
    payload = bytes(theirs.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
    assert convert.twist_of(decode_ros(payload, TOPICS["cmd"].type)) == (0.8, -0.4)
    stop = theirs.types["std_msgs/msg/Bool"](data=True)
    assert decode_ros(
        bytes(theirs.serialize_cdr(stop, "std_msgs/msg/Bool")), TOPICS["estop"].type
    ).data

    header = theirs.types["std_msgs/msg/Header"](
        stamp=theirs.types["builtin_interfaces/msg/Time"](sec=3, nanosec=500_000_000), frame_id="r1"
    )
    seen = theirs.types["pcsa_link_msgs/msg/LandmarkObservation"]
    scan = theirs.types["pcsa_link_msgs/msg/LandmarkScan"](
        header=header,
        seq=4,
        observations=[
            seen(landmark_id=6, range=5.0, bearing=0.25),
            seen(landmark_id=-1, range=2.0, bearing=-1.0),
        ],
    )
    payload = bytes(theirs.serialize_cdr(scan, "pcsa_link_msgs/msg/LandmarkScan"))
    ours = convert.scan_from_ros(decode_ros(payload, TOPICS["scan"].type), "r1", 1)
    assert ours == LandmarkScan(
        robot_id="r1",
        session=1,
        seq=4,
        stamp=3.5,
        observations=[
            Observation(landmark_id=6, range=5.0, bearing=0.25),
            Observation(landmark_id=None, range=2.0, bearing=-1.0),
        ],
    )
    again = _read(theirs, "scan", convert.scan_message(ours, "r1"))
    assert [(o.landmark_id, o.range) for o in again.observations] == [(6, 5.0), (-1, 2.0)]


def test_bad_ros_input_is_a_value_error_naming_what_is_wrong(theirs):
    with pytest.raises(ValueError, match="not a CDR geometry_msgs/msg/Twist"):
        decode_ros(b"\x00\x01\x00\x00\x01\x02", TOPICS["cmd"].type)
    vector = theirs.types["geometry_msgs/msg/Vector3"]
    bad = theirs.types["geometry_msgs/msg/Twist"](
        linear=vector(x=math.nan, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.0)
    )
    with pytest.raises(ValueError, match="must be finite"):
        convert.twist_of(bad)
    header = theirs.types["std_msgs/msg/Header"](
        stamp=theirs.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="r1"
    )
    seen = theirs.types["pcsa_link_msgs/msg/LandmarkObservation"]
    scan = theirs.types["pcsa_link_msgs/msg/LandmarkScan"](
        header=header, seq=0, observations=[seen(landmark_id=6, range=-1.0, bearing=0.0)]
    )
    with pytest.raises(ValueError, match="range"):
        convert.scan_from_ros(scan, "r1", 1)


@pytest.mark.parametrize("steer", [0.0, 0.2, -0.45])
def test_a_twist_s_turn_rate_steers_the_bicycle_to_that_rate(steer):
    wheelbase, speed = 4.0, 3.0
    turn = speed * math.sin(steer) / wheelbase  # the bicycle's heading rate
    assert convert.steer_for(speed, turn, wheelbase, 0.5) == pytest.approx(steer, abs=1e-12)
    assert convert.steer_for(0.0, 0.7, wheelbase, 0.5) == 0.0  # standing still, it cannot turn
    assert convert.steer_for(1.0, 10.0, wheelbase, 0.5) == 0.5  # clipped to its largest angle
    assert np.isfinite(convert.steer_for(-2.0, 0.3, wheelbase, 0.5))
