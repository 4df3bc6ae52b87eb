"""One simulated robot between the Zenoh callbacks and the control loop: its command gate,
its clocks, its vehicle and sensor, and the messages it makes (``RobotNode``). The process
around it (``main.py``) speaks our protocol with it, or ROS 2 (``ros2.py``)."""

from __future__ import annotations

import logging
import math
import threading

from pcsa_link.clock import Sample
from pcsa_link.io import load_scenario
from pcsa_link.seeding import rng_for
from pcsa_link.world.fleet import robot_index, robot_scenario
from pcsa_link.world.robot import CommandGate, SafetyConfig, SimulatedRobot, Verdict
from protocols.codec import DecodeError, decode, encode
from protocols.keys import robot_key, truth_key
from protocols.messages import (
    GroundTruth,
    LandmarkScan,
    Message,
    MotionCommand,
    Observation,
    Odometry,
    RobotState,
    RobotStatus,
    TelemetryFrame,
)
from services.common.shell import MalformedLog, WallClock
from services.common.timesync import PeerClock
from services.robot.settings import RobotSettings
from services.security.sessions import (
    COMMANDS,
    SessionKeys,
    SessionSealer,
    command_keys_name,
    load_opener,
    load_recipient,
)
from services.security.signing import OPERATOR, Rejected, Signer, Verifier, robot_identity

__all__ = ["RobotNode"]

log = logging.getLogger("pcsa_link.robot")
COMMAND_KEYS = 8  # command keys a robot holds: two (a rotation's) for each of four operators


