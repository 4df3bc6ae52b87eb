"""A shard's telemetry, robot by robot: a subscriber for each robot it serves, the robots it
hears of, and the history it asks for when it takes one over.

Each robot's telemetry publishers are ``zenoh.ext``'s advanced publishers
(``services.common.shell.Publishers``): each declares a liveliness token (publisher detection)
and keeps its last ``--telemetry-history`` samples in a cache that answers queries on
``pcsa/{id}/robot/{kind}/@adv/**`` (``protocols.keys.history_key``); the link carries the tokens
down and the queries up, the replies down. A shard learns of a robot from those tokens, opens
a subscriber to it only while it serves it (so the hub routes it none of the other robots'
samples), and, taking one over, asks its publishers for what they hold.

Why the history is asked for here and not by ``zenoh.ext``'s advanced subscriber: across the
link a reply reaches the shard without the publisher's source info (zenoh-python 1.10.2's
``Query.reply`` takes none, so the link cannot pass it on), and the advanced subscriber can
then neither order the replies against live samples nor recognise a repeat. Our messages carry
their own session, sequence number and telemetry time: the core skips what its checkpoint
covers and applies the rest in telemetry-time order (``EstimatorCore.replay``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from protocols.keys import DOWNLINK_KINDS, history_key, publisher_tokens_key, robot_id_of
from services.estimator.shard import ShardRouter

__all__ = ["RobotFeeds"]

log = logging.getLogger("pcsa_link.estimator")


class RobotFeeds:
    """``subscribe(robot_id)``: the subscribers that bring one robot's telemetry to the
    worker. ``sync`` and ``history`` are the worker's; the token callback is Zenoh's."""

    def __init__(
        self,
        session: Any,
        router: ShardRouter,
        subscribe: Callable[[str], list[Any]],
        timeout: float = 1.0,
    ) -> None:
        import zenoh

        self._zenoh = zenoh
        self._session = session
        self._router = router
        self._subscribe = subscribe
        self.timeout = timeout
        self.open: dict[str, list[Any]] = {}  # robot → its subscribers, while served here
        self.history_replies = 0  # replies to this shard's history queries, every robot
        self._tokens = session.liveliness().declare_subscriber(
            publisher_tokens_key("*"), self._on_token, history=True
        )

    def _on_token(self, sample: Any) -> None:
        if sample.kind == self._zenoh.SampleKind.PUT:
            robot_id = robot_id_of(str(sample.key_expr))
            if robot_id is not None:
                self._router.learn(robot_id)

    def sync(self, served: set[str]) -> list[str]:
        """A feed for each robot in ``served``, none for any other; the robots whose feeds
        were opened now."""
        opened = sorted(served - self.open.keys())
        for robot_id in opened:
            self.open[robot_id] = self._subscribe(robot_id)
            log.info("robot %s: its telemetry subscribed to (this shard serves it)", robot_id)
        for robot_id in sorted(self.open.keys() - served):
            for subscriber in self.open.pop(robot_id):
                subscriber.undeclare()
        return opened

    def history(self, robots: list[str]) -> dict[str, list[tuple[str, bytes]]]:
        """What each robot's telemetry publishers still hold, as (key, payload), each
        publisher's oldest first. Asked after the robot's feed is open (the feed then brings
        whatever the caches did not hold yet) and all at once: each query waits ``timeout``
        at most, a lost one (the link loses queries as it loses samples) costs that once per
        takeover, and what it would have brought is counted lost. Every telemetry kind's,
        the session keys' handshakes too (a shard that has just started has heard none yet);
        a reply on another robot's key is the core's to drop (``EstimatorCore.replay``)."""
        pending = [
            (
                robot_id,
                self._session.get(
                    history_key(robot_id, kind),
                    accept_replies=self._zenoh.ReplyKeyExpr.ANY,  # replies on the topic's key
                    consolidation=self._zenoh.ConsolidationMode.NONE,  # every sample, in order
                    timeout=self.timeout,
                ),
            )
            for robot_id in robots
            for kind in DOWNLINK_KINDS
        ]
        held: dict[str, list[tuple[str, bytes]]] = {robot_id: [] for robot_id in robots}
        for robot_id, replies in pending:
            for reply in replies:
                sample = reply.ok
                if sample is None or sample.kind != self._zenoh.SampleKind.PUT:
                    continue
                held[robot_id].append((str(sample.key_expr), sample.payload.to_bytes()))
        self.history_replies += sum(len(kept) for kept in held.values())
        return held

    def close(self) -> None:
        self._tokens.undeclare()
        self.sync(set())
