"""One robot on the worker's side (``RobotTrack``) and its stats as the API serves them."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pcsa_link.algorithms import SLAM_ALGORITHMS, SLAMFamily
from pcsa_link.live import RobotEstimator
from pcsa_link.slam.fastslam import Association
from pcsa_link.slam.interface import SLAMFilter
from protocols.messages import (
    GroundTruth,
    Landmark,
    LandmarkMap,
    LandmarkScan,
    Observation,
    Odometry,
    PoseEstimate,
    RobotStatus,
    SuspectLandmark,
)
from services.common.shell import MalformedLog
from services.estimator.settings import EstimatorSettings
from services.estimator.snapshot import (
    LatencySummary,
    TrajectoryBuffer,
    TrajectoryPoint,
)

__all__ = [
    "RobotTrack",
    "already_applied",
    "effective_sample_size",
    "gate_summary",
    "landmark_map",
    "stats_fields",
    "within_caps",
]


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
    filter_seconds: float = 0.0  # wall time in the filter (descheduled time included)
    filter_cpu_seconds: float = 0.0  # CPU time the worker thread spent in the filter
    simulated_seconds: float = 0.0
    last_published: float = -math.inf
    restored: bool = False  # resumed from a checkpoint
    took_over_from: str | None = None  # the shard whose checkpoint it resumed from
    history_replayed: int = 0  # messages of its publishers' history applied at takeover
    # per stream (message type), the last number the takeover's history gave: a live copy of
    # one of those, queued meanwhile, is skipped
    replayed_through: dict[str, int] = field(default_factory=dict)
    # samples zenoh.ext's sample-miss detection reported lost, by kind (the library's count,
    # from its publishers' sequence numbers, beside ours from the messages' own)
    zenoh_missed: dict[str, int] = field(default_factory=dict)
    observations_refused: int = 0  # over max_observations or max_landmarks
    smoothed: tuple[TrajectoryPoint, ...] | None = None  # a smoother's, when last refreshed
    smoothed_at: float = -math.inf
    status: RobotStatus | None = None  # the robot's latest, verified as its telemetry is
    truth: TrajectoryBuffer | None = None  # a simulated robot's true path, for the live map
    particles: tuple[tuple[float, float, float, float], ...] | None = None  # x, y, φ, w
    ess: tuple[tuple[int, int], float] | None = None  # ((restarts, updates), N_eff) cached

    def keep_truth(self, truth: GroundTruth, new_buffer: Callable[[], TrajectoryBuffer]) -> None:
        """A simulated robot's true pose, kept every 5 cm for the live map."""
        if self.truth is None:
            self.truth = new_buffer()
        last = self.truth.last()
        if last is None or (last[1] - truth.x) ** 2 + (last[2] - truth.y) ** 2 >= 0.0025:
            self.truth.append((truth.stamp, truth.x, truth.y, truth.heading))


