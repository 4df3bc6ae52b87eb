"""Signed commands and telemetry: what the robot and the estimator accept, and refuse."""

import stat
import time

import pytest

from pcsa_link.world.robot import SafetyState, Verdict
from protocols.codec import decode, encode
from protocols.messages import MotionCommand, Odometry
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.security.provisioning import init_keys
from services.security.signing import Rejected, Signer, Verifier


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    init_keys(directory, ["r1"])
    return directory


@pytest.fixture(scope="module")
def stranger(tmp_path_factory):
    """Keys of another installation: same names, other secrets."""
    directory = tmp_path_factory.mktemp("stranger")
    init_keys(directory, ["r1"])
    return directory


def command(seq, now, session=1, **changes):
    fields = {
        "robot_id": "r1",
        "session": session,
        "seq": seq,
        "stamp": now,
        "speed": 2.0,
        "steer": 0.1,
        **changes,
    }
    return encode(MotionCommand(**fields))


def test_keys_init_makes_private_keys_only_their_owner_reads(keys):
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    for private in keys.glob("*.key"):
        assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert {p.name for p in keys.iterdir()} == {
        "operator.key",
        "operator.pub",
        "robot-r1.key",
        "robot-r1.pub",
        *(f"shard-estimator-{k}.{kind}" for k in range(1, 5) for kind in ("key", "pub")),
        "telemetry.key",
        "telemetry.pub",
        "commands-r1.key",  # X25519: the teleop seals its command keys for r1 to .pub
        "commands-r1.pub",
        "tls",
        "zenohd.json5",
        "zenohd-robot.json5",
    }
    tls = keys / "tls"
    assert stat.S_IMODE(tls.stat().st_mode) == 0o700
    assert {"ca.pem", "hub.pem", "link.key", "robot-r1.pem", "operator.key", "fuzzer.pem"} <= {
        p.name for p in tls.iterdir()
    }
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in tls.glob("*.key"))
    before = (keys / "operator.key").read_bytes()
    assert init_keys(keys, ["r1"]) == []  # existing keys are kept
    assert (keys / "operator.key").read_bytes() == before


