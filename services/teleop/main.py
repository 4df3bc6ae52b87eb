"""``pcsa-link teleop``: the operator's side, sending motion commands at the control rate.

Modes:
- ``autopilot``: drives the scenario's waypoint course (Bailey's steering controller), with
  the pose from ground truth (``pcsa/{id}/truth/pose``, as in the paper's simulation) or from
  the estimator (``pcsa/{id}/estimate/pose``); stops (speed 0) when the course is done;
- ``scripted``: commands from a CSV file with the header ``time,speed,steer_deg`` and optional
  ``estop`` and ``rearm`` columns (0/1); each row is in force from its ``time`` (simulated
  seconds since the teleop started) until the next row;
- ``keyboard``: w/s speed ±0.5 m/s, a/d steering ±5°, space stop, e e-stop, r re-arm, q quit.

Every command carries this run's session id, a sequence number and the wall-clock stamp.
Commands go to ``pcsa/{id}/robot/cmd`` on the ground network (the link carries them to the
robot's); the robot's status comes back on ``pcsa/{id}/robot/status`` and the link quality it
reports is logged. Progress
is published on ``pcsa/{id}/teleop/status`` (never crosses the link).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from typing import Any

from pcsa_link.io import load_scenario
from pcsa_link.world.fleet import robot_scenario
from pcsa_link.world.scenario import Scenario
from protocols.codec import DecodeError, decode, encode
from protocols.keys import estimate_key, robot_key, teleop_key, truth_key
from protocols.messages import (
    GroundTruth,
    MotionCommand,
    PoseEstimate,
    RobotState,
    RobotStatus,
    TeleopStatus,
)
from services.common.shell import MalformedLog, Publishers, sleep_until, stop_event
from services.security.signing import OPERATOR, Signer
from services.teleop.drivers import (
    Autopilot,
    Drive,
    Driver,
    KeyboardDriver,
    ScriptedDriver,
    load_script,
    read_keys,
)
from services.teleop.settings import TeleopSettings

__all__ = [
    "Autopilot",
    "Drive",
    "KeyboardDriver",
    "ScriptedDriver",
    "TeleopNode",
    "load_script",
    "main",
    "make_driver",
]

log = logging.getLogger("pcsa_link.teleop")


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
        self.driver.set_pose(pose.x, pose.y, pose.heading)

    def on_status(self, payload: bytes) -> None:
        try:
            status = decode(payload, RobotStatus)
        except DecodeError as error:
            self.malformed.drop("status", str(error))
            return
        with self._lock:
            previous = self.status
            self.status, self.statuses_received = status, self.statuses_received + 1
        if previous is None or previous.state != status.state:
            log.info("robot %s is %s", self.robot_id, status.state)

    def tick(self, now: float, wall: float) -> list[tuple[str, bytes]]:
        """One control period: what to publish now."""
        settings = self.settings
        sim_time = (now - self.start) * settings.time_scale
        drive = self.driver.command(sim_time, self._control_period)
        with self._lock:
            status = self.status
        rearm = self._auto_rearm(status)
        out = []
        if drive is not None:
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
            )
            payload = encode(command)
            if self.signer is not None:  # signed end to end: the link forwards it untouched
                payload = self.signer.seal(payload)
            out.append((robot_key(self.robot_id, "cmd"), payload))
            self.seq += 1
        if now >= self._next_status:
            out.append((teleop_key(self.robot_id), encode(self._progress(status, wall))))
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
            link_quality=status.link_quality if status else None,
        )

    def _report(self, status: RobotStatus | None) -> None:
        if status is None:
            log.info("no status from robot %s yet (downlink silent)", self.robot_id)
            return
        log.info(
            "robot %s %s · link quality %.0f%% · %d commands applied, %d duplicates, "
            "%d out of order, %d stale dropped",
            self.robot_id,
            status.state,
            100 * status.link_quality,
            status.commands_applied,
            status.dropped_duplicate,
            status.dropped_out_of_order,
            status.dropped_stale,
        )


def make_driver(
    settings: TeleopSettings, scenario: Scenario, stop: threading.Event
) -> Autopilot | ScriptedDriver | KeyboardDriver:
    """The driver the mode names; the keyboard's reads keys on a thread until ``stop``."""

    if settings.mode == "autopilot":
        return Autopilot(scenario, settings.loops)
    if settings.mode == "scripted":
        if settings.script is None:
            raise ValueError("script: scripted mode needs --script FILE")
        return ScriptedDriver(load_script(settings.script))
    if not sys.stdin.isatty():
        raise ValueError("mode: keyboard mode needs a terminal on standard input")
    driver = KeyboardDriver(scenario.speed * 2, scenario.max_steer)
    threading.Thread(target=read_keys, args=(driver, stop), daemon=True).start()
    print(__doc__.split("- ``keyboard``: ")[1].split("\n")[0], file=sys.stderr)
    return driver


def main(settings: TeleopSettings) -> int:
    """One driver per robot (a fleet: one autopilot each, on its own course), one session."""
    stop = stop_event()
    start, session_id = time.monotonic(), time.time_ns()
    base = load_scenario(settings.scenario)
    nodes = []
    for rid in settings.robot_ids():
        driver = make_driver(settings, robot_scenario(base, rid), stop)
        nodes.append(TeleopNode(settings, driver, session_id, start, rid))
    period = base.control_period / settings.time_scale
    with settings.open_session() as session:
        subscribers: list[Any] = []
        for node in nodes:
            rid = node.robot_id
            pose = truth_key(rid) if settings.pose_source == "truth" else estimate_key(rid, "pose")
            subscribers += [
                session.declare_subscriber(
                    pose, lambda s, node=node: node.on_pose(s.payload.to_bytes())
                ),
                session.declare_subscriber(
                    robot_key(rid, "status"),
                    lambda s, node=node: node.on_status(s.payload.to_bytes()),
                ),
            ]
        publishers = Publishers(session)
        log.info(
            "teleop %s: %s (pose from %s), %.0f commands/s each",
            ", ".join(n.robot_id for n in nodes),
            settings.mode,
            settings.pose_source,
            1.0 / period,
        )
        next_tick = start
        try:
            while not stop.is_set():
                now = time.monotonic()
                for node in nodes:
                    for key, payload in node.tick(now, time.time()):
                        publishers.put(key, payload)
                if all(node.finished for node in nodes):
                    break
                next_tick += period
                if now - next_tick > 0.25:
                    next_tick = now
                if sleep_until(next_tick, stop):
                    break
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
    log.info("teleop stopped after %d commands", sum(node.seq for node in nodes))
    return 0
