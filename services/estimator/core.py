"""The decode-and-filter loop: telemetry in, one filter per robot, snapshots out.

``EstimatorCore.process(key, payload)`` decodes one message from ``pcsa/{id}/ground/{odom,
scan}`` (malformed ones are counted and dropped), feeds the robot's ``RobotEstimator``
(``pcsa_link.live``: sequence numbers, gaps, sessions) and publishes the robot's new
``RobotSnapshot``. Single-threaded: the live service runs it on one worker thread, replay and
``bench record`` call it directly. ``clock`` times the filter (latency, real-time factor),
``wall`` stamps the estimates.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from pcsa_link.algorithms import SLAM_ALGORITHMS, SLAMFamily, make_slam
from pcsa_link.fastslam import Association
from pcsa_link.io import load_scenario
from pcsa_link.live import RobotEstimator
from pcsa_link.scenario import Scenario
from pcsa_link.seeding import rng_for
from pcsa_link.slam_api import SLAMFilter
from protocols.codec import DecodeError, decode, encode
from protocols.keys import estimate_key, parse_side_key, robot_id_of, truth_key
from protocols.messages import (
    GroundTruth,
    Landmark,
    LandmarkMap,
    LandmarkScan,
    Observation,
    Odometry,
    PoseEstimate,
    RobotStatus,
)
from services.estimator.checkpoint import read_checkpoint, write_checkpoint
from services.estimator.settings import EstimatorSettings
from services.estimator.snapshot import (
    LatencySummary,
    RobotSnapshot,
    RobotStats,
    StreamCountsModel,
    TrajectoryBuffer,
    TrajectoryPoint,
)
from services.security import Rejected, Verifier, robot_identity
from services.shell import MalformedLog

__all__ = ["EstimatorCore", "RobotTrack"]

log = logging.getLogger("pcsa_link.estimator")


@dataclass
class RobotTrack:
    """One robot on the worker's side: its filter and bookkeeping (never read by a handler)."""

    robot_id: str
    estimator: RobotEstimator
    trajectory: TrajectoryBuffer
    pose: PoseEstimate | None = None
    landmarks: LandmarkMap | None = None
    version: int = 0
    update_seconds: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    latency: LatencySummary = field(default_factory=LatencySummary)
    filter_seconds: float = 0.0
    simulated_seconds: float = 0.0
    last_published: float = -math.inf
    restored: bool = False  # resumed from a checkpoint
    observations_refused: int = 0  # over max_observations or max_landmarks
    smoothed: tuple[TrajectoryPoint, ...] | None = None  # a smoother's, when last refreshed
    smoothed_at: float = -math.inf
    status: RobotStatus | None = None  # the robot's latest, verified as its telemetry is
    truth: TrajectoryBuffer | None = None  # a simulated robot's true path, for the live map
    particles: tuple[tuple[float, float, float, float], ...] | None = None  # x, y, φ, w


