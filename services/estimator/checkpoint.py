"""Checkpoints: every robot's filter written to ``state_dir`` atomically, read back at start.

A checkpoint records the settings that decide the estimates (``EstimatorSettings.identity``);
one made with other settings, or damaged, is ignored with a warning and the service starts
afresh. The file is our own state directory's: it is trusted (pickle).
"""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

from pcsa_link.live import RobotEstimator

__all__ = ["CHECKPOINT", "read_checkpoint", "write_checkpoint"]

log = logging.getLogger("pcsa_link.estimator")
CHECKPOINT = "estimator-state.pkl"


def write_checkpoint(
    directory: Path, identity: dict[str, Any], robots: dict[str, RobotEstimator]
) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    partial = directory / (CHECKPOINT + ".partial")
    with partial.open("wb") as handle:
        pickle.dump({"identity": identity, "robots": robots}, handle, pickle.HIGHEST_PROTOCOL)
    partial.replace(directory / CHECKPOINT)


def read_checkpoint(directory: Path, identity: dict[str, Any]) -> dict[str, RobotEstimator]:
    """The robots' estimators of the checkpoint in ``directory``; none if there is none, it
    is damaged or it was made with other settings."""
    path = directory / CHECKPOINT
    if not path.exists():
        return {}
    try:
        with path.open("rb") as handle:
            state = pickle.load(handle)  # our own state directory: trusted
        made_with, robots = state["identity"], state["robots"]
    except Exception as error:  # a damaged checkpoint must not stop the service
        log.warning("ignoring the checkpoint %s: %s: %s", path, type(error).__name__, error)
        return {}
    if made_with != identity:
        log.warning("ignoring the checkpoint %s: it was made with %s", path, made_with)
        return {}
    return dict(robots)
