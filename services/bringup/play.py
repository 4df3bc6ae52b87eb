"""``up --play DIR``: real robots' recordings in place of the simulator and the teleop.

Each recording (one robot's, as ``import mrclam`` writes them) is played by a robot process of
its own (``robot-r1`` …) on the robot network, under that robot's certificate and key; the
estimator takes the robot profile the recordings carry, with each robot's own start pose
(``RobotProfile.starts``), so the whole stack, link and live map included, runs on the real
robots: all of a run's robots at once as a fleet.
"""

from __future__ import annotations

import json
from pathlib import Path

from pcsa_link.io import load_profile, recording_metadata, recording_summary
from protocols.keys import parse_robot_key

__all__ = ["played_profile", "played_recordings"]


def played_recordings(play: Path) -> list[tuple[str, Path]]:
    """(robot id, recording) of each recording to play, in robot order; a ValueError names a
    file that holds no robot's telemetry, or several, or a robot twice."""
    paths = [play] if play.is_file() else sorted(play.glob("*.mcap"))
    found: dict[str, Path] = {}
    for path in paths:
        robots = {
            parsed[0]
            for topic in recording_summary(path)["topics"]
            for parsed in [parse_robot_key(topic)]
            if parsed is not None
        }
        if len(robots) != 1:
            raise ValueError(f"play: {path} must hold one robot's telemetry, not {sorted(robots)}")
        (robot_id,) = robots
        if robot_id in found:
            raise ValueError(f"play: robot {robot_id} is in both {found[robot_id]} and {path}")
        found[robot_id] = path
    return sorted(found.items(), key=lambda item: (len(item[0]), item[0]))


def played_profile(recordings: list[tuple[str, Path]], chosen: str | None = None) -> str:
    """The robot profile for the estimator's ``robot_profile``, as inline JSON: ``chosen``
    (``up --robot-profile``) or else the one the recordings carry (the first's; ``mrclam``
    for a recording that carries none), with every robot's start pose from its recording."""
    starts = {}
    profile = None if chosen is None else load_profile(chosen)
    for robot_id, path in recordings:
        carried = recording_metadata(path).get("estimator", {}).get("robot_profile")
        own = load_profile(carried if carried else "mrclam")
        profile = profile or own
        starts[robot_id] = list(own.start_pose)
    assert profile is not None
    data = profile.model_dump(mode="json")
    data["starts"] = starts
    return json.dumps(data)
