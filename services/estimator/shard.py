"""Estimator shards: K estimator processes split a fleet, and take over a dead one's robots.

A shard (``--shard NAME``, with a ``state_dir`` of its own) announces itself with a
Zenoh liveliness token on ``pcsa/_estimators/{name}`` and watches the others' tokens. Each
robot belongs to one live shard, by rendezvous hashing (``pcsa_link.world.fleet.owner``), which
every shard computes alike from the same set of live shards; so when a shard dies (its token
goes with its session, at once for a killed process) only its robots move, each to the shard
ranking next for it.

Every shard receives the whole fleet's telemetry. A robot's messages go to the filter worker
when the shard serves it, and otherwise into a bounded backlog (the last ``backlog_seconds``).
On taking a robot over, the worker resumes its filter from the checkpoint the previous owner
wrote and sent over Zenoh (``services.estimator.exchange``; kept in this shard's
``state_dir/robots/{id}.ckpt``, at most ``checkpoint_every`` old), applies the backlog's
messages that came after it, then goes on live: no telemetry is lost to a failover. A new
shard that finds others alive keeps backlogs for ``shard_warmup`` seconds before it announces
itself, so that the robots it then takes over from them resume with no gap either. A robot
handed to another shard is checkpointed at once and dropped.

Each shard also answers ``pcsa/{id}/estimate/api/{what}`` queries for the robots it serves
(``services.estimator.queries``): the pose API front (``services.front.main``) asks there.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pcsa_link.world.fleet import owner
from protocols.keys import SHARDS, robot_id_of, shard_key

__all__ = ["FleetMembership", "ShardRouter"]

log = logging.getLogger("pcsa_link.estimator")


class ShardRouter:
    """Which robots this shard serves, and the backlog of the others' telemetry. Thread-safe:
    Zenoh's callbacks route, the worker takes backlogs."""

    def __init__(
        self,
        name: str,
        backlog_seconds: float,
        clock: Callable[[], float] = time.monotonic,
        on_change: Callable[[], None] | None = None,
        max_robots: int = 1024,
        max_bytes: int = 256 * 2**20,
    ) -> None:
        self.name = name
        self.backlog_seconds = backlog_seconds
        # a flood of invented robot ids cannot grow the backlogs, or the ownership cache,
        # without bound: past these, messages are dropped and counted
        self.max_robots, self.max_bytes = max_robots, max_bytes
        self.backlog_bytes = 0
        self.backlog_dropped = 0
        self.others: set[str] = set()
        self.announced = False
        self.previous: set[str] = set()  # the shards alive before the last change
        self._clock = clock
        self.on_change = on_change  # told when the split may have changed (the worker's)
        self._owned: dict[str, bool] = {}  # robot → served here, for the current membership
        self._backlog: dict[str, deque[tuple[float, str, bytes]]] = {}
        self._lock = threading.Lock()

    def live(self) -> set[str]:
        """The shards robots are split among: the others, and this one once it has announced
        itself (or while no other is alive: then it serves everything at once)."""
        mine = {self.name} if self.announced or not self.others else set()
        return self.others | mine

    def owns(self, robot_id: str) -> bool:
        with self._lock:
            owned = self._owned.get(robot_id)
            if owned is None:
                owned = owner(robot_id, self.live()) == self.name
                if len(self._owned) < self.max_robots:
                    self._owned[robot_id] = owned
            return owned

    def route(self, key: str, payload: bytes) -> bool:
        """True: give the message to the filter; False: kept in the robot's backlog."""
        robot_id = robot_id_of(key)
        if robot_id is None or key.endswith("/robot/key") or self.owns(robot_id):
            return True  # every shard learns every robot's session keys: it may take one over
        if "/truth/" in key:
            return False  # a simulated robot's truth: for the live map of its owner only
        now = self._clock()
        with self._lock:
            backlog = self._backlog.get(robot_id)
            full = self.backlog_bytes + len(payload) > self.max_bytes
            if full or (backlog is None and len(self._backlog) >= self.max_robots):
                self.backlog_dropped += 1
                return False
            if backlog is None:
                backlog = self._backlog[robot_id] = deque()
            backlog.append((now, key, payload))
            self.backlog_bytes += len(payload)
            while backlog and now - backlog[0][0] > self.backlog_seconds:
                self.backlog_bytes -= len(backlog.popleft()[2])
        return False

    def take_backlog(self, robot_id: str) -> list[tuple[str, bytes]]:
        with self._lock:
            backlog = self._backlog.pop(robot_id, deque())
            self.backlog_bytes -= sum(len(payload) for _, _, payload in backlog)
        return [(key, payload) for _, key, payload in backlog]

    def change(self, joined: str | None = None, left: str | None = None) -> None:
        """A shard's token appeared or went (this shard's own is not counted as another)."""
        with self._lock:
            before = self.live()
            if joined and joined != self.name:
                self.others.add(joined)
            if left:
                self.others.discard(left)
            after = self.live()
            if after == before:
                return
            self.previous = before
            self._owned.clear()
        log.info("shards alive: %s", ", ".join(sorted(after)) or "none")
        if self.on_change is not None:
            self.on_change()

    def previous_owner(self, robot_id: str) -> str | None:
        """The shard that served ``robot_id`` before the last change of the shards alive."""
        with self._lock:
            return owner(robot_id, self.previous)

    def announce(self) -> None:
        with self._lock:
            self.previous = self.live()
            self.announced = True
            self._owned.clear()
        if self.on_change is not None:
            self.on_change()


class FleetMembership:
    """This shard in the fleet over Zenoh: the others' tokens watched (those alive now read
    first, so the split is right from the first message), its own declared after ``warmup``
    seconds. ``close`` leaves."""

    def __init__(self, session: Any, router: ShardRouter, warmup: float) -> None:
        self.router = router
        self.token: Any = None
        self._session = session
        for reply in session.liveliness().get(shard_key("*"), timeout=2.0):
            if reply.ok is not None:
                router.change(joined=_shard_of(str(reply.ok.key_expr)))
        self._subscriber = session.liveliness().declare_subscriber(
            shard_key("*"), self._on_token, history=True
        )
        # alone, there is no robot to take over from anyone: no backlog to wait for
        self._timer = threading.Timer(warmup if router.others else 0.0, self._announce)
        self._timer.daemon = True
        self._timer.start()

    def _on_token(self, sample: Any) -> None:
        import zenoh

        name = _shard_of(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.PUT:
            self.router.change(joined=name)
        else:
            log.warning("shard %s is gone: its robots move to the shards alive", name)
            self.router.change(left=name)

    def _announce(self) -> None:
        self.token = self._session.liveliness().declare_token(shard_key(self.router.name))
        self.router.announce()
        log.info("shard %s announced on %s", self.router.name, shard_key(self.router.name))

    def close(self) -> None:
        self._timer.cancel()
        if self.token is not None:
            self.token.undeclare()
        self._subscriber.undeclare()


def _shard_of(key: str) -> str:
    return key.removeprefix(SHARDS + "/")
