"""What a replay found: per robot, the replay's estimates against the recorded truth and the
live run's estimates (``replay`` of our MCAP recordings and of ROS 2 bags alike)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcsa_link.io import RecordedMessage
from protocols.codec import DecodeError, decode, encode, schema_name
from protocols.keys import parse_robot_key, robot_key
from protocols.messages import TelemetryFrame
from services.estimator.settings import EstimatorSettings
from services.estimator.tracks import gate_summary

__all__ = ["ReplayResult", "RobotReplay", "feed", "result_of", "stamp_key", "unbatched"]


def stamp_key(stamp: float) -> float:
    return round(stamp, 6)


@dataclass
class RobotReplay:
    robot_id: str
    estimates: list[tuple[float, float, float, float]] = field(default_factory=list)
    snapshots: dict[float, list[tuple[float, float, float]]] = field(default_factory=dict)
    truth: dict[float, tuple[float, float, float]] = field(default_factory=dict)
    # the live estimates recorded: (stamp, x, y, heading), heading None where the recording
    # holds it as a quaternion (a ROS 2 bag), so only x and y can be compared bit for bit
    live: list[tuple[float, float, float, float | None]] = field(default_factory=list)

    def errors(self) -> np.ndarray:
        """Position errors against the truth at the same stamps (a simulated robot's truth
        shares its odometry's); where no stamp matches (a real robot's ground truth runs on
        its own clock, Vicon's), against the truth interpolated to each estimate inside it."""
        pairs = [
            (x - self.truth[stamp_key(t)][0], y - self.truth[stamp_key(t)][1])
            for t, x, y, _ in self.estimates
            if stamp_key(t) in self.truth
        ]
        if not pairs and len(self.truth) > 1 and self.estimates:
            stamps = np.array(sorted(self.truth))
            true = np.array([self.truth[t][:2] for t in stamps])
            est = np.array([e[:3] for e in self.estimates])
            inside = est[(est[:, 0] >= stamps[0]) & (est[:, 0] <= stamps[-1])]
            pairs = list(
                zip(
                    inside[:, 1] - np.interp(inside[:, 0], stamps, true[:, 0]),
                    inside[:, 2] - np.interp(inside[:, 0], stamps, true[:, 1]),
                    strict=True,
                )
            )
        delta = np.array(pairs, dtype=np.float64).reshape(-1, 2)
        errors: np.ndarray = np.hypot(delta[:, 0], delta[:, 1])
        return errors

    def reproduced(self) -> tuple[int, int]:
        """(live estimates found bit for bit among the replay's, live estimates)."""
        found = 0
        for stamp, x, y, heading in self.live:
            candidates = self.snapshots.get(stamp_key(stamp), [])
            if any((x, y) == (cx, cy) and heading in (None, ch) for cx, cy, ch in candidates):
                found += 1
        return found, len(self.live)


@dataclass
class ReplayResult:
    settings: dict[str, Any]
    robots: dict[str, RobotReplay]
    seconds: float
    simulated_seconds: float
    messages: int
    stats: dict[str, dict[str, Any]]
    # per robot: observations the known-landmark gate refused, and the landmarks it suspects
    gate: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        return self.simulated_seconds / self.seconds if self.seconds > 0 else math.inf

    def summary(self) -> dict[str, Any]:
        robots = {}
        for robot_id, replay in self.robots.items():
            errors = replay.errors()
            found, live = replay.reproduced()
            robots[robot_id] = {
                "estimates": len(replay.estimates),
                "compared_with_truth": int(errors.size),
                "mean_error": float(errors.mean()) if errors.size else None,
                "rmse": float(np.sqrt(np.mean(errors**2))) if errors.size else None,
                "max_error": float(errors.max()) if errors.size else None,
                "final_error": float(errors[-1]) if errors.size else None,
                "live_estimates": live,
                "live_reproduced": found,
                "stats": self.stats.get(robot_id, {}),
                **self.gate.get(robot_id, {}),
            }
        return {
            "settings": self.settings,
            "messages": self.messages,
            "seconds": self.seconds,
            "simulated_seconds": self.simulated_seconds,
            "real_time_factor": self.real_time_factor,
            "robots": robots,
        }


def unbatched(messages: Iterable[RecordedMessage]) -> Iterator[RecordedMessage]:
    """The recording's messages with each batched frame (``TelemetryFrame`` on
    ``pcsa/{id}/robot/frame``) as its parts, each on its own key as if sent alone (at the
    frame's times); a frame that does not decode is passed on as it is."""
    for message in messages:
        parsed = parse_robot_key(message.topic)
        if parsed is None or parsed[1] != "frame":
            yield message
            continue
        try:
            frame = decode(message.data, TelemetryFrame)
        except DecodeError:
            yield message
            continue
        for kind, part in frame.parts():
            yield dataclasses.replace(
                message, topic=robot_key(parsed[0], kind), schema_name=schema_name(type(part)),
                data=encode(part),
            )  # fmt: skip


def feed(core: Any, replay: RobotReplay, key: str, data: bytes, *, odometry: bool) -> None:
    """One telemetry message through the estimator's core (``EstimatorCore.process``), and
    the robot's estimate after it kept: every one to match the live run's against, and each
    odometry step's as the replay's trajectory."""
    core.process(key, data)
    track = core.robots.get(replay.robot_id)
    if track is None or track.pose is None:
        return
    pose = track.pose
    replay.snapshots.setdefault(stamp_key(pose.stamp), []).append((pose.x, pose.y, pose.heading))
    if odometry:
        replay.estimates.append((pose.stamp, pose.x, pose.y, pose.heading))


def result_of(
    core: Any,
    settings: EstimatorSettings,
    robots: dict[str, RobotReplay],
    seconds: float,
    messages: int,
) -> ReplayResult:
    simulated = max((track.simulated_seconds for track in core.robots.values()), default=0.0)
    return ReplayResult(
        settings=settings.identity(),
        robots={r: v for r, v in robots.items() if v.estimates or v.truth},
        seconds=seconds,
        simulated_seconds=simulated,
        messages=messages,
        stats={rid: s.stats.model_dump() for rid, s in core.snapshots.items()},
        gate={rid: gate_summary(t.landmarks) for rid, t in core.robots.items() if t.landmarks},
    )
