"""ROS 2 recordings (``record --protocol ros2``): rosbag2 bags with MCAP storage, written by
``rosbags`` (no bag format is written by hand here), which ``ros2 bag``, Foxglove and
``rosbags`` read.

A bag is a directory ``<output>/<name>/`` holding ``metadata.yaml`` and ``<name>.mcap``; the
MCAP file has the ``ros2`` profile, a ``ros2msg`` schema per type (its full definition) and a
``cdr`` channel per topic, and the bag's metadata inside it too (rosbag2 version 9).

- Every sample on ``<domain>/**`` that ``rmw_zenoh`` would take (its key parses, it carries
  the attachment, its type is one the recorder knows and its payload is a CDR message of it)
  is recorded as it arrived, on its ROS topic (``/r1/odom`` …), at its arrival time; any other
  is counted as malformed and dropped.
- The simulator's truth (``pcsa/{id}/truth/pose``, our JSON) is recorded as a
  ``geometry_msgs/PoseStamped`` on ``/{id}/truth/pose`` in the ``map`` frame, so a replay can
  score the estimate.
- The run's metadata (our settings and versions, the estimator's and link's configuration) is
  the bag's ``custom_data``: ``pcsa-link.<section>`` → that section as JSON.

What it does not keep: ``rmw_zenoh``'s attachments (a rosbag2 bag has no place for them, so
the sequence numbers are gone; ``replay`` infers the gaps from the stamps). Durability:
``rosbags`` writes a chunk per MiB and the index and ``metadata.yaml`` when the bag closes,
so a SIGKILL loses the last MiB and leaves an MCAP file without its summary (``recover``
rescues the messages of its complete chunks, as plain MCAP); SIGINT and SIGTERM close it whole.

``replay`` reads a bag (its directory or its ``.mcap``) through ``rosbags``' reader into the
estimator's ROS 2 face and core (``replay_rosbag``).
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from tqdm import tqdm

from pcsa_link.io import load_scenario
from protocols.codec import DecodeError, decode
from protocols.keys import parse_truth_key
from protocols.messages import GroundTruth
from protocols.ros2 import TOPICS, parse_topic_key, topic_key, type_name_of
from services.common.shell import MalformedLog
from services.estimator.core import EstimatorCore
from services.estimator.ros2 import TELEMETRY_TOPICS, RosEstimator
from services.estimator.settings import EstimatorSettings
from services.estimator.snapshot import TrajectoryView
from services.recording.outcome import ReplayResult, RobotReplay, feed, result_of, stamp_key
from services.recording.settings import RecorderSettings
from services.ros2.convert import planar_of, seconds_of, truth_message
from services.ros2.wire import Attachment, entity_gid, type_store

__all__ = [
    "CUSTOM_PREFIX",
    "TRUTH_TOPIC",
    "BagMessage",
    "RosbagSink",
    "bag_metadata",
    "is_rosbag",
    "read_bag",
    "replay_rosbag",
]

log = logging.getLogger("pcsa_link.recorder")

BAG_VERSION: Literal[9] = 9  # rosbag2's metadata version (Jazzy writes 9)
CUSTOM_PREFIX = "pcsa-link."  # custom_data keys of the run's metadata sections
TRUTH_TOPIC = "truth/pose"  # under the robot's namespace, a geometry_msgs/PoseStamped
TRUTH_TYPE = "geometry_msgs/msg/PoseStamped"
REORDER_WINDOW = 64  # a robot's messages a replay holds back to restore its order (≈ 1.4 s)
RESTART_GAP = 5.0  # s: a stamp this far behind the robot's newest is a restart
_ZERO = QosTime(0, 0)
# what our publishers offer (rmw_zenoh's default profile: reliable, volatile, keep last 10)
_OFFERED = [
    Qos(
        history=QosHistory.KEEP_LAST,
        depth=10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.VOLATILE,
        deadline=_ZERO,
        lifespan=_ZERO,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_ZERO,
        avoid_ros_namespace_conventions=False,
    )
]


class RosbagSink:
    """The recorder's sink in ROS 2 mode: one rosbag2 bag per part, single-threaded."""

    def __init__(self, settings: RecorderSettings, metadata: dict[str, dict[str, str]]) -> None:
        self.settings = settings
        self.metadata = metadata
        self.malformed = MalformedLog(log)
        self.files: list[Path] = []
        self.messages = 0
        self._index = 0
        self._writer: Writer | None = None
        self._connections: dict[tuple[str, str], Any] = {}
        self._opened_at = 0.0
        self._store = type_store()

    def _path(self) -> Path:
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        name = self.settings.name.format(time=stamp, index=self._index)
        if self._index and "{index}" not in self.settings.name:
            name = f"{name}-{self._index}"
        return self.settings.output / name

    def open(self) -> None:
        if self._writer is None:
            self._open()

    def _open(self) -> Writer:
        path = self._path()
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        if self.settings.compression == "zstd":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        sections = {**self.metadata, "recording": {"part": str(self._index)}}
        for section, values in sections.items():
            writer.set_custom_data(f"{CUSTOM_PREFIX}{section}", json.dumps(values))
        self._writer, self._connections = writer, {}
        self._opened_at = time.monotonic()
        self.files.append(path)
        self._index += 1
        log.info("recording a rosbag2 bag in %s", path)
        return writer

    def write(self, key: str, payload: bytes, log_time: int, attachment: bytes | None) -> None:
        truth = parse_truth_key(key)
        if truth is not None:
            try:
                message = decode(payload, GroundTruth)
            except DecodeError as error:
                self.malformed.drop("truth", str(error))
                return
            data = bytes(self._store.serialize_cdr(truth_message(message, "map"), TRUTH_TYPE))
            self._put(f"/{truth}/{TRUTH_TOPIC}", TRUTH_TYPE, data, log_time)
            return
        parsed = parse_topic_key(key)
        type_name = None if parsed is None else type_name_of(parsed[2])
        if parsed is None or type_name is None:
            self.malformed.drop("ros2", f"not an rmw_zenoh topic key: {key!r}")
            return
        kind = parsed[1].rsplit("/", 1)[-1]
        if type_name not in self._store.fielddefs:
            self.malformed.drop(kind, f"{type_name} is not a type this recorder knows")
            return
        try:
            if attachment is None:
                raise ValueError("no rmw_zenoh attachment (rmw_zenoh drops such a sample too)")
            Attachment.decode(attachment)
            self._store.deserialize_cdr(payload, type_name)
        except Exception as error:  # rosbags raises struct.error, IndexError, …
            self.malformed.drop(kind, f"not a {type_name}: {error}")
            return
        self._put(parsed[1], type_name, payload, log_time)

    def _put(self, topic: str, type_name: str, data: bytes, log_time: int) -> None:
        writer = self._writer or self._open()
        connection = self._connections.get((topic, type_name))
        if connection is None:
            connection = self._connections[topic, type_name] = writer.add_connection(
                topic, type_name, typestore=self._store, offered_qos_profiles=_OFFERED
            )
        writer.write(connection, log_time, data)
        self.messages += 1

    def flush(self) -> None:
        """Nothing to do: ``rosbags`` writes a chunk per MiB (see the module's docstring)."""

    def _size(self) -> int:
        if not self.files:
            return 0
        return sum(p.stat().st_size for p in self.files[-1].glob("*.mcap"))

    def maybe_rotate(self) -> None:
        if self._writer is None:
            return
        if self.settings.rotation_due(self._size(), time.monotonic() - self._opened_at):
            self.close()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            log.info("closed the bag %s", self.files[-1])
            self._writer = None


