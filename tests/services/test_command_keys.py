"""Commands under a per-session key: the teleop's handshake (signed by the operator, sealed to
the robot), commands signed until the robot's status lists the key and tagged after, and what
the robot refuses (forged tags, keys it never heard, handshakes no operator signed or sealed
to another robot). The nodes in one process, no Zenoh; the whole stack in
tests/integration/test_security.py."""

from itertools import pairwise

import pytest

from pcsa_link.world.robot import Verdict
from protocols.codec import decode, encode
from protocols.envelope import split
from protocols.messages import MotionCommand, RobotStatus, SessionKey
from services.robot.node import COMMAND_KEYS, RobotNode
from services.robot.settings import RobotSettings
from services.security.provisioning import init_keys
from services.security.sessions import (
    COMMANDS,
    SessionSealer,
    command_keys_name,
    load_recipient,
)
from services.security.signing import Signer
from services.teleop.drivers import Drive, ScriptedDriver
from services.teleop.node import TeleopNode
from services.teleop.settings import TeleopSettings

START = 1.7e9
CMD, CMDKEY = "pcsa/r1/robot/cmd", "pcsa/r1/robot/cmdkey"


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    init_keys(directory, ["r1", "r2"], shards=[])
    return directory


@pytest.fixture(scope="module")
def stranger(tmp_path_factory):
    directory = tmp_path_factory.mktemp("stranger")
    init_keys(directory, ["r1"], shards=[])
    return directory


def _teleop(keys, lifetime=3600.0, session=7):
    settings = TeleopSettings(
        scenario="yard-loop", mode="scripted", keys=keys, status_rate=5.0, key_lifetime=lifetime
    )
    driver = ScriptedDriver([(0.0, Drive(2.0, 0.0)), (1e9, Drive(0.0, 0.0))])
    return TeleopNode(settings, driver, session_id=session, start=0.0)


def _robot(keys, session=5):
    return RobotNode(RobotSettings(scenario="yard-loop", keys=keys), session_id=session)


def _drive(teleop, robot, seconds, start=0.0):
    """Both nodes over ``seconds`` with no delay: every command and key the teleop sends
    reaches the robot, a status every eighth period reaches the teleop. The commands sent:
    (tagged?, the robot's verdict)."""
    period, sent = robot.period, []
    for k in range(int(seconds / period)):
        t = start + k * period
        for key, payload in teleop.tick(t, START + t):
            if key == CMDKEY:
                robot.on_command_key(payload)
            elif key == CMD:
                sent.append((split(payload).mac, robot.on_command(payload, START + t)))
        robot.step(START + t)
        if k % 8 == 0:
            teleop.on_status(robot.status(START + t), START + t)
    return sent


def _cause(robot, action):
    before = dict(robot.rejected)
    action()
    return next(c for c in robot.rejected if robot.rejected[c] != before.get(c, 0))


def test_commands_are_signed_until_the_robot_lists_the_key_then_tagged_and_obeyed(keys):
    teleop, robot = _teleop(keys), _robot(keys)
    first = [(k, p) for k, p in teleop.tick(0.0, START) if k != "pcsa/r1/teleop/status"]
    assert [k for k, _ in first] == [CMDKEY, CMD]  # the key's handshake before the command
    handshake = decode(first[0][1], SessionKey)
    assert (handshake.robot_id, handshake.session) == ("r1", 7)
    assert not split(first[0][1]).mac  # the handshake is signed with the operator's key
    assert robot.on_command_key(first[0][1]) == teleop.sealer.key_id
    assert not split(first[1][1]).mac  # the command signed: the robot has not said it holds it
    sent = _drive(teleop, robot, 4.0, start=0.025)
    tagged = [mac for mac, _ in sent]
    switch = tagged.index(True)
    # signed while the robot's status did not list the key (a status every 0.2 s), tagged
    # from the first command after it did, and never signed again
    assert 0 < switch <= 9 and all(tagged[switch:])
    assert decode(robot.status(START + 4.0), RobotStatus).command_keys == [teleop.sealer.key_id]
    assert not robot.rejected
    assert [v for _, v in sent[switch:]].count(Verdict.APPLIED) == len(sent) - switch
    assert robot.gate.holder == "operator"  # a tag vouches for the handshake's signer
    # once a second the handshake again (a robot that restarted holds no key)
    ticks = [4.0 + 0.025 * k for k in range(160)]
    at = [t for t in ticks for key, _ in teleop.tick(t, START + t) if key == CMDKEY]
    assert len(at) >= 3 and all(1.0 - 1e-9 <= b - a <= 1.025 + 1e-9 for a, b in pairwise(at))


