"""The teleop's ROS 2 face (``teleop --protocol ros2``): the same drivers and node
(``services.teleop.node.TeleopNode``), its commands as ROS 2 messages on ``rmw_zenoh``'s keys.

Out: each command as a ``geometry_msgs/Twist`` on ``/<robot>/cmd_vel`` (``linear.x`` the speed,
     ``angular.z`` the bicycle's turn rate V·sin(G)/B); an e-stop as ``std_msgs/Bool`` true
     and a re-arm as false on ``/<robot>/estop``; each with ``rmw_zenoh``'s attachment (the
     source time is the command's stamp). The progress stays on our teleop key.
In:  the robot's ``DiagnosticArray`` on ``/<robot>/diagnostics`` as its status, and with
     ``pose_source = estimate`` the estimator's ``PoseWithCovarianceStamped``.
Graph: the node ``/<robot>/teleop`` and its topics' liveliness tokens.
"""

from __future__ import annotations

import math
from typing import Any

from protocols.codec import encode
from protocols.messages import MotionCommand, TeleopStatus
from protocols.ros2 import (
    TOPICS,
    subscription_key,
    topic_key,
)
from services.ros2.convert import planar_of, status_from_diagnostics, twist_message
from services.ros2.wire import NodeEntities, decode_ros, encode_ros, ros_class
from services.teleop.node import TeleopNode

__all__ = ["RosTeleop"]

_OUT = ("cmd", "estop")
_IN = ("status", "pose")


class RosTeleop:
    """One robot's teleop topics around its ``TeleopNode``."""

    def __init__(self, node: TeleopNode, domain: int, zid: str, node_id: int, wheelbase: float):
        self.node, self._wheelbase = node, wheelbase
        ns = node.robot_id
        self.keys = {r: topic_key(domain, ns, TOPICS[r].name, TOPICS[r].type) for r in _OUT}
        self.listen = {r: subscription_key(domain, ns, TOPICS[r].name, TOPICS[r].type)
                       for r in _IN}  # fmt: skip
        self.graph = NodeEntities(domain, zid, node_id, ns, "teleop", _OUT, _IN)
        self.tokens = self.graph.tokens

    def tick(self, now: float, wall: float) -> list[tuple[str, bytes, bytes | None]]:
        out: list[tuple[str, bytes, bytes | None]] = []
        for key, message in self.node.messages(now, wall):
            if isinstance(message, TeleopStatus):
                out.append((key, encode(message), None))
            else:
                out.extend(self._command(message))
        return out

    def _command(self, command: MotionCommand) -> list[tuple[str, bytes, bytes | None]]:
        stamp = round(command.stamp * 1e9)
        if command.estop or command.rearm:
            flag = ros_class("std_msgs/msg/Bool")(data=command.estop)
            return [self._put("estop", encode_ros(flag, TOPICS["estop"].type), stamp)]
        turn = command.speed * math.sin(command.steer) / self._wheelbase
        twist = twist_message(command.speed, turn)
        return [self._put("cmd", encode_ros(twist, TOPICS["cmd"].type), stamp)]

    def _put(self, role: str, payload: bytes, stamp: int) -> tuple[str, bytes, bytes | None]:
        return self.keys[role], payload, self.graph.attachment(role, stamp)

    def on_status(self, payload: bytes, wall: float) -> None:
        try:
            message = decode_ros(payload, TOPICS["status"].type)
            status = status_from_diagnostics(message, self.node.robot_id, wall)
        except ValueError as error:
            self.node.malformed.drop("diagnostics", str(error))
            return
        self.node.take_status(status, wall)

    def on_pose(self, payload: bytes) -> Any:
        """The estimator's pose (``pose_source = estimate``) for the autopilot."""
        try:
            pose = decode_ros(payload, TOPICS["pose"].type).pose.pose
        except ValueError as error:
            self.node.malformed.drop("estimate", str(error))
            return
        self.node.set_pose(*planar_of(pose))