# -- reading ----------------------------------------------------------------------------


def _bag_path(path: Path) -> Path:
    """The bag's directory when ``path`` is the ``.mcap`` file inside one (its metadata.yaml
    holds the custom data), else ``path``."""
    if path.suffix == ".mcap" and (path.parent / "metadata.yaml").exists():
        return path.parent
    return path


def is_rosbag(path: Path) -> bool:
    """Whether ``path`` is a rosbag2 bag: a directory with ``metadata.yaml``, or an MCAP file
    written with rosbag2's ``ros2`` profile."""
    if path.is_dir():
        return (path / "metadata.yaml").exists()
    if path.suffix != ".mcap":
        return False
    with path.open("rb") as handle:
        head = handle.read(32)
    # magic (8 bytes), then the header record: opcode, length (8), profile as a string
    return (
        len(head) >= 25
        and head[8] == 0x01
        and head[17:21] == b"\x04\x00\x00\x00"
        and (head[21:25] == b"ros2")
    )


def bag_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The run's metadata sections the recorder put in the bag's custom data."""
    with Reader(_bag_path(path)) as reader:
        custom = reader.storage.metadata.custom or {}
    out: dict[str, dict[str, str]] = {}
    for key, value in custom.items():
        if key.startswith(CUSTOM_PREFIX):
            try:
                section = json.loads(value)
            except ValueError:
                continue
            if isinstance(section, dict):
                out[key[len(CUSTOM_PREFIX) :]] = {k: str(v) for k, v in section.items()}
    return out


@dataclass(frozen=True)
class BagMessage:
    topic: str  # /r1/odom
    type_name: str  # nav_msgs/msg/Odometry
    log_time: int  # ns
    data: bytes  # CDR


def read_bag(path: Path) -> Iterator[BagMessage]:
    """Every message of the bag, in the order of its timestamps."""
    with Reader(_bag_path(path)) as reader:
        for connection, timestamp, data in reader.messages():
            yield BagMessage(connection.topic, connection.msgtype, timestamp, bytes(data))


def bag_message_count(path: Path) -> int:
    with Reader(_bag_path(path)) as reader:
        return int(reader.message_count)


class SampleRebuilder:
    """A bag's ``odom`` and ``landmarks`` as the ``rmw_zenoh`` samples the estimator took live:
    the key of the topic, and an attachment whose sequence number is inferred, since a bag
    keeps none. An odometry message ``k`` periods after the robot's previous one is ``k``
    sequence numbers on (the live estimator saw the same gap and bridged it alike); scans
    count on one by one. The GID is the topic's, so each robot is one session."""

    def __init__(self, domain: int, period: float) -> None:
        self.domain, self.period = domain, period
        self._last: dict[str, tuple[int, float]] = {}  # topic → (seq, stamp)

    def sample(self, message: BagMessage, stamp: float) -> tuple[str, bytes, bytes] | None:
        robot, _, name = message.topic.strip("/").partition("/")
        role = TELEMETRY_TOPICS.get(name)
        if role is None or not robot:
            return None
        seq, last_stamp = self._last.get(message.topic, (0, math.nan))
        step = 1
        if role == "odom" and math.isfinite(last_stamp) and self.period > 0:
            step = max(1, round((stamp - last_stamp) / self.period))
        self._last[message.topic] = (seq + step, stamp)
        topic = TOPICS[role]
        key = topic_key(self.domain, robot, topic.name, topic.type)
        gid = entity_gid(key)
        return key, message.data, Attachment(seq + step, round(stamp * 1e9), gid).encode()


