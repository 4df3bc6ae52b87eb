"""The decode-and-filter loop: telemetry in, one filter per robot, snapshots out.

``EstimatorCore.process(key, payload)`` decodes one message of a robot's telemetry
(``protocols.keys.DOWNLINK_KINDS``) as the link delivered it to the ground network (malformed
and unauthenticated ones are counted and dropped), feeds the robot's ``RobotEstimator``
(``pcsa_link.live``: sequence numbers, gaps, sessions) and publishes its new ``RobotSnapshot``.
Single-threaded: the live service runs it on one worker thread, replay and ``bench record``
call it directly. ``clock`` times the filter (latency, pace), ``wall`` stamps the estimates.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections.abc import Callable, Iterable, Mapping
from types import MappingProxyType

import numpy as np

from pcsa_link.algorithms import estimator_models, make_slam
from pcsa_link.io import load_profile, load_scenario
from pcsa_link.live import RobotEstimator
from pcsa_link.seeding import rng_for
from pcsa_link.slam.interface import SLAMFilter
from pcsa_link.world.scenario import Scenario
from protocols.codec import DecodeError, decode, encode
from protocols.keys import (
    DOWNLINK_KINDS,
    estimate_key,
    parse_robot_key,
    robot_id_of,
    robot_key,
    truth_key,
)
from protocols.messages import (
    GroundTruth,
    LandmarkScan,
    Odometry,
    PoseEstimate,
    RobotStatus,
    TelemetryFrame,
)
from services.common.settings import Protocol
from services.common.shell import MalformedLog
from services.estimator.checkpoint import checkpointed_robots, read_checkpoint, write_checkpoint
from services.estimator.settings import EstimatorSettings
from services.estimator.snapshot import LatencySummary, RobotSnapshot, TrajectoryBuffer
from services.estimator.tracks import (
    RobotTrack,
    already_applied,
    effective_sample_size,
    landmark_map,
    stats_fields,
    within_caps,
)
from services.estimator.trust import TelemetryTrust
from services.security.sessions import SessionKeys, load_opener
from services.security.signing import Verifier

__all__ = ["EstimatorCore", "RobotTrack"]

log = logging.getLogger("pcsa_link.estimator")
_MODELS: dict[str, type[Odometry | LandmarkScan | RobotStatus | TelemetryFrame]] = {
    "odom": Odometry, "scan": LandmarkScan, "status": RobotStatus, "frame": TelemetryFrame,
}  # fmt: skip
Telemetry = Odometry | LandmarkScan | RobotStatus  # what the filter and the page take


class EstimatorCore:
    """Decodes telemetry and runs the filters; one thread at a time (the service's worker)."""

    def __init__(
        self,
        settings: EstimatorSettings,
        *,
        clock: Callable[[], float] = time.perf_counter,
        cpu_clock: Callable[[], float] = time.thread_time,
        wall: Callable[[], float] = time.time,
        publish: Callable[[str, bytes], None] | None = None,
    ) -> None:
        self.settings = settings
        self.scenario: Scenario = load_scenario(settings.scenario)
        profile = settings.robot_profile  # a real robot's models replace the scenario's
        self.profile = None if profile is None else load_profile(profile)
        self._diff_drive = self.profile is not None and self.profile.takes_turn_rate
        self.robots: dict[str, RobotTrack] = {}
        self.malformed = MalformedLog(log)
        self.rejected_robots = 0
        self.snapshots: Mapping[str, RobotSnapshot] = MappingProxyType({})
        self._clock = clock
        self._cpu_clock = cpu_clock  # the worker thread's CPU time: what the filter costs
        self._wall = wall
        self._publish = publish
        # signed telemetry: each robot's own key (None: --insecure, or replay of a recording)
        self.trust = (
            None  # ROS 2 mode: ROS payloads carry no signature (docs/security.md)
            if settings.keys is None or settings.protocol is Protocol.ROS2
            else TelemetryTrust(
                SessionKeys(Verifier.load(settings.keys, "robot-"), load_opener(settings.keys)),
                self.malformed,
            )
        )
        # telemetry refused, by cause
        self.unauthenticated = {} if self.trust is None else self.trust.refused
        self._last_checkpoint = clock()
        self.on_checkpoint: Callable[[str, bytes], None] | None = None  # each one written
        # not sharded: every robot of the state directory resumes now; a shard resumes a
        # robot when it starts serving it (``track``)
        if settings.state_dir is not None and settings.shard is None:
            for robot_id in checkpointed_robots(settings.state_dir)[: settings.max_robots]:
                self.track(robot_id, new=False)

    # -- robots -----------------------------------------------------------------------------
    def _buffer(self) -> TrajectoryBuffer:
        return TrajectoryBuffer(self.settings.trajectory_limit)

    def _make_filter(self, robot_id: str, first: int = 0) -> Callable[[], SLAMFilter]:
        robot_hash = zlib.crc32(robot_id.encode())
        starts = iter(range(first, 1 << 62))
        s = self.settings

        # a diff-drive profile: odometry without a turn rate is dropped as malformed
        scenario = estimator_models(self.scenario, self.profile, robot_id, turn_rates=True)

        def make() -> SLAMFilter:
            rng = rng_for(s.seed, robot_hash, next(starts))
            return make_slam(
                s.algorithm, scenario, s.particles, rng, s.association, s.max_landmarks
            )

        return make

    def _add(self, track: RobotTrack) -> None:
        self.robots[track.robot_id] = track
        self._publish_snapshot(track)

    def track(self, robot_id: str, new: bool = True) -> RobotTrack | None:
        """The robot's track: resumed from its checkpoint if it has one, else (``new``) a
        fresh filter; None past ``max_robots``, or with neither."""
        track = self.robots.get(robot_id)
        if track is not None:
            return track
        if len(self.robots) >= self.settings.max_robots:
            self.rejected_robots += 1
            return None
        s = self.settings
        saved = (
            None if s.state_dir is None else read_checkpoint(s.state_dir, s.identity(), robot_id)
        )
        if saved is not None:
            estimator = saved.estimator
            estimator.reattach(self._make_filter(robot_id, first=estimator.restarts + 1))
            track = RobotTrack(robot_id, estimator, self._buffer(), restored=True)
            if saved.shard is not None and saved.shard != s.shard:
                track.took_over_from = saved.shard  # unless the service knows better
            log.info(
                "robot %s resumed at telemetry time %.2f s from the checkpoint of %s",
                robot_id,
                estimator.stamp or 0.0,
                saved.shard or "this estimator",
            )
        elif new:
            track = RobotTrack(
                robot_id, RobotEstimator(self._make_filter(robot_id)), self._buffer()
            )
            log.info("new robot %s: %s, %d particles", robot_id, s.algorithm, s.particles)
        else:
            return None
        self._add(track)
        return track

    def release(self, robot_id: str) -> None:
        """Stop serving ``robot_id`` (another shard now owns it): its checkpoint written for
        the new owner, its track and snapshot dropped."""
        track = self.robots.pop(robot_id, None)
        if track is None:
            return
        if self.settings.state_dir is not None:
            self._write(robot_id, track)
        self.snapshots = MappingProxyType(
            {rid: snap for rid, snap in self.snapshots.items() if rid != robot_id}
        )
        log.info("robot %s handed over: another shard serves it now", robot_id)

    def replay(
        self,
        robot_id: str,
        history: Iterable[tuple[str, bytes]],
        taken_from: str | None = None,
    ) -> int:
        """Take ``robot_id`` over (from shard ``taken_from``): its track resumed from its
        checkpoint, then what its publishers still hold (``history``: their caches, each
        oldest first; the keys' handshakes read first) that the filter has not had, in
        telemetry-time order (a live filter's order on a link that keeps order); the number
        applied. Live copies of these that arrive meanwhile are skipped, not counted."""
        track = self.track(robot_id)
        if track is None:
            return 0
        if taken_from is not None:
            track.took_over_from = taken_from
        mine = [(key, payload) for key, payload in history if robot_id_of(key) == robot_id]
        mine.sort(key=lambda message: not message[0].endswith("/key"))  # its keys first
        parts = [part for key, payload in mine for _, part in self._parts(key, payload)]
        parts.sort(key=lambda part: part.stamp)  # stable: a period's odometry before its scan
        before = track.history_replayed
        for part in parts:
            self._take(robot_id, part, replay=True)
        applied = track.history_replayed - before
        log.info("robot %s: %d messages of its publishers' history applied", robot_id, applied)
        if track.pose is None and track.estimator.stamp is not None:
            self._estimate(track, map_changed=True)  # the checkpoint's, until the next message
        else:
            self._publish_snapshot(track)
        return applied

    def robot_ids(self) -> list[str]:
        return sorted(self.snapshots)

    # -- the loop ---------------------------------------------------------------------------
    def process(self, key: str, payload: bytes) -> None:
        """One message from ``pcsa/{id}/robot/{odom,scan,status,key,frame}`` (a key: a
        robot's session key handshake, ``trust.py``; a frame: a batched period's telemetry)
        or ``pcsa/{id}/truth/pose``; malformed and unauthenticated ones are counted."""
        truth_of = robot_id_of(key) if parse_robot_key(key) is None else None
        if truth_of is not None and key == truth_key(truth_of):
            self._truth(truth_of, payload)
            return
        for robot_id, part in self._parts(key, payload):
            self._take(robot_id, part)

    def _parts(self, key: str, payload: bytes) -> list[tuple[str, Telemetry]]:
        """The telemetry a message carries once authenticated and decoded, as (robot id,
        message): a frame's parts, or the message (none if refused, or a key's handshake;
        with it, the messages held back for that key)."""
        parsed = parse_robot_key(key)
        if parsed is None or parsed[1] not in DOWNLINK_KINDS:
            return []
        robot_id, kind = parsed
        if self.trust is None:  # unsigned or signed, read as it is (a replay, --insecure)
            return [] if kind == "key" else self._decoded(robot_id, kind, payload)
        return [
            part
            for trusted_kind, message in self.trust.admit(robot_id, kind, payload)
            for part in self._decoded(robot_id, trusted_kind, message)
        ]

    def _decoded(self, robot_id: str, kind: str, payload: bytes) -> list[tuple[str, Telemetry]]:
        """One message by its kind; a frame (``TelemetryFrame``) as each of its parts."""
        key = robot_key(robot_id, kind)
        try:
            message = decode(payload, _MODELS[kind])
            if message.robot_id != robot_id:
                raise DecodeError(f"robot_id {message.robot_id!r} on {key}")
            parts = message.parts() if isinstance(message, TelemetryFrame) else [(kind, message)]
            odometry = parts[0][1]
            if isinstance(odometry, Odometry) and self._diff_drive and odometry.turn_rate is None:
                raise DecodeError("a differential-drive robot's odometry needs turn_rate")
        except DecodeError as error:
            self.malformed.drop(kind, str(error))
            return []
        return [(robot_id, part) for _, part in parts]

    def _take(self, robot_id: str, message: Telemetry, replay: bool = False) -> None:
        if isinstance(message, RobotStatus):  # what the robot says of itself, for the page
            known = self.robots.get(robot_id)
            if known is not None:
                known.status = message
                self._publish_snapshot(known)
            return
        track = self.track(robot_id)
        if track is None:
            return
        seen, stream = already_applied(track.estimator, message), type(message).__name__
        through = track.replayed_through.get(stream, -1)
        if replay:
            track.replayed_through[stream] = max(through, message.seq)
            if seen:
                return
            track.history_replayed += 1
        elif seen and message.seq <= through:
            return  # a live copy of what the takeover's history gave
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
        track.keep_truth(truth, self._buffer)

    def _apply(self, track: RobotTrack, message: Odometry | LandmarkScan) -> None:
        estimator = track.estimator
        restarts, updates = estimator.restarts, estimator.updates
        start, cpu_start = self._clock(), self._cpu_clock()
        if isinstance(message, Odometry):
            estimator.on_odometry(
                message.session,
                message.seq,
                message.stamp,
                message.speed,
                (message.turn_rate or 0.0) if self._diff_drive else message.steer,
                message.dt,
            )
        else:
            observations = within_caps(track, message, self.settings, self.malformed)
            ids = [o.landmark_id for o in observations]
            z = np.array([[o.range, o.bearing] for o in observations]).reshape(-1, 2)
            estimator.on_scan(message.session, message.seq, message.stamp, ids, z)
        elapsed = self._clock() - start
        track.filter_seconds += elapsed
        track.filter_cpu_seconds += self._cpu_clock() - cpu_start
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
            seconds = track.update_seconds
            latencies = np.fromiter(seconds, float, len(seconds)) * 1e3
            p50, p99 = np.percentile(latencies, [50, 99])
            track.latency = LatencySummary(p50=float(p50), p99=float(p99), count=latencies.size)
        since = None if track.pose is None else estimator.stamp - track.pose.stamp
        # between scans, within estimate_period of the last estimate: the snapshot (and its
        # counts) waits for the next estimate
        if updated or since is None or not 0.0 <= since < self.settings.estimate_period - 1e-9:
            self._estimate(track, map_changed=updated or track.landmarks is None)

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
            effective_sample_size=effective_sample_size(track),
        )
        if track.trajectory.last_stamp() != stamp:
            track.trajectory.append((stamp, x, y, heading))
        if map_changed:
            track.landmarks = landmark_map(track.robot_id, stamp, wall, slam)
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
            stats_fields=stats_fields(track, self.settings),
            update_p99_seconds=None if track.latency.p99 is None else track.latency.p99 / 1e3,
            smoothed=track.smoothed,
            truth=None if track.truth is None else track.truth.view(),
            particles=track.particles,
        )
        self.snapshots = MappingProxyType({**self.snapshots, track.robot_id: snapshot})

    # -- checkpoints ------------------------------------------------------------------------
    def checkpoint(self, force: bool = False) -> bool:
        """Write every robot's filter to ``state_dir`` (atomically), at most every
        ``checkpoint_every`` s unless forced; True if written (none yet spends no period)."""
        directory = self.settings.state_dir
        now = self._clock()
        due = force or now - self._last_checkpoint >= self.settings.checkpoint_every
        if directory is None or not self.robots or not due:
            return False
        self._last_checkpoint = now
        for robot_id, track in list(self.robots.items()):
            self._write(robot_id, track)
        return True

    def _write(self, robot_id: str, track: RobotTrack) -> None:
        assert self.settings.state_dir is not None
        data = write_checkpoint(
            self.settings.state_dir,
            self.settings.identity(),
            robot_id,
            track.estimator,
            self.settings.shard,
        )
        if data is not None and self.on_checkpoint is not None:
            self.on_checkpoint(robot_id, data)  # a shard's: to the others (``exchange``)
