"""Checkpoints between shards with no shared disk: the blob, what a shard refuses (forged,
mislabelled, older, other settings, a pickle that would run code) and the exchange over a real
Zenoh router, down to a shard that starts with an empty directory and takes a robot over."""

import os
import pickle

import pytest

from services.estimator.checkpoint import (
    MAGIC,
    CheckpointError,
    checkpoint_path,
    decode_checkpoint,
    encode_checkpoint,
    read_checkpoint,
    read_header,
)
from services.estimator.core import EstimatorCore
from services.estimator.exchange import CheckpointExchange, admit
from services.security.provisioning import init_keys
from services.security.signing import Rejected, Signer, Verifier, robot_identity, shard_identity
from tests.integration.conftest import _client, _router, wait_for
from tests.services.test_estimator_api import settings, telemetry

SHARDS = ["estimator-1", "estimator-2", "estimator-3"]


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    init_keys(directory, ["r1"], shards=SHARDS)
    return directory


@pytest.fixture(scope="module")
def progress():
    """A filter's checkpoints at three points of one run, as written by estimator-2."""
    messages = telemetry(240)[1]
    core = EstimatorCore(settings())
    out = []
    for end in (80, 160, 240):
        for key, payload in messages[end - 80 : end]:
            core.process(key, payload)
        estimator = core.robots["r1"].estimator
        out.append(encode_checkpoint(core.settings.identity(), "r1", estimator, "estimator-2"))
    return out


def _signer(keys, shard="estimator-2"):
    return Signer.load(keys, shard_identity(shard))


IDENTITY = settings().identity()
KEY = "pcsa/_checkpoints/r1"


def test_a_checkpoints_header_reads_without_unpickling_and_its_filter_round_trips(progress):
    header = read_header(progress[1])
    assert header.robot_id == "r1" and header.shard == "estimator-2"
    assert header.identity == IDENTITY
    assert read_header(progress[0]).progress < header.progress < read_header(progress[2]).progress
    saved = decode_checkpoint(progress[1], IDENTITY, "r1")
    assert saved.estimator.stamp == header.progress[1]
    with pytest.raises(CheckpointError) as other:
        decode_checkpoint(progress[1], {**IDENTITY, "seed": 9}, "r1")
    assert other.value.cause == "other_settings"
    with pytest.raises(CheckpointError) as robot:
        decode_checkpoint(progress[1], IDENTITY, "r2")
    assert robot.value.cause == "wrong_robot"
    for damaged in (b"", progress[1][:20], b"PCSA-CKPT2\n\xff\xff\xff\xff{}"):
        with pytest.raises(CheckpointError) as cut:
            read_header(damaged)
        assert cut.value.cause == "malformed"


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch /tmp/pcsa-checkpoint-exploit",))


def test_a_checkpoint_whose_pickle_names_anything_else_is_refused_before_it_runs(progress):
    size = int.from_bytes(progress[0][len(MAGIC) : len(MAGIC) + 4], "big")
    start = len(MAGIC) + 4 + size  # its header kept, its filter replaced
    hostile = progress[0][:start] + pickle.dumps(_Exploit())
    assert read_header(hostile) == read_header(progress[0])
    if os.path.exists("/tmp/pcsa-checkpoint-exploit"):
        os.remove("/tmp/pcsa-checkpoint-exploit")
    with pytest.raises(CheckpointError) as refused:
        decode_checkpoint(hostile, IDENTITY, "r1")
    assert refused.value.cause == "forbidden" and "system" in str(refused.value)
    assert not os.path.exists("/tmp/pcsa-checkpoint-exploit")


def test_a_shard_admits_only_checkpoints_its_writer_signed_for_the_robot_of_the_key(keys, progress):
    verifier = Verifier.load(keys, "shard-")
    sealed = _signer(keys).seal(progress[1])
    assert admit(KEY, sealed, IDENTITY, verifier)[1] == progress[1]

    def cause(key, payload, identity=IDENTITY):
        with pytest.raises(Rejected) as refused:
            admit(key, payload, identity, verifier)
        return refused.value.cause

    forged = bytearray(sealed)
    forged[-100] ^= 0x01  # one bit of the filter changed after signing
    assert cause(KEY, bytes(forged)) == "bad_signature"
    assert cause(KEY, progress[1]) == "unsigned"
    robot_signed = Signer.load(keys, robot_identity("r1")).seal(progress[1])
    assert cause(KEY, robot_signed) == "unknown_key"  # a robot is no shard
    # another shard's valid signature on a checkpoint naming estimator-2 as its writer
    assert cause(KEY, _signer(keys, "estimator-1").seal(progress[1])) == "wrong_signer"
    assert cause("pcsa/_checkpoints/r2", sealed) == "wrong_robot"
    assert cause("pcsa/r1/robot/odom", sealed) == "wrong_robot"
    assert cause(KEY, sealed, {**IDENTITY, "particles": 7}) == "other_settings"
    assert cause(KEY, _signer(keys).seal(b"not a checkpoint")) == "malformed"