def stamp_of(message: BagMessage) -> float | None:
    """The header stamp of a message of ours with one (odometry, scans, poses), else None."""
    try:
        decoded = type_store().deserialize_cdr(message.data, message.type_name)
    except Exception:  # rosbags raises struct.error, IndexError, …
        return None
    header = getattr(decoded, "header", None)
    return None if header is None else seconds_of(header.stamp)


def pose_of(message: BagMessage) -> tuple[float, float, float, float] | None:
    """(stamp, x, y, heading) of a recorded truth or estimate pose, else None (a message of
    another type on its topic included)."""
    if message.type_name not in (TRUTH_TYPE, TOPICS["pose"].type.name):
        return None
    try:
        decoded = type_store().deserialize_cdr(message.data, message.type_name)
    except Exception:  # rosbags raises struct.error, IndexError, …
        return None
    with_covariance = message.type_name.endswith("WithCovarianceStamped")
    pose = decoded.pose.pose if with_covariance else decoded.pose
    return (seconds_of(decoded.header.stamp), *planar_of(pose))


def in_robot_order(
    messages: Iterable[BagMessage],
) -> Iterator[tuple[BagMessage, float | None]]:
    """The bag's messages with the stamps of the odometry and scans, each robot's in the order
    it sent them: by stamp, a period's odometry before its scan. The two come from two
    publishers, between which Zenoh keeps no order, and the recorder and the estimator each
    hear them in their own: a scan can come in after the next odometry, or before its own.
    So each robot's are held back, up to ``REORDER_WINDOW`` of them, and let go in the robot's
    order; a stamp far behind the newest (``RESTART_GAP``) is the robot's restart, which lets
    go of all held first. Other messages pass through as they come."""
    held: dict[str, list[tuple[float, int, int, BagMessage]]] = {}
    newest: dict[str, float] = {}
    arrival = itertools.count()
    for message in messages:
        robot, _, name = message.topic.strip("/").partition("/")
        stamp = stamp_of(message) if name in TELEMETRY_TOPICS else None
        if stamp is None:
            yield message, None
            continue
        heap = held.setdefault(robot, [])
        if stamp < newest.get(robot, stamp) - RESTART_GAP:  # a restart: its stamps begin again
            yield from _let_go(heap, 0)
            newest[robot] = stamp
        else:
            newest[robot] = max(newest.get(robot, stamp), stamp)
        heapq.heappush(heap, (stamp, 0 if name == "odom" else 1, next(arrival), message))
        yield from _let_go(heap, REORDER_WINDOW)
    for heap in held.values():
        yield from _let_go(heap, 0)


