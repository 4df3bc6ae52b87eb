"""Per-session telemetry keys: the handshake the robot signs, the tags, what the estimator
refuses (forged tags, keys it never heard, handshakes another robot signed, keys sealed for
another handshake or another estimator), rotation, and the robot and estimator doing it."""

import base64
import json

import pytest
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey

from protocols.codec import decode, encode
from protocols.envelope import split
from protocols.messages import Odometry, SessionKey
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.security.provisioning import init_keys
from services.security.sessions import (
    KEEP,
    SessionKeys,
    SessionSealer,
    load_opener,
    load_recipient,
)
from services.security.signing import Rejected, Signer, Verifier


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    init_keys(directory, ["r1", "r2"], shards=[])
    return directory


def _odometry(seq, session=5):
    fields = dict(robot_id="r1", session=session, seq=seq, stamp=0.025 * (seq + 1), speed=1.0)
    return encode(Odometry(steer=0.0, dt=0.025, **fields))


def _sealer(keys, robot="r1", session=5, now=0.0, lifetime=3600.0):
    signer = Signer.load(keys, f"robot-{robot}")
    return SessionSealer(signer, load_recipient(keys), robot, session, now, lifetime)


def _estimator_keys(keys):
    return SessionKeys(Verifier.load(keys, "robot-"), load_opener(keys))


def _cause(action):
    with pytest.raises(Rejected) as refused:
        action()
    return refused.value.cause


def test_a_tagged_message_opens_under_the_key_its_signed_handshake_carried(keys):
    sealer, estimator = _sealer(keys), _estimator_keys(keys)
    tagged = sealer.seal(_odometry(0))
    assert decode(tagged, Odometry).seq == 0  # readable without keys, as a signed one is
    assert _cause(lambda: estimator.open("r1", tagged)) == "unknown_session"
    assert estimator.accept("r1", sealer.handshake) == sealer.key_id == "r1.5.0"
    assert estimator.accept("r1", sealer.handshake) is None  # a repeat: nothing new
    assert estimator.open("r1", tagged) == ("robot-r1", _odometry(0))
    # the key never crosses in the clear: the handshake holds it sealed (HPKE)
    handshake = decode(sealer.handshake, SessionKey)
    assert sealer._key not in base64.b64decode(handshake.sealed)
    assert sealer._key not in sealer.handshake
    # any bit changed, of the message or of the tag, fails
    body = bytearray(tagged)
    body[-5] ^= 0x01
    tag = bytearray(tagged)
    tag[len(b"PCSA-MAC1") + 1 + len(sealer.key_id)] ^= 0x80
    assert _cause(lambda: estimator.open("r1", bytes(body))) == "bad_signature"
    assert _cause(lambda: estimator.open("r1", bytes(tag))) == "bad_signature"
    # r1's key does not vouch for r2's topic; a signed message still verifies as before
    assert _cause(lambda: estimator.open("r2", tagged)) == "unknown_session"
    signed = Signer.load(keys, "robot-r1").seal(_odometry(1))
    assert estimator.open("r1", signed) == ("robot-r1", _odometry(1))


def test_the_estimator_refuses_handshakes_it_cannot_trust(keys, tmp_path):
    estimator = _estimator_keys(keys)
    r1 = _sealer(keys)
    # signed by another robot, or by nobody
    r2 = _sealer(keys, robot="r2")
    assert _cause(lambda: estimator.accept("r1", r2.handshake)) == "wrong_key"
    unsigned = split(r1.handshake).message
    assert _cause(lambda: estimator.accept("r1", unsigned)) == "unsigned"
    assert _cause(lambda: estimator.accept("r1", b"garbage")) == "malformed"
    # r1's own signature over a sealed key taken from another of its handshakes (other key id)
    other = _sealer(keys, session=6)
    moved = json.loads(split(r1.handshake).message)
    moved["sealed"] = decode(other.handshake, SessionKey).sealed
    resigned = Signer.load(keys, "robot-r1").seal(json.dumps(moved).encode())
    assert _cause(lambda: estimator.accept("r1", resigned)) == "bad_signature"
    # sealed to another estimator's key: this one cannot open it
    stranger = _sealer(keys)
    stranger.recipient = X25519PrivateKey.generate().public_key()
    stranger.rotate(1.0)
    assert _cause(lambda: estimator.accept("r1", stranger.handshake)) == "bad_signature"
    # an estimator without telemetry.key cannot open any
    blind = SessionKeys(Verifier.load(keys, "robot-"), None)
    assert _cause(lambda: blind.accept("r1", r1.handshake)) == "unknown_session"
    assert estimator.known("r1") == [] and estimator.accept("r1", r1.handshake) == "r1.5.0"


