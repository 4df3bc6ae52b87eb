"""``pcsa-link estimator``: the SLAM estimator service and its HTTP API (default 127.0.0.1:8000).

Consumes the ground side of the downlink (``pcsa/*/ground/odom`` and ``…/scan``), runs one
filter per robot id seen (FastSLAM 2.0, PCSA, GFA … as configured; ``pcsa_link.live`` tracks
sequence numbers: lost, late and duplicate telemetry is counted and a gap in odometry is
bridged) and serves:

    GET /healthz                      alive (503 if the filter worker has died)
    GET /readyz                       503 until some robot has an estimate
    GET /robots                       the robots seen
    GET /robots/{id}/pose             pose, covariance, stamp and age
    GET /robots/{id}/pose/stream      the poses as server-sent events
    GET /robots/{id}/map              landmarks: id, mean, covariance
    GET /robots/{id}/trajectory       estimated poses over time (?since=, ?max_points=)
    GET /robots/{id}/stats            algorithm, particles, N_eff, update latency, messages
    GET /stats                        service-wide: malformed payloads by kind, queue
    GET /metrics                      Prometheus text format
    GET /openapi.json                 the OpenAPI document

The Zenoh callback only queues the bytes; one worker thread decodes them and runs the
filters, and publishes each new state as an immutable snapshot that HTTP handlers read
without waiting on the filter. Estimates are also published on ``pcsa/{id}/estimate/pose``
and ``…/map``.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import pickle
import queue
import threading
import time
import zlib
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Annotated, Any, ClassVar

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Path, Query, Response
from fastapi.sse import EventSourceResponse
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from pydantic import BaseModel, Field
from pydantic_settings import SettingsConfigDict

from pcsa_link import kernels
from pcsa_link.algorithms import SLAMAlgorithm, make_slam
from pcsa_link.fastslam import Association, FastSLAM
from pcsa_link.io import load_scenario
from pcsa_link.live import RobotEstimator
from pcsa_link.scenario import Scenario
from pcsa_link.seeding import rng_for
from protocols.codec import DecodeError, decode, encode
from protocols.keys import estimate_key, ground_key, parse_side_key
from protocols.messages import Landmark, LandmarkMap, LandmarkScan, Odometry, PoseEstimate
from services.settings import ScenarioName, WritableDirectory, ZenohSettings
from services.shell import MalformedLog, api_app

__all__ = [
    "EstimatorCore",
    "EstimatorService",
    "EstimatorSettings",
    "RobotTrack",
    "create_app",
    "main",
]

log = logging.getLogger("pcsa_link.estimator")
CHECKPOINT = "estimator-state.pkl"
ROBOT_ID = Annotated[str, Path(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class EstimatorSettings(ZenohSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_ESTIMATOR_", extra="forbid")
    section: ClassVar[str] = "estimator"

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    scenario: ScenarioName = "bailey-webmap"
    algorithm: SLAMAlgorithm = SLAMAlgorithm.PCSA
    particles: int = Field(100, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    association: Association = Association.KNOWN
    max_robots: int = Field(16, ge=1)
    trajectory_limit: int = Field(200_000, ge=1, description="poses kept per robot")
    queue_limit: int = Field(50_000, ge=1, description="messages waiting for the filter")
    publish_estimates: bool = True
    publish_rate: float = Field(20.0, gt=0.0, description="estimate poses per wall s per robot")
    state_dir: WritableDirectory | None = Field(
        None, description="checkpoint the filters here and resume from them after a restart"
    )
    checkpoint_every: float = Field(2.0, gt=0.0, description="wall s between checkpoints")

    # what decides the estimates: a replay needs these, a checkpoint must match them
    IDENTITY_FIELDS: ClassVar[tuple[str, ...]] = (
        "scenario",
        "algorithm",
        "particles",
        "seed",
        "association",
    )

    def identity(self) -> dict[str, Any]:
        """The settings that decide the estimates, as plain JSON values."""
        return {
            name: str(value) if isinstance(value, enum.Enum) else value
            for name in self.IDENTITY_FIELDS
            for value in [getattr(self, name)]
        }

    log_level: str = "info"
    access_log: bool = Field(False, description="log every HTTP request")


@dataclass
class RobotTrack:
    """One robot: its filter, its latest snapshot and its bookkeeping."""

    robot_id: str
    estimator: RobotEstimator
    pose: PoseEstimate | None = None
    landmarks: LandmarkMap | None = None
    version: int = 0
    trajectory: deque[tuple[float, float, float, float]] = field(default_factory=deque)
    update_seconds: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    filter_seconds: float = 0.0
    simulated_seconds: float = 0.0
    last_published: float = -math.inf
    restored: bool = False  # resumed from a checkpoint


class EstimatorCore:
    """Decodes telemetry and runs the filters; single-threaded (the service serialises).

    ``clock`` times the filter (update latency, real-time factor); ``wall`` stamps estimates.
    Offline replay drives this same class.
    """

    def __init__(
        self,
        settings: EstimatorSettings,
        *,
        clock: Callable[[], float] = time.perf_counter,
        wall: Callable[[], float] = time.time,
        publish: Callable[[str, bytes], None] | None = None,
    ) -> None:
        self.settings = settings
        self.scenario: Scenario = load_scenario(settings.scenario)
        self.robots: dict[str, RobotTrack] = {}
        self.malformed = MalformedLog(log)
        self.rejected_robots = 0
        self._clock = clock
        self._wall = wall
        self._publish = publish
        self._lock = threading.Lock()  # guards the robots dict's membership
        self._last_checkpoint = clock()
        if settings.state_dir is not None:
            self._restore(settings.state_dir / CHECKPOINT)

    def checkpoint(self, force: bool = False) -> bool:
        """Write every robot's filter to ``state_dir`` (atomically), at most every
        ``checkpoint_every`` seconds unless forced; True when written."""
        directory = self.settings.state_dir
        now = self._clock()
        if directory is None or (
            not force and now - self._last_checkpoint < self.settings.checkpoint_every
        ):
            return False
        self._last_checkpoint = now
        directory.mkdir(parents=True, exist_ok=True)
        state = {"identity": self.settings.identity(),
                 "robots": {rid: t.estimator for rid, t in self.robots.items()}}  # fmt: skip
        partial = directory / (CHECKPOINT + ".partial")
        with partial.open("wb") as handle:
            pickle.dump(state, handle, protocol=pickle.HIGHEST_PROTOCOL)
        partial.replace(directory / CHECKPOINT)
        return True

    def _restore(self, path: FilePath) -> None:
        if not path.exists():
            return
        try:
            with path.open("rb") as handle:
                state = pickle.load(handle)  # our own state directory: trusted
            identity, robots = state["identity"], state["robots"]
        except Exception as error:  # a damaged checkpoint must not stop the service
            log.warning("ignoring the checkpoint %s: %s: %s", path, type(error).__name__, error)
            return
        if identity != self.settings.identity():
            log.warning("ignoring the checkpoint %s: it was made with %s", path, identity)
            return
        for robot_id, estimator in robots.items():
            estimator.reattach(self._make_filter(robot_id, first=estimator.restarts + 1))
            track = RobotTrack(robot_id, estimator, restored=True)
            track.trajectory = deque(maxlen=self.settings.trajectory_limit)
            self.robots[robot_id] = track
            log.info(
                "robot %s resumed from %s at telemetry time %.2f s",
                robot_id, path, estimator.stamp or 0.0,
            )  # fmt: skip

    def _make_filter(self, robot_id: str, first: int = 0) -> Callable[[], FastSLAM]:
        robot_hash = zlib.crc32(robot_id.encode())
        starts = iter(range(first, 1 << 62))

        def make() -> FastSLAM:
            rng = rng_for(self.settings.seed, robot_hash, next(starts))
            return make_slam(
                self.settings.algorithm,
                self.scenario,
                self.settings.particles,
                rng,
                self.settings.association,
            )

        return make

    def track(self, robot_id: str) -> RobotTrack | None:
        track = self.robots.get(robot_id)
        if track is None:
            if len(self.robots) >= self.settings.max_robots:
                self.rejected_robots += 1
                return None
            track = RobotTrack(robot_id, RobotEstimator(self._make_filter(robot_id)))
            track.trajectory = deque(maxlen=self.settings.trajectory_limit)
            with self._lock:
                self.robots[robot_id] = track
            log.info(
                "new robot %s: %s, %d particles",
                robot_id,
                self.settings.algorithm,
                self.settings.particles,
            )
        return track

    def robot_ids(self) -> list[str]:
        with self._lock:
            return sorted(self.robots)

    def process(self, key: str, payload: bytes) -> None:
        """One message from ``pcsa/{id}/ground/{odom,scan}``; malformed ones are counted."""
        parsed = parse_side_key(key)
        if parsed is None or parsed[1] != "ground" or parsed[2] not in ("odom", "scan"):
            return
        robot_id, _, kind = parsed
        message: Odometry | LandmarkScan
        try:
            model: type[Odometry] | type[LandmarkScan] = (
                Odometry if kind == "odom" else LandmarkScan
            )
            message = decode(payload, model)
            if message.robot_id != robot_id:
                raise DecodeError(f"robot_id {message.robot_id!r} on {key}")
        except DecodeError as error:
            self.malformed.drop(kind, str(error))
            return
        track = self.track(robot_id)
        if track is None:
            return
        estimator = track.estimator
        restarts, updates = estimator.restarts, estimator.updates
        start = self._clock()
        if isinstance(message, Odometry):
            estimator.on_odometry(
                message.session,
                message.seq,
                message.stamp,
                message.speed,
                message.steer,
                message.dt,
            )
        else:
            ids = [o.landmark_id for o in message.observations]
            z = np.array([[o.range, o.bearing] for o in message.observations]).reshape(-1, 2)
            estimator.on_scan(message.session, message.seq, message.stamp, ids, z)
        elapsed = self._clock() - start
        track.filter_seconds += elapsed
        if estimator.restarts != restarts:
            log.warning("robot %s restarted (new session): its filter starts again", robot_id)
            track.trajectory.clear()
            track.landmarks = None
        if estimator.stamp is None:
            return  # nothing applied yet: no estimate to serve
        if track.pose is None and estimator.joined_mid_run:
            log.warning(
                "joined robot %s mid-run (first odometry seq %d): the estimate starts at the "
                "scenario's start pose, so it is offset by wherever the robot was",
                robot_id,
                estimator.first_odometry_seq,
            )
        track.simulated_seconds = estimator.stamp
        updated = estimator.updates != updates
        if updated:
            track.update_seconds.append(elapsed)
        self._snapshot(track, map_changed=updated or track.landmarks is None)

    def _snapshot(self, track: RobotTrack, map_changed: bool) -> None:
        estimator = track.estimator
        slam = estimator.slam
        stamp = estimator.stamp if estimator.stamp is not None else 0.0
        estimate = slam.pose_estimate()
        x, y, heading = (float(v) for v in estimate.mean)
        if not all(math.isfinite(v) for v in (x, y, heading)):
            self.malformed.drop("estimate", "the filter produced a non-finite pose; not served")
            return
        wall = self._wall()
        track.pose = PoseEstimate(
            robot_id=track.robot_id,
            stamp=stamp,
            wall_time=wall,
            x=x,
            y=y,
            heading=heading,
            covariance=estimate.covariance.tolist(),
            algorithm=str(self.settings.algorithm),
            n_particles=slam.n_particles,
            effective_sample_size=slam.effective_sample_size(),
        )
        if not track.trajectory or track.trajectory[-1][0] != stamp:
            track.trajectory.append((stamp, x, y, heading))
        if map_changed:
            track.landmarks = LandmarkMap(
                robot_id=track.robot_id,
                stamp=stamp,
                wall_time=wall,
                landmarks=[
                    Landmark(
                        id=lm.landmark_id,
                        x=float(lm.mean[0]),
                        y=float(lm.mean[1]),
                        covariance=lm.covariance.tolist(),
                    )
                    for lm in slam.landmark_estimates()
                ],
            )
        track.version += 1
        if self._publish is not None and self.settings.publish_estimates:
            now = self._clock()
            if now - track.last_published >= 1.0 / self.settings.publish_rate:
                track.last_published = now
                self._publish(estimate_key(track.robot_id, "pose"), encode(track.pose))
                if track.landmarks is not None and map_changed:
                    self._publish(estimate_key(track.robot_id, "map"), encode(track.landmarks))

    def robot_stats(self, track: RobotTrack) -> dict[str, Any]:
        estimator = track.estimator
        latencies = np.array(track.update_seconds) * 1e3
        pose = track.pose
        return {
            "robot_id": track.robot_id,
            "algorithm": str(self.settings.algorithm),
            "particles": self.settings.particles,
            "association": str(self.settings.association),
            "effective_sample_size": pose.effective_sample_size if pose else None,
            "stamp": pose.stamp if pose else None,
            "update_latency_ms": {
                "p50": float(np.percentile(latencies, 50)) if latencies.size else None,
                "p99": float(np.percentile(latencies, 99)) if latencies.size else None,
                "count": int(latencies.size),
            },
            "real_time_factor": (
                track.simulated_seconds / track.filter_seconds if track.filter_seconds else None
            ),
            "messages": {
                "odom": estimator.odometry.counts.to_dict(),
                "scan": estimator.scans.counts.to_dict(),
            },
            "bridged_steps": estimator.bridged_steps,
            "pending_scans": estimator.pending_scans,
            "restarts": estimator.restarts,
            "joined_mid_run": estimator.joined_mid_run,
            "restored": track.restored,
            "landmarks": len(track.landmarks.landmarks) if track.landmarks else 0,
        }


class EstimatorService:
    """The core behind a queue and one worker thread: Zenoh callbacks never wait."""

    def __init__(self, core: EstimatorCore) -> None:
        self.core = core
        self.queue: queue.Queue[tuple[str, bytes] | None] = queue.Queue(core.settings.queue_limit)
        self.overflow = 0
        self.worker_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="estimator", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def submit(self, key: str, payload: bytes) -> None:
        try:
            self.queue.put_nowait((key, payload))
        except queue.Full:
            self.overflow += 1

    def _run(self) -> None:
        try:
            while True:
                item = self.queue.get()
                try:
                    if item is None:
                        return
                    self.core.process(*item)
                    self.core.checkpoint()
                finally:
                    self.queue.task_done()
        except Exception as error:  # the service must say so rather than hang silently
            self.worker_error = f"{type(error).__name__}: {error}"
            log.exception("the filter worker died")

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() or not self._thread.ident

    def wait_idle(self, timeout: float) -> bool:
        """True once every queued message has been processed (for tests and replay)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.queue.unfinished_tasks == 0:
                return True
            time.sleep(0.005)
        return False

    def stop(self) -> None:
        if self._thread.is_alive():
            self.queue.put(None)
            self._thread.join(timeout=10)
        self.core.checkpoint(force=True)


