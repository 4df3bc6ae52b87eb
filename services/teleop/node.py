"""One robot's operator side between the Zenoh callbacks and the loop: its driver, the
robot's status and clock as seen here, and the commands and progress it makes
(``TeleopNode``); the link quality the statuses show (``LinkQuality``). The process around it
(``main.py``) speaks our protocol with it, or ROS 2 (``ros2.py``)."""

from __future__ import annotations

import logging
import threading
from collections import deque

from pcsa_link.io import load_scenario
from protocols.codec import DecodeError, decode, encode
from protocols.keys import robot_key, teleop_key
from protocols.messages import (
    GroundTruth,
    MotionCommand,
    PoseEstimate,
    RobotState,
    RobotStatus,
    TelemetryFrame,
    TeleopStatus,
)
from services.common.shell import MalformedLog
from services.common.timesync import PeerClock
from services.security.sessions import COMMANDS, SessionSealer, command_keys_name, load_recipient
from services.security.signing import OPERATOR, Signer
from services.teleop.drivers import Autopilot, Driver
from services.teleop.settings import TeleopSettings

__all__ = ["DROP_CAUSES", "LinkQuality", "TeleopNode"]

log = logging.getLogger("pcsa_link.teleop")


DROP_CAUSES = (
    "stale",
    "unauthenticated",
    "latched",
    "implausible",
    "unsynced",
    "duplicate",
    "out_of_order",
)


class LinkQuality:
    """The share of this teleop's commands the robot applied over the last ``window`` s of its
    statuses, and, when most were not, why. Each status echoes the stamp of the last command
    the robot verified, so the commands sent between two statuses' echoes are exact; when no
    echo advanced (nothing verified arrived), the commands sent between the two statuses'
    arrivals are counted instead, and the cause is the robot's largest drop or
    ``not_received``."""

    def __init__(self, window: float = 5.0) -> None:
        self.window = window
        self.share: float | None = None
        self.cause: str | None = None
        self._sent: dict[float, int] = {}  # our command stamps → their sequence numbers
        self._snapshots: deque[tuple[float, RobotStatus, int | None, int]] = deque()

    def sent(self, stamp: float, seq: int) -> None:
        self._sent[stamp] = seq
        if len(self._sent) > 4096:
            del self._sent[next(iter(self._sent))]

    def update(self, status: RobotStatus, arrived: float, sent: int) -> None:
        """A fresh status, here at ``arrived``; ``sent``: our commands sent so far."""
        echoed = self._sent.get(status.cmd_stamp) if status.cmd_stamp is not None else None
        self._snapshots.append((arrived, status, echoed, sent))
        while len(self._snapshots) > 2 and self._snapshots[1][0] <= arrived - self.window:
            self._snapshots.popleft()
        if len(self._snapshots) < 2:
            return
        _, first, first_echo, first_sent = self._snapshots[0]
        _, last, last_echo, last_sent = self._snapshots[-1]
        if first_echo is not None and last_echo is not None and last_echo > first_echo:
            commands = last_echo - first_echo
        else:
            commands = last_sent - first_sent
        if commands <= 0:
            return  # nothing sent meanwhile: the share stands
        applied = last.commands_applied - first.commands_applied
        self.share = max(0.0, min(1.0, applied / commands))
        self.cause = None
        if self.share < 0.5:
            drops = {c: _drops(last, c) - _drops(first, c) for c in DROP_CAUSES}
            cause, count = max(drops.items(), key=lambda item: item[1])
            received = last.commands_received - first.commands_received
            self.cause = cause if count > 0 else "not_received" if received == 0 else "unknown"


def _drops(status: RobotStatus, cause: str) -> int:
    value = getattr(status, f"dropped_{cause}")
    assert isinstance(value, int)
    return value


