"""Every message on the wire, as frozen pydantic v2 models with a ``schema_version``.

Units: metres, radians, seconds. Two clocks appear in stamps, and each field says which:
``stamp`` on commands is the sender's wall clock (Unix seconds; the robot bounds a command's
age across the two machines' unsynchronised clocks from these stamps and the echoes of its
own, ``pcsa_link.clock``), ``stamp`` on telemetry is the robot's
simulated clock (seconds since the robot started, advancing ``time_scale`` times faster than
the wall clock). ``session`` identifies one run of the sending process (its start time in
nanoseconds), so a restarted sender's sequence numbers starting again at 0 are not mistaken
for duplicates.

Non-finite numbers are refused everywhere (``allow_inf_nan=False``), unknown fields are
refused (``extra="forbid"``) and every bound below is part of the contract.
"""

from __future__ import annotations

import enum
import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from protocols.keys import ROBOT_ID_PATTERN

__all__ = [
    "SCHEMA_VERSION",
    "GroundTruth",
    "Landmark",
    "LandmarkMap",
    "LandmarkScan",
    "LinkStatsMessage",
    "Message",
    "MotionCommand",
    "Observation",
    "Odometry",
    "PoseEstimate",
    "RobotState",
    "RobotStatus",
    "SessionKey",
    "TelemetryFrame",
    "TeleopStatus",
]

SCHEMA_VERSION: Literal[1] = 1

RobotId = Annotated[str, Field(pattern=ROBOT_ID_PATTERN)]  # one robot id type, everywhere
Seq = Annotated[int, Field(ge=0, lt=2**63)]
Session = Annotated[int, Field(ge=0, lt=2**63)]
Count = Annotated[int, Field(ge=0)]
SimStamp = Annotated[float, Field(ge=0.0, description="robot's simulated clock, s")]
WallStamp = Annotated[float, Field(ge=0.0, description="wall clock, Unix seconds")]
Angle = Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, description="rad")]
Coordinate = Annotated[float, Field(ge=-1e6, le=1e6, description="m")]
KeyId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,200}$")]  # a session key's name
Matrix3 = Annotated[
    list[Annotated[list[float], Field(min_length=3, max_length=3)]],
    Field(min_length=3, max_length=3),
]
Matrix2 = Annotated[
    list[Annotated[list[float], Field(min_length=2, max_length=2)]],
    Field(min_length=2, max_length=2),
]


class Message(BaseModel):
    """The base of every message: strict, immutable, versioned."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    schema_version: Literal[1] = SCHEMA_VERSION


class MotionCommand(Message):
    """Teleop → robot (``pcsa/{id}/robot/cmd``, across the uplink from the ground network)."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: WallStamp = Field(description="sender's wall clock when sent, Unix seconds")
    speed: float = Field(ge=-20.0, le=20.0, description="m/s")
    steer: float = Field(ge=-1.5, le=1.5, description="steering angle, rad")
    max_age: float = Field(0.5, gt=0.0, le=10.0, description="older than this: stale, s")
    estop: bool = False
    rearm: bool = Field(False, description="clear a comms-lost or e-stop latch")
    sync_stamp: WallStamp | None = Field(
        None, description="echo: the wall_time of the robot's last status received (its clock)"
    )
    sync_received: WallStamp | None = Field(
        None, description="echo: when the sender received that status (the sender's clock)"
    )


class Odometry(Message):
    """Robot → estimator, at the control rate: the measured (noisy) speed and steering, or for
    a differential-drive robot its speed and turn rate, over the ``dt`` seconds that end at
    ``stamp``."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: SimStamp
    speed: float = Field(ge=-100.0, le=100.0, description="m/s")
    steer: Angle = Field(description="the steering angle (0 for a differential-drive robot)")
    dt: float = Field(gt=0.0, le=10.0, description="control period this measurement covers, s")
    turn_rate: float | None = Field(
        None, ge=-100.0, le=100.0, description="rad/s, a differential-drive robot's"
    )


class Observation(Message):
    """One range-bearing measurement; ``landmark_id`` when the sensor knows it."""

    landmark_id: Annotated[int, Field(ge=0, lt=2**31)] | None = None
    range: float = Field(ge=0.0, le=1e4, description="m")
    bearing: Angle


class LandmarkScan(Message):
    """Robot → estimator, at the sensor rate."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: SimStamp
    observations: list[Observation] = Field(max_length=4096)


