"""``pcsa-link record`` (alias ``recorder``): every message of a run into one MCAP file.

Subscribes to ``keys`` (``pcsa/**`` by default) with one subscriber, so the file holds the
messages in the order this process received them, and writes:

- a channel per key with the JSON Schema of its message type (``pcsa.Odometry`` …, from
  ``protocols``), log time = arrival, publish time = the sender's wall-clock stamp when the
  message has one; payloads that are not valid messages of their key's type are counted and
  not recorded (a garbage-free file every JSON reader can open); a signed message is
  recorded as its JSON, without its envelope (the services verified it when it arrived; a
  recording keeps what was said, not the signatures);
- Foxglove channels beside them (``pcsa/{id}/foxglove/…``): ``foxglove.PoseInFrame`` of the
  true and estimated poses, ``foxglove.PosesInFrame`` of both trajectories (once a second),
  ``foxglove.SceneUpdate`` of the estimated landmarks, ``foxglove.Log`` of the robot's state
  changes;
- metadata: the recorder's settings and versions, and the estimator's and link's
  configuration when their APIs answer (``estimator_url``, ``link_url``).

A Zenoh query on ``pcsa/_recorder/stats`` answers how many messages it has received and
recorded so far.

Chunks of ``chunk_size`` bytes, compressed; every ``flush_every`` seconds the open chunk is
written out and fsynced, so a SIGKILL loses at most that long. SIGINT and SIGTERM finish the
file with its index. ``rotate_bytes`` / ``rotate_seconds`` start a new file.

In ROS 2 mode (``--protocol ros2``) it records the ROS domain's topics as a rosbag2 bag
instead (``services.recording.rosbag``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import platform
import queue
import time
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import Any

import httpx2
from pydantic import SecretStr

from pcsa_link.io import McapRecorder
from protocols.codec import DecodeError, decode, model_for_key, schema_name
from protocols.envelope import split
from protocols.messages import (
    Message,
    MotionCommand,
)
from services.common.settings import Protocol
from services.common.shell import MalformedLog, stop_event
from services.recording.foxglove_channels import FoxgloveDerivation, schema_of
from services.recording.rosbag import RosbagSink
from services.recording.settings import RecorderSettings

__all__ = ["STATS_KEY", "RecordingSink", "main"]

DRAIN_SECONDS = 5.0  # after a stop signal, then the file is closed
log = logging.getLogger("pcsa_link.recorder")

_SCHEMAS: dict[type[Message], dict[str, Any]] = {}
# a Zenoh query here answers {"received", "recorded", "malformed", "files"}
STATS_KEY = "pcsa/_recorder/stats"


def _schema(model: type[Message]) -> dict[str, Any]:
    schema = _SCHEMAS.get(model)
    if schema is None:
        schema = _SCHEMAS[model] = model.model_json_schema()
    return schema


class RecordingSink:
    """Decodes, derives the Foxglove messages and writes; single-threaded, clock injected."""

    def __init__(
        self,
        settings: RecorderSettings,
        metadata: dict[str, dict[str, str]],
        wall_ns: Any = time.time_ns,
    ) -> None:
        self.settings = settings
        self.metadata = metadata
        self.malformed = MalformedLog(log)
        self.files: list[Path] = []
        self.messages = 0
        self._wall_ns = wall_ns
        self._index = 0
        self._recorder: McapRecorder | None = None
        self._opened_at = 0.0
        self._derivation = FoxgloveDerivation(settings.trajectory_every)

    def _path(self) -> Path:
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        name = self.settings.name.format(time=stamp, index=self._index)
        if self._index and "{index}" not in self.settings.name:
            name = f"{name}-{self._index}"
        return self.settings.output / f"{name}.mcap"

    def open(self) -> None:
        """Start the first file now (a launcher waits for it to know the recorder is up)."""
        if self._recorder is None:
            self._open()

    def _open(self) -> McapRecorder:
        path = self._path()
        metadata = {**self.metadata, "recording": {"part": str(self._index)}}
        self._recorder = McapRecorder(
            path,
            chunk_size=self.settings.chunk_size,
            compression=self.settings.compression,
            metadata=metadata,
        )
        self._opened_at = time.monotonic()
        self.files.append(path)
        self._index += 1
        log.info("recording to %s", path)
        return self._recorder

    def write(
        self, key: str, payload: bytes, log_time: int, attachment: bytes | None = None
    ) -> None:
        """One sample (``attachment``: Zenoh's, which our messages do not use)."""
        model = model_for_key(key)
        if model is None:
            try:
                json.loads(payload)
            except (ValueError, RecursionError):  # nested past the parser's depth included
                self.malformed.drop(key, "not JSON on a key of no known type")
                return
            self._put(key, None, None, payload, log_time, None)
            return
        try:
            message = decode(payload, model)
        except DecodeError as error:
            self.malformed.drop(key.rsplit("/", 1)[-1], str(error))
            return
        framed = split(payload)  # decode read through any envelope: it is whole
        self._put(
            key,
            schema_name(model),
            _schema(model),
            payload if framed is None else framed.message,  # JSON, as the channel says
            log_time,
            _publish_time(message),
        )
        if self.settings.foxglove:
            self._foxglove(key, message, log_time)

    def _put(
        self,
        key: str,
        name: str | None,
        schema: dict[str, Any] | None,
        payload: bytes,
        log_time: int,
        publish_time: int | None,
    ) -> None:
        recorder = self._recorder or self._open()
        recorder.write(key, name, schema, payload, log_time, publish_time)
        self.messages += 1

    def _foxglove(self, key: str, message: Message, log_time: int) -> None:
        for topic, derived in self._derivation.derive(key, message, log_time):
            name, schema = schema_of(derived)
            self._put(topic, name, schema, derived.model_dump_json().encode(), log_time, None)

    def flush(self) -> None:
        if self._recorder is not None:
            self._recorder.flush()

    def maybe_rotate(self) -> None:
        recorder = self._recorder
        if recorder is None:
            return
        if self.settings.rotation_due(recorder.size(), time.monotonic() - self._opened_at):
            recorder.close()
            log.info("closed %s (%d messages)", recorder.path, recorder.messages)
            self._recorder = None
            self._derivation.forget_trajectories()  # a new file starts its own

    def close(self) -> None:
        if self._recorder is not None:
            self._recorder.close()
            log.info("closed %s (%d messages)", self._recorder.path, self._recorder.messages)
            self._recorder = None


def _publish_time(message: Message) -> int | None:
    if isinstance(message, MotionCommand):
        return int(message.stamp * 1e9)
    wall = getattr(message, "wall_time", None)
    return int(wall * 1e9) if isinstance(wall, float) else None


def _fetch(url: str | None, path: str, token: SecretStr | None = None) -> str | None:
    if url is None:
        return None

    headers = {} if token is None else {"authorization": f"Bearer {token.get_secret_value()}"}
    deadline = time.monotonic() + 10.0
    while True:  # the service may still be starting
        try:
            response = httpx2.get(f"{url.rstrip('/')}{path}", headers=headers, timeout=2.0)
            response.raise_for_status()
            return response.text
        except httpx2.HTTPError as error:
            refused = isinstance(error, httpx2.HTTPStatusError) and error.response.is_client_error
            if refused or time.monotonic() > deadline:  # a 401 does not go away by waiting
                log.warning("could not read %s%s for the metadata: %s", url, path, error)
                return None
            time.sleep(0.2)


def run_metadata(settings: RecorderSettings) -> dict[str, dict[str, str]]:

    metadata = {
        "pcsa-link": {
            "version": version("pcsa-link"),
            "python": platform.python_version(),
            "eclipse-zenoh": version("eclipse-zenoh"),
            "mcap": version("mcap"),
            "started": datetime.now(UTC).isoformat(),
            "keys": json.dumps(settings.recorded_keys()),
        }
    }
    estimator = _fetch(settings.estimator_url, "/config", settings.estimator_token)
    if estimator is not None:
        metadata["estimator"] = {k: str(v) for k, v in json.loads(estimator).items()}
    links = _fetch(settings.link_url, "/links")
    if links is not None:
        metadata["link"] = {k: json.dumps(v) for k, v in json.loads(links).items()}
    return metadata


def main(settings: RecorderSettings) -> int:
    import zenoh

    stop = stop_event()
    sink: RecordingSink | RosbagSink
    if settings.protocol is Protocol.ROS2:
        sink = RosbagSink(settings, run_metadata(settings))
    else:
        sink = RecordingSink(settings, run_metadata(settings))
    inbox: queue.SimpleQueue[tuple[str, bytes, int, bytes | None]] = queue.SimpleQueue()

    received = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key != STATS_KEY:
            received[0] += 1
            attachment = None if sample.attachment is None else sample.attachment.to_bytes()
            inbox.put((key, sample.payload.to_bytes(), time.time_ns(), attachment))

    def on_stats(query: zenoh.Query) -> None:
        query.reply(
            STATS_KEY,
            json.dumps(
                {
                    "received": received[0],
                    "recorded": sink.messages,
                    "malformed": sink.malformed.total(),
                    "files": [str(p) for p in sink.files],
                }
            ),
        )

    with settings.open_session() as session:
        keys = settings.recorded_keys()
        subscribers: list[Any] = [session.declare_subscriber(k, on_sample) for k in keys]
        subscribers.append(session.declare_queryable(STATS_KEY, on_stats))
        sink.open()
        log.info("recording %s into %s", ", ".join(keys), settings.output)
        next_flush = time.monotonic() + settings.flush_every
        try:
            while not stop.is_set():
                with contextlib.suppress(queue.Empty):
                    sink.write(*inbox.get(timeout=0.05))
                if time.monotonic() >= next_flush:
                    sink.flush()
                    sink.maybe_rotate()
                    next_flush = time.monotonic() + settings.flush_every
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            # what arrived before the stop is recorded too, for at most DRAIN_SECONDS: a file
            # closed in time is complete, one killed mid-write (up waits 10 s) is not
            deadline = time.monotonic() + DRAIN_SECONDS
            while time.monotonic() < deadline:
                try:
                    sink.write(*inbox.get_nowait())
                except queue.Empty:
                    break
            if not inbox.empty():
                log.warning(
                    "recorder: %d messages still queued at the stop were not recorded (the "
                    "recorder was behind); the file is closed complete without them",
                    inbox.qsize(),
                )
            sink.close()
    log.info(
        "recorder stopped: %d messages in %s; %d malformed dropped",
        sink.messages,
        ", ".join(str(p) for p in sink.files) or "no file",
        sink.malformed.total(),
    )
    return 0
