"""The one codec: a message to bytes and back, and which message type each key carries.

Encoding is compact JSON (UTF-8), so any language can read the wire and MCAP files can hold the
payloads as they are with a JSON Schema channel. ``decode`` never raises anything but
``DecodeError``: random bytes, the wrong schema, NaN or inf, an out-of-range value or a payload
over ``MAX_PAYLOAD_BYTES`` all become one, with the reason.
"""

from __future__ import annotations

import re
from typing import TypeVar

from pydantic import ValidationError

from protocols.envelope import EnvelopeError, split
from protocols.keys import KEY_CHUNK
from protocols.messages import (
    GroundTruth,
    LandmarkMap,
    LandmarkScan,
    LinkStatsMessage,
    Message,
    MotionCommand,
    Odometry,
    PoseEstimate,
    RobotStatus,
    SessionKey,
    TelemetryFrame,
    TeleopStatus,
)

__all__ = [
    "KIND_MODELS",
    "MAX_PAYLOAD_BYTES",
    "MESSAGE_TYPES",
    "DecodeError",
    "decode",
    "encode",
    "model_for_key",
    "schema_name",
]

MAX_PAYLOAD_BYTES = 1 << 20  # 1 MiB: a scan of 4096 observations is about 300 KiB

M = TypeVar("M", bound=Message)

# kind (the last part of a pcsa/{id}/… key, with its group) → message type
KIND_MODELS: dict[str, type[Message]] = {
    "cmd": MotionCommand,
    "odom": Odometry,
    "scan": LandmarkScan,
    "status": RobotStatus,
    "key": SessionKey,  # the robot's telemetry key, sealed and signed
    "cmdkey": SessionKey,  # the teleop's command key for the robot, sealed and signed
    "frame": TelemetryFrame,  # a control period's odometry, scan and status (batch)
    "truth/pose": GroundTruth,
    "teleop/status": TeleopStatus,
    "estimate/pose": PoseEstimate,
    "estimate/map": LandmarkMap,
    "uplink/stats": LinkStatsMessage,  # pcsa/_link/{direction}/stats, once a second
    "downlink/stats": LinkStatsMessage,
}

_ALL: list[type[Message]] = list(dict.fromkeys(KIND_MODELS.values()))
MESSAGE_TYPES: dict[str, type[Message]] = {f"pcsa.{model.__name__}": model for model in _ALL}

_KEY = re.compile(rf"^pcsa/{KEY_CHUNK}/(?:(?:ground|robot)/([a-z]+)|([a-z]+/[a-z]+))$")


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type."""


def schema_name(model: type[Message]) -> str:
    return f"pcsa.{model.__name__}"


def encode(message: Message) -> bytes:
    return message.model_dump_json().encode()


def decode(payload: bytes | bytearray | memoryview, model: type[M]) -> M:
    """The ``model`` message in ``payload`` (read through a signed envelope, unverified: the
    services that must trust it verify first), or ``DecodeError`` saying why not."""
    size = len(payload)
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    data = bytes(payload)
    try:
        sealed = split(data)
    except EnvelopeError as error:
        raise DecodeError(str(error)) from None
    if sealed is not None:
        data = sealed.message
    try:
        return model.model_validate_json(data)
    except ValidationError as error:
        first = error.errors(include_url=False)[0]
        where = ".".join(str(part) for part in first["loc"]) or "payload"
        raise DecodeError(
            f"not a {model.__name__}: {where}: {first['msg']} ({error.error_count()} errors)"
        ) from None


def model_for_key(key: str) -> type[Message] | None:
    """The message type published on ``key`` (``pcsa/{id}/robot/odom`` → Odometry), if any."""
    match = _KEY.match(key)
    if match is None:
        return None
    return KIND_MODELS.get(match.group(1) or match.group(2))
