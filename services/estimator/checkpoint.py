"""Checkpoints: each robot's filter as one self-describing blob, in its own file of ``state_dir``.

A checkpoint is the same bytes on disk and on the wire (``services.estimator.exchange`` sends
them to the other shards, signed)::

    b"PCSA-CKPT2\\n" | header length (4 bytes, big endian) | header (JSON) | the filter (pickle)

The header says which robot, the settings that decide the estimates
(``EstimatorSettings.identity``), the shard that wrote it and how far the filter had got (its
robot session and telemetry stamp): all of it readable without unpickling anything. A store
never replaces a checkpoint that is further along (the old owner of a robot handed over,
releasing it late, cannot overwrite the new owner's newer one, nor can an old checkpoint
replayed over the network). A checkpoint made with other settings, or damaged, is ignored with
a warning and the robot starts afresh.

The filter is unpickled with an allow-list of classes (ours, numpy's arrays and generators,
``collections.deque``): a blob that names anything else, ``os.system`` say, is refused before
anything of it runs. A checkpoint from the network is also verified against its shard's
signature first (``services.estimator.exchange``).
"""

from __future__ import annotations

import enum
import io
import json
import logging
import math
import pickle
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pcsa_link.live import RobotEstimator

__all__ = [
    "Checkpoint",
    "CheckpointError",
    "Header",
    "checkpoint_path",
    "checkpointed_robots",
    "decode_checkpoint",
    "encode_checkpoint",
    "read_checkpoint",
    "read_header",
    "store_checkpoint",
    "write_checkpoint",
]

log = logging.getLogger("pcsa_link.estimator")
ROBOTS = "robots"
SUFFIX = ".ckpt"
MAGIC = b"PCSA-CKPT2\n"
MAX_HEADER = 64 * 1024
_STORING = threading.Lock()  # the filter worker and Zenoh's callbacks both store

# what a filter's pickle may name: our classes, and the numpy pieces they hold
_ALLOWED_MODULES = ("pcsa_link.",)
_ALLOWED = {
    ("collections", "deque"),
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pcg64", "PCG64"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    ("numpy.random.bit_generator", "SeedSequence"),
}


class CheckpointError(ValueError):
    """A blob that is not a checkpoint we may use; ``cause`` says why (``malformed``,
    ``other_settings``, ``wrong_robot``, ``forbidden``)."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause


def _member(owner: Any, name: str) -> Any:
    """``getattr`` as newer Pythons pickle an enum member with: an enum's public member only."""
    if isinstance(owner, type) and issubclass(owner, enum.Enum) and not name.startswith("_"):
        return getattr(owner, name)
    raise CheckpointError("forbidden", f"a checkpoint may not take {name!r} of {owner!r}")


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("builtins", "getattr"):
            return _member
        if (module, name) in _ALLOWED or module.startswith(_ALLOWED_MODULES):
            return super().find_class(module, name)
        raise CheckpointError("forbidden", f"a checkpoint may not hold {module}.{name}")


@dataclass(frozen=True)
class Header:
    robot_id: str
    identity: dict[str, Any]
    shard: str | None  # the shard that wrote it (None: an estimator not sharded)
    progress: tuple[int, float]  # (robot session, telemetry stamp): how far the filter got


@dataclass(frozen=True)
class Checkpoint:
    estimator: RobotEstimator
    shard: str | None


def checkpoint_path(directory: Path, robot_id: str) -> Path:
    return directory / ROBOTS / f"{robot_id}{SUFFIX}"


def _progress(estimator: RobotEstimator) -> tuple[int, float]:
    stamp = estimator.stamp
    return (estimator.session or 0, -math.inf if stamp is None else stamp)


def encode_checkpoint(
    identity: dict[str, Any], robot_id: str, estimator: RobotEstimator, shard: str | None = None
) -> bytes:
    session, stamp = _progress(estimator)
    header = {
        "robot_id": robot_id,
        "identity": identity,
        "shard": shard,
        "progress": [session, None if math.isinf(stamp) else stamp],
    }
    raw = json.dumps(header, sort_keys=True).encode()
    body = pickle.dumps(estimator, pickle.HIGHEST_PROTOCOL)
    return MAGIC + len(raw).to_bytes(4, "big") + raw + body


