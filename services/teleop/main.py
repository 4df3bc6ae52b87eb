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
robot's); the robot's status comes back on ``pcsa/{id}/robot/status``. Each command echoes the
last status's stamp and when it arrived, each status the last command's, so both sides bound
the offset between their clocks (``services.common.timesync``): a status provably older than
``max_age`` is not acted on. The link quality logged is the share of the commands sent that
the robot applied, with the cause when most were not. Progress is published on
``pcsa/{id}/teleop/status`` (never crosses the link).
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
from protocols.keys import estimate_key, robot_key, truth_key
from services.common.settings import Protocol
from services.common.shell import Publishers, WallClock, sleep_until, stop_event
from services.teleop.drivers import (
    Autopilot,
    Drive,
    KeyboardDriver,
    ScriptedDriver,
    load_script,
    read_keys,
)
from services.teleop.node import TeleopNode
from services.teleop.ros2 import RosTeleop
from services.teleop.settings import TeleopSettings

__all__ = [
    "Autopilot",
    "Drive",
    "KeyboardDriver",
    "ScriptedDriver",
    "load_script",
    "main",
    "make_driver",
]

log = logging.getLogger("pcsa_link.teleop")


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
    wall = WallClock(settings.clock_shift, settings.clock_drift_ppm)
    base = load_scenario(settings.scenario)
    nodes = []
    for rid in settings.robot_ids():
        driver = make_driver(settings, robot_scenario(base, rid), stop)
        nodes.append(TeleopNode(settings, driver, session_id, start, rid))
    period = base.control_period / settings.time_scale
    ros = settings.protocol is Protocol.ROS2
    with settings.open_session() as session:
        subscribers: list[Any] = []
        faces: list[TeleopNode | RosTeleop] = []
        zid = str(session.info.zid())
        for index, node in enumerate(nodes):
            face: TeleopNode | RosTeleop = node
            if ros:
                face = RosTeleop(node, settings.ros_domain, zid, 16 * index, base.wheelbase)
                subscribers += [session.liveliness().declare_token(t) for t in face.tokens]
            subscribers += _subscribe(session, settings, face, wall)
            faces.append(face)
        publishers = Publishers(session)
        log.info(
            "teleop %s: %s (pose from %s), %.0f commands/s each%s",
            ", ".join(n.robot_id for n in nodes),
            settings.mode,
            settings.pose_source,
            1.0 / period,
            f", ROS 2 mode (domain {settings.ros_domain})" if ros else "",
        )
        next_tick = start
        try:
            while not stop.is_set():
                now = time.monotonic()
                for face in faces:
                    for key, payload, *attachment in face.tick(now, wall()):
                        publishers.put(key, payload, *attachment)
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


def _subscribe(
    session: Any, settings: TeleopSettings, face: TeleopNode | RosTeleop, wall: WallClock
) -> list[Any]:
    """The robot's status and the pose the autopilot steers by, in either protocol."""
    rid = face.robot_id if isinstance(face, TeleopNode) else face.node.robot_id
    if isinstance(face, RosTeleop):
        status_key = face.listen["status"]
        pose = truth_key(rid) if settings.pose_source == "truth" else face.listen["pose"]
        on_pose = face.node.on_pose if settings.pose_source == "truth" else face.on_pose
        on_frame = None  # ROS 2 has no frames
    else:
        status_key = robot_key(rid, "status")
        pose = truth_key(rid) if settings.pose_source == "truth" else estimate_key(rid, "pose")
        on_pose = face.on_pose
        on_frame = face.on_frame  # a batched robot's status comes in its frames
    on_status = face.on_status
    subscribers = [
        session.declare_subscriber(pose, lambda s: on_pose(s.payload.to_bytes())),
        session.declare_subscriber(status_key, lambda s: on_status(s.payload.to_bytes(), wall())),
    ]
    if on_frame is not None:
        subscribers.append(
            session.declare_subscriber(
                robot_key(rid, "frame"),
                lambda s: None if s.attachment is None else on_frame(s.payload.to_bytes(), wall()),
            )
        )
    return subscribers
