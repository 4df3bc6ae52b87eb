"""What the HTTP handlers read: one immutable snapshot per robot, swapped whole.

The worker thread builds a new ``RobotSnapshot`` after each message that changed the
estimate and replaces the robot's entry in an immutable mapping with one assignment; a
handler takes the mapping once and reads only that, so it never sees half an update and never
waits for the filter. The trajectory is kept in immutable chunks, so a snapshot shares all but
the newest chunk with the one before it (no copy of 200,000 poses per message).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from pydantic import BaseModel, Field

from protocols.codec import encode
from protocols.messages import LandmarkMap, PoseEstimate
from services.common.http import pose_with_age

__all__ = [
    "LatencySummary",
    "RobotSnapshot",
    "RobotStats",
    "StreamCountsModel",
    "TrajectoryBuffer",
    "TrajectoryView",
]

TrajectoryPoint = tuple[float, float, float, float]  # stamp, x, y, heading
CHUNK = 1024


@dataclass(frozen=True)
class TrajectoryView:
    """The poses of a trajectory at one moment: full chunks, then the newest partial one."""

    chunks: tuple[tuple[TrajectoryPoint, ...], ...] = ()
    skip: int = 0  # poses of the first chunk past the limit, not served

    def __iter__(self) -> Iterator[TrajectoryPoint]:
        for index, chunk in enumerate(self.chunks):
            yield from (chunk[self.skip :] if index == 0 else chunk)

    def __len__(self) -> int:
        return sum(len(chunk) for chunk in self.chunks) - self.skip


@dataclass
class TrajectoryBuffer:
    """The worker's side: poses appended, at most ``limit`` kept, viewed as immutable chunks."""

    limit: int
    _chunks: deque[tuple[TrajectoryPoint, ...]] = field(default_factory=deque)
    _current: list[TrajectoryPoint] = field(default_factory=list)
    _size: int = 0

    def append(self, point: TrajectoryPoint) -> None:
        self._current.append(point)
        self._size += 1
        if len(self._current) == CHUNK:
            self._chunks.append(tuple(self._current))
            self._current = []
        while self._chunks and self._size - len(self._chunks[0]) >= self.limit:
            self._size -= len(self._chunks.popleft())

    def last(self) -> TrajectoryPoint | None:
        if self._current:
            return self._current[-1]
        return self._chunks[-1][-1] if self._chunks else None

    def last_stamp(self) -> float | None:
        if self._current:
            return self._current[-1][0]
        return self._chunks[-1][-1][0] if self._chunks else None

    def clear(self) -> None:
        self._chunks.clear()
        self._current = []
        self._size = 0

    def view(self) -> TrajectoryView:
        chunks = (*self._chunks, tuple(self._current)) if self._current else tuple(self._chunks)
        return TrajectoryView(chunks, max(0, self._size - self.limit))


class StreamCountsModel(BaseModel):
    received: int
    applied: int
    lost: int
    late: int
    duplicate: int
    implausible: int
    zenoh_missed: int = Field(
        0, description="lost by zenoh.ext's count (its publisher's sample numbers), beside ours"
    )


class LatencySummary(BaseModel):
    p50: float | None = None  # ms
    p99: float | None = None
    count: int = 0


class RobotStats(BaseModel):
    """``GET /robots/{id}/stats``: the filter and its telemetry, as of the snapshot."""

    robot_id: str
    algorithm: str
    particles: int
    association: str
    effective_sample_size: float | None
    stamp: float | None
    update_latency_ms: LatencySummary
    real_time_factor: float | None = Field(
        description="telemetry seconds filtered per wall second spent filtering (time the "
        "worker was descheduled or waited for the GIL counts)"
    )
    cpu_real_time_factor: float | None = Field(
        None, description="telemetry seconds filtered per CPU second the filter took"
    )
    messages: dict[str, StreamCountsModel]
    bridged_steps: int
    pending_scans: int
    restarts: int
    joined_mid_run: bool
    restored: bool
    landmarks: int
    observations_refused: int = 0  # over the per-scan or per-robot landmark caps
    smoothed: bool = False  # the algorithm smooths: GET trajectory?kind=smoothed serves it
    robot_state: str | None = None  # from the robot's status: driving, holding, comms_lost …
    link_quality: float | None = None  # the share of commands the robot received lately
    clock_offset: float | None = Field(
        None, description="the robot's clock − its operator's, as the robot estimates it, s"
    )
    clock_uncertainty: float | None = None  # ± s around that estimate
    uplink_delay_p50: float | None = None  # the commands' one-way delay, robot's estimate, s
    uplink_delay_p99: float | None = None
    has_truth: bool = False  # a true path to compare with: GET trajectory?kind=truth
    shard: str | None = None  # the estimator shard serving the robot (None: not sharded)
    took_over_from: str | None = Field(
        None,
        description="the shard that served the robot before this one took it over (that "
        "shard died or left, or this one joined); None: never taken over",
    )
    history_replayed: int = Field(
        0,
        description="telemetry the robot's publishers still held (zenoh.ext's caches) applied "
        "when this shard took the robot over",
    )


@dataclass(frozen=True)
class RobotSnapshot:
    """One robot as the API serves it; never changed once published."""

    robot_id: str
    version: int
    pose: PoseEstimate | None
    landmarks: LandmarkMap | None
    trajectory: TrajectoryView
    stats_fields: Mapping[str, Any]  # RobotStats's, as plain values (``tracks.stats_fields``)
    update_p99_seconds: float | None  # for the metrics
    # the smoother's whole trajectory as of its last refresh (None: the algorithm has none)
    smoothed: tuple[TrajectoryPoint, ...] | None = None
    truth: TrajectoryView | None = None  # a simulated robot's true path (None: none seen)
    particles: tuple[tuple[float, float, float, float], ...] | None = None  # x, y, φ, weight

    @cached_property
    def stats(self) -> RobotStats:
        """Built at the first read, without validation (``model_construct``): every field is
        ours and typed."""
        fields = dict(self.stats_fields)
        fields["messages"] = {
            kind: StreamCountsModel.model_construct(None, **counts)
            for kind, counts in fields["messages"].items()
        }
        return RobotStats.model_construct(**fields)

    @cached_property
    def pose_json(self) -> bytes | None:
        """The estimate's JSON (``"age":null``), encoded once, at the first request for it."""
        return None if self.pose is None else encode(self.pose)

    def served_pose(self, now: float) -> bytes | None:
        """The body of ``GET /robots/{id}/pose`` at wall time ``now`` (None: no estimate yet):
        the one pose-serving path, of the route and of the fast path before it."""
        if self.pose is None or self.pose_json is None:
            return None
        return pose_with_age(self.pose_json, self.pose.wall_time, now)
