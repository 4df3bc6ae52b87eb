"""Batched telemetry (``batch``): one authenticated frame per control period carrying that
period's odometry, scan and status. The frames carry exactly the messages an unbatched robot
sends, the estimator reads them as if they had come one by one, a forged frame is refused
whole, the operator reads the status out of the frames marked as carrying one, and a
recording of frames replays and exports as one of separate messages."""

import pytest
from pydantic import ValidationError

from pcsa_link.io import RecordedMessage, load_scenario
from protocols.codec import decode
from protocols.envelope import split
from protocols.messages import LandmarkScan, Odometry, RobotStatus, TelemetryFrame
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.recording.outcome import unbatched
from services.robot.main import STATUS_MARK, Ours
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.security.provisioning import init_keys
from services.teleop.main import Autopilot
from services.teleop.node import TeleopNode
from services.teleop.settings import TeleopSettings

PERIODS = 40  # 1 s at 1×: 5 scans (every 8th period), statuses every 8th period below


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    init_keys(directory, ["r1"], shards=[])
    return directory


def _robot(keys, batch):
    settings = RobotSettings(scenario="yard-loop", keys=keys, clock_offset_bound=0.0, batch=batch)
    return RobotNode(settings, session_id=5)


def _run(node, periods=PERIODS):
    """Every period's messages, with a status every 8th (as 5 a second at 40 Hz)."""
    now, out = 1000.0, []
    for k in range(periods):
        out += node.step(now, status_due=k % 8 == 3)
        now += node.period
    return out


def _messages(published, kind):
    return [p for key, p in published if key == f"pcsa/r1/robot/{kind}"]


def test_a_batched_robot_sends_one_frame_a_period_holding_what_it_would_send_alone(keys):
    alone, batched = _run(_robot(keys, False)), _run(_robot(keys, True))
    frames = [decode(p, TelemetryFrame) for p in _messages(batched, "frame")]
    assert len(frames) == PERIODS
    for kind in ("odom", "scan", "status"):
        assert _messages(batched, kind) == []  # nothing sent on its own key
    assert [f.odom for f in frames] == [decode(p, Odometry) for p in _messages(alone, "odom")]
    scans = [f.scan for f in frames if f.scan is not None]
    assert len(scans) == 5
    assert scans == [decode(p, LandmarkScan) for p in _messages(alone, "scan")]
    statuses = [f.status for f in frames if f.status is not None]
    assert [s.seq for s in statuses] == [0, 1, 2, 3, 4]
    assert [s.seq for s in (decode(p, RobotStatus) for p in _messages(alone, "status"))] == [
        0, 1, 2, 3, 4,
    ]  # fmt: skip
    # one tag each, under the session key its handshake (sent first) carries
    assert batched[0][0] == "pcsa/r1/robot/key"
    sealed = [split(p) for p in _messages(batched, "frame")]
    assert all(s is not None and s.mac and s.key_id == "r1.5.0" for s in sealed)
    # the truth stays the simulator's, on its own key, unsigned
    truths = [p for key, p in batched if key == "pcsa/r1/truth/pose"]
    assert len(truths) == PERIODS and split(truths[0]) is None


def test_the_estimator_reads_frames_as_the_messages_they_carry_and_refuses_a_forged_one(keys):
    settings = EstimatorSettings(scenario="yard-loop", particles=20, keys=keys)
    estimates = []
    for batch in (False, True):
        core = EstimatorCore(settings)
        for key, payload in _run(_robot(keys, batch)):
            core.process(key, payload)
        track = core.robots["r1"]
        estimates.append((track.pose.stamp, track.pose.x, track.pose.y, track.pose.heading))
        counts = core.snapshots["r1"].stats.messages
        assert counts["odom"].applied == PERIODS and counts["scan"].applied == 5
        assert track.status is not None and track.status.seq == 4
    assert estimates[0] == estimates[1]  # the same filter steps, bit for bit, in one process
    # a bit flipped anywhere in a frame: refused whole, counted, nothing of it applied
    node = _robot(keys, True)
    published = _run(node)
    core = EstimatorCore(settings)
    for key, payload in published:
        core.process(key, payload)
    forged = bytearray(node.step(1000.0 + PERIODS * node.period)[0][1])
    forged[-5] ^= 0x01
    core.process("pcsa/r1/robot/frame", bytes(forged))
    assert core.unauthenticated == {"bad_signature": 1}
    assert core.snapshots["r1"].stats.messages["odom"].applied == PERIODS
    # a frame on another robot's key, or holding another robot's part, is malformed
    with pytest.raises(ValidationError, match="a part of robot 'r2'"):
        frame = decode(_messages(published, "frame")[0], TelemetryFrame)
        TelemetryFrame(robot_id="r1", odom=frame.odom.model_copy(update={"robot_id": "r2"}))


