"""The link's Zenoh bridge: every message on a routed key through the emulator in force for
its direction, robot and kind (``state.py``), delivered when its delay is due, or dropped and
counted; and the per-direction stats published once a second."""

from __future__ import annotations

import heapq
import json
import logging
import math
import threading
import time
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
from services.link.state import Direction, LinkState

log = logging.getLogger("pcsa_link.link")

__all__ = ["LinkBridge", "publish_stats"]


class LinkBridge:
    """Carries messages across the emulated link over Zenoh.

    Uplink: ``pcsa/*/ground/cmd`` → ``pcsa/{id}/robot/cmd``; downlink:
    ``pcsa/*/robot/{odom,scan,status}`` → ``pcsa/{id}/ground/…``. Each arriving message goes
    through its direction's emulator at the service clock's time; its deliveries wait in a
    heap and a scheduler thread publishes each at its due time. The robot's distance from the
    base station, for the radio model, comes from ``pcsa/{id}/truth/pose`` (a JSON object
    with numeric ``x`` and ``y``; anything else there is counted and ignored).
    """

    def __init__(self, session: Any, state: LinkState) -> None:
        self.session = session
        self.state = state
        self.malformed_truth = 0
        self._positions: dict[str, tuple[float, float]] = {}
        self._publishers = Publishers(session)
        self._heap: list[tuple[float, int, int, str, bytes]] = []  # due, order, generation, …
        self._counter = 0
        self._wake = threading.Condition()
        self._closing = False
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
        self.delivery_restarts = 0
        self._thread = threading.Thread(target=self._run, name="link-scheduler", daemon=True)
        self._thread.start()
        state.workers["delivery"] = self._thread.is_alive
        state.restarts["delivery"] = lambda: self.delivery_restarts

    def _on_truth(self, sample: Any) -> None:
        parsed = str(sample.key_expr).split("/")
        try:
            data = json.loads(sample.payload.to_bytes())
            x, y = float(data["x"]), float(data["y"])
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError("not finite")
        except (ValueError, KeyError, TypeError, RecursionError):  # deep nesting included
            self.malformed_truth += 1
            return
        self._positions[parsed[1]] = (x, y)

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
            distance = self._distance(robot_id, emulator.profile)
            deliveries = emulator.submit(now, payload, distance)
            generation = self.state.generation
        if not deliveries:
            return
        with self._wake:
            for delivery in deliveries:
                self._counter += 1
                entry = (delivery.time, self._counter, generation, target, delivery.payload)
                heapq.heappush(self._heap, entry)
            self._wake.notify()

    def _distance(self, robot_id: str, profile: LinkProfile) -> float | None:
        if profile.radio is None or robot_id not in self._positions:
            return None
        x, y = self._positions[robot_id]
        bx, by = profile.radio.base_station
        return math.hypot(x - bx, y - by)

    def _run(self) -> None:
        """The delivery loop, supervised: an error in it is logged and the loop restarted
        (after a tenth of a second, so a persistent fault cannot spin), never silent."""
        while True:
            try:
                self._deliver()
                return
            except Exception:
                self.delivery_restarts += 1
                log.exception("the link's delivery loop failed: restarting it")
                time.sleep(0.1)

    def _deliver(self) -> None:
        while True:
            with self._wake:
                while not self._closing and (not self._heap or self._heap[0][0] > self.state.now()):
                    timeout = self._heap[0][0] - self.state.now() if self._heap else None
                    self._wake.wait(timeout)
                if self._closing:
                    return
                _, _, generation, key, payload = heapq.heappop(self._heap)
            if generation != self.state.generation:
                continue  # scheduled before a /reset: flushed
            self._publishers.put(key, payload)

    def pending(self) -> int:
        with self._wake:
            return len(self._heap)

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(timeout=5)
        for subscriber in self._subscribers:
            subscriber.undeclare()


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
