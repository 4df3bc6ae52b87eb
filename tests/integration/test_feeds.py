"""A shard's feeds against ``zenoh.ext``'s own advanced publisher, across the link with its
default routes: the shard hears of a robot from the publisher's liveliness token, and its
history query gets the publisher's cache, in order, from the robot's network."""

from __future__ import annotations

import threading

import pytest
import zenoh

from protocols.keys import robot_key
from services.common.processes import wait_until
from services.common.shell import Publishers
from services.estimator.feeds import RobotFeeds
from services.estimator.shard import ShardRouter
from services.link.routes import DEFAULT_ROUTES
from services.link.testing import two_networks

pytestmark = pytest.mark.integration


def test_a_shard_hears_of_robots_and_gets_their_publishers_caches_across_the_link():
    with (
        two_networks(DEFAULT_ROUTES) as net,
        zenoh.open(zenoh.Config.from_json5(net.client_config("ground"))) as ground,
        zenoh.open(zenoh.Config.from_json5(net.client_config("robot"))) as robot,
    ):
        r7, r8 = Publishers(robot, history=20), Publishers(robot, history=5)
        for i in range(30):  # the cache keeps the last 20
            r7.put(robot_key("r7", "odom"), b"o%d" % i)
        for i in range(3):
            r7.put(robot_key("r7", "scan"), b"s%d" % i)
        r8.put(robot_key("r8", "odom"), b"theirs")
        router = ShardRouter("estimator-1")
        received: list[bytes] = []
        lock = threading.Lock()

        def on(sample: zenoh.Sample) -> None:
            with lock:
                received.append(sample.payload.to_bytes())

        subscribe = lambda robot_id: [ground.declare_subscriber(robot_key(robot_id, "*"), on)]  # noqa: E731
        feeds = RobotFeeds(ground, router, subscribe)
        wait_until(lambda: router.robots == {"r7", "r8"}, 30.0, "both robots heard of")
        assert feeds.sync({"r7"}) == ["r7"] and feeds.sync({"r7"}) == []
        held = feeds.history(["r7"])["r7"]
        assert all(key.startswith("pcsa/r7/robot/") for key, _ in held)  # never r8's
        assert [p for k, p in held if k.endswith("/odom")] == [b"o%d" % i for i in range(10, 30)]
        assert [p for k, p in held if k.endswith("/scan")] == [b"s0", b"s1", b"s2"]
        assert feeds.history_replies == 23

        def live() -> bool:  # the feed is open: what the robot publishes now comes live
            r7.put(robot_key("r7", "odom"), b"live")
            with lock:
                return b"live" in received

        wait_until(live, 30.0, "r7's live telemetry through its feed", interval=0.2)
        with lock:
            assert b"theirs" not in received  # r8's feed was never opened
        assert feeds.sync(set()) == [] and feeds.open == {}
        feeds.close()
