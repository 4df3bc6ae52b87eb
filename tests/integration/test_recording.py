"""The recorder as a process over real Zenoh: clean stops, SIGKILL and recover, exact replay."""

import json
import signal
import threading
import time

import pytest

from pcsa_link.io import read_recording, recording_metadata, recover_recording
from protocols.codec import encode
from protocols.keys import estimate_key, teleop_key
from protocols.messages import Odometry
from services.estimator.settings import EstimatorSettings
from services.recording.recorder import STATS_KEY
from services.recording.replay import replay_recording
from tests.integration.conftest import Service, wait_for

pytestmark = pytest.mark.integration


def recorder_stats(session):
    for reply in session.get(STATS_KEY, timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def start_recorder(hub, session, out, *extra):
    service = Service(["record", "--output", str(out), "--name", "rec", "--zenoh-connect", hub,
                       *extra], None)  # fmt: skip
    wait_for(lambda: recorder_stats(session) is not None, 30.0, "the recorder to answer")
    return service


class Sender:
    """Odometry messages at a steady rate on a key the recorder records, send times kept."""

    def __init__(self, session, rate):
        self.publisher = session.declare_publisher("pcsa/t1/robot/odom")
        self.rate = rate
        self.sent = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        start = time.monotonic()
        seq = 0
        while not self.stop.is_set():
            message = Odometry(robot_id="t1", session=1, seq=seq, stamp=seq * 0.01, speed=1.0,
                               steer=0.0, dt=0.01)  # fmt: skip
            self.publisher.put(encode(message))
            self.sent.append(time.monotonic())
            seq += 1
            self.stop.wait(max(0.0, start + seq / self.rate - time.monotonic()))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()


def recorded_seqs(path):
    return [json.loads(m.data)["seq"] for m in read_recording(path) if m.topic.endswith("odom")]


def test_sigterm_finishes_the_file_and_loses_nothing(zenoh_hub, zenoh_client, tmp_path):
    # flushing only every 30 s: what the file holds at the end is the stop's doing
    recorder = start_recorder(zenoh_hub, zenoh_client, tmp_path, "--flush-every", "30")
    with Sender(zenoh_client, rate=500) as sender:
        wait_for(lambda: len(sender.sent) >= 1000, 10.0, "1000 messages sent")
    count = len(sender.sent)
    wait_for(lambda: recorder_stats(zenoh_client)["received"] >= count, 10.0, "all received")
    recorder.process.send_signal(signal.SIGTERM)
    assert recorder.process.wait(timeout=15) == 0
    recorder.stop()
    path = tmp_path / "rec.mcap"
    assert recorded_seqs(path) == list(range(count))  # a complete, indexed file, all of it
    assert recording_metadata(path)["pcsa-link"]["keys"] == '["pcsa/**"]'


@pytest.mark.parametrize("after", [1.3, 2.2, 3.6])
def test_sigkill_then_recover_loses_at_most_the_last_second(zenoh_hub, zenoh_client, tmp_path,
                                                           after):  # fmt: skip
    recorder = start_recorder(zenoh_hub, zenoh_client, tmp_path, "--flush-every", "1.0")
    with Sender(zenoh_client, rate=200) as sender:
        start = time.monotonic()
        wait_for(lambda: time.monotonic() - start >= after, after + 5, "the moment to kill")
        recorder.process.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        recorder.process.wait(timeout=10)
    recorder.stop()
    broken = tmp_path / "rec.mcap"
    with pytest.raises(ValueError, match="recover"):
        list(read_recording(broken))
    report = recover_recording(broken, tmp_path / "fixed.mcap")
    seqs = recorded_seqs(tmp_path / "fixed.mcap")
    assert seqs == list(range(len(seqs))) and report.kept >= len(seqs)
    sent_before = [i for i, t in enumerate(sender.sent) if t < killed - 1.0 - 0.25]
    assert len(seqs) >= len(sent_before) > 0, (len(seqs), len(sent_before), len(sender.sent))


def test_a_live_recording_replays_to_the_live_estimates_exactly(stack, zenoh_hub, zenoh_client,
                                                              tmp_path):  # fmt: skip
    s = stack()
    recorder = start_recorder(zenoh_hub, zenoh_client, tmp_path, "--estimator-url", s.api_url,
                              "--link-url", s.link_url)  # fmt: skip
    s.drive()
    wait_for(
        lambda: (t := s.observer.last(teleop_key("r1"))) is not None and t.waypoint >= 3,
        40.0,
        "three waypoints driven",
    )
    live = s.get("/robots/r1/stats").json()
    s.services["teleop"].stop()
    s.services["robot"].stop()
    estimates = s.get("/robots/r1/pose").json()
    wait_for(lambda: recorder_stats(zenoh_client)["recorded"] > 1000, 10.0, "the recorder busy")
    recorder.stop()
    path = tmp_path / "rec.mcap"
    metadata = recording_metadata(path)["estimator"]
    assert metadata["algorithm"] == "pcsa-fastslam2" and metadata["particles"] == "50"
    settings = EstimatorSettings(
        scenario=metadata["scenario"], algorithm=metadata["algorithm"],
        particles=int(metadata["particles"]), seed=int(metadata["seed"]), insecure=True,
    )  # fmt: skip
    result = replay_recording(path, settings)
    summary = result.summary()["robots"]["r1"]
    assert summary["live_estimates"] > 20
    assert summary["live_reproduced"] == summary["live_estimates"]
    assert summary["stats"]["messages"]["odom"]["applied"] >= live["messages"]["odom"]["applied"]
    assert summary["mean_error"] < 1.5
    final = result.robots["r1"].snapshots[round(estimates["stamp"], 6)]
    assert (estimates["x"], estimates["y"], estimates["heading"]) in final
    assert any(m.topic == estimate_key("r1", "pose") for m in read_recording(path))


def test_replay_realtime_republishes_at_the_recorded_pace(zenoh_client, zenoh_hub, tmp_path):
    from pcsa_link.io import McapRecorder
    from services.recording.replay import publish_realtime

    path = tmp_path / "paced.mcap"
    recorder = McapRecorder(path)
    for i in range(20):  # 20 messages over 1.9 s of log time
        message = Odometry(robot_id="t2", session=1, seq=i, stamp=i * 0.1, speed=1.0,
                           steer=0.0, dt=0.1)  # fmt: skip
        recorder.write("pcsa/t2/robot/odom", "pcsa.Odometry", {"type": "object"},
                       encode(message), 10**9 + i * 100_000_000)  # fmt: skip
        recorder.write("pcsa/t2/foxglove/truth_pose", None, None, b"{}", 10**9 + i)
    recorder.close()
    received = []
    subscriber = zenoh_client.declare_subscriber(
        "pcsa/t2/**",
        lambda s: received.append((time.monotonic(), str(s.key_expr), s.payload.to_bytes())),
    )
    start = time.monotonic()
    assert publish_realtime(path, [zenoh_hub], ["pcsa/*/robot/*"], speed=1.0) == 20
    wait_for(lambda: len(received) >= 20, 5.0, "20 republished messages")
    subscriber.undeclare()
    assert {key for _, key, _ in received} == {"pcsa/t2/robot/odom"}  # Foxglove left out
    assert [json.loads(p)["seq"] for _, _, p in received] == list(range(20))
    span = received[-1][0] - received[0][0]
    assert 1.7 <= span <= 3.0 and received[-1][0] - start >= 1.7