class Trajectory(BaseModel):
    robot_id: str
    columns: tuple[str, str, str, str] = ("stamp", "x", "y", "heading")
    poses: list[tuple[float, float, float, float]]


class _Collector(Collector):
    def __init__(self, service: EstimatorService) -> None:
        self.service = service

    def collect(self) -> Iterator[Metric]:
        core = self.service.core
        messages = CounterMetricFamily(
            "pcsa_estimator_messages",
            "Telemetry messages by robot, kind and outcome",
            labels=["robot", "kind", "outcome"],
        )
        ess = GaugeMetricFamily(
            "pcsa_estimator_effective_sample_size", "N_eff of the latest estimate", labels=["robot"]
        )
        age = GaugeMetricFamily(
            "pcsa_estimator_estimate_stamp_seconds",
            "Telemetry time of the estimate",
            labels=["robot"],
        )
        update = GaugeMetricFamily(
            "pcsa_estimator_update_latency_p99_seconds",
            "p99 of filter update time",
            labels=["robot"],
        )
        for robot_id in core.robot_ids():
            track = core.robots[robot_id]
            estimator = track.estimator
            for kind, counts in (
                ("odom", estimator.odometry.counts),
                ("scan", estimator.scans.counts),
            ):
                for outcome, value in counts.to_dict().items():
                    messages.add_metric([robot_id, kind, outcome], value)
            if track.pose is not None:
                ess.add_metric([robot_id], track.pose.effective_sample_size)
                age.add_metric([robot_id], track.pose.stamp)
            if track.update_seconds:
                update.add_metric([robot_id], float(np.percentile(track.update_seconds, 99)))
        malformed = CounterMetricFamily(
            "pcsa_estimator_malformed", "Payloads dropped as malformed", labels=["kind"]
        )
        for kind, count in sorted(core.malformed.counts.items()):
            malformed.add_metric([kind], count)
        depth = GaugeMetricFamily("pcsa_estimator_queue_depth", "Messages waiting for the filter")
        depth.add_metric([], self.service.queue.qsize())
        overflow = CounterMetricFamily(
            "pcsa_estimator_queue_overflow", "Messages dropped because the queue was full"
        )
        overflow.add_metric([], self.service.overflow)
        yield from (messages, ess, age, update, malformed, depth, overflow)