def stats_fields(track: RobotTrack, settings: EstimatorSettings) -> dict[str, Any]:
    """The fields of the robot's ``RobotStats`` as of now, as plain values: the worker takes
    them at every estimate (20 a second per robot), the snapshot builds the model only when
    someone reads it (``RobotSnapshot.stats``)."""
    estimator, pose, status = track.estimator, track.pose, track.status
    return dict(
        robot_id=track.robot_id,
        algorithm=str(settings.algorithm),
        particles=estimator.slam.n_particles,  # 1 for the Gaussian estimators
        association=str(settings.association),
        effective_sample_size=pose.effective_sample_size if pose else None,
        stamp=pose.stamp if pose else None,
        update_latency_ms=track.latency,
        real_time_factor=(
            track.simulated_seconds / track.filter_seconds if track.filter_seconds else None
        ),
        cpu_real_time_factor=(
            track.simulated_seconds / track.filter_cpu_seconds if track.filter_cpu_seconds else None
        ),
        messages={
            kind: {**counts.to_dict(), "zenoh_missed": track.zenoh_missed.get(kind, 0)}
            for kind, counts in (
                ("odom", estimator.odometry.counts),
                ("scan", estimator.scans.counts),
            )
        },
        bridged_steps=estimator.bridged_steps,
        pending_scans=estimator.pending_scans,
        restarts=estimator.restarts,
        joined_mid_run=estimator.joined_mid_run,
        restored=track.restored,
        landmarks=len(track.landmarks.landmarks) if track.landmarks else 0,
        observations_refused=track.observations_refused,
        smoothed=SLAM_ALGORITHMS[settings.algorithm].family is SLAMFamily.SMOOTHER,
        robot_state=None if track.status is None else track.status.state,
        link_quality=None if track.status is None else track.status.link_quality,
        clock_offset=None if status is None else status.clock_offset,
        clock_uncertainty=None if status is None else status.clock_uncertainty,
        uplink_delay_p50=None if status is None else status.uplink_delay_p50,
        uplink_delay_p99=None if status is None else status.uplink_delay_p99,
        has_truth=track.truth is not None,
        shard=settings.shard,
        took_over_from=track.took_over_from,
        history_replayed=track.history_replayed,
    )


def effective_sample_size(track: RobotTrack) -> float:
    """The filter's effective sample size, recomputed only when its weights can have changed
    (a scan applied, a restart): predictions leave the weights as they are."""
    estimator = track.estimator
    key = (estimator.restarts, estimator.updates)
    if track.ess is None or track.ess[0] != key:
        track.ess = (key, estimator.slam.effective_sample_size())
    return track.ess[1]


def landmark_map(robot_id: str, stamp: float, wall: float, slam: SLAMFilter) -> LandmarkMap:
    """The filter's map now, with what its known-landmark gate refused and suspects."""
    landmarks = [
        Landmark(
            id=lm.landmark_id,
            x=float(lm.mean[0]),
            y=float(lm.mean[1]),
            covariance=lm.covariance.tolist(),
        )
        for lm in slam.landmark_estimates()
    ]
    gate = slam.known_gate
    return LandmarkMap(
        robot_id=robot_id,
        stamp=stamp,
        wall_time=wall,
        landmarks=landmarks,
        rejected_observations=0 if gate is None else gate.total_rejected,
        suspect_landmarks=[] if gate is None else [SuspectLandmark(**s) for s in gate.suspects()],
    )


def gate_summary(landmarks: LandmarkMap) -> dict[str, Any]:
    """What the known-landmark gate refused and suspects, for a run's summary."""
    return {
        "rejected_observations": landmarks.rejected_observations,
        "suspect_landmarks": [s.model_dump() for s in landmarks.suspect_landmarks],
    }


def already_applied(estimator: RobotEstimator, message: Odometry | LandmarkScan) -> bool:
    """Whether the filter has had this message (a takeover replays only what it has not)."""
    stream = estimator.odometry if isinstance(message, Odometry) else estimator.scans
    same_session = estimator.session == message.session
    return same_session and stream.last is not None and message.seq <= stream.last


def within_caps(
    track: RobotTrack, scan: LandmarkScan, settings: EstimatorSettings, malformed: MalformedLog
) -> list[Observation]:
    """The scan's observations, or none of them if it has more than ``max_observations``;
    with known association, those of ids new to the filter only while it has fewer than
    ``max_landmarks`` (a flood of made-up ids cannot grow the map without bound; the cap
    holds up to the scans still waiting for the odometry). The rest counted refused."""
    observations = list(scan.observations)
    if len(observations) > settings.max_observations:
        track.observations_refused += len(observations)
        malformed.drop(
            "scan",
            f"{len(observations)} observations in one scan "
            f"(max_observations {settings.max_observations})",
        )
        return []
    if settings.association is not Association.KNOWN:
        return observations
    known = track.estimator.slam.known_slots
    room = settings.max_landmarks - len(known)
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