def test_keys_init_writes_the_hub_config_for_its_certificates(keys):
    import json

    from services.hub.settings import HubSettings

    config = json.loads((keys / "zenohd.json5").read_text())
    assert config["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    tls = config["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["listen_private_key"] == str(keys.absolute() / "tls/hub.key")
    control = config["access_control"]
    assert control["enabled"] and control["default_permission"] == "deny"
    ground = {s["id"] for s in control["subjects"]}
    assert {"operator", "link", "estimator", "api", "recorder"} <= ground
    assert "robot-r1" not in ground  # a robot joins its own network's hub, never the ground's
    robot_hub = json.loads((keys / "zenohd-robot.json5").read_text())["access_control"]
    assert {s["id"] for s in robot_hub["subjects"]} == {
        "robot-r1",
        "link",
        "observer",
        "fuzzer",
        "hub",
    }
    # another endpoint rewrites it; plain TCP is refused with the field named
    rewritten = init_keys(keys, ["r1"], hub_listen="tls/127.0.0.1:7999")
    assert rewritten == [keys / "zenohd.json5", keys / "zenohd-robot.json5"]
    with pytest.raises(ValueError, match="hub_listen"):
        init_keys(keys, ["r1"], hub_listen="tcp/0.0.0.0:7447")
    with pytest.raises(ValueError, match="zenoh_config"):
        HubSettings(zenoh_config=keys / "zenohd.json5", tls=keys / "tls")
    with pytest.raises(ValueError, match="zenoh_config"):
        HubSettings(zenoh_config=keys / "missing.json5")


def test_a_sealed_message_verifies_and_any_change_to_it_does_not(keys, stranger):
    signer, verifier = Signer.load(keys, "operator"), Verifier.load(keys, "operator")
    sealed = signer.seal(b'{"hello": 1}')
    assert verifier.open(sealed) == ("operator", b'{"hello": 1}')
    assert decode(signer.seal(command(0, 1.0)), MotionCommand).seq == 0  # readable without keys
    causes = []
    for payload in (
        b'{"hello": 1}',  # unsigned
        sealed[:-1] + b"2",  # the message changed (re-stamped, re-numbered, corrupted)
        sealed[:20] + bytes([sealed[20] ^ 1]) + sealed[21:],  # the signature corrupted
        Signer.load(stranger, "operator").seal(b'{"hello": 1}'),  # a key not trusted here
        sealed[:12],  # cut short
    ):
        with pytest.raises(Rejected) as rejected:
            verifier.open(payload)
        causes.append(rejected.value.cause)
    assert causes == [
        "unsigned",
        "bad_signature",
        "bad_signature",
        "bad_signature",
        "bad_signature",
    ]
    other_id = Signer(key_id="operator-2", key=Signer.load(stranger, "operator").key)
    with pytest.raises(Rejected, match="unknown_key"):
        verifier.open(other_id.seal(b"{}"))


def test_the_robot_obeys_only_the_operator_signed_fresh_and_new(keys, stranger):
    node = RobotNode(
        RobotSettings(scenario="yard-loop", keys=keys, clock_offset_bound=0.0), session_id=5
    )
    operator = Signer.load(keys, "operator")
    now = time.time()
    real = operator.seal(command(0, now))
    assert node.on_command(real, now) is Verdict.APPLIED
    forged = [
        command(1, now, speed=-2.0),  # unsigned
        Signer.load(stranger, "operator").seal(command(1, now)),  # another installation's key
        real.replace(b'"seq":0', b'"seq":1'),  # re-numbered
        real.replace(repr(now).encode(), repr(now + 0.5).encode()),  # re-stamped
    ]
    for payload in forged:
        assert node.on_command(payload, now) is Verdict.UNAUTHENTICATED
    assert node.on_command(real, now + 0.01) is Verdict.DUPLICATE  # replayed as captured
    stale = operator.seal(command(2, now - 5.0))
    assert node.on_command(stale, now) is Verdict.STALE
    assert node.on_command(operator.seal(command(3, now)), now) is Verdict.APPLIED
    assert node.gate.speed == 2.0 and node.gate.holder == "operator"
    status = decode(
        node.status(now),
        type(
            decode(
                node.status(now),
                __import__("protocols.messages", fromlist=["RobotStatus"]).RobotStatus,
            )
        ),
    )
    assert status.dropped_unauthenticated == 4 and status.operator == "operator"


def test_only_the_operator_holding_the_robot_re_arms_it(keys, stranger, tmp_path):
    both = tmp_path / "keys"
    both.mkdir()
    for path in keys.glob("*.*"):
        (both / path.name).write_bytes(path.read_bytes())
    (both / "operator-2.pub").write_bytes((stranger / "operator.pub").read_bytes())
    node = RobotNode(
        RobotSettings(scenario="yard-loop", keys=both, clock_offset_bound=0.0), session_id=5
    )
    holder = Signer.load(both, "operator")
    second = Signer(key_id="operator-2", key=Signer.load(stranger, "operator").key)
    now = time.time()
    assert node.on_command(holder.seal(command(0, now)), now) is Verdict.APPLIED
    # an e-stop from any authenticated operator latches at once ...
    assert node.on_command(second.seal(command(7, now, estop=True)), now) is Verdict.ESTOP
    assert node.gate.state is SafetyState.ESTOP
    # ... a re-arm from the other one does not release it, nor does a forged one ...
    assert node.on_command(second.seal(command(8, now, rearm=True)), now) is Verdict.LATCHED
    assert node.on_command(command(1, now, rearm=True), now) is Verdict.UNAUTHENTICATED
    assert node.gate.state is SafetyState.ESTOP
    # ... the holder's does
    assert node.on_command(holder.seal(command(9, now, rearm=True)), now) is Verdict.APPLIED
    assert node.gate.state is SafetyState.DRIVING


def test_forged_telemetry_never_reaches_the_filter(keys, stranger):
    core = EstimatorCore(EstimatorSettings(scenario="yard-loop", particles=10, keys=keys))
    robot = Signer.load(keys, "robot-r1")
    odom = {"robot_id": "r1", "session": 1, "stamp": 0.025, "speed": 1.0, "steer": 0.0, "dt": 0.025}
    core.process("pcsa/r1/robot/odom", robot.seal(encode(Odometry(seq=0, **odom))))
    core.process("pcsa/r1/robot/odom", encode(Odometry(seq=1, **odom)))  # unsigned
    core.process(
        "pcsa/r1/robot/odom",
        Signer.load(stranger, "robot-r1").seal(encode(Odometry(seq=1, **odom))),
    )
    core.process(
        "pcsa/r1/robot/odom", Signer.load(keys, "operator").seal(encode(Odometry(seq=1, **odom)))
    )  # signed, but not by this robot
    assert core.snapshots["r1"].stats.messages["odom"].applied == 1
    assert core.unauthenticated == {"unsigned": 1, "bad_signature": 1, "unknown_key": 1}


def test_a_service_without_keys_needs_insecure_said_explicitly(tmp_path):
    with pytest.raises(ValueError, match="keys: give a key directory"):
        RobotSettings()
    with pytest.raises(ValueError, match=r"keys: .* is not a directory"):
        RobotSettings(keys=tmp_path / "missing")
    assert RobotSettings(insecure=True).keys is None