def test_shards_exchange_checkpoints_over_zenoh_and_a_new_shard_takes_over_from_them(
    keys, progress, tmp_path
):
    verifier = Verifier.load(keys, "shard-")
    dirs = {name: tmp_path / name for name in SHARDS}  # no path shared
    with _router() as hub, _client(hub) as a, _client(hub) as b:
        sender = CheckpointExchange(
            a, "estimator-2", dirs["estimator-2"], IDENTITY, _signer(keys), verifier
        )
        keeper = CheckpointExchange(
            b, "estimator-1", dirs["estimator-1"], IDENTITY, _signer(keys, "estimator-1"), verifier,
            max_robots=1,
        )  # fmt: skip
        wait_for(lambda: _matched(a), 10.0, "the keeper subscribed")
        sender.publish("r1", progress[1])
        wait_for(lambda: keeper.accepted == 1, 10.0, "the checkpoint kept")
        kept = checkpoint_path(dirs["estimator-1"], "r1")
        assert kept.read_bytes() == progress[1]
        # an older one (a replay of an old signed checkpoint) is refused, a newer one kept
        a.put(KEY, _signer(keys).seal(progress[0]))
        wait_for(lambda: keeper.refused.get("older") == 1, 10.0, "the older one refused")
        assert kept.read_bytes() == progress[1]
        forged = bytearray(_signer(keys).seal(progress[2]))
        forged[-50] ^= 0x80
        a.put(KEY, bytes(forged))
        wait_for(lambda: keeper.refused.get("bad_signature") == 1, 10.0, "the forgery refused")
        assert kept.read_bytes() == progress[1]
        sender.publish("r1", progress[2])
        wait_for(lambda: keeper.accepted == 2, 10.0, "the newer one kept")
        assert kept.read_bytes() == progress[2]
        # a second robot, validly signed, past the keeper's max_robots (1)
        other = encode_checkpoint(IDENTITY, "r2", decode_checkpoint(progress[0], IDENTITY,
                                  "r1").estimator, "estimator-2")  # fmt: skip
        a.put("pcsa/_checkpoints/r2", _signer(keys).seal(other))
        wait_for(lambda: keeper.refused.get("too_many_robots") == 1, 10.0, "r2 refused")
        assert not checkpoint_path(dirs["estimator-1"], "r2").exists()
        assert keeper.stats() == {
            "sent": 0,
            "accepted": 2,
            "refused": {"older": 1, "bad_signature": 1, "too_many_robots": 1},
            "held": 1,
        }
        sender.close()
        a.close()  # estimator-2 is gone, its directory with it
        with _client(hub) as c:
            newcomer = CheckpointExchange(
                c, "estimator-3", dirs["estimator-3"], IDENTITY, _signer(keys, "estimator-3"),
                verifier,
            )  # fmt: skip
            assert newcomer.fetch(timeout=5.0) == 1  # from the keeper, signed by estimator-2
            newcomer.close()
        keeper.close()
    core = EstimatorCore(settings(state_dir=dirs["estimator-3"], shard="estimator-3"))
    track = core.track("r1", new=False)
    assert track is not None and track.restored and track.took_over_from == "estimator-2"
    assert track.estimator.stamp == read_header(progress[2]).progress[1]
    assert read_checkpoint(dirs["estimator-3"], IDENTITY, "r1") is not None


def _matched(session):
    """A subscriber elsewhere reads the checkpoint keys (so a put now reaches it)."""
    publisher = session.declare_publisher(KEY)
    try:
        return publisher.matching_status.matching
    finally:
        publisher.undeclare()


class _Reach:
    def __reduce__(self):
        from pcsa_link.live import RobotEstimator  # an allowed class, but no enum

        return (getattr, (RobotEstimator, "__init__"))


def test_getattr_in_a_checkpoint_reaches_an_enums_members_only(progress):
    """Newer Pythons pickle an enum member as getattr(its enum, name): only that is allowed."""
    size = int.from_bytes(progress[0][len(MAGIC) : len(MAGIC) + 4], "big")
    hostile = progress[0][: len(MAGIC) + 4 + size] + pickle.dumps(_Reach())
    with pytest.raises(CheckpointError) as refused:
        decode_checkpoint(hostile, IDENTITY, "r1")
    assert refused.value.cause == "forbidden" and "__init__" in str(refused.value)