def _split(data: bytes) -> tuple[Header, int]:
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise CheckpointError("malformed", "not a checkpoint")
    size = int.from_bytes(data[len(MAGIC) : len(MAGIC) + 4], "big")
    start = len(MAGIC) + 4
    if size > MAX_HEADER or len(data) < start + size:
        raise CheckpointError("malformed", "a checkpoint cut short")
    try:
        raw = json.loads(data[start : start + size])
        session, stamp = raw["progress"]
        header = Header(
            str(raw["robot_id"]),
            dict(raw["identity"]),
            None if raw["shard"] is None else str(raw["shard"]),
            (int(session), -math.inf if stamp is None else float(stamp)),
        )
    except (ValueError, KeyError, TypeError) as error:
        raise CheckpointError("malformed", f"its header: {error}") from None
    return header, start + size


def read_header(data: bytes) -> Header:
    """The header of a checkpoint, read without unpickling anything."""
    return _split(data)[0]


def decode_checkpoint(data: bytes, identity: dict[str, Any], robot_id: str) -> Checkpoint:
    """The filter of a checkpoint of ``robot_id`` made with these settings; else
    ``CheckpointError``."""
    header, start = _split(data)
    if header.robot_id != robot_id:
        raise CheckpointError("wrong_robot", f"it is {header.robot_id!r}'s, not {robot_id!r}'s")
    if header.identity != identity:
        raise CheckpointError("other_settings", f"it was made with {header.identity}")
    try:
        estimator = _Unpickler(io.BytesIO(data[start:])).load()
    except CheckpointError:
        raise
    except Exception as error:
        raise CheckpointError("malformed", f"{type(error).__name__}: {error}") from None
    if not isinstance(estimator, RobotEstimator):
        raise CheckpointError("malformed", "it holds no robot estimator")
    return Checkpoint(estimator, header.shard)


def _held(path: Path) -> Header | None:
    try:
        with path.open("rb") as handle:
            head = handle.read(len(MAGIC) + 4)
            size = int.from_bytes(head[len(MAGIC) :], "big") if len(head) == len(MAGIC) + 4 else 0
            return read_header(head + handle.read(min(size, MAX_HEADER)))
    except (OSError, CheckpointError):  # none, or damaged: it is replaced
        return None


def store_checkpoint(directory: Path, data: bytes, shard: str | None = None) -> bool:
    """Keep a checkpoint's bytes as its robot's file (atomically) unless the one there, made
    with the same settings, is as far along or further; True if stored."""
    header = read_header(data)
    path = checkpoint_path(directory, header.robot_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _STORING:
        there = _held(path)
        same = there is not None and there.identity == header.identity
        if same and there is not None and there.progress >= header.progress:
            return False
        partial = path.with_suffix(f".partial-{shard or 'local'}")  # writers never share one
        partial.write_bytes(data)
        partial.replace(path)
    return True


def write_checkpoint(
    directory: Path,
    identity: dict[str, Any],
    robot_id: str,
    estimator: RobotEstimator,
    shard: str | None = None,
) -> bytes | None:
    """Write the robot's checkpoint unless the one there is as far along or further; its
    bytes if written."""
    data = encode_checkpoint(identity, robot_id, estimator, shard)
    return data if store_checkpoint(directory, data, shard) else None


def read_checkpoint(directory: Path, identity: dict[str, Any], robot_id: str) -> Checkpoint | None:
    """The robot's checkpoint; None if there is none, it is damaged or it was made with other
    settings (with a warning)."""
    path = checkpoint_path(directory, robot_id)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as error:
        log.warning("ignoring the checkpoint %s: %s", path, error)
        return None
    try:
        return decode_checkpoint(data, identity, robot_id)
    except CheckpointError as error:  # a damaged checkpoint must not stop the service
        log.warning("ignoring the checkpoint %s: %s", path, error)
        return None


def checkpointed_robots(directory: Path) -> list[str]:
    """The robots with a checkpoint file in ``directory``."""
    return sorted(p.stem for p in (directory / ROBOTS).glob(f"*{SUFFIX}"))
