"""The link as a radio between two Zenoh networks (two routers, not meshed), with clients we
did not write: a ROS 2 message serialised by ``rosbags`` with ``rmw_zenoh``'s attachment made
by ``zenoh.ext.z_serialize``, and the ``zenoh`` command-line client from PyPI."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

from services.common.processes import wait_until
from services.link.testing import two_networks

pytestmark = pytest.mark.integration

LEASE = 2.0  # s: a short liveliness lease, so an outage longer than it is quick to make
TWIST = "geometry_msgs/msg/Twist"
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
CMD_VEL = f"0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"  # rmw_zenoh's key


@pytest.fixture(scope="module")
def net():
    with two_networks(["uplink=**", "downlink=**"], lease=LEASE) as networks:
        yield networks


@pytest.fixture(autouse=True)
def _fresh_link(net):
    yield
    net.link.reset()


@pytest.fixture
def ground(net):
    with zenoh.open(zenoh.Config.from_json5(net.client_config("ground"))) as session:
        yield session


@pytest.fixture
def robot(net):
    with zenoh.open(zenoh.Config.from_json5(net.client_config("robot"))) as session:
        yield session


class Inbox:
    """Samples received by a subscriber, thread-safe."""

    def __init__(self, session, key: str) -> None:
        self.samples: list[zenoh.Sample] = []
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(key, self._add)

    def _add(self, sample) -> None:
        with self._lock:
            self.samples.append(sample)

    def arrived(self) -> list[str]:
        with self._lock:
            return [str(s.key_expr) for s in self.samples]

    def __len__(self) -> int:
        with self._lock:
            return len(self.samples)


@contextmanager
def _sides(net):
    with (
        zenoh.open(zenoh.Config.from_json5(net.client_config("ground"))) as ground,
        zenoh.open(zenoh.Config.from_json5(net.client_config("robot"))) as robot,
    ):
        yield ground, robot


def _crossing(net, session, key: str, inbox: Inbox, timeout: float = 30.0) -> None:
    """Wait until the link carries ``key`` from ``session`` to ``inbox``'s side (the link's
    subscriptions reach the routers some time after it starts)."""
    marks = 0

    def arrived() -> bool:
        nonlocal marks
        marks += 1
        session.put(key, f"probe {marks}".encode())
        return key in inbox.arrived()

    wait_until(arrived, timeout, f"{key} to cross the link")


def test_a_ros2_twist_made_by_rosbags_crosses_byte_identical_with_its_attachment(
    net, ground, robot
):
    store = get_typestore(Stores.ROS2_JAZZY)
    Twist, Vector3 = store.types[TWIST], store.types["geometry_msgs/msg/Vector3"]
    message = Twist(linear=Vector3(x=0.5, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.3))
    cdr = bytes(store.serialize_cdr(message, TWIST))
    gid = bytes(range(16))
    attachment = zenoh.ext.z_serialize((zenoh.ext.Int64(7), zenoh.ext.Int64(123_456_789), gid))
    inbox = Inbox(robot, "0/r1/cmd_vel/**")
    _crossing(net, ground, "0/r1/cmd_vel/probe", inbox)
    ground.put(
        CMD_VEL,
        cdr,
        attachment=attachment,
        encoding=zenoh.Encoding("application/cdr"),
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        express=True,
    )
    wait_until(lambda: CMD_VEL in inbox.arrived(), 10.0, "the Twist to cross")
    sample = next(s for s in inbox.samples if str(s.key_expr) == CMD_VEL)
    assert sample.payload.to_bytes() == cdr and cdr[:4] == b"\x00\x01\x00\x00"
    assert sample.attachment.to_bytes() == attachment.to_bytes()
    fields = tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes]  # rmw_zenoh's: seq, stamp, gid
    assert len(sample.attachment.to_bytes()) == 33
    assert zenoh.ext.z_deserialize(fields, sample.attachment) == (7, 123_456_789, gid)
    assert str(sample.encoding) == "application/cdr"
    assert sample.priority == zenoh.Priority.REAL_TIME and sample.express
    assert sample.congestion_control == zenoh.CongestionControl.BLOCK
    twist = store.deserialize_cdr(sample.payload.to_bytes(), TWIST)
    assert (twist.linear.x, twist.angular.z) == (0.5, 0.3)


def test_a_delete_crosses_as_a_delete(net, ground, robot):
    inbox = Inbox(robot, "demo/del/**")
    _crossing(net, ground, "demo/del/probe", inbox)
    ground.delete("demo/del/gone")
    wait_until(lambda: "demo/del/gone" in inbox.arrived(), 10.0, "the delete to cross")
    gone = [s for s in inbox.samples if str(s.key_expr) == "demo/del/gone"]
    assert [s.kind for s in gone] == [zenoh.SampleKind.DELETE]


def _zenoh_cli(net, side: str, *args: str) -> list[str]:
    endpoint = net.ground if side == "ground" else net.robot
    zenoh_cli = Path(sys.executable).with_name("zenoh")
    return [
        str(zenoh_cli),
        "--mode",
        "client",
        "--connect",
        endpoint,
        "--cfg",
        "scouting/multicast/enabled:false",
        *args,
    ]


def test_the_zenoh_command_line_client_publishes_on_one_side_and_we_receive_on_the_other(
    net, ground, robot
):
    inbox = Inbox(robot, "cli/**")
    _crossing(net, ground, "cli/probe", inbox)
    subprocess.run(
        _zenoh_cli(net, "ground", "put", "-k", "cli/hello", "-v", "from zenoh-cli"),
        check=True,
        timeout=60,
        capture_output=True,
    )
    wait_until(lambda: "cli/hello" in inbox.arrived(), 10.0, "zenoh-cli's put to cross")
    sample = next(s for s in inbox.samples if str(s.key_expr) == "cli/hello")
    assert sample.payload.to_bytes() == b"from zenoh-cli"


def test_with_half_the_uplink_lost_about_half_arrive(net, ground, robot):
    inbox = Inbox(robot, "loss/**")
    _crossing(net, ground, "loss/probe", inbox)
    net.link.set(uplink={"loss": {"kind": "random", "probability": 0.5}, "seed": 3})
    route = 0  # uplink=**
    start = net.link.routes()[route]["counts"]
    n = 400
    for i in range(n):
        ground.put("loss/data", i.to_bytes(2, "big"))

    def counts() -> dict[str, int]:
        now = net.link.routes()[route]["counts"]
        return {k: now[k] - start[k] for k in ("samples", "delivered", "dropped")}

    wait_until(lambda: counts()["samples"] >= n, 30.0, "every sample counted")
    delivered = counts()["delivered"]
    arrived = lambda: inbox.arrived().count("loss/data")  # noqa: E731
    wait_until(lambda: arrived() >= delivered, 30.0, "every delivery to arrive")
    # binomial(400, 0.5): mean 200, sd 10; 5 sd either side fails once in 1.7 million runs
    assert abs(arrived() - n / 2) < 5 * math.sqrt(n / 4)
    assert arrived() == delivered and counts()["dropped"] == n - delivered


def test_a_key_both_sides_publish_does_not_echo(net, ground, robot):
    with zenoh.open(zenoh.Config.from_json5(net.client_config("ground"))) as observer:
        at_ground, at_robot = Inbox(observer, "echo/**"), Inbox(robot, "echo/**")
        _crossing(net, ground, "echo/probe", at_robot)
        ground.put("echo/both", b"from the ground")
        robot.put("echo/both", b"from the robot")
        ground.put("echo/last", b"sentinel")  # uplink after both
        robot.put("echo/last", b"sentinel")  # downlink after both
        wait_until(lambda: at_ground.arrived().count("echo/last") == 2, 10.0, "the sentinels")
        wait_until(lambda: at_robot.arrived().count("echo/last") == 2, 10.0, "the sentinels")
        # each side saw each publication exactly once: its own, and the other side's
        assert at_ground.arrived().count("echo/both") == 2
        assert at_robot.arrived().count("echo/both") == 2


def test_a_liveliness_token_is_mirrored_while_alive_and_dropped_after_an_outage(net, ground, robot):
    seen: list[tuple[str, zenoh.SampleKind]] = []
    ground.liveliness().declare_subscriber(  # history: a token declared before is seen too
        "graph/**", lambda s: seen.append((str(s.key_expr), s.kind)), history=True
    )
    token = robot.liveliness().declare_token("graph/r1/node")
    alive = ("graph/r1/node", zenoh.SampleKind.PUT)
    gone = ("graph/r1/node", zenoh.SampleKind.DELETE)
    wait_until(lambda: alive in seen, 20.0, "the token on the ground side")
    # an outage longer than the lease: the radio misses it, the ground side drops the token
    with net.link.outage(seconds=4 * LEASE, direction="downlink"):
        wait_until(lambda: gone in seen, 4 * LEASE, "the token to expire on the ground side")
    wait_until(lambda: seen.count(alive) == 2, 20.0, "the token back after the outage")
    token.undeclare()
    wait_until(lambda: seen.count(gone) == 2, 20.0, "the undeclared token to go")
    replies = ground.liveliness().get("graph/**", timeout=5.0)
    assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == []


def test_a_query_crosses_and_its_reply_comes_back(net, ground, robot):
    asked: list[bytes] = []

    def answer(query):
        asked.append(query.payload.to_bytes() if query.payload is not None else b"")
        query.reply("svc/echo", b"reply to " + asked[-1], attachment=b"meta")

    queryable = robot.declare_queryable("svc/echo", answer)
    inbox = Inbox(robot, "svc/**")
    _crossing(net, ground, "svc/probe", inbox)
    try:
        replies = list(ground.get("svc/echo", payload=b"hi", timeout=10.0))
        oks = [r.ok for r in replies if r.ok is not None]
        assert [s.payload.to_bytes() for s in oks] == [b"reply to hi"]
        assert oks[0].attachment.to_bytes() == b"meta"
        net.link.set(downlink={"down": True})  # the replies' direction cut
        replies = list(ground.get("svc/echo", payload=b"again", timeout=3.0))
        assert [r for r in replies if r.ok is not None] == []
        assert asked[-1] == b"again"  # the query crossed; its reply did not
    finally:
        queryable.undeclare()
    assert net.link.routes()[0]["counts"]["queries"] >= 1


def test_a_full_rate_limit_queue_drops_and_counts_and_stalls_no_other_route():
    routes = ["uplink=slow/**", "uplink=fast/**"]
    with two_networks(routes) as net, _sides(net) as (ground, robot):
        fast = Inbox(robot, "fast/**")
        _crossing(net, ground, "fast/probe", fast)
        # 8 kbit/s, one message may wait: a 10 kB sample takes 10 s to serialise
        net.link.set_route(0, {"rate": {"bits_per_second": 8000.0, "queue_limit": 1}})
        for _ in range(5):
            ground.put("slow/big", b"x" * 10_000)
        ground.put("fast/after", b"at once")
        wait_until(lambda: "fast/after" in fast.arrived(), 5.0, "the other route's sample")
        wait_until(lambda: net.link.routes()[0]["counts"]["samples"] == 5, 10.0, "the big samples")
        counts = net.link.routes()[0]["counts"]
        assert counts["dropped"] >= 3  # beyond the one sending and the one waiting
        assert net.link.routes()[0]["profile"]["rate"]["queue_limit"] == 1


def test_with_the_link_stopped_nothing_crosses_there_is_no_bypass():
    with two_networks(["uplink=nobypass/**"]) as net, _sides(net) as (ground, robot):
        inbox = Inbox(robot, "**")
        _crossing(net, ground, "nobypass/probe", inbox)
        ground.put("unrouted/key", b"not a route")  # before a routed sentinel
        ground.put("nobypass/sentinel", b"routed")
        wait_until(lambda: "nobypass/sentinel" in inbox.arrived(), 10.0, "the sentinel")
        assert "unrouted/key" not in inbox.arrived()
        net.stop_link()
        before = len(inbox)
        for _ in range(20):
            ground.put("nobypass/after", b"the link is stopped")
        with pytest.raises(TimeoutError):  # nothing arrives, for two seconds
            wait_until(lambda: len(inbox) > before, 2.0, "anything to cross")


USERS_TEST = """
import zenoh
import pytest
from services.common.processes import wait_until

