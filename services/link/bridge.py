"""The link's Zenoh bridge: every message on a routed key through the emulator in force for
its direction, robot and kind (``state.py``), delivered when its delay is due, or dropped and
counted; and the per-direction stats published once a second."""

from __future__ import annotations

import json
import logging
import math
import threading
from functools import partial
from typing import Any

from pcsa_link.radio.profile import LinkProfile
from protocols.codec import encode
from protocols.keys import (
    DOWNLINK_KINDS,
    UPLINK_KINDS,
    ground_key,
    link_stats_key,
    parse_side_key,
    robot_key,
    truth_key,
)
from protocols.messages import LinkStatsMessage
from services.common.shell import Publishers
from services.link.scheduler import Scheduler
from services.link.state import Direction, LinkState

log = logging.getLogger("pcsa_link.link")

__all__ = ["LinkBridge", "publish_stats", "radio_distance", "truth_position"]


class LinkBridge:
    """Carries messages across the emulated link on one hub, renaming them on the way.

    Uplink: ``pcsa/*/ground/cmd`` → ``pcsa/{id}/robot/cmd``; downlink:
    ``pcsa/*/robot/{odom,scan,status}`` → ``pcsa/{id}/ground/…``. Each arriving message goes
    through its direction's emulator at the service clock's time; the scheduler
    (``scheduler.py``) publishes each delivery at its due time. The robot's distance from the
    base station, for the radio model, comes from ``pcsa/{id}/truth/pose`` (a JSON object
    with numeric ``x`` and ``y``; anything else there is counted and ignored). Between two
    Zenoh networks, keys unchanged, the link is ``radio.RadioBridge``.
    """

    def __init__(self, session: Any, state: LinkState) -> None:
        self.session = session
        self.state = state
        self.malformed_truth = 0
        self._positions: dict[str, tuple[float, float]] = {}
        self._publishers = Publishers(session)
        self.scheduler = Scheduler(state)
        self._subscribers = (
            [
                session.declare_subscriber(ground_key("*", kind), self._on_message)
                for kind in UPLINK_KINDS
            ]
            + [
                session.declare_subscriber(robot_key("*", kind), self._on_message)
                for kind in DOWNLINK_KINDS
            ]
            + [session.declare_subscriber(truth_key("*"), self._on_truth)]
        )

    def _on_truth(self, sample: Any) -> None:
        position = truth_position(sample.payload.to_bytes())
        if position is None:
            self.malformed_truth += 1
            return
        self._positions[str(sample.key_expr).split("/")[1]] = position

    def _on_message(self, sample: Any) -> None:
        parsed = parse_side_key(str(sample.key_expr))
        if parsed is None:
            return
        robot_id, side, kind = parsed
        direction = Direction.UPLINK if side == "ground" else Direction.DOWNLINK
        target = robot_key(robot_id, kind) if side == "ground" else ground_key(robot_id, kind)
        payload = sample.payload.to_bytes()
        with self.state.lock:
            now = self.state.now()
            emulator = self.state.emulator_for(direction, kind, robot_id)
            distance = radio_distance(self._positions.get(robot_id), emulator.profile)
            deliveries = emulator.submit(now, payload, distance)
            generation = self.state.generation
        for delivery in deliveries:
            self.scheduler.schedule(
                delivery.time, partial(self._publishers.put, target), delivery.payload, generation
            )

    def pending(self) -> int:
        return self.scheduler.pending()

    def close(self) -> None:
        self.scheduler.close()
        for subscriber in self._subscribers:
            subscriber.undeclare()


def truth_position(payload: bytes) -> tuple[float, float] | None:
    """(x, y) of a ``pcsa/{id}/truth/pose`` payload, or None if it is not a JSON object with
    finite numeric ``x`` and ``y``."""
    try:
        data = json.loads(payload)
        x, y = float(data["x"]), float(data["y"])
    except (ValueError, KeyError, TypeError, RecursionError):  # deep nesting included
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def radio_distance(position: tuple[float, float] | None, profile: LinkProfile) -> float | None:
    """The robot's distance from the profile's base station, when the profile has a radio
    model and the robot's position is known."""
    if profile.radio is None or position is None:
        return None
    bx, by = profile.radio.base_station
    return math.hypot(position[0] - bx, position[1] - by)


def publish_stats(session: Any, state: LinkState, stop: threading.Event) -> None:
    """Each direction's counts on ``pcsa/_link/{direction}/stats`` once a second (the
    recorder records them, Foxglove shows them)."""

    publishers = {d: session.declare_publisher(link_stats_key(d)) for d in state.emulators}
    while not stop.wait(1.0):
        with state.lock:
            now = state.now()
            counts = {d: e.stats.to_dict(e.queue_depth(now)) for d, e in state.emulators.items()}
        for direction, data in counts.items():
            try:
                publishers[direction].put(_stats_message(direction, data))
            except Exception:  # one bad count must not end the stats for good
                log.exception("link: could not publish the %s stats", direction)


def _stats_message(direction: str, data: dict[str, Any]) -> bytes:

    latency = {  # no delivery yet: no percentile (None, not NaN, on the wire)
        k: v if v is not None and math.isfinite(v) else None for k, v in data["latency_ms"].items()
    }
    return encode(
        LinkStatsMessage.model_validate({**data, "latency_ms": latency, "direction": direction})
    )
