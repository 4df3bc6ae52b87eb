"""``pcsa-link robot``: the robot simulator, in real time (or ``time_scale`` times faster).

One process hosts one robot (``robot_id``) or a fleet (``--robots N``: ``r1`` … ``rN``, each
starting on the course where ``pcsa_link.world.fleet`` puts it, with its own noise stream, its own
Zenoh session and certificate, and its own signing key). Every control period (the
scenario's, 25 ms simulated by default) each takes the command gate's verdict
(``pcsa_link.world.robot``), moves its true vehicle, and publishes on its side of the link:

    pcsa/{id}/robot/odom     Odometry, every period: measured speed and steering (noisy)
    pcsa/{id}/robot/scan     LandmarkScan, every ``observe_every`` periods
    pcsa/{id}/robot/status   RobotStatus, ``status_rate`` times a (wall) second
    pcsa/{id}/robot/frame    TelemetryFrame, instead of the three above with ``batch``: each
                             period's odometry, scan and status under one tag
    pcsa/{id}/truth/pose     GroundTruth, every period; this key never crosses the link

and obeys ``pcsa/{id}/robot/cmd`` (signed by an operator, or tagged under the key of an
operator's handshake on ``pcsa/{id}/robot/cmdkey``: ``services.security.sessions``). Safety
timers run on the wall clock; a command's age is judged across the robot's and the
operator's clocks, which need not agree: each command's stamp and its echo of the robot's
last status stamp bound the offset (``services.common.timesync``, ``pcsa_link.clock``), and
the status reports the estimate.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

from protocols.keys import is_telemetry, robot_key
from services.common.settings import Protocol
from services.common.shell import Publishers, WallClock, sleep_until, stop_event
from services.robot.node import RobotNode
from services.robot.player import load_played_robot, play
from services.robot.ros2 import Outgoing, RosRobot
from services.robot.settings import RobotSettings
from services.security.signing import Signer, robot_identity

__all__ = ["main"]

log = logging.getLogger("pcsa_link.robot")
STATUS_MARK = b"status"  # the attachment of a frame that carries the robot's status


def main(settings: RobotSettings) -> int:
    """Every hosted robot stepped in one loop, each through its own session (or, with
    ``play``, a recording played as the robot it holds)."""
    stop = stop_event()
    session_id = time.time_ns()
    if settings.play is not None:
        return _play(settings, stop, session_id)
    clock = WallClock(settings.clock_shift, settings.clock_drift_ppm)
    nodes = [RobotNode(settings, session_id, rid, clock) for rid in settings.robot_ids()]
    ros = settings.protocol is Protocol.ROS2
    with contextlib.ExitStack() as stack:
        faces, publishers, inboxes = [], [], []
        for node in nodes:
            session = stack.enter_context(settings.open_session(robot_identity(node.robot_id)))
            face = (
                RosRobot(node, settings.ros_domain, str(session.info.zid())) if ros else Ours(node)
            )
            for token in face.tokens:  # the ROS graph's
                stack.callback(session.liveliness().declare_token(token).undeclare)
            inbox = Inbox(partial(_inbox_full, node))
            for key, handler in face.listens:
                inbox.listen(session, key, handler)
            stack.callback(inbox.close)
            faces.append(face)
            inboxes.append(inbox)
            # our telemetry through zenoh.ext's advanced publishers; commands are not ours to
            # publish, and ROS 2 mode's keys are rmw_zenoh's, without them
            history = 0 if ros else settings.telemetry_history
            publishers.append(Publishers(session, history, is_telemetry).put)
        log.info(
            "%s on %s%s: %.0f Hz control, time scale %g, timeout %g s, comms lost after %g s",
            f"robot {nodes[0].robot_id}" if len(nodes) == 1 else f"{len(nodes)} robots",
            settings.scenario,
            f", ROS 2 mode (domain {settings.ros_domain})" if ros else "",
            1.0 / nodes[0].period,
            settings.time_scale,
            settings.command_timeout,
            settings.comms_lost_after,
        )
        _control_loop(settings, faces, inboxes, publishers, stop, clock)
    for node in nodes:
        log.info(
            "robot %s stopped (%s, %d commands applied)",
            node.robot_id,
            node.gate.state,
            node.gate.counts.applied,
        )
    return 0


# samples a robot's inbox holds between two control periods: 25 s of commands at 40 Hz; a
# flood of more within one period pushes the oldest out, unjudged (a full drain is counted)
INBOX = 1024


class Inbox:
    """What a robot's subscribers received since its last control period, in Zenoh's own ring
    buffers: read by the control loop before each step (``drain``), not on a thread of their
    own. A command is judged when the robot next acts on it, at most a period after it came
    (its age judged from then: older, never younger), and no thread per robot contends for
    the interpreter with the loop (docs/results-fleet.md, "Where the CPU goes per robot")."""

    def __init__(self, on_full: Callable[[str], None] = lambda key: None) -> None:
        self._subscribers: list[tuple[Any, Callable[[bytes, bytes | None, float], Any]]] = []
        self._on_full = on_full  # a drain that found the ring full: some may have been lost

    def listen(
        self, session: Any, key: str, handler: Callable[[bytes, bytes | None, float], Any]
    ) -> None:
        import zenoh

        ring: Any = zenoh.handlers.RingChannel(INBOX)
        self._subscribers.append((session.declare_subscriber(key, ring), handler))

    def drain(self, clock: Callable[[], float]) -> int:
        """Every sample received since the last drain to its handler, as come when taken out
        (``clock()`` read after: never before it came, even one that came during the drain)."""
        handled = 0
        for subscriber, handler in self._subscribers:
            taken = 0
            while (sample := subscriber.try_recv()) is not None:
                attachment = sample.attachment
                handler(
                    sample.payload.to_bytes(),
                    None if attachment is None else attachment.to_bytes(),
                    clock(),
                )
                taken += 1
            if taken >= INBOX:
                self._on_full(str(subscriber.key_expr))
            handled += taken
        return handled

    def close(self) -> None:
        for subscriber, _ in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()


def _inbox_full(node: RobotNode, key: str) -> None:
    node.malformed.drop("cmd", f"{INBOX} samples on {key} within one period: the oldest were lost")


class Ours:
    """A robot's face in our protocol: signed messages on ``pcsa/{id}/robot/…``."""

    tokens: tuple[str, ...] = ()  # no ROS graph

    def __init__(self, node: RobotNode) -> None:
        self.node = node
        # the operators' command keys first: a key and the first command under it, come in one
        # period, are taken in that order
        self.listens = [
            (robot_key(node.robot_id, "cmdkey"), self.on_command_key),
            (robot_key(node.robot_id, "cmd"), self.on_command),
        ]

    def on_command_key(self, payload: bytes, _attachment: bytes | None, _now: float) -> None:
        self.node.on_command_key(payload)

    def on_command(self, payload: bytes, _attachment: bytes | None, now: float) -> None:
        self.node.on_command(payload, now)

    def step(self, now: float, status_due: bool = False) -> list[Outgoing]:
        """One control period's messages; with ``status_due`` the status too (inside the
        period's frame when batched)."""
        # a frame that carries a status is marked, for the operator that reads only those
        mark = STATUS_MARK if status_due and self.node.settings.batch else None
        return [
            (key, payload, mark if key.endswith("/frame") else None)
            for key, payload in self.node.step(now, status_due)
        ]