class EstimatorCore:
    """Decodes telemetry and runs the filters; one thread at a time (the service's worker)."""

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
        self.snapshots: Mapping[str, RobotSnapshot] = MappingProxyType({})
        self._clock = clock
        self._wall = wall
        self._publish = publish
        # signed telemetry: each robot's own key (None: --insecure, or replay of a recording)
        self.robot_keys = None if settings.keys is None else Verifier.load(settings.keys, "robot-")
        self.unauthenticated: dict[str, int] = {}  # telemetry refused, by cause
        self._last_checkpoint = clock()
        if settings.state_dir is not None:
            for robot_id, estimator in read_checkpoint(
                settings.state_dir, settings.identity()
            ).items():
                estimator.reattach(self._make_filter(robot_id, first=estimator.restarts + 1))
                self._add(RobotTrack(robot_id, estimator, self._buffer(), restored=True))
                log.info(
                    "robot %s resumed at telemetry time %.2f s", robot_id, estimator.stamp or 0.0
                )

    # -- robots -----------------------------------------------------------------------------
    def _buffer(self) -> TrajectoryBuffer:
        return TrajectoryBuffer(self.settings.trajectory_limit)

    def _make_filter(self, robot_id: str, first: int = 0) -> Callable[[], SLAMFilter]:
        robot_hash = zlib.crc32(robot_id.encode())
        starts = iter(range(first, 1 << 62))
        s = self.settings

        def make() -> SLAMFilter:
            rng = rng_for(s.seed, robot_hash, next(starts))
            return make_slam(
                s.algorithm, self.scenario, s.particles, rng, s.association, s.max_landmarks
            )

        return make

    def _add(self, track: RobotTrack) -> None:
        self.robots[track.robot_id] = track
        self._publish_snapshot(track)

    def track(self, robot_id: str) -> RobotTrack | None:
        track = self.robots.get(robot_id)
        if track is None:
            if len(self.robots) >= self.settings.max_robots:
                self.rejected_robots += 1
                return None
            track = RobotTrack(
                robot_id, RobotEstimator(self._make_filter(robot_id)), self._buffer()
            )
            self._add(track)
            log.info(
                "new robot %s: %s, %d particles",
                robot_id,
                self.settings.algorithm,
                self.settings.particles,
            )
        return track

    def robot_ids(self) -> list[str]:
        return sorted(self.snapshots)

    # -- the loop ---------------------------------------------------------------------------
    def process(self, key: str, payload: bytes) -> None:
        """One message from ``pcsa/{id}/ground/{odom,scan}``; malformed ones are counted."""
        parsed = parse_side_key(key)
        truth_of = robot_id_of(key) if parsed is None else None
        if truth_of is not None and key == truth_key(truth_of):
            self._truth(truth_of, payload)
            return
        if parsed is None or parsed[1] != "ground" or parsed[2] not in ("odom", "scan", "status"):
            return
        robot_id, _, kind = parsed
        if self.robot_keys is not None:
            try:
                key_id, payload = self.robot_keys.open(payload)
                if key_id != robot_identity(robot_id):
                    raise Rejected("wrong_key", f"{key_id!r} signed telemetry of {robot_id!r}")
            except Rejected as rejected:
                self.unauthenticated[rejected.cause] = (
                    self.unauthenticated.get(rejected.cause, 0) + 1
                )
                self.malformed.drop(f"{kind} ({rejected.cause})", str(rejected))
                return
        message: Odometry | LandmarkScan | RobotStatus
        try:
            if kind == "odom":
                message = decode(payload, Odometry)
            elif kind == "scan":
                message = decode(payload, LandmarkScan)
            else:
                message = decode(payload, RobotStatus)
            if message.robot_id != robot_id:
                raise DecodeError(f"robot_id {message.robot_id!r} on {key}")
        except DecodeError as error:
            self.malformed.drop(kind, str(error))
            return
        if isinstance(message, RobotStatus):  # what the robot says of itself, for the page
            known = self.robots.get(robot_id)
            if known is not None:
                known.status = message
                self._publish_snapshot(known)
            return
        track = self.track(robot_id)
        if track is not None:
            self._apply(track, message)

    def _truth(self, robot_id: str, payload: bytes) -> None:
        """A simulated robot's true pose (unsigned: the simulator's, not the robot's word),
        kept every 5 cm for the live map; never given to the filter."""
        track = self.robots.get(robot_id)
        if track is None:
            return
        try:
            truth = decode(payload, GroundTruth)
        except DecodeError as error:
            self.malformed.drop("truth", str(error))
            return
        if track.truth is None:
            track.truth = self._buffer()
        last = track.truth.last()
        if last is None or (last[1] - truth.x) ** 2 + (last[2] - truth.y) ** 2 >= 0.0025:
            track.truth.append((truth.stamp, truth.x, truth.y, truth.heading))

    def _apply(self, track: RobotTrack, message: Odometry | LandmarkScan) -> None:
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
            observations = self._within_caps(track, message)
            ids = [o.landmark_id for o in observations]
            z = np.array([[o.range, o.bearing] for o in observations]).reshape(-1, 2)
            estimator.on_scan(message.session, message.seq, message.stamp, ids, z)
        elapsed = self._clock() - start
        track.filter_seconds += elapsed
        if estimator.restarts != restarts:
            log.warning("robot %s restarted (new session): its filter starts again", track.robot_id)
            track.trajectory.clear()
            track.landmarks = None
            track.particles = None
            track.smoothed, track.smoothed_at = None, -math.inf
        if estimator.stamp is None:
            return  # nothing applied yet: no estimate to serve
        if track.pose is None and estimator.joined_mid_run:
            log.warning(
                "joined robot %s mid-run (first odometry seq %d): the estimate starts at the "
                "scenario's start pose, so it is offset by wherever the robot was",
                track.robot_id,
                estimator.first_odometry_seq,
            )
        track.simulated_seconds = estimator.stamp
        updated = estimator.updates != updates
        if updated:
            track.update_seconds.append(elapsed)
            latencies = np.array(track.update_seconds) * 1e3
            p50, p99 = np.percentile(latencies, [50, 99])
            track.latency = LatencySummary(p50=float(p50), p99=float(p99), count=latencies.size)
        self._estimate(track, map_changed=updated or track.landmarks is None)

    def _within_caps(self, track: RobotTrack, scan: LandmarkScan) -> list[Observation]:
        """The scan's observations, or none of them if it has more than ``max_observations``;
        with known association, those of ids new to the filter only while it has fewer than
        ``max_landmarks`` (a flood of made-up ids cannot grow the map without bound; the cap
        holds up to the scans still waiting for the odometry). The rest counted refused."""
        observations = list(scan.observations)
        if len(observations) > self.settings.max_observations:
            track.observations_refused += len(observations)
            self.malformed.drop(
                "scan",
                f"{len(observations)} observations in one scan "
                f"(max_observations {self.settings.max_observations})",
            )
            return []
        if self.settings.association is not Association.KNOWN:
            return observations
        known = track.estimator.slam.known_slots
        room = self.settings.max_landmarks - len(known)
        kept: list[Observation] = []
        new: set[int] = set()
        for observation in observations:
            landmark_id = observation.landmark_id
            if landmark_id is not None and landmark_id not in known and landmark_id not in new:
                if len(new) >= room:
                    track.observations_refused += 1
                    continue
                new.add(landmark_id)
            kept.append(observation)
        return kept

    def _estimate(self, track: RobotTrack, map_changed: bool) -> None:
        """The filter's estimate as messages, then the robot's new snapshot."""
        slam = track.estimator.slam
        stamp = track.estimator.stamp or 0.0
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
        if track.trajectory.last_stamp() != stamp:
            track.trajectory.append((stamp, x, y, heading))
        if map_changed:
            landmarks = [
                Landmark(
                    id=lm.landmark_id,
                    x=float(lm.mean[0]),
                    y=float(lm.mean[1]),
                    covariance=lm.covariance.tolist(),
                )
                for lm in slam.landmark_estimates()
            ]
            track.landmarks = LandmarkMap(
                robot_id=track.robot_id, stamp=stamp, wall_time=wall, landmarks=landmarks
            )
            self._refresh_smoothed(track)
            particles = slam.particles()
            if particles is not None:
                poses, weights = particles
                track.particles = tuple(
                    (float(p[0]), float(p[1]), float(p[2]), float(w))
                    for p, w in zip(poses, weights, strict=True)
                )
        track.version += 1
        self._publish_snapshot(track)
        if self._publish is not None and self.settings.publish_estimates:
            now = self._clock()
            if now - track.last_published >= 1.0 / self.settings.publish_rate:
                track.last_published = now
                self._publish(estimate_key(track.robot_id, "pose"), encode(track.pose))
                if track.landmarks is not None and map_changed:
                    self._publish(estimate_key(track.robot_id, "map"), encode(track.landmarks))

    def _refresh_smoothed(self, track: RobotTrack) -> None:
        """A smoother's whole trajectory, at most every ``smoothed_every`` wall seconds (it
        costs a full solution), stamped on the telemetry's clock."""
        now = self._clock()
        if now - track.smoothed_at < self.settings.smoothed_every:
            return
        estimator = track.estimator
        trajectory = estimator.slam.smoothed_trajectory()
        if trajectory is None or estimator.start_stamp is None:
            return
        track.smoothed_at = now
        start = estimator.start_stamp
        track.smoothed = tuple(
            (start + float(t), float(x), float(y), float(h))
            for t, (x, y, h) in zip(trajectory.times, trajectory.poses, strict=True)
        )

    def _publish_snapshot(self, track: RobotTrack) -> None:
        snapshot = RobotSnapshot(
            robot_id=track.robot_id,
            version=track.version,
            pose=track.pose,
            landmarks=track.landmarks,
            trajectory=track.trajectory.view(),
            stats=self.robot_stats(track),
            update_p99_seconds=None if track.latency.p99 is None else track.latency.p99 / 1e3,
            smoothed=track.smoothed,
            truth=None if track.truth is None else track.truth.view(),
            particles=track.particles,
        )
        self.snapshots = MappingProxyType({**self.snapshots, track.robot_id: snapshot})

    def robot_stats(self, track: RobotTrack) -> RobotStats:
        estimator, pose = track.estimator, track.pose
        return RobotStats(
            robot_id=track.robot_id,
            algorithm=str(self.settings.algorithm),
            particles=estimator.slam.n_particles,  # 1 for the Gaussian estimators
            association=str(self.settings.association),
            effective_sample_size=pose.effective_sample_size if pose else None,
            stamp=pose.stamp if pose else None,
            update_latency_ms=track.latency,
            real_time_factor=(
                track.simulated_seconds / track.filter_seconds if track.filter_seconds else None
            ),
            messages={
                "odom": StreamCountsModel(**estimator.odometry.counts.to_dict()),
                "scan": StreamCountsModel(**estimator.scans.counts.to_dict()),
            },
            bridged_steps=estimator.bridged_steps,
            pending_scans=estimator.pending_scans,
            restarts=estimator.restarts,
            joined_mid_run=estimator.joined_mid_run,
            restored=track.restored,
            landmarks=len(track.landmarks.landmarks) if track.landmarks else 0,
            observations_refused=track.observations_refused,
            smoothed=SLAM_ALGORITHMS[self.settings.algorithm].family is SLAMFamily.SMOOTHER,
            robot_state=None if track.status is None else track.status.state,
            link_quality=None if track.status is None else track.status.link_quality,
            has_truth=track.truth is not None,
        )

    # -- checkpoints ------------------------------------------------------------------------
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
        estimators = {rid: t.estimator for rid, t in self.robots.items()}
        write_checkpoint(directory, self.settings.identity(), estimators)
        return True
