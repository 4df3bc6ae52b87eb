"""A fleet on one course: robot ids, each robot's start on the course, and shard ownership.

Every process of a stack derives the same things from a robot's id alone, so nothing about
the fleet has to be sent around: the simulator starts robot ``rK`` where the teleop drives it
from and where the estimator starts its filter.

- ``fleet_ids(n)``: ``r1`` … ``rN``.
- ``robot_scenario(scenario, robot_id)``: the scenario as robot ``rK`` drives it. ``r1`` (and
  any id not of the form ``rK``) drives it as it is; robot ``rK`` starts at the fraction
  ``frac((K − 1)·φ⁻¹)`` of the closed waypoint loop's length (a golden-ratio sequence: any
  number of robots spread along the loop, no two at one point), heading along the loop, and
  takes the waypoints from the next one on, so that its course is one lap from its own start.
- ``owner(robot_id, shards)``: rendezvous (highest random weight) hashing. Each robot belongs
  to the live shard with the highest hash of (shard, robot); when a shard goes, only its
  robots move, each to the shard that ranks next for it; when it comes back they return.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Iterable

import numpy as np

from pcsa_link.world.scenario import Scenario

__all__ = ["fleet_ids", "owner", "robot_index", "robot_scenario"]

_FLEET_ID = re.compile(r"^r([1-9][0-9]{0,5})$")
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # φ⁻¹


def fleet_ids(n: int) -> list[str]:
    if n < 1:
        raise ValueError(f"robots: a fleet has at least one robot, not {n}")
    return [f"r{k}" for k in range(1, n + 1)]


def robot_index(robot_id: str) -> int:
    """K − 1 for ``rK``; 0 for any other id (it drives the scenario as it is)."""
    match = _FLEET_ID.match(robot_id)
    return int(match.group(1)) - 1 if match else 0


def robot_scenario(scenario: Scenario, robot_id: str) -> Scenario:
    """The scenario with robot ``robot_id``'s start pose and waypoint order."""
    index = robot_index(robot_id)
    waypoints = scenario.waypoint_array
    if index == 0 or len(waypoints) < 2:
        return scenario
    segments = np.roll(waypoints, -1, axis=0) - waypoints  # segment i: waypoint i → i + 1
    lengths = np.hypot(segments[:, 0], segments[:, 1])
    where = ((index * _GOLDEN) % 1.0) * float(lengths.sum())
    ends = np.cumsum(lengths)
    i = min(int(np.searchsorted(ends, where, side="right")), len(waypoints) - 1)
    along = (where - (ends[i] - lengths[i])) / lengths[i] if lengths[i] > 0 else 0.0
    x, y = waypoints[i] + along * segments[i]
    heading = math.degrees(math.atan2(segments[i][1], segments[i][0]))
    order = np.roll(waypoints, -(i + 1), axis=0)  # from the segment's end onwards
    return scenario.model_copy(
        update={
            "start_pose": (float(x), float(y), heading),
            "waypoints": [(float(a), float(b)) for a, b in order],
        }
    )


def _weight(shard: str, robot_id: str) -> bytes:
    return hashlib.blake2b(f"{shard}\0{robot_id}".encode(), digest_size=8).digest()


def owner(robot_id: str, shards: Iterable[str]) -> str | None:
    """The shard that serves ``robot_id`` among ``shards`` (None when there is none)."""
    return max(shards, key=lambda shard: _weight(shard, robot_id), default=None)
