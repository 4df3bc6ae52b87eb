"""Zenoh key expressions, all under ``pcsa/{robot_id}/``.

Two Zenoh networks, the ground's and the robot's; the link is the only path between them and
a key is one key on both (``services/link/routes.py``'s default routes).

| key | published by | crosses the link |
|---|---|---|
| ``pcsa/{id}/robot/cmd`` | teleop (ground) | uplink, to the robot |
| ``pcsa/{id}/robot/cmdkey`` | teleop: its command key for the robot, sealed and signed | uplink |
| ``pcsa/{id}/robot/{odom,scan,status}`` | robot | downlink, to the ground |
| ``pcsa/{id}/robot/key`` | robot: its telemetry key, sealed and signed | downlink |
| ``pcsa/{id}/robot/{kind}/@adv/**`` | zenoh.ext: a publisher's token, heartbeat, cache | both |
| ``pcsa/{id}/truth/pose`` | robot simulator | downlink, simulation-only: never impaired |
| ``pcsa/{id}/teleop/status`` | teleop | never (ground only, as every key below) |
| ``pcsa/{id}/estimate/{pose,map}`` | estimator | never |
| ``pcsa/{id}/estimate/api/{what}`` | an estimator shard answers queries | never |
| ``pcsa/_link/{uplink,downlink}/stats`` | link, once a second | never |
| ``pcsa/_estimators/{shard}`` | an estimator shard's liveliness token | never |
| ``pcsa/_checkpoints/{id}`` | an estimator shard: a robot's checkpoint, signed; queried | never |
"""

from __future__ import annotations

import re

__all__ = [
    "CHECKPOINTS",
    "DOWNLINK_KINDS",
    "KEY_CHUNK",
    "QUERIES",
    "ROBOT_ID_PATTERN",
    "SHARDS",
    "UPLINK_KINDS",
    "checkpoint_key",
    "estimate_key",
    "estimate_query_key",
    "history_key",
    "is_telemetry",
    "link_stats_key",
    "parse_robot_key",
    "parse_truth_key",
    "publisher_tokens_key",
    "robot_id_of",
    "robot_id_of_checkpoint",
    "robot_key",
    "shard_key",
    "shard_names",
    "teleop_key",
    "truth_key",
]

UPLINK_KINDS = ("cmd", "cmdkey")
SHARDS = "pcsa/_estimators"
CHECKPOINTS = "pcsa/_checkpoints"
QUERIES = ("pose", "map", "trajectory", "stats", "particles")
DOWNLINK_KINDS = ("odom", "scan", "status", "key", "frame")
KEY_CHUNK = r"[A-Za-z0-9_-]{1,64}"  # a robot id or a shard name: one chunk of a key expression
ROBOT_ID_PATTERN = rf"^{KEY_CHUNK}$"
_ROBOT_ID = re.compile(ROBOT_ID_PATTERN)
# recordings made before the two networks (issue 24) hold the ground side's copy of each
# robot key as pcsa/{id}/ground/{kind}: read as the same key
_ROBOT_KEY = re.compile(rf"^pcsa/({KEY_CHUNK})/(?:robot|ground)/([a-z]+)$")


def _check(robot_id: str) -> str:
    """A robot id, or ``*`` (Zenoh's one-chunk wildcard) for a subscription to every robot."""
    if robot_id != "*" and not _ROBOT_ID.match(robot_id):
        raise ValueError(f"robot_id must match {_ROBOT_ID.pattern}, got {robot_id!r}")
    return robot_id


def robot_key(robot_id: str, kind: str) -> str:
    """A robot's commands (``cmd``) and telemetry (``odom``, ``scan``, ``status``): the same
    key on the ground network and on the robot network."""
    return f"pcsa/{_check(robot_id)}/robot/{kind}"


def truth_key(robot_id: str) -> str:
    return f"pcsa/{_check(robot_id)}/truth/pose"