@pytest.mark.link_routes("uplink=app/cmd_vel", "downlink=app/odom")
def test_my_app_over_a_lossy_radio(two_networks):
    with zenoh.open(zenoh.Config.from_json5(two_networks.client_config("ground"))) as g, \\
         zenoh.open(zenoh.Config.from_json5(two_networks.client_config("robot"))) as r:
        got = []
        r.declare_subscriber("app/cmd_vel", lambda s: got.append(s.payload.to_bytes()))
        wait_until(lambda: g.put("app/cmd_vel", b"go") or got, 30.0, "a command across")
        assert [route["spec"] for route in two_networks.link.routes()] == [
            "uplink=app/cmd_vel", "downlink=app/odom"]
"""


def test_the_two_networks_fixture_serves_a_users_suite(pytester):
    pytester.makepyfile(test_user=USERS_TEST)
    result = pytester.runpytest_subprocess(
        "-p", "services.link.pytest_plugin", "-p", "no:cacheprovider"
    )
    result.assert_outcomes(passed=1)


def test_an_endpoint_that_does_not_answer_is_named_at_start_up():
    from services.common.processes import free_port

    dead = f"tcp/127.0.0.1:{free_port()}"
    with two_networks(["uplink=x/**"]) as net:
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.common.cli",
                "link",
                "--zenoh-wait",
                "0",
                "--port",
                "9",
                "--ground-connect",
                net.ground,
                "--robot-connect",
                dead,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert result.returncode != 0
    assert f"robot_connect: cannot reach {dead}" in result.stderr


def test_the_worked_example_in_docs_link_md_runs_as_written(pytester):
    docs = (Path(__file__).parents[2] / "docs" / "link.md").read_text()
    start = docs.index("```python\n# test_watchdog.py") + len("```python\n")
    example = docs[start : docs.index("```\n", start)]
    pytester.makepyfile(test_watchdog=example)
    result = pytester.runpytest_subprocess(
        "-p", "services.link.pytest_plugin", "-p", "no:cacheprovider"
    )
    result.assert_outcomes(passed=1)