def _play(settings: RobotSettings, stop: threading.Event, session_id: int) -> int:
    assert settings.play is not None
    recorded = load_played_robot(settings.play)
    if recorded.robot_id != settings.robot_id:
        raise ValueError(
            f"play: {settings.play} holds robot {recorded.robot_id}'s telemetry; run it with "
            f"--robot-id {recorded.robot_id} (its certificate and key are that robot's)"
        )
    signer = (
        None
        if settings.keys is None
        else Signer.load(settings.keys, robot_identity(recorded.robot_id))
    )
    span = recorded.messages[-1][0] - recorded.first_stamp
    with settings.open_session(robot_identity(recorded.robot_id)) as session:
        log.info(
            "robot %s playing %s: %d messages over %.0f s at time scale %g; it obeys no "
            "command and publishes no status",
            recorded.robot_id, settings.play, len(recorded.messages), span, settings.time_scale,
        )  # fmt: skip
        sent = play(recorded, Publishers(session).put, settings.time_scale, session_id, signer,
                    stop)  # fmt: skip
    log.info("robot %s: played %d messages%s", recorded.robot_id, sent,
             "" if recorded.done else " (stopped before the end)")  # fmt: skip
    return 0


def _control_loop(
    settings: RobotSettings,
    faces: Sequence[Ours | RosRobot],
    inboxes: Sequence[Inbox],
    publishers: Sequence[Callable[[str, bytes, bytes | None], None]],
    stop: threading.Event,
    clock: Callable[[], float],
) -> None:
    period = faces[0].node.period
    next_tick = next_status = time.monotonic()
    while not stop.is_set():
        now_mono = time.monotonic()
        if now_mono - next_tick > 0.25:  # fell far behind (a stall): skip ahead
            log.warning("control loop %.2f s behind; skipping ahead", now_mono - next_tick)
            next_tick = now_mono
        status_due = now_mono >= next_status
        for face, inbox, publish in zip(faces, inboxes, publishers, strict=True):
            inbox.drain(clock)  # the commands that came since its last period, judged now
            for key, payload, attachment in face.step(clock(), status_due):
                publish(key, payload, attachment)
        if status_due:
            next_status += 1.0 / settings.status_rate
            if next_status < now_mono:
                next_status = now_mono + 1.0 / settings.status_rate
        next_tick += period
        if sleep_until(next_tick, stop):
            break