def _let_go(
    heap: list[tuple[float, int, int, BagMessage]], keep: int
) -> Iterator[tuple[BagMessage, float | None]]:
    """The held messages, earliest first, until ``keep`` are left."""
    while len(heap) > keep:
        stamp, _, _, message = heapq.heappop(heap)
        yield message, stamp


def replay_rosbag(
    path: Path,
    settings: EstimatorSettings,
    *,
    clock: Callable[[], float] = time.perf_counter,
    progress: bool = False,
) -> ReplayResult:
    """A ROS 2 bag's ``odom`` and ``landmarks`` through the estimator's ROS 2 face and core,
    as the live estimator took them (``SampleRebuilder`` stands in for the attachments the bag
    does not keep), scored against the bag's ``truth/pose``."""
    scenario = load_scenario(settings.scenario)
    log_time = [0]
    core = EstimatorCore(settings, clock=clock, wall=lambda: log_time[0] / 1e9)
    face = RosEstimator(settings.ros_domain, "0" * 32, scenario.wheelbase,
                        scenario.control_period, lambda *_: None, lambda _: None,
                        lambda _: TrajectoryView(), core.malformed)  # fmt: skip
    rebuild = SampleRebuilder(settings.ros_domain, scenario.control_period)
    robots: dict[str, RobotReplay] = {}
    messages = 0
    start = clock()
    total = bag_message_count(path)
    messages_in = tqdm(read_bag(path), total=total, disable=not progress, unit="msg")
    for message, stamp in in_robot_order(messages_in):
        robot_id, _, name = message.topic.strip("/").partition("/")
        replay = robots.get(robot_id) or robots.setdefault(robot_id, RobotReplay(robot_id))
        if name in TELEMETRY_TOPICS:
            try:
                sample = None if stamp is None else rebuild.sample(message, stamp)
            except ValueError as error:  # a topic no rmw_zenoh key can carry: counted, dropped
                core.malformed.drop(name, str(error))
                continue
            translated = None if sample is None else face.on_sample(*sample)
            if translated is None:
                continue
            log_time[0] = message.log_time
            feed(core, replay, *translated, odometry=name == "odom")
            messages += 1
        elif name in (TRUTH_TOPIC, TOPICS["pose"].name):
            pose = pose_of(message)
            if pose is None:
                continue
            if name == TRUTH_TOPIC:
                replay.truth[stamp_key(pose[0])] = pose[1:]
            else:
                replay.live.append((*pose[:3], None))
    return result_of(core, settings, robots, clock() - start, messages)