class TeleopNode:
    """The teleop's logic, apart from Zenoh and the clock: feed it the robot's status and the
    pose with ``on_status`` / ``on_pose`` (payload bytes; malformed ones counted), and call
    ``tick(now, wall)`` at the control rate for the messages to publish, as (key, bytes):
    the command on ``pcsa/{id}/robot/cmd`` when the driver has one, and the teleop's
    progress on ``pcsa/{id}/teleop/status`` at ``status_rate``. ``now`` is monotonic seconds,
    ``wall`` Unix seconds (the commands' stamp)."""

    def __init__(
        self,
        settings: TeleopSettings,
        driver: Driver,
        session_id: int,
        start: float,
        robot_id: str | None = None,
    ) -> None:
        self.settings = settings
        self._robot_id = robot_id or settings.robot_id
        self.driver = driver
        self.session_id = session_id
        self.start = start
        self.seq = self.status_seq = 0
        self.status: RobotStatus | None = None
        self.statuses_received = 0
        self.malformed = MalformedLog(log)
        self.rearming = False  # re-arming a robot that reported comms lost (--auto-rearm)
        self.done_logged = False
        self._lock = threading.Lock()  # status arrives on a Zenoh thread
        self._next_status = self._next_report = start
        self._control_period = load_scenario(settings.scenario).control_period
        self.signer = None if settings.keys is None else Signer.load(settings.keys, OPERATOR)
        # commands tagged under a key sealed to the robot (sessions.py) when the key directory
        # has the robot's commands-{id}.pub and the robot's status lists the key; else signed
        self.recipient = None
        if settings.keys is not None and not settings.signed_commands:
            self.recipient = load_recipient(settings.keys, command_keys_name(self._robot_id))
        self.sealer: SessionSealer | None = None
        self.clock = PeerClock(
            log, f"robot {self._robot_id}", here_is_robot=False, prior=settings.clock_offset_bound
        )
        self.echo: tuple[float, float] | None = None  # the last status: its stamp, our arrival
        self.statuses_stale = 0
        self.quality: LinkQuality = LinkQuality()

    @property
    def robot_id(self) -> str:
        return self._robot_id

    def on_pose(self, payload: bytes) -> None:
        if not isinstance(self.driver, Autopilot):
            return
        pose: GroundTruth | PoseEstimate
        try:
            if self.settings.pose_source == "truth":
                pose = decode(payload, GroundTruth)
            else:
                pose = decode(payload, PoseEstimate)
        except DecodeError as error:
            self.malformed.drop(self.settings.pose_source, str(error))
            return
        self.set_pose(pose.x, pose.y, pose.heading)

    def set_pose(self, x: float, y: float, heading: float) -> None:
        """Where the robot is (the truth's or the estimate's): what the autopilot steers by."""
        if isinstance(self.driver, Autopilot):
            self.driver.set_pose(x, y, heading)

    def on_frame(self, payload: bytes, wall: float) -> None:
        """A batched robot's frame that carries a status (the robot marks those): the status
        in it, as ``on_status``'s."""
        try:
            status = decode(payload, TelemetryFrame).status
        except DecodeError as error:
            self.malformed.drop("frame", str(error))
            return
        if status is not None and status.robot_id == self.robot_id:
            self.take_status(status, wall)

    def on_status(self, payload: bytes, wall: float) -> None:
        """The robot's status, here at our wall time ``wall``."""
        try:
            status = decode(payload, RobotStatus)
        except DecodeError as error:
            self.malformed.drop("status", str(error))
            return
        self.take_status(status, wall)

    def take_status(self, status: RobotStatus, wall: float) -> None:
        """A status decoded (ours, or one made from a ROS 2 ``DiagnosticArray``)."""
        with self._lock:
            _, age = self.clock.arrival(
                wall, status.wall_time, (status.cmd_stamp, status.cmd_received)
            )
            self.echo = (status.wall_time, wall)
            if age.low > self.settings.max_age:  # provably old: the robot is not like this now
                self.statuses_stale += 1
                return
            previous = self.status
            self.status, self.statuses_received = status, self.statuses_received + 1
            self.quality.update(status, wall, self.seq)
        if previous is None or previous.state != status.state:
            log.info("robot %s is %s", self.robot_id, status.state)

    def tick(self, now: float, wall: float) -> list[tuple[str, bytes]]:
        """One control period: what to publish now (our protocol), encoded, the command
        authenticated end to end (the link forwards it): tagged under the command key once
        the robot holds it, signed until then; the key's handshake first when due."""
        out = []
        for key, message in self.messages(now, wall):
            payload = encode(message)
            if isinstance(message, MotionCommand) and self.signer is not None:
                handshake = self._handshake(now, wall)
                if handshake is not None:
                    out.append((robot_key(self._robot_id, "cmdkey"), handshake))
                payload = self._authenticate(payload)
            out.append((key, payload))
        return out

    def _handshake(self, now: float, wall: float) -> bytes | None:
        """The signed handshake of the command key, when due (``SessionSealer.due``): with
        the first command, on each rotation, and once a second (a robot that restarted holds
        no key)."""
        if self.recipient is None or self.signer is None:
            return None
        if self.sealer is None:
            self.sealer = SessionSealer(
                self.signer, self.recipient, self._robot_id, self.session_id, wall,
                self.settings.key_lifetime, COMMANDS,
            )  # fmt: skip
            log.info("robot %s: commands under key %s", self._robot_id, self.sealer.key_id)
        return self.sealer.due(wall, now)

    def _authenticate(self, payload: bytes) -> bytes:
        assert self.signer is not None
        status, sealer = self.status, self.sealer
        if sealer is not None and status is not None and sealer.key_id in status.command_keys:
            return sealer.seal(payload)  # an HMAC, not an Ed25519 signature to verify
        return self.signer.seal(payload)

    def messages(self, now: float, wall: float) -> list[tuple[str, MotionCommand | TeleopStatus]]:
        """One control period: the command (if the driver has one) and the progress due."""
        settings = self.settings
        sim_time = (now - self.start) * settings.time_scale
        drive = self.driver.command(sim_time, self._control_period)
        with self._lock:
            status = self.status
        rearm = self._auto_rearm(status)
        out: list[tuple[str, MotionCommand | TeleopStatus]] = []
        if drive is not None:
            with self._lock:
                echo = self.echo
                self.clock.sent(wall)
                self.quality.sent(wall, self.seq)
            command = MotionCommand(
                robot_id=self.robot_id,
                session=self.session_id,
                seq=self.seq,
                stamp=wall,
                speed=max(-20.0, min(20.0, drive.speed)),
                steer=max(-1.5, min(1.5, drive.steer)),
                max_age=settings.max_age,
                estop=drive.estop,
                rearm=drive.rearm or rearm,
                sync_stamp=None if echo is None else echo[0],
                sync_received=None if echo is None else echo[1],
            )
            out.append((robot_key(self.robot_id, "cmd"), command))
            self.seq += 1
        if now >= self._next_status:
            out.append((teleop_key(self.robot_id), self._progress(status, wall)))
            self.status_seq += 1
            self._next_status = now + 1.0 / settings.status_rate
        if now >= self._next_report:
            self._next_report = now + settings.report_every
            self._report(status)
        if self.driver.done and not self.done_logged:
            self.done_logged = True
            log.info("robot %s: course done after %d commands", self.robot_id, self.seq)
        return out

    @property
    def finished(self) -> bool:
        """The course is done and the settings say to exit then."""
        return self.driver.done and self.settings.exit_when_done

    def _auto_rearm(self, status: RobotStatus | None) -> bool:
        rearm = (
            self.settings.auto_rearm
            and status is not None
            and status.state is RobotState.COMMS_LOST
        )
        if rearm and not self.rearming:
            log.warning("robot %s reports comms lost: re-arming it (--auto-rearm)", self.robot_id)
        elif self.rearming and not rearm and status is not None:
            log.info("robot %s re-armed: %s", self.robot_id, status.state.value)
        self.rearming = rearm
        return rearm

    def _progress(self, status: RobotStatus | None, wall: float) -> TeleopStatus:
        follower = self.driver.follower if isinstance(self.driver, Autopilot) else None
        with self._lock:
            clock = self.clock.figures(wall)
            share, cause = self.quality.share, self.quality.cause
        return TeleopStatus(
            robot_id=self.robot_id,
            session=self.session_id,
            seq=self.status_seq,
            wall_time=wall,
            mode=self.settings.mode,
            commands_sent=self.seq,
            waypoint=follower.index if follower else 0,
            loops_done=follower.loops_done if follower else 0,
            done=self.driver.done,
            robot_state=status.state if status else None,
            link_quality=share,
            link_cause=cause,
            clock_offset=clock["clock_offset"],
            clock_uncertainty=clock["clock_uncertainty"],
            downlink_delay_p50=clock["delay_p50"],
            downlink_delay_p99=clock["delay_p99"],
            statuses_stale=self.statuses_stale,
        )

    def _report(self, status: RobotStatus | None) -> None:
        if status is None:
            log.info("no status from robot %s yet (downlink silent)", self.robot_id)
            return
        with self._lock:
            share, cause = self.quality.share, self.quality.cause
        applied = "…" if share is None else f"{100 * share:.0f}%"
        log.info(
            "robot %s %s · link quality %s of commands applied%s · %d applied, %d duplicates, "
            "%d out of order, %d stale, %d unsynced dropped",
            self.robot_id,
            status.state,
            applied,
            "" if cause is None else f" (the rest: {cause.replace('_', ' ')})",
            status.commands_applied,
            status.dropped_duplicate,
            status.dropped_out_of_order,
            status.dropped_stale,
            status.dropped_unsynced,
        )
