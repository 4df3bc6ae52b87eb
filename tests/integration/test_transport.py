"""The hub with mutual TLS and access control: who may connect, and publish where."""

import json
import subprocess
import sys

import pytest
import zenoh

from services.common.processes import stop_processes
from services.common.settings import zenoh_client_config
from services.security.provisioning import init_keys
from services.security.tls import write_router_config
from tests.integration.conftest import free_port, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture(params=["--tls", "--zenoh-config"])
def tls_hubs(request, tmp_path):
    """Both networks' hubs, told --tls DIR/tls --network, or given the configs keys init
    writes (compose's): (ground endpoint, robot endpoint, DIR/tls)."""
    keys = tmp_path / "keys"
    ground, robot = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    init_keys(keys, ["r1"], hub_listen=ground)
    sources = [
        ["--listen", endpoint, "--tls", str(keys / "tls"), "--network", network]
        for endpoint, network in ((ground, "ground"), (robot, "robot"))
    ]
    if request.param == "--zenoh-config":
        write_router_config(keys, robot, name="zenohd-robot.json5", network="robot")
        sources = [
            ["--zenoh-config", str(keys / f)] for f in ("zenohd.json5", "zenohd-robot.json5")
        ]
    hubs = [
        subprocess.Popen(
            [sys.executable, "-m", "services.common.cli", "hub", *source],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        for source in sources
    ]
    try:
        for endpoint in (ground, robot):
            wait_for(lambda e=endpoint: _can_open(e, keys / "tls", "observer"), 15.0, "a hub up")
        yield ground, robot, keys / "tls"
    finally:
        stop_processes(hubs, 10.0)


def _open(endpoint, tls, identity):
    config = json.loads(zenoh_client_config("client", [endpoint], tls=tls, identity=identity))
    config["connect"]["timeout_ms"] = 2000
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def _can_open(endpoint, tls, identity):
    try:
        _open(endpoint, tls, identity).close()
        return True
    except zenoh.ZError:
        return False


def test_a_client_without_a_certificate_or_from_another_ca_cannot_connect(tls_hubs, tmp_path):
    endpoint, _, tls = tls_hubs
    bare = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 2000},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": str(tls / "ca.pem"), "enable_mtls": True}}
        },
    }
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(bare)))
    other = tmp_path / "another-ca"
    init_keys(other, ["r1"])
    with pytest.raises(zenoh.ZError):
        _open(endpoint, other / "tls", "operator")
    plain = {
        "mode": "client",
        "connect": {"endpoints": [endpoint.replace("tls/", "tcp/")], "timeout_ms": 2000},
        "scouting": {"multicast": {"enabled": False}},
    }
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(plain)))


def _watching(endpoint, tls, seen):
    observer = _open(endpoint, tls, "observer")
    observer.declare_subscriber("pcsa/**", lambda s: seen.append(str(s.key_expr)))
    return observer


def test_each_identity_publishes_only_its_own_keys_on_its_own_network(tls_hubs):
    ground, robot_hub, tls = tls_hubs
    on_ground, on_robot = [], []
    with (
        _watching(ground, tls, on_ground),
        _watching(robot_hub, tls, on_robot),
        _open(robot_hub, tls, "robot-r1") as robot,
        _open(ground, tls, "robot-r1") as stray_robot,  # a robot on the ground's hub
        _open(ground, tls, "operator") as op,
    ):
        odom = robot.declare_publisher("pcsa/r1/robot/odom")
        cmd = op.declare_publisher("pcsa/r1/robot/cmd")
        for publisher in (odom, cmd):  # the observers' subscriptions have reached the hubs
            wait_for(lambda p=publisher: p.matching_status.matching, 10.0, "a subscriber")
        odom.put(b"1")  # its own, on its network: delivered
        robot.put("pcsa/r1/robot/cmd", b"2")  # commands are the operator's: denied
        robot.put("pcsa/r2/robot/odom", b"3")  # another robot's: denied
        stray_robot.put("pcsa/r1/robot/odom", b"4")  # not on the ground's hub: denied
        cmd.put(b"5")  # its own, on the ground network: delivered
        op.put("pcsa/r1/robot/odom", b"6")  # telemetry comes only across the link: denied
        op.put("pcsa/r1/estimate/pose", b"7")  # the estimator's: denied
        # each session's messages arrive in order: once both last ones are in, anything
        # denied that got through would have arrived before them
        odom.put(b"end")
        cmd.put(b"end")
        stray_robot.put("pcsa/r1/robot/status", b"end")  # denied as well: nothing to wait on
        wait_for(lambda: on_robot.count("pcsa/r1/robot/odom") == 2, 10.0, "the robot's last")
        wait_for(lambda: on_ground.count("pcsa/r1/robot/cmd") == 2, 10.0, "the operator's last")
    assert sorted(on_robot) == ["pcsa/r1/robot/odom"] * 2
    assert sorted(on_ground) == ["pcsa/r1/robot/cmd"] * 2


def test_a_robot_answers_from_its_caches_on_its_telemetry_keys_and_never_on_its_commands(
    tls_hubs,
):
    _, robot_hub, tls = tls_hubs
    # the link asks on the robot's hub for a shard on the ground's (an "@adv" chunk is
    # verbatim: an observer's pcsa/** takes in none of those keys)
    with _open(robot_hub, tls, "robot-r1") as robot, _open(robot_hub, tls, "link") as asker:
        # declared first: once the cache below answers, this declaration has reached the hub
        robot.declare_queryable("pcsa/r1/robot/cmd", lambda q: q.reply(q.key_expr, b"forged"))
        cache = robot.declare_queryable(  # as zenoh.ext's cache does: on the topic's own key
            "pcsa/r1/robot/odom/@adv/pub/cache", lambda q: q.reply("pcsa/r1/robot/odom", b"1")
        )

        def replies(key):
            got = asker.get(key, accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=2.0)
            return [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in got if r.ok]

        wait_for(lambda: replies("pcsa/r1/robot/odom/@adv/**"), 10.0, "the cache's answer")
        assert replies("pcsa/r1/robot/odom/@adv/**") == [("pcsa/r1/robot/odom", b"1")]
        assert replies("pcsa/r1/robot/cmd") == []  # a forged answer on its command key: denied
        cache.undeclare()