def create_app(settings: EstimatorSettings, service: EstimatorService | None = None) -> FastAPI:
    """The HTTP API over ``service`` (a fresh, unstarted one when none is given)."""
    if service is None:
        service = EstimatorService(EstimatorCore(settings))
    core = service.core
    app = api_app(
        title="pcsa-link estimator",
        description="Pose and landmark map of each robot, estimated by "
        f"{settings.algorithm} with {settings.particles} particles.",
    )
    app.state.service = service
    registry = CollectorRegistry()
    registry.register(_Collector(service))

    def track_of(robot_id: str) -> RobotTrack:
        track = core.robots.get(robot_id)
        if track is None or track.pose is None:
            raise HTTPException(
                404,
                f"no estimate for robot {robot_id!r} (seen: "
                f"{', '.join(core.robot_ids()) or 'none'})",
            )
        return track

    @app.get("/healthz")
    def healthz(response: Response) -> dict[str, Any]:
        if not service.alive:
            response.status_code = 503
            return {"status": "worker stopped", "error": service.worker_error}
        return {"status": "ok"}

    @app.get("/readyz")
    def readyz(response: Response) -> dict[str, Any]:
        ready = [r for r in core.robot_ids() if core.robots[r].pose is not None]
        if not ready:
            response.status_code = 503
            return {"status": "waiting for telemetry", "robots": []}
        return {"status": "ready", "robots": ready}

    @app.get("/robots")
    def robots() -> list[dict[str, Any]]:
        result = []
        for robot_id in core.robot_ids():
            pose = core.robots[robot_id].pose
            result.append({"robot_id": robot_id, "stamp": pose.stamp if pose else None})
        return result

    def with_age(current: PoseEstimate) -> PoseEstimate:
        """The estimate with ``age``: wall seconds since it was made, as served now."""
        return current.model_copy(update={"age": max(0.0, time.time() - current.wall_time)})

    @app.get("/robots/{robot_id}/pose")
    def pose(robot_id: ROBOT_ID) -> PoseEstimate:
        current = track_of(robot_id).pose
        assert current is not None
        return with_age(current)

    def require_robot(robot_id: str) -> None:
        track_of(robot_id)  # before the stream starts, so an unknown robot gets its 404

    @app.get(
        "/robots/{robot_id}/pose/stream",
        response_class=EventSourceResponse,
        dependencies=[Depends(require_robot)],
    )
    async def pose_stream(
        robot_id: ROBOT_ID,
        max_events: Annotated[int | None, Query(ge=1, description="stop after this many")] = None,
    ) -> AsyncIterator[PoseEstimate]:
        track = track_of(robot_id)
        seen, sent = -1, 0
        while max_events is None or sent < max_events:
            if track.version != seen and track.pose is not None:
                seen = track.version
                sent += 1
                yield with_age(track.pose)
            await asyncio.sleep(0.05)

    @app.get("/robots/{robot_id}/map")
    def landmark_map(robot_id: ROBOT_ID) -> LandmarkMap:
        track = track_of(robot_id)
        if track.landmarks is None:
            assert track.pose is not None
            return LandmarkMap(
                robot_id=robot_id,
                stamp=track.pose.stamp,
                wall_time=track.pose.wall_time,
                landmarks=[],
            )
        return track.landmarks

    @app.get("/robots/{robot_id}/trajectory")
    def trajectory(
        robot_id: ROBOT_ID,
        since: Annotated[float, Query(ge=0.0, description="telemetry time, s")] = 0.0,
        max_points: Annotated[int, Query(ge=1, le=1_000_000)] = 10_000,
    ) -> Trajectory:
        poses = [p for p in list(track_of(robot_id).trajectory) if p[0] >= since]
        if len(poses) > max_points:  # evenly thinned, keeping the last
            step = math.ceil(len(poses) / max_points)
            poses = poses[::-1][::step][::-1]
        return Trajectory(robot_id=robot_id, poses=poses)

    @app.get("/robots/{robot_id}/stats")
    def robot_stats(robot_id: ROBOT_ID) -> dict[str, Any]:
        return core.robot_stats(track_of(robot_id))

    @app.get("/stats")
    def stats() -> dict[str, Any]:
        return {
            "robots": core.robot_ids(),
            "malformed": dict(core.malformed.counts),
            "rejected_robots": core.rejected_robots,
            "queue_depth": service.queue.qsize(),
            "queue_overflow": service.overflow,
        }

    @app.get("/config")
    def config() -> dict[str, Any]:
        """What a replay needs to reproduce this estimator's results."""
        return settings.identity()

    @app.get("/metrics")
    def metrics() -> Response:
        return Response(generate_latest(registry), media_type="text/plain; version=0.0.4")

    return app


