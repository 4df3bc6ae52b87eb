"""Checkpoints: each robot's filter in its own file of ``state_dir``, written atomically.

``state_dir/robots/{id}.pkl`` holds a small header (the settings that decide the estimates,
``EstimatorSettings.identity``; the shard that wrote it; how far the filter had got: its
robot session and telemetry stamp) and then the robot's ``RobotEstimator``. A write never
replaces a checkpoint that is further along (the old owner of a robot handed over, releasing
it late, cannot overwrite the new owner's newer one). One file per robot
lets estimator shards share one directory: a shard taking over a robot reads that robot's
file alone, whichever shard wrote it. A checkpoint made with other settings, or damaged, is
ignored with a warning and the robot starts afresh. The files are our own state directory's:
they are trusted (pickle).
"""

from __future__ import annotations

import logging
import math
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pcsa_link.live import RobotEstimator

__all__ = [
    "Checkpoint",
    "checkpoint_path",
    "checkpointed_robots",
    "read_checkpoint",
    "write_checkpoint",
]

log = logging.getLogger("pcsa_link.estimator")
ROBOTS = "robots"


@dataclass(frozen=True)
class Checkpoint:
    estimator: RobotEstimator
    shard: str | None  # the shard that wrote it (None: an estimator not sharded)


def checkpoint_path(directory: Path, robot_id: str) -> Path:
    return directory / ROBOTS / f"{robot_id}.pkl"


def _progress(estimator: RobotEstimator) -> tuple[int, float]:
    stamp = estimator.stamp
    return (estimator.session or 0, -math.inf if stamp is None else stamp)


def _header(path: Path) -> dict[str, Any] | None:
    try:
        with path.open("rb") as handle:
            header = pickle.load(handle)  # our own state directory: trusted
    except Exception:  # none, or damaged: it is replaced
        return None
    return header if isinstance(header, dict) else None


def write_checkpoint(
    directory: Path,
    identity: dict[str, Any],
    robot_id: str,
    estimator: RobotEstimator,
    shard: str | None = None,
) -> bool:
    """Write the robot's checkpoint unless the one there is further along; True if written."""
    path = checkpoint_path(directory, robot_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    progress = _progress(estimator)
    there = _header(path)
    if (
        there is not None
        and there.get("identity") == identity
        and tuple(there.get("progress", (0, -math.inf))) > progress
    ):
        return False
    partial = path.with_suffix(f".partial-{shard or 'local'}")  # shards never share one
    with partial.open("wb") as handle:
        header = {"identity": identity, "shard": shard, "progress": progress}
        pickle.dump(header, handle, pickle.HIGHEST_PROTOCOL)
        pickle.dump(estimator, handle, pickle.HIGHEST_PROTOCOL)
    partial.replace(path)
    return True


def read_checkpoint(directory: Path, identity: dict[str, Any], robot_id: str) -> Checkpoint | None:
    """The robot's checkpoint; None if there is none, it is damaged or it was made with other
    settings."""
    path = checkpoint_path(directory, robot_id)
    if not path.exists():
        return None
    try:
        with path.open("rb") as handle:
            header = pickle.load(handle)  # our own state directory: trusted
            estimator = pickle.load(handle)
        made_with, shard = header["identity"], header["shard"]
    except Exception as error:  # a damaged checkpoint must not stop the service
        log.warning("ignoring the checkpoint %s: %s: %s", path, type(error).__name__, error)
        return None
    if made_with != identity:
        log.warning("ignoring the checkpoint %s: it was made with %s", path, made_with)
        return None
    if not isinstance(estimator, RobotEstimator):
        log.warning("ignoring the checkpoint %s: it holds no robot estimator", path)
        return None
    return Checkpoint(estimator, shard)


def checkpointed_robots(directory: Path) -> list[str]:
    """The robots with a checkpoint file in ``directory``."""
    return sorted(p.stem for p in (directory / ROBOTS).glob("*.pkl"))
