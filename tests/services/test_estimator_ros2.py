"""The estimator's ROS 2 translator on ``rmw_zenoh`` samples made by ``rosbags`` and
``zenoh.ext`` (no Zenoh session): periods from the stamps, lost messages, sessions per robot,
and what it refuses."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import zenoh.ext

from protocols.codec import decode
from protocols.messages import LandmarkScan, Odometry
from protocols.ros2 import TOPICS, topic_key
from services.common.shell import MalformedLog
from services.estimator.ros2 import RosEstimator
from services.estimator.snapshot import TrajectoryView

PERIOD, WHEELBASE = 0.025, 4.0


class _Token:
    def undeclare(self):
        pass


@pytest.fixture
def face():
    tokens = []
    made = RosEstimator(0, "z1", WHEELBASE, PERIOD, lambda *a: None,
                        lambda t: tokens.append(t) or _Token(), lambda r: TrajectoryView(),
                        MalformedLog(logging.getLogger("test")))  # fmt: skip
    made.tokens_declared = tokens
    return made


def _attachment(seq, gid):
    return zenoh.ext.z_serialize((zenoh.ext.Int64(seq), zenoh.ext.Int64(0), gid)).to_bytes()


def _odom(theirs, stamp, speed=2.0, turn=0.1):
    t = theirs.types
    vector = t["geometry_msgs/msg/Vector3"]
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=vector(x=speed, y=0.0, z=0.0),
                                           angular=vector(x=0.0, y=0.0, z=turn)),
        covariance=np.zeros(36))  # fmt: skip
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))  # fmt: skip
    sec = int(stamp)
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp - sec) * 1e9)),
        frame_id="r1/odom")  # fmt: skip
    message = t["nav_msgs/msg/Odometry"](header=header, child_frame_id="r1/base_link",
                                          pose=pose, twist=twist)  # fmt: skip
    return bytes(theirs.serialize_cdr(message, "nav_msgs/msg/Odometry"))


ODOM = topic_key(0, "r1", "odom", TOPICS["odom"].type)
SCAN = topic_key(0, "r1", "landmarks", TOPICS["scan"].type)
GID, NEW_GID = b"\x01" * 16, b"\x02" * 16


def _decoded(face, key, payload, seq, gid=GID):
    made = face.on_sample(key, payload, _attachment(seq, gid))
    assert made is not None, face.malformed.counts
    return decode(made[1], Odometry if made[0].endswith("/odom") else LandmarkScan)


def test_each_period_is_the_time_since_the_robot_s_previous_odometry(theirs, face):
    first = _decoded(face, ODOM, _odom(theirs, 1.000), 1)
    assert first.dt == PERIOD  # nothing before it: the scenario's period
    second = _decoded(face, ODOM, _odom(theirs, 1.040), 2)
    assert second.dt == pytest.approx(0.040)
    # two lost: the core predicts once per lost one with this period, then once with this
    third = _decoded(face, ODOM, _odom(theirs, 1.160), 5)
    assert third.dt == pytest.approx(0.040)
    assert (first.seq, third.seq) == (0, 4)  # rmw_zenoh counts from 1, our telemetry from 0
    late = _decoded(face, ODOM, _odom(theirs, 1.100), 4)  # late: the stamps say nothing
    assert late.dt == pytest.approx(0.040)
    # the twist's turn rate is the bicycle's steering angle and the diff-drive's turn rate
    assert third.turn_rate == 0.1
    assert 2.0 * math.sin(third.steer) / WHEELBASE == pytest.approx(0.1)


def test_a_robot_has_one_session_for_its_scans_and_odometry_until_it_restarts(theirs, face):
    t = theirs.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                      frame_id="r1")  # fmt: skip
    seen = t["pcsa_link_msgs/msg/LandmarkObservation"](landmark_id=3, range=4.0, bearing=0.5)
    scan = bytes(theirs.serialize_cdr(t["pcsa_link_msgs/msg/LandmarkScan"](
        header=header, seq=0, observations=[seen]), "pcsa_link_msgs/msg/LandmarkScan"))  # fmt: skip
    scanned = _decoded(face, SCAN, scan, 1, gid=b"\x05" * 16)  # its scans' publisher first
    odometry = _decoded(face, ODOM, _odom(theirs, 1.0), 1)
    assert scanned.session == odometry.session and scanned.seq == 0
    assert _decoded(face, SCAN, scan, 2, gid=b"\x05" * 16).session == odometry.session
    restarted = _decoded(face, ODOM, _odom(theirs, 0.025), 1, gid=NEW_GID)
    assert restarted.session > odometry.session  # a newer start of the robot
    assert _decoded(face, SCAN, scan, 3, gid=b"\x06" * 16).session == restarted.session
    assert any(t.endswith("/NN/%/%r1/estimator") for t in face.tokens_declared)


def t_scan(theirs):
    t = theirs.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                      frame_id="r1")  # fmt: skip
    scan = t["pcsa_link_msgs/msg/LandmarkScan"](header=header, seq=0, observations=[])
    return bytes(theirs.serialize_cdr(scan, "pcsa_link_msgs/msg/LandmarkScan"))


def test_what_it_cannot_read_is_counted_and_dropped(theirs, face):
    assert face.on_sample(ODOM, _odom(theirs, 1.0), None) is None  # no attachment
    assert face.on_sample(ODOM, b"\x00\x01\x00\x00\x05", _attachment(1, GID)) is None
    assert face.on_sample(ODOM, _odom(theirs, 1.0), b"\x01") is None
    bad_speed = _odom(theirs, 1.0, speed=500.0)  # beyond Odometry's bounds
    assert face.on_sample(ODOM, bad_speed, _attachment(1, GID)) is None
    other = topic_key(0, "r1", "cmd_vel", TOPICS["cmd"].type)
    assert face.on_sample(other, b"", _attachment(1, GID)) is None
    empty = t_scan(theirs)
    assert face.on_sample(SCAN, empty, _attachment(-1, GID)) is None  # a negative number
    assert face.on_sample(SCAN, empty, _attachment(0, GID)) is None  # rmw_zenoh's start at 1
    assert sum(face.malformed.counts.values()) == 7
