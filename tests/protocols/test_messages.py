import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocols.codec import (
    KIND_MODELS,
    MAX_PAYLOAD_BYTES,
    MESSAGE_TYPES,
    DecodeError,
    decode,
    encode,
    model_for_key,
)
from protocols.keys import link_stats_key
from protocols.messages import (
    GroundTruth,
    Landmark,
    LandmarkMap,
    LandmarkScan,
    LinkStatsMessage,
    MotionCommand,
    Observation,
    Odometry,
    PoseEstimate,
    RobotState,
    RobotStatus,
    SessionKey,
    TelemetryFrame,
    TeleopStatus,
)
from protocols.schemas import SCHEMA_DIR, render_schemas

EYE3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
EXAMPLES = [
    MotionCommand(robot_id="r1", session=7, seq=3, stamp=1.7e9, speed=3.0, steer=0.1),
    Odometry(robot_id="r1", session=7, seq=3, stamp=0.075, speed=2.9, steer=0.09, dt=0.025),
    LandmarkScan(
        robot_id="r1",
        session=7,
        seq=1,
        stamp=0.2,
        observations=[
            Observation(landmark_id=4, range=10.0, bearing=-0.5),
            Observation(range=3.0, bearing=1.0),
        ],
    ),
    GroundTruth(
        robot_id="r1",
        session=7,
        seq=9,
        stamp=0.2,
        wall_time=1.7e9,
        x=1.0,
        y=2.0,
        heading=0.3,
        speed=3.0,
        steer=0.0,
        cmd_seq=8,
        cmd_stamp=1.7e9,
    ),
    RobotStatus(
        robot_id="r1",
        session=7,
        seq=0,
        stamp=0.0,
        wall_time=1.7e9,
        state=RobotState.HOLDING,
        link_quality=0.5,
    ),
    TeleopStatus(
        robot_id="r1", session=1, seq=0, wall_time=1.7e9, mode="autopilot", commands_sent=5
    ),
    PoseEstimate(
        robot_id="r1",
        stamp=1.0,
        wall_time=1.7e9,
        x=0.0,
        y=0.0,
        heading=0.0,
        covariance=EYE3,
        algorithm="fastslam2",
        n_particles=100,
        effective_sample_size=50.0,
    ),
    LandmarkMap(
        robot_id="r1",
        stamp=1.0,
        wall_time=1.7e9,
        landmarks=[Landmark(id=0, x=1.0, y=2.0, covariance=[[1.0, 0.0], [0.0, 1.0]])],
    ),
    LinkStatsMessage(
        direction="uplink",
        sent=1,
        delivered=1,
        dropped={},
        duplicated=0,
        reordered=0,
        corrupted=0,
        queue_depth=0,
        latency_ms={"p50": 0.1},
    ),
    SessionKey(robot_id="r1", session=7, seq=0, stamp=1.7e9, key_id="r1.7.0", sealed="AAAA"),
]
EXAMPLES.append(
    TelemetryFrame(robot_id="r1", odom=EXAMPLES[1], scan=EXAMPLES[2], status=EXAMPLES[4])
)


def test_every_message_type_has_an_example_and_round_trips():
    assert {type(m) for m in EXAMPLES} == set(MESSAGE_TYPES.values())
    for message in EXAMPLES:
        payload = encode(message)
        assert decode(payload, type(message)) == message
        assert json.loads(payload)["schema_version"] == 1


@given(
    seq=st.integers(0, 2**63 - 1),
    speed=st.floats(-20, 20),
    steer=st.floats(-1.5, 1.5),
    stamp=st.floats(0, 4e9),
)
def test_command_round_trip_is_exact(seq, speed, steer, stamp):
    command = MotionCommand(robot_id="a", session=1, seq=seq, stamp=stamp, speed=speed, steer=steer)
    assert decode(encode(command), MotionCommand) == command


def _odometry_json(**changes):
    data = json.loads(encode(EXAMPLES[1]))
    data.update(changes)
    return json.dumps(data).encode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\x00\xff\x13garbage", "not a Odometry"),
        (b"", "not a Odometry"),
        (encode(EXAMPLES[0]), "not a Odometry"),  # the wrong schema
        (_odometry_json(speed=float("nan")), "speed"),
        (_odometry_json(speed=float("inf")), "speed"),
        (_odometry_json(dt=-1.0), "dt"),
        (_odometry_json(speed=1e9), "speed"),
        (_odometry_json(robot_id="../etc"), "robot_id"),
        (_odometry_json(schema_version=2), "schema_version"),
        (_odometry_json(extra_field=1), "extra_field"),
        (b" " * (MAX_PAYLOAD_BYTES + 1), "exceeds"),
    ],
)
def test_bad_payloads_raise_decode_error_with_the_reason(payload, reason):
    with pytest.raises(DecodeError, match=reason):
        decode(payload, Odometry)


def test_messages_are_frozen():
    with pytest.raises(ValueError, match="frozen"):
        EXAMPLES[0].seq = 5  # type: ignore[misc]


def test_model_for_key():
    assert model_for_key("pcsa/r1/robot/cmd") is MotionCommand
    assert model_for_key("pcsa/r1/robot/cmd") is MotionCommand
    assert model_for_key("pcsa/r1/robot/odom") is Odometry
    assert model_for_key("pcsa/r1/robot/scan") is LandmarkScan
    assert model_for_key("pcsa/r1/truth/pose") is GroundTruth
    assert model_for_key("pcsa/r1/estimate/map") is LandmarkMap
    assert model_for_key(link_stats_key("uplink")) is LinkStatsMessage
    assert model_for_key("pcsa/r1/robot/nothing") is None
    assert model_for_key("other/r1/robot/cmd") is None
    assert set(KIND_MODELS) >= {"cmd", "odom", "scan", "status"}


def test_exported_json_schemas_are_current():
    rendered = render_schemas()
    on_disk = {p.name: p.read_text() for p in SCHEMA_DIR.glob("*.json")}
    assert on_disk == rendered, "run: python -m protocols.schemas"
    command = json.loads(rendered["pcsa.MotionCommand.json"])
    assert command["additionalProperties"] is False
    assert command["properties"]["speed"]["maximum"] == 20.0


def test_non_finite_is_refused_at_construction_too():
    with pytest.raises(ValueError, match="finite"):
        Odometry(robot_id="r", session=0, seq=0, stamp=0.0, speed=math.nan, steer=0.0, dt=0.1)
