"""A simulated robot's ROS 2 face (``robot --protocol ros2``): the same robot, safety gate
and timers as in our protocol (``services.robot.node.RobotNode``), speaking ROS 2 on
``rmw_zenoh``'s keys under its namespace (``/r1/…``, the ROS domain a setting).

In:  ``cmd_vel`` (``geometry_msgs/Twist``) from any publisher the access control admits, and
     ``estop`` (``std_msgs/Bool``: true stops and latches, false re-arms). Each publisher is
     a session of its own (from its GID), the attachment's sequence number is the command's,
     and its source time the command's stamp, judged against ``clock_offset_bound``.
     A sample without an attachment, or whose CDR does not parse, is counted and dropped, as
     ``rmw_zenoh`` drops it.
Out: ``odom`` (``nav_msgs/Odometry``: the pose dead-reckoned from the robot's own measured
     controls, and the measured speed and turn rate, each with its covariance), ``landmarks``
     (``pcsa_link_msgs/LandmarkScan``), ``diagnostics`` (``DiagnosticArray``), each with
     ``rmw_zenoh``'s attachment; the simulator's truth stays on our truth key.
Graph: a liveliness token for the node ``/r1/robot`` and for each publisher and subscription,
     so ``ros2 node list`` and ``ros2 topic list`` would show them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pcsa_link.motion.vehicle_model import BicycleModel
from pcsa_link.world.robot import Verdict
from protocols.codec import encode
from protocols.keys import truth_key
from protocols.messages import GroundTruth, LandmarkScan, MotionCommand, Odometry
from protocols.ros2 import (
    TOPICS,
    subscription_key,
    topic_key,
)
from services.robot.node import RobotNode
from services.ros2.convert import (
    diagnostics_from_status,
    odometry_message,
    scan_message,
    steer_for,
    twist_of,
)
from services.ros2.wire import (
    Attachment,
    NodeEntities,
    PublisherSessions,
    decode_ros,
    encode_ros,
)

__all__ = ["Outgoing", "RosRobot"]

_OUT = ("odom", "scan", "status")
_IN = ("cmd", "estop")
Outgoing = tuple[str, bytes, bytes | None]  # key, payload, attachment (None: not ROS)


class RosRobot:
    """One robot's ROS 2 topics and graph tokens around its ``RobotNode``."""

    def __init__(self, node: RobotNode, domain: int, zid: str, node_id: int = 0) -> None:
        self.node = node
        ns = node.robot_id
        self.publish_keys = {r: topic_key(domain, ns, TOPICS[r].name, TOPICS[r].type) for r in _OUT}
        self.listen_keys = {
            r: subscription_key(domain, ns, TOPICS[r].name, TOPICS[r].type) for r in _IN
        }
        self.graph = NodeEntities(domain, zid, node_id, ns, "robot", _OUT, _IN)
        self.tokens = self.graph.tokens
        self.listens = [(self.listen_keys["cmd"], self.on_twist),
                        (self.listen_keys["estop"], self.on_estop)]  # fmt: skip
        # the newest publisher on cmd_vel takes the robot (after its second message, as a new
        # session of ours does); an older one is then refused as out of order
        self.session_of = PublisherSessions()
        scenario = node.scenario
        self._model = BicycleModel(scenario.wheelbase, scenario.control_covariance)
        self._pose, self._cov = scenario.start.copy(), np.zeros((3, 3))
        self._frames = (f"{ns}/odom", f"{ns}/base_link")

    # -- in ------------------------------------------------------------------------------
    def _command(self, role: str, payload: bytes, attachment: bytes | None) -> tuple[Any, Any]:
        if attachment is None:
            raise ValueError("no rmw_zenoh attachment (rmw_zenoh drops such a sample too)")
        return decode_ros(payload, TOPICS[role].type), Attachment.decode(attachment)

    def on_twist(self, payload: bytes, attachment: bytes | None, now: float) -> Verdict | None:
        """A ``Twist`` on ``cmd_vel``: the gate's verdict, or None if it was malformed."""
        try:
            twist, meta = self._command("cmd", payload, attachment)
            speed, turn = twist_of(twist)
            scenario = self.node.scenario
            command = MotionCommand(
                robot_id=self.node.robot_id,
                session=self.session_of(meta.gid),
                seq=meta.seq,
                stamp=meta.source_time_ns * 1e-9,
                speed=speed,
                steer=steer_for(speed, turn, scenario.wheelbase, scenario.max_steer),
            )
        except ValueError as error:  # pydantic's ValidationError is one too
            self.node.malformed.drop("cmd_vel", str(error))
            return None
        return self.node.offer(command, now)

    def on_estop(self, payload: bytes, attachment: bytes | None, now: float) -> Verdict | None:
        """A ``Bool`` on ``estop``: true latches the e-stop (from any publisher, as in our
        protocol), false re-arms (``RobotNode.release``: outside the command sessions)."""
        try:
            flag, meta = self._command("estop", payload, attachment)
            session, stamp = self.session_of(meta.gid), meta.source_time_ns * 1e-9
            if not flag.data:
                return self.node.release(now, session, stamp)
            command = MotionCommand(robot_id=self.node.robot_id, session=session, seq=meta.seq,
                                    stamp=stamp, speed=0.0, steer=0.0, estop=True)  # fmt: skip
        except ValueError as error:
            self.node.malformed.drop("estop", str(error))
            return None
        return self.node.offer(command, now)

    # -- out -----------------------------------------------------------------------------
    def step(self, now: float, status_due: bool = False) -> list[Outgoing]:
        """One control period: the robot's telemetry as ROS 2 messages (and the truth); with
        ``status_due``, its status after them."""
        out: list[Outgoing] = []
        for key, message in self.node.telemetry(now):
            if isinstance(message, Odometry):
                out.append(
                    (
                        self.publish_keys["odom"],
                        self._odometry(message),
                        self.graph.attachment("odom"),
                    )
                )
            elif isinstance(message, LandmarkScan):
                made = encode_ros(scan_message(message, self._frames[1]), TOPICS["scan"].type)
                out.append((self.publish_keys["scan"], made, self.graph.attachment("scan")))
            elif isinstance(message, GroundTruth):
                out.append((truth_key(self.node.robot_id), encode(message), None))
            else:  # pragma: no cover - telemetry makes only these
                raise TypeError(f"unexpected telemetry {type(message).__name__} on {key}")
        if status_due:
            out.append(self.status(now))
        return out

    def status(self, now: float) -> Outgoing:
        status = self.node.status_message(now)
        made = diagnostics_from_status(status, self.node.robot.time)
        payload = encode_ros(made, TOPICS["status"].type)
        return self.publish_keys["status"], payload, self.graph.attachment("status")

    def _odometry(self, odometry: Odometry) -> bytes:
        """The pose dead-reckoned from the measured controls (its covariance grows as the
        estimators' would), and the measured twist with the control noise's covariance."""
        speed, steer, dt = odometry.speed, odometry.steer, odometry.dt
        self._pose, self._cov, _ = self._model.predict_gaussian(
            self._pose, self._cov, speed, steer, dt
        )
        wheelbase = self._model.wheelbase
        q = self._model.control_covariance
        turn = speed * math.sin(steer) / wheelbase
        turn_var = (math.sin(steer) / wheelbase) ** 2 * q[0, 0] + (
            speed * math.cos(steer) / wheelbase
        ) ** 2 * q[1, 1]
        pose = (float(self._pose[0]), float(self._pose[1]), float(self._pose[2]))
        made = odometry_message(odometry.stamp, self._frames, pose, self._cov.tolist(), speed,
                                turn, (float(q[0, 0]), turn_var))  # fmt: skip
        return encode_ros(made, TOPICS["odom"].type)
