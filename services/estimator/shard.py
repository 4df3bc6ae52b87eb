"""Estimator shards: K estimator processes split a fleet, and take over a dead one's robots.

A shard (``--shard NAME``, with a ``state_dir`` of its own) announces itself with a
Zenoh liveliness token on ``pcsa/_estimators/{name}`` and watches the others' tokens. Each
robot belongs to one live shard, by rendezvous hashing (``pcsa_link.world.fleet.owner``), which
every shard computes alike from the same set of live shards; so when a shard dies (its token
goes with its session, at once for a killed process) only its robots move, each to the shard
ranking next for it.

A shard receives the telemetry of the robots it serves only: one subscriber per robot
(``services.estimator.feeds``), opened when the robot becomes its own and closed when it moves
on, so the hub routes none of the others' samples to it. It learns of robots from their
telemetry publishers' liveliness tokens (``zenoh.ext``'s publisher detection) and from the
session-key handshakes every shard receives. On taking a robot over, the worker resumes its
filter from the checkpoint the previous owner wrote and sent over Zenoh
(``services.estimator.exchange``; kept in this shard's ``state_dir/robots/{id}.ckpt``, at most
``checkpoint_every`` old), asks the robot's publishers for their history (``zenoh.ext``'s
publisher caches, across the link), applies what came after the checkpoint in telemetry-time
order, then goes on live: no telemetry is lost to a failover. A robot handed to another shard
is checkpointed at once and dropped.

Each shard also answers ``pcsa/{id}/estimate/api/{what}`` queries for the robots it serves
(``services.estimator.queries``): the pose API front (``services.front.main``) asks there.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from pcsa_link.world.fleet import owner
from protocols.keys import SHARDS, robot_id_of, shard_key

__all__ = ["FleetMembership", "ShardRouter"]

log = logging.getLogger("pcsa_link.estimator")


class ShardRouter:
    """Which robots this shard serves. Thread-safe: Zenoh's callbacks route and learn, the
    worker asks what it serves."""

    def __init__(
        self,
        name: str,
        on_change: Callable[[], None] | None = None,
        max_robots: int = 1024,
    ) -> None:
        self.name = name
        # a flood of invented robot ids cannot grow what it knows without bound: past this,
        # a robot is neither learnt nor cached
        self.max_robots = max_robots
        self.others: set[str] = set()
        self.announced = False
        self.previous: set[str] = set()  # the shards alive before the last change
        self.on_change = on_change  # told when the split may have changed (the worker's)
        self.robots: set[str] = set()  # the robots heard of (tokens, handshakes, telemetry)
        self._owned: dict[str, bool] = {}  # robot → served here, for the current membership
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

    def learn(self, robot_id: str) -> None:
        """A robot heard of; the worker is told of a new one (it may be this shard's)."""
        if robot_id in self.robots:  # every message's robot: no lock (the set only grows)
            return
        with self._lock:
            if robot_id in self.robots or len(self.robots) >= self.max_robots:
                return
            self.robots.add(robot_id)
        if self.on_change is not None:
            self.on_change()

    def served(self) -> set[str]:
        """The robots heard of that this shard serves now."""
        with self._lock:
            robots = set(self.robots)
        return {robot_id for robot_id in robots if self.owns(robot_id)}

    def route(self, key: str) -> bool:
        """True: give the message to the filter; False: another shard's robot (a sample
        still in flight from before a handover, or a ROS 2 robot's, whose topics reach every
        shard), dropped."""
        robot_id = robot_id_of(key)
        if robot_id is None:
            return True
        self.learn(robot_id)
        return key.endswith("/robot/key") or self.owns(robot_id)  # any robot's session keys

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
    first, so the split is right from the first message), then its own declared. ``close``
    leaves."""

    def __init__(self, session: Any, router: ShardRouter) -> None:
        self.router = router
        self.token: Any = None
        self._session = session
        for reply in session.liveliness().get(shard_key("*"), timeout=2.0):
            if reply.ok is not None:
                router.change(joined=_shard_of(str(reply.ok.key_expr)))
        self._subscriber = session.liveliness().declare_subscriber(
            shard_key("*"), self._on_token, history=True
        )
        self._announce()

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
        if self.token is not None:
            self.token.undeclare()
        self._subscriber.undeclare()


def _shard_of(key: str) -> str:
    return key.removeprefix(SHARDS + "/")