def test_the_operator_reads_the_status_from_the_frames_marked_as_carrying_one(keys):
    face = Ours(_robot(keys, True))
    marked = []
    for k in range(16):
        for key, payload, attachment in face.step(1000.0 + 0.025 * k, status_due=k in (3, 11)):
            if key.endswith("/frame"):
                marked.append((attachment, payload))
    assert [a for a, _ in marked].count(STATUS_MARK) == 2
    assert all(a in (None, STATUS_MARK) for a, _ in marked)
    settings = TeleopSettings(scenario="yard-loop", insecure=True)
    teleop = TeleopNode(settings, Autopilot(load_scenario("yard-loop")), session_id=9, start=0.0)
    for attachment, payload in marked:
        if attachment is not None:
            teleop.on_frame(payload, 1000.5)
    assert teleop.status is not None and teleop.status.seq == 1
    teleop.on_frame(b"not a frame", 1000.6)
    assert teleop.malformed.total() == 1


def test_a_recording_of_frames_replays_and_exports_as_one_of_separate_messages(keys):
    alone, batched = _run(_robot(keys, False)), _run(_robot(keys, True))

    def recorded(published):
        return [
            RecordedMessage(key, None, 1000 + i, 1000 + i, i, payload)
            for i, (key, payload) in enumerate(published)
            if "/robot/key" not in key and "/truth/" not in key
        ]

    parts = list(unbatched(recorded(batched)))
    expected = recorded(alone)
    assert [m.topic for m in parts] == [m.topic for m in expected]
    # each part is the message sent alone (the tag of the frame is not on the part)
    assert [split(m.data) for m in parts] == [None] * len(parts)
    assert [m.data for m in parts] == [split(m.data).message for m in expected]
    broken = RecordedMessage("pcsa/r1/robot/frame", None, 1, 1, 0, b"{}")
    assert list(unbatched([broken])) == [broken]  # passed on for the reader to count


def test_the_robots_inbox_hands_each_sample_to_its_handler_in_order_and_counts_a_full_one():
    from services.robot.main import INBOX, Inbox

    class Ring:  # a subscriber's RingChannel, as the control loop reads it
        key_expr = "pcsa/r1/robot/cmd"

        def __init__(self, payloads):
            self.samples = [
                type("Sample", (), {"payload": _Bytes(p), "attachment": None})() for p in payloads
            ]

        def try_recv(self):
            return self.samples.pop(0) if self.samples else None

    got, full = [], []
    inbox = Inbox(full.append)
    inbox._subscribers.append((Ring([b"a", b"b"]), lambda p, a, now: got.append((p, a, now))))
    times = iter([5.0, 5.1, 6.0])
    # each judged at the time it is taken out: one that came during the drain is never
    # stamped before it came
    assert inbox.drain(lambda: next(times)) == 2 and got == [(b"a", None, 5.0), (b"b", None, 5.1)]
    assert inbox.drain(lambda: 6.0) == 0 and full == []
    inbox._subscribers[0] = (Ring([b"x"] * INBOX), lambda p, a, now: None)
    assert inbox.drain(lambda: 7.0) == INBOX and full == ["pcsa/r1/robot/cmd"]


class _Bytes:
    def __init__(self, data):
        self.data = data

    def to_bytes(self):
        return self.data


def test_a_batched_robots_frames_recorded_to_mcap_read_back_with_the_plain_reader(keys, tmp_path):
    import json

    from mcap.reader import make_reader

    from services.recording.recorder import RecordingSink
    from services.recording.replay import export_recording
    from services.recording.settings import RecorderSettings

    sink = RecordingSink(RecorderSettings(output=tmp_path, name="run", foxglove=False), {})
    for i, (key, payload) in enumerate(_run(_robot(keys, True))):
        sink.write(key, payload, 1_000 + i)
    sink.close()
    with open(sink.files[0], "rb") as handle:  # mcap's own reader: the schema and JSON it holds
        reader = make_reader(handle)
        frames = [(s, m) for s, c, m in reader.iter_messages() if c.topic == "pcsa/r1/robot/frame"]
    assert len(frames) == PERIODS
    assert {s.name for s, _ in frames} == {"pcsa.TelemetryFrame"}
    assert all(json.loads(m.data)["odom"]["robot_id"] == "r1" for _, m in frames)
    written = export_recording(sink.files[0], tmp_path / "out")  # its parts, as if sent alone
    assert written["odom_r1.csv"] == PERIODS and written["scan_r1.csv"] > 0
    assert written["status_r1.csv"] == 5