def test_a_restarted_robot_gets_signed_commands_until_it_holds_the_key_again(keys):
    teleop, robot = _teleop(keys), _robot(keys)
    _drive(teleop, robot, 2.0)
    restarted = _robot(keys, session=6)  # no key: the handshake is a second away
    teleop.on_status(restarted.status(START + 2.0), START + 2.0)
    sent = _drive(teleop, restarted, 3.0, start=2.0)
    tagged = [mac for mac, _ in sent]
    assert not tagged[0] and tagged[-1]  # signed, then tagged once its status lists the key
    assert Verdict.UNAUTHENTICATED not in [v for _, v in sent]
    assert not restarted.rejected


def test_a_rotated_key_is_used_once_the_robot_lists_it(keys):
    teleop, robot = _teleop(keys, lifetime=1.0), _robot(keys)
    _drive(teleop, robot, 3.5)
    assert teleop.sealer.epoch == 3  # a new key at 1, 2 and 3 s
    held = decode(robot.status(START + 3.5), RobotStatus).command_keys
    assert held[-1] == teleop.sealer.key_id and len(held) == 4 <= COMMAND_KEYS
    assert not robot.rejected


def test_the_robot_refuses_command_keys_and_tags_it_cannot_trust(keys, stranger):
    teleop, robot = _teleop(keys), _robot(keys)
    sent = _drive(teleop, robot, 1.0)
    assert sent[-1][0]  # tagged by now
    tagged = dict(teleop.tick(1.0, START + 1.0))[CMD]
    fresh = MotionCommand(
        robot_id="r1", session=7, seq=10**4, stamp=START + 1.0, speed=-3.0, steer=0.0
    )

    # under a key the robot never heard: another teleop's, whose handshake was lost
    other = _teleop(keys, session=8)
    _drive(other, _robot(keys), 1.0)
    lost = other.sealer.seal(encode(fresh))
    assert _cause(robot, lambda: robot.on_command(lost, START + 1.0)) == "unknown_session"
    # a tag that does not check: the command changed after tagging, or the tag corrupted
    renumbered = tagged.replace(b'"seq":', b'"seq":1')
    assert _cause(robot, lambda: robot.on_command(renumbered, START + 1.0)) == "bad_signature"
    # a replay of the real tagged command: authentic, but the gate's duplicate
    assert robot.on_command(tagged, START + 1.0) in (Verdict.APPLIED, Verdict.DUPLICATE)
    assert robot.on_command(tagged, START + 1.0) is Verdict.DUPLICATE

    def handshake(signer, recipient, robot_id="r1", purpose=COMMANDS):
        return SessionSealer(signer, recipient, robot_id, 99, START, 3600.0, purpose).handshake

    r1_pub = load_recipient(keys, command_keys_name("r1"))
    operator = Signer.load(keys, "operator")
    refused = [
        # another installation's operator key (same name, another secret)
        ("bad_signature", handshake(Signer.load(stranger, "operator"), r1_pub)),
        # a robot's own key signs no command key: only operator keys are trusted for them
        ("unknown_key", handshake(Signer.load(keys, "robot-r1"), r1_pub)),
        # a handshake for r2: not this robot's
        ("wrong_key", handshake(operator, r1_pub, robot_id="r2")),
        # sealed to r2's key but naming r1: r1 cannot open it
        ("bad_signature", handshake(operator, load_recipient(keys, command_keys_name("r2")))),
        # a telemetry key (sealed to the estimators, bound to telemetry) is not a command key
        ("bad_signature", handshake(operator, load_recipient(keys), purpose="telemetry")),
    ]
    for cause, payload in refused:
        assert _cause(robot, lambda p=payload: robot.on_command_key(p)) == cause
    status = decode(robot.status(START + 1.0), RobotStatus)
    assert status.command_keys == [teleop.sealer.key_id]
    assert status.dropped_unauthenticated == sum(robot.rejected.values()) == 2 + len(refused)
