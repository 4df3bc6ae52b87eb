"""The estimator's ROS 2 face (``estimator --protocol ros2``): every robot's ``odom`` and
``landmarks`` from ``rmw_zenoh``'s keys into the same core, and the core's estimates out as
ROS 2 messages under the robot's namespace.

In:  ``<domain>/<robot>/odom`` (``nav_msgs/Odometry``: its twist is the measured speed and turn
     rate; the bicycle's steering angle is asin(ω·B/V), the period the time since the robot's
     previous message) and ``<domain>/<robot>/landmarks`` (``pcsa_link_msgs/LandmarkScan``),
     any type hash; the attachment's sequence number less one is the message's (rmw_zenoh
     counts from 1, ours from 0); one session per robot. Malformed samples are counted
     (``malformed``) and dropped.
Out: ``estimate/pose`` (``PoseWithCovarianceStamped``), ``estimate/map`` (``MarkerArray``) and,
     with each map, ``estimate/path`` (``nav_msgs/Path``, at most ``PATH_POSES`` poses), in the
     ``map`` frame, each with ``rmw_zenoh``'s attachment; a liveliness token for the node
     ``/<robot>/estimator`` and its topics once the robot is first heard.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from typing import Any

from protocols.codec import decode, encode
from protocols.keys import robot_key
from protocols.messages import LandmarkMap, Odometry, PoseEstimate
from protocols.ros2 import (
    TOPICS,
    parse_topic_key,
    topic_key,
)
from services.common.shell import MalformedLog
from services.estimator.snapshot import TrajectoryView
from services.ros2.convert import (
    markers_from_map,
    path_message,
    pose_message,
    scan_from_ros,
    seconds_of,
    steer_for,
    twist_of,
)
from services.ros2.wire import Attachment, NodeEntities, PublisherSessions, decode_ros, encode_ros

__all__ = ["PATH_POSES", "TELEMETRY_TOPICS", "RosEstimator"]

log = logging.getLogger("pcsa_link.estimator")

PATH_POSES = 2000  # a Path longer than this is thinned to it
# a robot's ROS topic the estimator reads → our telemetry kind (and its role in TOPICS)
TELEMETRY_TOPICS = {"odom": "odom", "landmarks": "scan"}
Put = Callable[[str, bytes, bytes | None], None]


class RosEstimator:
    """Translates between ``rmw_zenoh``'s samples and the core's messages."""

    def __init__(
        self,
        domain: int,
        zid: str,
        wheelbase: float,
        period: float,
        put: Put,
        declare_token: Callable[[str], Any],
        trajectory: Callable[[str], TrajectoryView],
        malformed: MalformedLog,
    ) -> None:
        self.domain = domain
        self.listen_keys = [
            f"{domain}/*/{TOPICS[role].name}/{TOPICS[role].type.dds_name}/*"
            for role in ("odom", "scan")
        ]
        self._zid, self._wheelbase, self._period = zid, wheelbase, period
        self._put, self._declare, self._trajectory = put, declare_token, trajectory
        self.malformed = malformed  # the core's: one count of what was dropped
        self._sessions = PublisherSessions(limit=4096)
        self._odometry_gid: dict[str, bytes] = {}
        self._robot_session: dict[str, int] = {}
        # robot → its newest odometry: session, sequence number, stamp, period
        self._last_odometry: dict[str, tuple[int, int, float, float]] = {}
        self._known: dict[str, NodeEntities] = {}  # robot → its estimator node's entities
        self._tokens: list[Any] = []

    # -- in ------------------------------------------------------------------------------
    def translate(self, key: str, payload: bytes, attachment: bytes | None) -> tuple[str, bytes]:
        """(our telemetry key, our encoding) of one ROS sample; a ValueError says why not."""
        parsed = parse_topic_key(key)
        if parsed is None:
            raise ValueError(f"not an rmw_zenoh topic key: {key!r}")
        _, name, _, _ = parsed
        robot, _, topic = name.strip("/").partition("/")
        if topic not in TELEMETRY_TOPICS:
            raise ValueError(f"not a robot's odom or landmarks: {name!r}")
        robot_key(robot, "odom")  # a ValueError names a robot id our keys cannot carry
        if attachment is None:
            raise ValueError("no rmw_zenoh attachment (rmw_zenoh drops such a sample too)")
        meta = Attachment.decode(attachment)
        seq = meta.seq - 1  # rmw_zenoh counts from 1, our telemetry from 0 (a start)
        kind = TELEMETRY_TOPICS[topic]
        session = self._session(robot, meta.gid if kind == "odom" else None)
        self._meet(robot)
        if kind == "scan":
            scan = scan_from_ros(decode_ros(payload, TOPICS["scan"].type), robot, session, seq)
            return robot_key(robot, "scan"), encode(scan)
        message = decode_ros(payload, TOPICS["odom"].type)
        speed, turn = twist_of(message.twist.twist)
        stamp = seconds_of(message.header.stamp)
        odometry = Odometry(
            robot_id=robot,
            session=session,
            seq=seq,
            stamp=stamp,
            speed=speed,
            steer=steer_for(speed, turn, self._wheelbase, math.pi / 2),
            dt=self._period_of(robot, session, seq, stamp),
            turn_rate=turn,
        )
        return robot_key(robot, "odom"), encode(odometry)

    def _period_of(self, robot: str, session: int, seq: int, stamp: float) -> float:
        """The period an odometry message covers: the time since the robot's previous one,
        shared evenly with the messages lost between them (the core bridges each lost one
        with this period, as ours carry it); the previous period, or the scenario's, when
        the stamps say nothing (the first message, a restart, a late or repeated one)."""
        last = self._last_odometry.get(robot)
        period = self._period if last is None else last[3]
        if last is not None and last[0] == session and seq > last[1]:
            span = (stamp - last[2]) / (seq - last[1])
            if 0.0 < span <= 10.0:
                period = span
        if last is None or last[0] != session or seq > last[1]:
            self._last_odometry[robot] = (session, seq, stamp, period)
        return period

    def _session(self, robot: str, odometry_gid: bytes | None) -> int:
        """One session per robot, as its telemetry has in our protocol (its odometry and its
        scans come from two publishers with two GIDs): a new one when the robot's odometry
        publisher changes, that is when the robot restarted."""
        known = self._odometry_gid.get(robot)
        if odometry_gid is not None and known != odometry_gid:
            self._odometry_gid[robot] = odometry_gid
            if known is None and robot in self._robot_session:
                return self._robot_session[robot]  # its scans came first: the same start
            self._robot_session[robot] = self._sessions(odometry_gid)
        if robot not in self._robot_session:
            self._robot_session[robot] = self._sessions(robot.encode())
        return self._robot_session[robot]

    def on_sample(
        self, key: str, payload: bytes, attachment: bytes | None
    ) -> tuple[str, bytes] | None:
        try:
            return self.translate(key, payload, attachment)
        except ValueError as error:  # pydantic's ValidationError is one too
            self.malformed.drop(key.split("/")[2] if key.count("/") > 2 else "ros2", str(error))
            return None

    def _meet(self, robot: str) -> None:
        """A robot first heard: its estimator node and topics join the ROS graph."""
        if robot in self._known:
            return
        graph = NodeEntities(self.domain, self._zid, 16 * len(self._known), robot, "estimator",
                             ("pose", "map", "path"), ("odom", "scan"))  # fmt: skip
        self._tokens += [self._declare(token) for token in graph.tokens]
        self._known[robot] = graph

    # -- out -----------------------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        """The core's ``publish``: our estimate on ``pcsa/{id}/estimate/{pose,map}``, sent as
        ROS 2 messages instead."""
        parts = key.split("/")
        if len(parts) != 4 or parts[0] != "pcsa" or parts[2] != "estimate":
            return
        robot, kind = parts[1], parts[3]
        if kind == "pose":
            pose = decode(payload, PoseEstimate)
            self._send(robot, "pose", pose_message(pose, "map"))
        elif kind == "map":
            landmarks = decode(payload, LandmarkMap)
            self._send(robot, "map", markers_from_map(landmarks, "map"))
            poses = self._trajectory(robot)  # a view: thinned as it is read, not copied whole
            step = max(1, math.ceil(len(poses) / PATH_POSES))
            thinned = list(itertools.islice(poses, 0, None, step))
            self._send(robot, "path", path_message(thinned, landmarks.stamp, "map"))

    def _send(self, robot: str, role: str, message: Any) -> None:
        self._meet(robot)
        topic = TOPICS[role]
        self._put(topic_key(self.domain, robot, topic.name, topic.type),
                  encode_ros(message, topic.type), self._known[robot].attachment(role))  # fmt: skip

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        self._tokens.clear()
