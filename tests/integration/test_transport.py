"""The hub with mutual TLS and access control: who may connect, and publish where."""

import json
import subprocess
import sys

import pytest
import zenoh

from services.common.processes import stop_processes
from services.common.settings import zenoh_client_config
from services.security.provisioning import init_keys
from tests.integration.conftest import free_port, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture(params=["--tls", "--zenoh-config"])
def tls_hub(request, tmp_path):
    """The hub told --tls DIR/tls, or given the zenohd.json5 keys init writes (compose's)."""
    keys = tmp_path / "keys"
    endpoint = f"tls/127.0.0.1:{free_port()}"
    init_keys(keys, ["r1"], hub_listen=endpoint)
    source = ["--listen", endpoint, "--tls", str(keys / "tls")]
    if request.param == "--zenoh-config":
        source = ["--zenoh-config", str(keys / "zenohd.json5")]
    hub = subprocess.Popen(
        [sys.executable, "-m", "services.common.cli", "hub", *source],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(lambda: _can_open(endpoint, keys / "tls", "observer"), 15.0, "the hub up")
        yield endpoint, keys / "tls"
    finally:
        stop_processes([hub], 10.0)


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


def test_a_client_without_a_certificate_or_from_another_ca_cannot_connect(tls_hub, tmp_path):
    endpoint, tls = tls_hub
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


def test_each_identity_publishes_only_its_own_keys(tls_hub):
    endpoint, tls = tls_hub
    seen = []
    with _open(endpoint, tls, "observer") as observer:
        observer.declare_subscriber("pcsa/**", lambda s: seen.append(str(s.key_expr)))
        with _open(endpoint, tls, "robot-r1") as robot, _open(endpoint, tls, "operator") as op:
            odom = robot.declare_publisher("pcsa/r1/robot/odom")
            cmd = op.declare_publisher("pcsa/r1/ground/cmd")
            for publisher in (odom, cmd):  # the observer's subscription has reached the hub
                wait_for(lambda p=publisher: p.matching_status.matching, 10.0, "a subscriber")
            odom.put(b"1")  # its own: delivered
            robot.put("pcsa/r1/ground/cmd", b"2")  # the operator's key: denied
            robot.put("pcsa/r2/robot/odom", b"3")  # another robot's: denied
            cmd.put(b"4")  # its own: delivered
            op.put("pcsa/r1/robot/cmd", b"5")  # only the link crosses the link: denied
            op.put("pcsa/r1/estimate/pose", b"6")  # the estimator's: denied
            # each session's messages arrive in order: once both last ones are in, anything
            # denied that got through would have arrived before them
            odom.put(b"end")
            cmd.put(b"end")
            wait_for(lambda: seen.count("pcsa/r1/robot/odom") == 2, 10.0, "the robot's last")
            wait_for(lambda: seen.count("pcsa/r1/ground/cmd") == 2, 10.0, "the operator's last")
    assert sorted(seen) == ["pcsa/r1/ground/cmd"] * 2 + ["pcsa/r1/robot/odom"] * 2
