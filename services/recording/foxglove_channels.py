"""The Foxglove channels derived from our messages, one definition for a recording and for
the live Foxglove server alike (``services.recording.recorder``, ``services.recording.foxglove``).

``FoxgloveDerivation.derive(key, message, log_time)`` gives the (topic, message) pairs a
message adds under ``pcsa/{robot}/foxglove/``: ``estimate_pose`` and ``truth_pose``
(``foxglove.PoseInFrame``), ``estimate_trajectory`` and ``truth_trajectory``
(``foxglove.PosesInFrame``, every ``trajectory_every`` seconds of log time, a point per 20 cm),
``landmarks`` (``foxglove.SceneUpdate``) and ``log`` (``foxglove.Log``: the robot's state
changes). ``FOXGLOVE_SCHEMAS`` are their JSON Schemas, from the models in
``protocols.foxglove``.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from protocols import foxglove
from protocols.keys import robot_id_of
from protocols.messages import GroundTruth, LandmarkMap, Message, PoseEstimate, RobotStatus

__all__ = ["FOXGLOVE_SCHEMAS", "FoxgloveDerivation", "schema_of"]

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    name: model.model_json_schema() for name, model in foxglove.FOXGLOVE_TYPES.items()
}


def schema_of(message: BaseModel) -> tuple[str, dict[str, Any]]:
    """A Foxglove message's schema name and JSON Schema."""
    name = message.model_config.get("title")
    assert name is not None
    return name, FOXGLOVE_SCHEMAS[name]


class FoxgloveDerivation:
    """Keeps the trajectories and robot states it has seen; single-threaded."""

    def __init__(self, trajectory_every: float = 1.0) -> None:
        self.trajectory_every = trajectory_every
        self._trajectories: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
        self._last_trajectory: dict[str, int] = {}
        self._states: dict[str, str] = {}

    def forget_trajectories(self) -> None:
        self._trajectories.clear()

    def derive(self, key: str, message: Message, log_time: int) -> list[tuple[str, BaseModel]]:
        robot_id = robot_id_of(key) or "unknown"
        base = f"pcsa/{robot_id}/foxglove"
        out: list[tuple[str, BaseModel]] = []
        if isinstance(message, GroundTruth | PoseEstimate):
            which = "truth" if isinstance(message, GroundTruth) else "estimate"
            out.append((f"{base}/{which}_pose", foxglove.pose_in_frame(message, log_time)))
            path = self._trajectories.setdefault((robot_id, which), [])
            if not path or (path[-1][0] - message.x) ** 2 + (path[-1][1] - message.y) ** 2 > 0.04:
                path.append((message.x, message.y, message.heading))
            last = self._last_trajectory.get(robot_id, 0)
            if log_time - last >= self.trajectory_every * 1e9:
                self._last_trajectory[robot_id] = log_time
                for (rid, kind), poses in self._trajectories.items():
                    if rid == robot_id:
                        trajectory = foxglove.poses_in_frame(poses, log_time)
                        out.append((f"{base}/{kind}_trajectory", trajectory))
        elif isinstance(message, LandmarkMap):
            out.append((f"{base}/landmarks", foxglove.landmark_scene(message, log_time)))
        elif isinstance(message, RobotStatus):
            previous = self._states.get(robot_id)
            if previous != message.state:
                self._states[robot_id] = message.state
                level = 2 if message.state in ("driving", "holding") else 3
                text = f"robot {robot_id}: {previous or 'start'} → {message.state}"
                out.append((f"{base}/log", foxglove.log_message(text, "robot", log_time, level)))
        return out