class RobotState(enum.StrEnum):
    DRIVING = "driving"  # applying a fresh command
    HOLDING = "holding"  # no valid command within the timeout: braking or stopped
    COMMS_LOST = "comms_lost"  # latched after a longer silence, until a re-arm
    ESTOP = "estop"  # latched by an e-stop command, until a re-arm


class GroundTruth(Message):
    """The simulator's true state (``pcsa/{id}/truth/pose``; never crosses the link)."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: SimStamp
    wall_time: WallStamp = Field(description="true time of this period, whatever the robot's clock")
    x: Coordinate
    y: Coordinate
    heading: Angle
    speed: float = Field(ge=-100.0, le=100.0, description="true speed, m/s")
    steer: Angle
    cmd_seq: Seq | None = Field(None, description="the command in effect")
    cmd_stamp: WallStamp | None = Field(None, description="its sender's stamp")
    cmd_received: WallStamp | None = Field(
        None, description="when the robot accepted it, true time"
    )
    clock_error: float | None = Field(
        None, description="the robot's clock minus the true time (shifted in tests), s"
    )


class SessionKey(Message):
    """Robot → ground, once a second: the key the robot's telemetry is authenticated with
    (HMAC-SHA256), sealed to the estimators' public key with HPKE (RFC 9180), in a message the
    robot signs with its Ed25519 key (``services.security.sessions``). A new one at every start
    and every rotation (``seq``: the rotation, from 0). The same message the other way, on
    ``pcsa/{id}/robot/cmdkey``: the teleop's key for its commands to robot ``robot_id``, sealed
    to that robot and signed by the operator (``session``: the teleop's)."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: WallStamp = Field(description="the robot's wall clock when the key was made")
    key_id: KeyId = Field(description="names it in a MAC1 frame")
    sealed: str = Field(
        max_length=1024, description="the key, HPKE-sealed to the estimators (base64)"
    )


class RobotStatus(Message):
    """Robot → ground, a few times a second: its safety state and what it did with commands."""

    robot_id: RobotId
    session: Session
    seq: Seq
    stamp: SimStamp
    wall_time: WallStamp
    state: RobotState
    last_cmd_seq: Seq | None = None
    commands_received: Count = 0
    commands_applied: Count = 0
    dropped_duplicate: Count = 0
    dropped_out_of_order: Count = 0
    dropped_stale: Count = 0
    dropped_latched: Count = 0
    dropped_implausible: Count = 0  # far sequence jumps and new sessions not confirmed
    dropped_unauthenticated: Count = 0  # unsigned, untrusted key or bad signature (signed runs)
    dropped_unsynced: Count = 0  # before the first echo: the age has no upper bound yet
    commands_undecided: Count = Field(
        0, description="applied on the age estimate: the bounds could not decide (docs/live.md)"
    )
    cmd_stamp: WallStamp | None = Field(
        None, description="echo: the last verified command's stamp (its sender's clock)"
    )
    cmd_received: WallStamp | None = Field(
        None, description="echo: when this robot received that command (its clock)"
    )
    clock_offset: float | None = Field(
        None, description="this robot's clock minus its operator's, estimated, s"
    )
    clock_uncertainty: float | None = Field(
        None, ge=0.0, description="the offset is within ± this of the estimate, s"
    )
    clock_drift_ppm: float | None = Field(None, description="the offset's drift, 10⁻⁶ s/s")
    uplink_delay_p50: float | None = Field(
        None, ge=0.0, description="one-way delay of the last 10 s of commands, estimated, s"
    )
    uplink_delay_p99: float | None = Field(None, ge=0.0)
    operator: str | None = Field(
        None, max_length=255, description="key id of the operator the robot obeys"
    )
    malformed: Count = 0
    link_quality: float = Field(
        ge=0.0, le=1.0, description="share of the expected commands received over the last second"
    )
    command_keys: list[KeyId] = Field(
        default_factory=list,
        max_length=16,
        description="the operators' command keys this robot holds: an operator tags its "
        "commands under its key once listed here, and signs them until then",
    )


class TelemetryFrame(Message):
    """Robot → ground, once a control period with ``batch`` on (``pcsa/{id}/robot/frame``):
    that period's odometry, its scan if one was taken, and its status if one was due, under
    one tag or signature instead of one each. Each part is the message it would be on its own
    key, and is read as if it had come there."""

    robot_id: RobotId
    odom: Odometry
    scan: LandmarkScan | None = None
    status: RobotStatus | None = None

    @model_validator(mode="after")
    def _one_robot(self) -> TelemetryFrame:
        for part in (self.odom, self.scan, self.status):
            if part is not None and part.robot_id != self.robot_id:
                raise ValueError(f"a part of robot {part.robot_id!r} in {self.robot_id!r}'s frame")
        return self

    def parts(self) -> list[tuple[str, Odometry | LandmarkScan | RobotStatus]]:
        """(kind, message) in the order the robot made them: odometry, scan, status."""
        out: list[tuple[str, Odometry | LandmarkScan | RobotStatus]] = [("odom", self.odom)]
        if self.scan is not None:
            out.append(("scan", self.scan))
        if self.status is not None:
            out.append(("status", self.status))
        return out


class TeleopStatus(Message):
    """The teleop's own progress (``pcsa/{id}/teleop/status``; never crosses the link)."""

    robot_id: RobotId
    session: Session
    seq: Seq
    wall_time: WallStamp
    mode: Literal["autopilot", "scripted", "keyboard"]
    commands_sent: Count
    waypoint: Count = 0
    loops_done: Count = 0
    done: bool = False
    robot_state: RobotState | None = None
    link_quality: float | None = Field(
        None, ge=0.0, le=1.0, description="share of the commands sent that the robot applied"
    )
    link_cause: str | None = Field(
        None,
        max_length=64,
        description="why commands were not applied, when most were not: the largest "
        "drop (stale, unauthenticated, latched, implausible, unsynced, …) or not_received",
    )
    clock_offset: float | None = Field(
        None, description="the robot's clock minus this operator's, estimated here, s"
    )
    clock_uncertainty: float | None = Field(None, ge=0.0)
    downlink_delay_p50: float | None = Field(
        None, ge=0.0, description="one-way delay of the robot's status, estimated, s"
    )
    downlink_delay_p99: float | None = Field(None, ge=0.0)
    statuses_stale: Count = Field(0, description="robot statuses provably older than max_age")


class PoseEstimate(Message):
    """Estimator output (``pcsa/{id}/estimate/pose``, and ``GET /robots/{id}/pose``)."""

    robot_id: RobotId
    stamp: SimStamp = Field(description="the telemetry time this estimate is for")
    wall_time: WallStamp = Field(description="when the estimator produced it")
    x: Coordinate
    y: Coordinate
    heading: Angle
    covariance: Matrix3
    algorithm: str
    n_particles: Count
    effective_sample_size: float = Field(ge=0.0)
    age: float | None = Field(None, ge=0.0, description="s since wall_time, when served")


class Landmark(Message):
    id: Annotated[int, Field(ge=0)]
    x: Coordinate
    y: Coordinate
    covariance: Matrix2


class SuspectLandmark(Message):
    """A known landmark whose observations keep failing the χ² gate: a mislabelled id, a
    reflection, or a landmark that moved (``pcsa_link/slam/gating.py``)."""

    landmark_id: int
    tested: Count
    rejected: Count
    rejected_share: float = Field(ge=0.0, le=1.0)
    mean_rejected_nis: float = Field(ge=0.0, description="their mean NIS, against the gate")


class LandmarkMap(Message):
    """Estimator output (``pcsa/{id}/estimate/map``, and ``GET /robots/{id}/map``)."""

    robot_id: RobotId
    stamp: SimStamp
    wall_time: WallStamp
    landmarks: list[Landmark] = Field(max_length=100_000)
    rejected_observations: Count = Field(0, description="observations the gate refused")
    suspect_landmarks: list[SuspectLandmark] = Field(default_factory=list, max_length=100_000)


class LinkStatsMessage(Message):
    """One direction's counts, as the link control API serves them."""

    direction: Literal["uplink", "downlink"]
    sent: Count
    delivered: Count
    dropped: dict[str, Count]
    duplicated: Count
    reordered: Count
    corrupted: Count
    queue_depth: Count
    latency_ms: dict[str, float | None]