def main(settings: EstimatorSettings) -> int:
    from services.shell import Publishers, serve_http, stop_event

    stop_event()  # uvicorn stops on the signal; these handlers keep the process for cleanup
    started = time.monotonic()
    kernels.compile_all()  # seconds on a first start, then loaded from numba's disk cache
    log.info("estimator: filter kernels ready in %.1f s", time.monotonic() - started)
    with settings.open_session() as session:
        publishers = Publishers(session)
        service = EstimatorService(EstimatorCore(settings, publish=publishers.put))
        service.start()
        # one subscriber for both kinds keeps the order in which they arrive (a recorder
        # subscribed to pcsa/** sees the same order, so a replay reproduces the estimates)
        subscribers: list[Any] = [
            session.declare_subscriber(
                ground_key("*", "*"),
                lambda s: service.submit(str(s.key_expr), s.payload.to_bytes()),
            )
        ]
        log.info(
            "estimator: %s, %d particles, %s association; API on http://%s:%d",
            settings.algorithm,
            settings.particles,
            settings.association,
            settings.host,
            settings.port,
        )
        try:
            serve_http(
                create_app(settings, service),
                settings.host,
                settings.port,
                settings.log_level,
                settings.access_log,
            )  # returns on SIGINT / SIGTERM
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            service.stop()
            log.info("estimator: stopped")
    return 0