# zenoh.ext's advanced publisher keeps its own keys under its topic's, in a verbatim chunk
# (one that no wildcard matches): its liveliness token, last-sample heartbeat and cache
ADVANCED = "@adv"


def history_key(robot_id: str, kind: str) -> str:
    """Where a robot's telemetry publisher of ``kind`` (``*``: each) answers for its cache
    (zenoh.ext's history). Its replies come on the topic's own key: ask accepting any key."""
    return f"{robot_key(robot_id, kind)}/{ADVANCED}/**"


def publisher_tokens_key(robot_id: str) -> str:
    """The liveliness tokens of a robot's telemetry publishers (zenoh.ext's publisher
    detection; ``*``: every robot's), ``pcsa/{id}/robot/{kind}/@adv/pub/{zid}/{eid}/…``."""
    return f"{robot_key(robot_id, '*')}/{ADVANCED}/pub/**"


def teleop_key(robot_id: str) -> str:
    return f"pcsa/{_check(robot_id)}/teleop/status"


def estimate_key(robot_id: str, kind: str) -> str:
    """``kind``: ``pose`` or ``map``."""
    return f"pcsa/{_check(robot_id)}/estimate/{kind}"


def estimate_query_key(robot_id: str, what: str) -> str:
    """Where the shard serving a robot answers for it (``what``: one of ``QUERIES``, or
    ``*``)."""
    if what != "*" and what not in QUERIES:
        raise ValueError(f"what must be one of {', '.join(QUERIES)}, got {what!r}")
    return f"pcsa/{_check(robot_id)}/estimate/api/{what}"


def shard_names(count: int) -> list[str]:
    """The names ``up`` gives a fleet's ``count`` estimator shards."""
    return [f"estimator-{i + 1}" for i in range(count)]


def shard_key(shard: str) -> str:
    """An estimator shard's liveliness token (``*``: every shard's)."""
    return f"{SHARDS}/{_check(shard)}"


def checkpoint_key(robot_id: str) -> str:
    """Where the shards exchange a robot's checkpoint (``*``: every robot's)."""
    return f"{CHECKPOINTS}/{_check(robot_id)}"


def robot_id_of_checkpoint(key: str) -> str | None:
    """The robot id of a ``pcsa/_checkpoints/{id}`` key, else None."""
    robot_id = key.removeprefix(CHECKPOINTS + "/")
    return robot_id if robot_id != key and _ROBOT_ID.match(robot_id) else None


def robot_id_of(key: str) -> str | None:
    """The robot id of any ``pcsa/{id}/…`` key."""
    parts = key.split("/")
    if len(parts) >= 3 and parts[0] == "pcsa" and _ROBOT_ID.match(parts[1]):
        return parts[1]
    return None


def parse_robot_key(key: str) -> tuple[str, str] | None:
    """(robot_id, kind) of a ``pcsa/{id}/robot/{kind}`` key (or of an older recording's
    ``pcsa/{id}/ground/{kind}``), else None."""
    match = _ROBOT_KEY.match(key)
    return (match.group(1), match.group(2)) if match else None


def is_telemetry(key: str) -> bool:
    """A robot's own telemetry (``pcsa/{id}/robot/{odom,scan,status,key,frame}``)."""
    parsed = parse_robot_key(key)
    return parsed is not None and parsed[1] in DOWNLINK_KINDS


def parse_truth_key(key: str) -> str | None:
    """The robot id of a ``pcsa/{id}/truth/pose`` key, else None."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == "pcsa" and parts[2:] == ["truth", "pose"]:
        return parts[1] if _ROBOT_ID.match(parts[1]) else None
    return None


def link_stats_key(direction: str) -> str:
    """Where the link publishes a direction's counts (``LinkStatsMessage``) once a second."""
    if direction not in ("uplink", "downlink"):
        raise ValueError(f"direction must be uplink or downlink, got {direction!r}")
    return f"pcsa/_link/{direction}/stats"