def test_keys_rotate_after_their_lifetime_and_the_estimator_keeps_the_last_two(keys):
    sealer, estimator = _sealer(keys, lifetime=3600.0), _estimator_keys(keys)
    sent = []
    for hour in range(KEEP + 1):
        assert sealer.rotate_if_due(hour * 3600.0) == (hour > 0)
        assert sealer.key_id == f"r1.5.{hour}"
        assert estimator.accept("r1", sealer.handshake) == sealer.key_id
        sent.append(sealer.seal(_odometry(hour)))
    assert not sealer.rotate_if_due(2 * 3600.0 + 3599.0)
    assert estimator.known("r1") == ["r1.5.1", "r1.5.2"]
    assert _cause(lambda: estimator.open("r1", sent[0])) == "unknown_session"  # forgotten
    assert [estimator.open("r1", s)[1] for s in sent[1:]] == [_odometry(1), _odometry(2)]
    with pytest.raises(ValueError, match="lifetime"):
        _sealer(keys, lifetime=0.0)


def test_the_robot_sends_its_handshake_first_then_once_a_second_and_tags_its_telemetry(keys):
    settings = RobotSettings(scenario="yard-loop", keys=keys, clock_offset_bound=0.0)
    node = RobotNode(settings.model_copy(update={"key_lifetime": 10.0}), session_id=5)
    first = node.step(1000.0)
    assert first[0][0] == "pcsa/r1/robot/key"
    assert decode(first[0][1], SessionKey).key_id == "r1.5.0"
    kinds = {key.rsplit("/", 1)[1]: payload for key, payload in first[1:]}
    assert split(kinds["odom"]).mac and split(kinds["odom"]).key_id == "r1.5.0"
    assert split(kinds["pose"]) is None  # the simulator's truth is not the robot's word
    assert split(node.status(1000.0)).mac
    times = [1000.0 + 0.025 * k for k in range(1, 90)]  # 2.2 s more
    handshakes = [t for t in times if node.step(t)[0][0] == "pcsa/r1/robot/key"]
    assert handshakes == pytest.approx([1001.0, 1002.0], abs=0.03)  # repeated once a second
    rotated = node.step(1010.0)
    assert decode(rotated[0][1], SessionKey).key_id == "r1.5.1"
    restarted = RobotNode(settings, session_id=6)  # a restart is a new session: a new key
    assert decode(restarted.step(1011.0)[0][1], SessionKey).key_id == "r1.6.0"


def test_the_estimator_applies_telemetry_that_came_before_its_key_and_never_a_forgery(keys):
    core = EstimatorCore(EstimatorSettings(scenario="yard-loop", particles=10, keys=keys))
    sealer = _sealer(keys)
    for seq in range(5):  # the handshake lost, or late
        core.process("pcsa/r1/robot/odom", sealer.seal(_odometry(seq)))
    assert "r1" not in core.robots and core.trust.held() == 5
    forged = bytearray(sealer.seal(_odometry(5)))
    forged[-3] ^= 0x01
    core.process("pcsa/r1/robot/odom", bytes(forged))
    core.process("pcsa/r1/robot/key", sealer.handshake)
    assert core.trust.held() == 0
    core.process("pcsa/r1/robot/odom", sealer.seal(_odometry(5)))
    odom = core.snapshots["r1"].stats.messages["odom"]
    assert odom.received == odom.applied == 6 and odom.lost == 0
    assert core.unauthenticated == {"bad_signature": 1}  # nothing lost for want of its key
    # the forgery was held (its key unknown then) and refused once the key came
    core.process("pcsa/r1/robot/odom", bytes(forged))
    assert core.unauthenticated.get("bad_signature", 0) == 2