class RobotNode:
    """The robot's state between the Zenoh callbacks and the control loop."""

    def __init__(
        self,
        settings: RobotSettings,
        session_id: int,
        robot_id: str | None = None,
        clock: WallClock | None = None,
    ) -> None:
        self.settings = settings
        self.wall = clock or WallClock(settings.clock_shift, settings.clock_drift_ppm)
        self.robot_id = robot_id or settings.robot_id
        self.scenario = robot_scenario(load_scenario(settings.scenario), self.robot_id)
        self.session_id = session_id
        self.gate = CommandGate(
            SafetyConfig(
                command_timeout=settings.command_timeout,
                comms_lost_after=settings.comms_lost_after,
                brake_decel=settings.brake_decel,
                max_speed=settings.max_speed,
            )
        )
        self.robot = SimulatedRobot(
            self.scenario, rng_for(settings.seed, robot_index(self.robot_id))
        )
        self.malformed = MalformedLog(log)
        # commands in, signed by an operator or tagged under a key an operator's signed
        # handshake sealed to this robot; signed telemetry out (None: --insecure)
        self.commands: SessionKeys | None = None
        self.signer: Signer | None = None
        # its telemetry tagged under a session key (sessions.py) when the key directory has
        # the estimators' telemetry.pub, else signed message by message
        self.recipient = None
        self.sealer: SessionSealer | None = None
        if settings.keys is not None:
            self.commands = SessionKeys(
                Verifier.load(settings.keys, OPERATOR),
                load_opener(settings.keys, command_keys_name(self.robot_id)),
                COMMANDS,
                COMMAND_KEYS,
            )
            self.signer = Signer.load(settings.keys, robot_identity(self.robot_id))
            self.recipient = load_recipient(settings.keys)
        self.rejected: dict[str, int] = {}  # unauthenticated commands by cause
        self.lock = threading.Lock()
        self.odom_seq = self.scan_seq = self.status_seq = 0
        self._last_state = self.gate.state
        self.clocks: dict[int, PeerClock] = {}  # per operator session: its clock, as seen here
        self._statuses_sent: list[float] = []  # this robot's status stamps, for new sessions
        self.echo: tuple[float, float] | None = None  # the last verified command: stamp, arrival

    def clock(self, session: int) -> PeerClock:
        """The clock of the operator session ``session`` (at most four kept: the one the
        robot obeys and the newest others)."""
        clock = self.clocks.get(session)
        if clock is None:
            if len(self.clocks) >= 4:
                others = [s for s in self.clocks if s != self.gate.session]
                del self.clocks[min(others)]
            clock = self.clocks[session] = PeerClock(
                log, f"robot {self.robot_id}", here_is_robot=True,
                prior=self.settings.clock_offset_bound,
            )  # fmt: skip
            for stamp in self._statuses_sent:
                clock.sent(stamp)
        return clock

    @property
    def period(self) -> float:
        """Wall seconds per control period."""
        return self.scenario.control_period / self.settings.time_scale

    def _refuse(self, kind: str, rejected: Rejected) -> None:
        with self.lock:
            self.rejected[rejected.cause] = self.rejected.get(rejected.cause, 0) + 1
        self.malformed.drop(f"{kind} ({rejected.cause})", str(rejected))

    def on_command_key(self, payload: bytes) -> str | None:
        """An operator's handshake on ``pcsa/{id}/robot/cmdkey``: the command key it makes
        usable (None: a repeat, or refused and counted as an unauthenticated command)."""
        if self.commands is None:
            return None  # --insecure: commands are read as they come
        try:
            key_id = self.commands.accept(self.robot_id, payload)
        except Rejected as rejected:
            self._refuse("cmdkey", rejected)
            return None
        if key_id is not None:
            log.info("robot %s: commands under key %s", self.robot_id, key_id)
        return key_id

    def on_command(self, payload: bytes, now: float) -> Verdict | None:
        operator = None
        if self.commands is not None:
            try:
                operator, payload = self.commands.open(self.robot_id, payload)
            except Rejected as rejected:
                self._refuse("cmd", rejected)
                return Verdict.UNAUTHENTICATED
        try:
            command = decode(payload, MotionCommand)
            if command.robot_id != self.robot_id:
                raise DecodeError(f"robot_id {command.robot_id!r} on this robot's key")
        except DecodeError as error:
            self.malformed.drop("cmd", str(error))
            return None
        return self.offer(command, now, operator)

    def release(self, now: float, session: int, stamp: float, max_age: float = 0.5) -> Verdict:
        """A re-arm outside the command stream (ROS 2 mode's ``estop`` false), stamped by its
        sender's clock: refused if its stamp contradicts what is known of that clock (as a
        command's is, ``offer``), or if it is provably older than ``max_age``."""
        with self.lock:
            sample, age = self.clock(session).arrival(now, stamp)
            if sample is Sample.IMPLAUSIBLE:
                self.gate.counts.implausible += 1
                return Verdict.IMPLAUSIBLE
            if age.low > max_age or math.isinf(age.high):
                self.gate.counts.stale += 1
                return Verdict.STALE
            if not self.gate.release(now):
                return Verdict.DUPLICATE  # nothing was latched
        log.info("robot %s: re-armed (ROS 2 estop false)", self.robot_id)
        return Verdict.APPLIED

    def offer(self, command: MotionCommand, now: float, operator: str | None = None) -> Verdict:
        """A command authenticated and decoded (ours, or a ROS 2 ``Twist`` made into one),
        judged by the gate."""
        with self.lock:
            sample, age = self.clock(command.session).arrival(
                now, command.stamp, (command.sync_stamp, command.sync_received)
            )
            self.echo = (command.stamp, now)
            verdict = self.gate.offer(
                now,
                session=command.session,
                seq=command.seq,
                stamp=command.stamp,
                speed=command.speed,
                steer=command.steer,
                max_age=command.max_age,
                estop=command.estop,
                rearm=command.rearm,
                operator=operator,
                age=age,
                clock_jump=sample is Sample.IMPLAUSIBLE,
            )
        if verdict is Verdict.ESTOP:
            log.warning(
                "robot %s: e-stop received (seq %d): latched until a re-arm",
                self.robot_id,
                command.seq,
            )
        return verdict

    def step(self, now: float, status_due: bool = False) -> list[tuple[str, bytes]]:
        """One control period at wall time ``now``: what to publish, by key, encoded and
        (but the truth) authenticated; with ``status_due`` the status too. Batched
        (``settings.batch``), the period's odometry, scan and status go in one frame."""
        made: list[tuple[str, Message]] = list(self.telemetry(now))
        status = self.status_message(now) if status_due else None
        truth = truth_key(self.robot_id)
        if self.settings.batch:
            parts = {key.rsplit("/", 1)[1]: message for key, message in made}
            frame = TelemetryFrame(
                robot_id=self.robot_id, odom=parts["odom"], scan=parts.get("scan"), status=status
            )
            made = [(robot_key(self.robot_id, "frame"), frame), *(m for m in made if m[0] == truth)]
        elif status is not None:
            made.append((robot_key(self.robot_id, "status"), status))
        out = [(key, encode(message)) for key, message in made]
        if self.signer is not None:
            handshake = self._handshake(now)
            out = [(k, p if k == truth else self._authenticate(p)) for k, p in out]
            if handshake is not None:  # before the telemetry it is the key of
                out.insert(0, (robot_key(self.robot_id, "key"), handshake))
        return out

    def _handshake(self, now: float) -> bytes | None:
        """The signed handshake of the session key, when due (``SessionSealer.due``): at the
        first period, on each rotation and once a wall second."""
        if self.recipient is None or self.signer is None:
            return None
        if self.sealer is None:
            self.sealer = SessionSealer(
                self.signer, self.recipient, self.robot_id, self.session_id, now,
                self.settings.key_lifetime,
            )  # fmt: skip
            log.info("robot %s: telemetry under session key %s", self.robot_id, self.sealer.key_id)
        return self.sealer.due(now)

    def _authenticate(self, payload: bytes) -> bytes:
        if self.sealer is not None:
            return self.sealer.seal(payload)
        assert self.signer is not None
        return self.signer.seal(payload)

    def telemetry(self, now: float) -> list[tuple[str, Odometry | LandmarkScan | GroundTruth]]:
        """One control period at wall time ``now``: the messages it makes, by key."""
        rid = self.robot_id
        with self.lock:
            target = self.gate.target(now)
            state = self.gate.state
            cmd_seq, cmd_stamp = self.gate.last_seq, self.gate.last_stamp
            cmd_received = self.gate.last_received
        if state is not self._last_state:
            log.info("robot %s: state %s → %s", rid, self._last_state, state)
            self._last_state = state
        robot = self.robot
        robot.step(target, self.scenario.control_period, self.settings.brake_decel)
        speed, steer = robot.odometry()
        odometry = Odometry(robot_id=rid, session=self.session_id, seq=self.odom_seq,
                            stamp=robot.time, speed=speed, steer=steer,
                            dt=self.scenario.control_period)  # fmt: skip
        out: list[tuple[str, Odometry | LandmarkScan | GroundTruth]] = [
            (robot_key(rid, "odom"), odometry)
        ]
        self.odom_seq += 1
        if robot.steps % self.scenario.observe_every == 0:
            ids, z = robot.scan()
            observations = [
                Observation(landmark_id=int(i), range=float(r), bearing=float(b))
                for i, (r, b) in zip(ids, z, strict=True)
            ]
            scan = LandmarkScan(
                robot_id=rid,
                session=self.session_id,
                seq=self.scan_seq,
                stamp=robot.time,
                observations=observations,
            )
            out.append((robot_key(rid, "scan"), scan))
            self.scan_seq += 1
        x, y, heading = (float(v) for v in robot.pose)
        truth = GroundTruth(
            robot_id=rid,
            session=self.session_id,
            seq=robot.steps,
            stamp=robot.time,
            wall_time=now - self.wall.error(now),
            x=x,
            y=y,
            heading=heading,
            speed=robot.speed,
            steer=robot.steer,
            cmd_seq=cmd_seq if target is not None else None,
            cmd_stamp=cmd_stamp if target is not None else None,
            cmd_received=(
                cmd_received - self.wall.error(cmd_received)
                if target is not None and cmd_received is not None
                else None
            ),
            clock_error=self.wall.error(now),
        )
        out.append((truth_key(rid), truth))  # the simulator's, not the robot's: unsigned
        return out

    def status(self, now: float) -> bytes:
        """The robot's status now, encoded and signed."""
        payload = encode(self.status_message(now))
        return payload if self.signer is None else self._authenticate(payload)

    def status_message(self, now: float) -> RobotStatus:
        with self.lock:
            gate = self.gate
            quality = gate.link_quality(now, 1.0 / self.period)
            counts = gate.counts
            session = (
                gate.session if gate.session in self.clocks else max(self.clocks, default=None)
            )
            clock = None if session is None else self.clocks[session].figures(now)
            echo = self.echo
            message = RobotStatus(
                robot_id=self.robot_id,
                session=self.session_id,
                seq=self.status_seq,
                stamp=self.robot.time,
                wall_time=now,
                state=RobotState(gate.state.value),
                last_cmd_seq=gate.last_seq,
                commands_received=counts.received,
                commands_applied=counts.applied,
                dropped_duplicate=counts.duplicate,
                dropped_out_of_order=counts.out_of_order,
                dropped_stale=counts.stale,
                dropped_latched=counts.latched,
                dropped_implausible=counts.implausible,
                dropped_unauthenticated=sum(self.rejected.values()),
                dropped_unsynced=counts.unsynced,
                commands_undecided=counts.undecided,
                cmd_stamp=None if echo is None else echo[0],
                cmd_received=None if echo is None else echo[1],
                clock_offset=None if clock is None else clock["clock_offset"],
                clock_uncertainty=None if clock is None else clock["clock_uncertainty"],
                clock_drift_ppm=None if clock is None else clock["clock_drift_ppm"],
                uplink_delay_p50=None if clock is None else clock["delay_p50"],
                uplink_delay_p99=None if clock is None else clock["delay_p99"],
                operator=gate.holder,
                malformed=self.malformed.total(),
                link_quality=quality,
                command_keys=[] if self.commands is None else self.commands.known(self.robot_id),
            )
            self._statuses_sent = [*self._statuses_sent[-255:], now]
            for peer in self.clocks.values():
                peer.sent(now)
        self.status_seq += 1
        return message
