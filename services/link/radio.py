"""The link as a radio between two Zenoh networks: the only path between a ground network and
a robot network, for any application, every key unchanged.

For each route (``routes.py``) the link's session on the near side subscribes to the route's
key expression, answers queries on it and watches its liveliness tokens; what arrives goes
through the emulator in force (``LinkState.route_emulator``) and, when its delivery is due
(``scheduler.py``), is published by the link's session on the far side:

- a sample with its payload bytes, encoding, attachment, kind (put or delete), congestion
  control, priority, express flag, timestamp (when the source stamps its samples) and source
  info (its publisher's id and sequence number: zenoh.ext's sample-miss detection on the far
  side then reports the samples the link lost), on the same key;
- a query with its selector, payload, encoding and attachment, asked on the far side; each
  reply comes back through the opposite direction's emulator;
- a liveliness token declared on the far side while it is alive on the near one. The radio
  also carries a keep-alive for each mirrored token every quarter lease: a token the far side
  has not heard of for ``liveliness_lease`` seconds (an outage, heavy loss) is undeclared
  there, and declared again when the radio carries its keep-alive once more.

Loops are impossible: subscribers and queryables take remote samples and queries only
(``Locality.REMOTE``: never the link's own publications on that side), tokens the link
declared itself are recognised by key, and where routes of one direction overlap, the first
route that covers a key carries it (once).
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from pcsa_link.radio.profile import LinkProfile
from protocols.keys import robot_id_of
from services.link.routes import Direction, Route
from services.link.scheduler import Action, Scheduler
from services.link.settings import SIDES, LinkSettings
from services.link.state import LinkState

log = logging.getLogger("pcsa_link.link")

__all__ = ["NEAR_FAR", "RadioBridge", "open_bridge", "radio_distance", "truth_position"]

NEAR_FAR = {Direction.UPLINK: ("ground", "robot"), Direction.DOWNLINK: ("robot", "ground")}
INTO = {far: direction for direction, (_, far) in NEAR_FAR.items()}  # side → direction into it
KEEPALIVE = b"\0" * 16  # the size of a liveliness keep-alive on the radio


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


class RadioBridge:
    """The link between the sessions ``sessions["ground"]`` and ``sessions["robot"]``."""

    def __init__(
        self,
        sessions: dict[str, Any],
        state: LinkState,
        lease: float = 10.0,
        query_timeout: float = 10.0,
    ) -> None:
        import zenoh

        self._zenoh = zenoh
        self.sessions = sessions
        self.state = state
        self.routes: tuple[Route, ...] = state.routes
        self.lease = lease
        self.query_timeout = query_timeout
        self.malformed_truth = 0
        self._positions: dict[str, tuple[float, float]] = {}
        self._owners: dict[tuple[Direction, str], int | None] = {}
        self._publishers: dict[tuple[str, str, str, str, bool], Any] = {}
        self._keys = [zenoh.KeyExpr(route.key_expr) for route in self.routes]
        self.scheduler = Scheduler(state)
        self._queries = ThreadPoolExecutor(8, thread_name_prefix="link-query")
        # liveliness: tokens alive at their source (side → key → route) and mirrored (side →
        # key → token, None while being declared); when each mirrored one was last heard of
        self._tokens_lock = threading.Lock()
        self._alive: dict[str, dict[str, int]] = {"ground": {}, "robot": {}}
        self._mirrored: dict[str, dict[str, Any]] = {"ground": {}, "robot": {}}
        self._heard: dict[str, dict[str, float]] = {"ground": {}, "robot": {}}
        self._declared: list[Any] = []
        for index, route in enumerate(self.routes):
            self._declare(index, route)
        self._stop = threading.Event()
        self._keeper = threading.Thread(target=self._keep_alive, name="link-tokens", daemon=True)
        self._keeper.start()
        state.workers["liveliness"] = self._keeper.is_alive

    def _declare(self, index: int, route: Route) -> None:
        near = self.sessions[NEAR_FAR[route.direction][0]]
        remote = self._zenoh.Locality.REMOTE
        self._declared += [
            near.declare_subscriber(
                route.key_expr, lambda s: self._on_sample(index, s), allowed_origin=remote
            ),
            near.declare_queryable(
                route.key_expr, lambda q: self._on_query(index, q), allowed_origin=remote
            ),
            near.liveliness().declare_subscriber(
                route.key_expr, lambda s: self._on_token(index, s), history=True
            ),
        ]

    # -- routing -------------------------------------------------------------------------
    def _owner(self, direction: Direction, key: str) -> int | None:
        """The first route of ``direction`` whose key expression meets ``key``: the one
        that carries it where routes overlap."""
        owner = self._owners.get((direction, key), -1)
        if owner == -1:
            owner = next(
                (
                    i
                    for i, route in enumerate(self.routes)
                    if route.direction == direction and self._keys[i].intersects(key)
                ),
                None,
            )
            if len(self._owners) > 100_000:  # keys seen are unbounded: start again
                self._owners.clear()
            self._owners[(direction, key)] = owner
        return owner

    def _send(
        self,
        direction: Direction,
        index: int | None,
        key: str,
        payload: bytes,
        action: Action,
        sample: bool = False,
    ) -> float | None:
        """``payload`` across ``direction`` (on route ``index``, or as a reply), ``action``
        run on each delivery; the last delivery's due time, None if the radio lost it.
        ``sample``: counted in the route's samples delivered or dropped."""
        robot = robot_id_of(key) or ""
        kind = key.rsplit("/", 1)[-1]
        with self.state.lock:
            now = self.state.now()
            generation = self.state.generation
            if index is not None and self.routes[index].simulation:
                deliveries = [(now, payload)]  # a simulator's truth: never impaired
            else:
                if index is None:
                    emulator = self.state.emulator_for(direction, kind, robot)
                else:
                    emulator = self.state.route_emulator(index, kind, robot)
                distance = radio_distance(self._positions.get(robot), emulator.profile)
                deliveries = [(d.time, d.payload) for d in emulator.submit(now, payload, distance)]
            if sample and index is not None:
                counts = self.state.route_counts[index]
                counts.delivered += len(deliveries)
                counts.dropped += not deliveries
        for due, data in deliveries:
            self.scheduler.schedule(due, action, data, generation)
        return max((due for due, _ in deliveries), default=None)

    # -- samples ---------------------------------------------------------------------------
    def _on_sample(self, index: int, sample: Any) -> None:
        route = self.routes[index]
        key = str(sample.key_expr)
        if self._owner(route.direction, key) != index:
            return  # an earlier route of this direction carries it
        with self.state.lock:
            self.state.route_counts[index].samples += 1
        payload = sample.payload.to_bytes()
        if route.simulation and key.endswith("/truth/pose"):
            self._track(key, payload)
        publisher = self._publisher(NEAR_FAR[route.direction][1], key, sample)
        extra = {
            "attachment": sample.attachment.to_bytes() if sample.attachment is not None else None,
            "timestamp": sample.timestamp,  # the source's, when its session stamps samples
            "source_info": sample.source_info,  # the publisher's, so its gaps show there
        }
        if sample.kind == self._zenoh.SampleKind.DELETE:
            self._send(
                route.direction, index, key, payload, lambda _: publisher.delete(**extra), True
            )
        else:
            encoding = sample.encoding
            self._send(
                route.direction,
                index,
                key,
                payload,
                lambda data: publisher.put(data, encoding=encoding, **extra),
                True,
            )

    def _publisher(self, side: str, key: str, sample: Any) -> Any:
        """A publisher on ``side`` for ``key`` with the sample's congestion control,
        priority and express flag, declared once (a put through a declared publisher costs
        less than one through the session)."""
        cc, priority, express = sample.congestion_control, sample.priority, sample.express
        slot = (side, key, str(cc), str(priority), bool(express))
        publisher = self._publishers.get(slot)
        if publisher is None:
            if len(self._publishers) >= 10_000:  # keys are unbounded: start again
                for old in self._publishers.values():
                    old.undeclare()
                self._publishers.clear()
            publisher = self._publishers[slot] = self.sessions[side].declare_publisher(
                key, congestion_control=cc, priority=priority, express=express
            )
        return publisher

    def _track(self, key: str, payload: bytes) -> None:
        position = truth_position(payload)
        robot = robot_id_of(key)
        if position is None or robot is None:
            self.malformed_truth += 1
        else:
            self._positions[robot] = position

    # -- queries ---------------------------------------------------------------------------
    def _on_query(self, index: int, query: Any) -> None:
        route = self.routes[index]
        if self._owner(route.direction, str(query.key_expr)) != index:
            query.drop()
            return
        with self.state.lock:
            self.state.route_counts[index].queries += 1
        payload = query.payload.to_bytes() if query.payload is not None else b""

        def ask(data: bytes) -> None:  # not in the delivery thread: a get waits for replies
            self._queries.submit(self._ask, index, query, data)

        due = self._send(route.direction, index, str(query.key_expr), payload, ask)
        if due is None:
            query.drop()  # lost on the way: the asker sees no reply (its own timeout)

    def _ask(self, index: int, query: Any, payload: bytes) -> None:
        """The query asked on the far side; each reply back through the other direction;
        the query finished once its last reply is delivered."""
        route = self.routes[index]
        far = self.sessions[NEAR_FAR[route.direction][1]]
        back = INTO[NEAR_FAR[route.direction][0]]  # the replies' way: into the near side
        attachment = query.attachment.to_bytes() if query.attachment is not None else None
        last = 0.0
        try:
            replies = far.get(
                str(query.selector),
                payload=payload or None,
                encoding=query.encoding if payload else None,
                attachment=attachment,
                timeout=self.query_timeout,
                consolidation=self._zenoh.ConsolidationMode.NONE,
            )
            for reply in replies:
                due = self._send(back, None, str(query.key_expr), *self._answer(query, reply))
                if due is not None:
                    with self.state.lock:
                        self.state.route_counts[index].replies += 1
                    last = max(last, due)
        finally:
            self.scheduler.schedule(last, lambda _: query.drop(), b"", self.state.generation)

    def _answer(self, query: Any, reply: Any) -> tuple[bytes, Action]:
        """A reply's payload and what delivering it does: the same reply to ``query``."""
        if reply.ok is None:
            error = reply.err
            encoding = error.encoding
            return error.payload.to_bytes(), lambda data: query.reply_err(data, encoding=encoding)
        sample = reply.ok
        key = str(sample.key_expr)
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        if sample.kind == self._zenoh.SampleKind.DELETE:
            return b"", lambda _: query.reply_del(key, attachment=attachment)
        encoding = sample.encoding
        return sample.payload.to_bytes(), lambda data: query.reply(
            key, data, encoding=encoding, attachment=attachment
        )

    # -- liveliness ------------------------------------------------------------------------
    def _on_token(self, index: int, sample: Any) -> None:
        route = self.routes[index]
        near, far = NEAR_FAR[route.direction]
        key = str(sample.key_expr)
        alive = sample.kind == self._zenoh.SampleKind.PUT
        with self._tokens_lock:
            if key in self._mirrored[near]:
                return  # a token the link itself declared on this side
            if self._owner(route.direction, key) != index:
                return
            if alive:
                self._alive[near][key] = index
            else:
                self._alive[near].pop(key, None)
        self._send(route.direction, index, key, KEEPALIVE, self._mirror_action(far, key, alive))

    def _mirror_action(self, side: str, key: str, alive: bool) -> Action:
        def action(_: bytes) -> None:
            if alive:
                self._heard_of(side, key)
            else:
                self._undeclare(side, key)

        return action

    def _heard_of(self, side: str, key: str) -> None:
        """The radio carried word that ``key`` lives: declared on ``side`` if it is not."""
        source = NEAR_FAR[INTO[side]][0]
        with self._tokens_lock:
            index = self._alive[source].get(key)
            if index is None:
                return  # it went away at its source meanwhile
            self._heard[side][key] = self.state.now()
            if key in self._mirrored[side]:
                return
            self._mirrored[side][key] = None  # before declaring: our own token is then known
        token = self.sessions[side].liveliness().declare_token(key)
        with self._tokens_lock:
            self._mirrored[side][key] = token
            with self.state.lock:
                self.state.route_counts[index].tokens += 1

    def _undeclare(self, side: str, key: str, expired: bool = False) -> None:
        with self._tokens_lock:
            token = self._mirrored[side].get(key)
            if token is None:
                return
            self._heard[side].pop(key, None)
        token.undeclare()
        with self._tokens_lock:
            self._mirrored[side].pop(key, None)
            index = self._owner(INTO[side], key)
        if index is not None:
            with self.state.lock:
                counts = self.state.route_counts[index]
                counts.tokens -= 1
                counts.tokens_expired += expired

    def _keep_alive(self) -> None:
        """Every quarter lease: a keep-alive across the radio for each token alive at its
        source; each mirrored token not heard of for a lease undeclared."""
        while not self._stop.wait(self.lease / 4):
            with self._tokens_lock:
                alive = [(key, i) for keys in self._alive.values() for key, i in keys.items()]
            for key, index in alive:
                route = self.routes[index]
                far = NEAR_FAR[route.direction][1]
                self._send(
                    route.direction, index, key, KEEPALIVE, self._mirror_action(far, key, True)
                )
            now = self.state.now()
            with self._tokens_lock:
                silent = [
                    (side, key)
                    for side, heard in self._heard.items()
                    for key, last in heard.items()
                    if now - last > self.lease
                ]
            for side, key in silent:
                log.info(
                    "link: liveliness token %s not heard of for %g s: undeclared", key, self.lease
                )
                self._undeclare(side, key, expired=True)

    def close(self) -> None:
        self._stop.set()
        self._keeper.join(timeout=5)
        self.scheduler.close()
        for entity in [*self._declared, *self._publishers.values()]:
            entity.undeclare()
        self._queries.shutdown(wait=False, cancel_futures=True)
        for side in ("ground", "robot"):
            for key in list(self._mirrored[side]):
                self._undeclare(side, key)


def open_bridge(settings: LinkSettings, state: LinkState) -> tuple[RadioBridge, Callable[[], None]]:
    """Both sides' sessions and the radio between them; the callable closes it all."""
    sessions = {}
    try:
        for side in SIDES:
            sessions[side] = settings.open_side(side)
    except BaseException:
        for session in sessions.values():
            session.close()
        raise
    bridge = RadioBridge(sessions, state, settings.liveliness_lease, settings.query_timeout)

    def close() -> None:
        bridge.close()
        for session in sessions.values():
            session.close()

    return bridge, close
