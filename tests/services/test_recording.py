"""The recorder's sink, replay and export, in-process (no Zenoh)."""

import json

import pytest
from mcap.reader import make_reader

from pcsa_link.io import read_recording, recording_metadata
from protocols.codec import encode, model_for_key
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.recording.recorder import RecordingSink
from services.recording.replay import export_recording, replay_recording
from services.recording.settings import RecorderSettings
from tests.protocols.test_messages import EXAMPLES
from tests.services.test_estimator_api import telemetry

KEYS = {
    "MotionCommand": "pcsa/r1/robot/cmd",
    "Odometry": "pcsa/r1/robot/odom",
    "LandmarkScan": "pcsa/r1/robot/scan",
    "GroundTruth": "pcsa/r1/truth/pose",
    "RobotStatus": "pcsa/r1/robot/status",
    "TeleopStatus": "pcsa/r1/teleop/status",
    "PoseEstimate": "pcsa/r1/estimate/pose",
    "LandmarkMap": "pcsa/r1/estimate/map",
}


def sink_in(tmp_path, **changes):
    settings = RecorderSettings(output=tmp_path, name="run", **changes)
    return RecordingSink(settings, {"estimator": {"algorithm": "fastslam2"}})


def test_every_message_type_round_trips_through_a_recording(tmp_path):
    sink = sink_in(tmp_path)
    sent = []
    for i, message in enumerate(m for m in EXAMPLES if type(m).__name__ in KEYS):
        key = KEYS[type(message).__name__]
        sink.write(key, encode(message), 1_000 + i)
        sent.append((key, message))
    sink.close()
    path = tmp_path / "run.mcap"
    ours = [m for m in read_recording(path) if "/foxglove/" not in m.topic]
    assert len(ours) == len(sent) == len(KEYS)
    for recorded, (key, message) in zip(ours, sent, strict=True):
        assert recorded.topic == key
        assert recorded.schema_name == f"pcsa.{type(message).__name__}"
        assert model_for_key(key).model_validate_json(recorded.data) == message
    assert recording_metadata(path)["estimator"] == {"algorithm": "fastslam2"}


def test_foxglove_channels_open_with_the_plain_reader(tmp_path):
    sink = sink_in(tmp_path, trajectory_every=0.001)
    for i, message in enumerate(EXAMPLES):
        name = type(message).__name__
        if name in KEYS:
            sink.write(KEYS[name], encode(message), 10**9 * (i + 1))
    sink.close()
    with (tmp_path / "run.mcap").open("rb") as f:
        rows = list(make_reader(f).iter_messages())
    schemas = {channel.topic: schema.name for schema, channel, _ in rows}
    assert schemas["pcsa/r1/foxglove/truth_pose"] == "foxglove.PoseInFrame"
    assert schemas["pcsa/r1/foxglove/estimate_pose"] == "foxglove.PoseInFrame"
    assert schemas["pcsa/r1/foxglove/truth_trajectory"] == "foxglove.PosesInFrame"
    assert schemas["pcsa/r1/foxglove/landmarks"] == "foxglove.SceneUpdate"
    assert schemas["pcsa/r1/foxglove/log"] == "foxglove.Log"
    for schema, channel, message in rows:
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        data = json.loads(message.data)
        if schema.name == "foxglove.PoseInFrame":
            q = data["pose"]["orientation"]
            assert data["frame_id"] == "map"
            assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)
            assert set(data["timestamp"]) == {"sec", "nsec"}
        if schema.name == "foxglove.SceneUpdate":
            entity = data["entities"][0]
            for required in ("timestamp", "frame_id", "id", "lifetime", "frame_locked",
                             "metadata", "arrows", "cubes", "spheres", "cylinders", "lines",
                             "triangles", "texts", "models"):  # fmt: skip
                assert required in entity
            assert json.loads(schema.data)["title"] == "foxglove.SceneUpdate"


def test_malformed_payloads_are_counted_and_not_recorded(tmp_path):
    sink = sink_in(tmp_path)
    sink.write("pcsa/r1/robot/odom", b"\x00garbage", 1)
    sink.write("pcsa/r1/robot/odom", b'{"speed": NaN}', 2)
    sink.write("pcsa/r1/custom/thing", b'{"free": "json"}', 3)  # no known type: schemaless
    sink.write("pcsa/r1/custom/thing", b"not json", 4)
    deep = b"[" * 200_000 + b"]" * 200_000  # 400 KB of nesting once crashed the recorder
    sink.write("pcsa/r1/custom/thing", deep, 5)
    sink.write("pcsa/r1/robot/scan", b'{"observations": ' * 50_000 + b"1" + b"}" * 50_000, 6)
    sink.close()
    recorded = list(read_recording(tmp_path / "run.mcap"))
    assert [(m.topic, m.schema_name) for m in recorded] == [("pcsa/r1/custom/thing", None)]
    assert sink.malformed.total() == 5


def test_rotation_by_size_starts_new_files(tmp_path):
    sink = sink_in(tmp_path, rotate_bytes=1 << 20, chunk_size=4096, foxglove=False,
                   compression="none")  # fmt: skip
    _, messages = telemetry(400)
    for _ in range(30):
        for i, (key, payload) in enumerate(messages):
            sink.write(key, payload, i)
        sink.flush()
        sink.maybe_rotate()
    sink.close()
    assert len(sink.files) >= 2
    total = sum(sum(1 for _ in read_recording(p)) for p in sink.files)
    assert total == 30 * len(messages)


def live_run(tmp_path, steps=600, **estimator):
    """An estimator fed like the live one, its published estimates recorded beside the
    telemetry, as the recorder sees them."""
    settings = EstimatorSettings(
        scenario="yard-loop", particles=30, seed=7, insecure=True, **estimator
    )
    sink = sink_in(tmp_path, foxglove=False)
    sink.metadata = {
        "estimator": {
            "scenario": "yard-loop",
            "algorithm": str(settings.algorithm),
            "particles": "30",
            "seed": "7",
            "association": "known",
        }
    }
    clock = iter(range(10**9))
    time_ns = [0]

    def publish(key, payload):
        sink.write(key, payload, time_ns[0])

    core = EstimatorCore(settings, clock=lambda: next(clock) * 0.01, publish=publish)
    run, messages = telemetry(steps, seed=2)
    for i, (key, payload) in enumerate(messages):
        time_ns[0] = i * 1000
        sink.write(key, payload, time_ns[0])
        core.process(key, payload)
    for k in range(steps):  # the truth, for the accuracy figures
        x, y, heading = (float(v) for v in run.true_poses[k + 1])
        truth = {"schema_version": 1, "robot_id": "r1", "session": 1, "seq": k,
                 "stamp": (k + 1) * run.dt, "wall_time": 0.0, "x": x, "y": y,
                 "heading": heading, "speed": 3.0, "steer": 0.0}  # fmt: skip
        sink.write("pcsa/r1/truth/pose", json.dumps(truth).encode(), 10**9 + k)
    sink.close()
    return settings, tmp_path / "run.mcap", core


def test_replay_with_the_live_settings_reproduces_every_live_estimate(tmp_path):
    settings, path, live = live_run(tmp_path)
    result = replay_recording(path, settings)
    summary = result.summary()["robots"]["r1"]
    assert summary["live_estimates"] > 30
    assert summary["live_reproduced"] == summary["live_estimates"]
    final = live.robots["r1"].pose  # the live estimator's last estimate, published or not
    snapshots = result.robots["r1"].snapshots[round(final.stamp, 6)]
    assert (final.x, final.y, final.heading) in snapshots
    assert summary["compared_with_truth"] == 600
    assert summary["mean_error"] < 1.0


@pytest.mark.parametrize("algorithm", ["fastslam2", "ekf-slam", "isam2"])
def test_replay_with_another_algorithm_differs_and_is_scored(tmp_path, algorithm):
    settings, path, _ = live_run(tmp_path)
    other = settings.model_copy(update={"algorithm": algorithm, "seed": 8})
    summary = replay_recording(path, other).summary()["robots"]["r1"]
    assert summary["live_reproduced"] < summary["live_estimates"] // 2
    assert summary["mean_error"] < 1.0


def test_export_writes_tum_and_csv(tmp_path):
    _, path, _ = live_run(tmp_path / "rec", steps=200)
    written = export_recording(path, tmp_path / "out")
    assert written["truth_r1.csv"] == 200 and written["truth_r1.tum"] == 200
    assert written["odom_r1.csv"] == 200
    assert written["scan_r1.csv"] > 25
    rows = (tmp_path / "out" / "truth_r1.tum").read_text().splitlines()
    _, _, _, z, qx, qy, qz, qw = map(float, rows[-1].split())
    assert z == qx == qy == 0.0 and qz**2 + qw**2 == pytest.approx(1.0, abs=1e-5)


def test_rotation_by_duration_starts_new_files(tmp_path, monkeypatch):
    now = [100.0]
    monkeypatch.setattr("services.recording.recorder.time.monotonic", lambda: now[0])
    sink = sink_in(tmp_path, rotate_seconds=60.0, foxglove=False)
    _, messages = telemetry(50)
    for minute in range(3):
        for i, (key, payload) in enumerate(messages):
            sink.write(key, payload, minute * 10**9 + i)
        now[0] += 61.0
        sink.maybe_rotate()
    sink.close()
    assert len(sink.files) == 3
    assert [sum(1 for _ in read_recording(p)) for p in sink.files] == [len(messages)] * 3


def test_the_recorder_reads_a_token_protected_estimator_config_with_its_token(tmp_path):
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from services.recording.recorder import run_metadata

    class Estimator(BaseHTTPRequestHandler):
        def do_GET(self):
            allowed = self.headers.get("authorization") == "Bearer s3cret"
            body = json.dumps({"algorithm": "ekf"} if allowed else {"detail": "token"}).encode()
            self.send_response(200 if allowed else 401)
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Estimator)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        token_file = tmp_path / "token"
        token_file.write_text("s3cret\n")
        with_token = RecorderSettings(estimator_url=url, estimator_token_file=token_file)
        assert run_metadata(with_token)["estimator"] == {"algorithm": "ekf"}
        # without it: refused at once (a 401 is not waited out), the rest of the metadata kept
        without = run_metadata(RecorderSettings(estimator_url=url))
        assert "estimator" not in without and "pcsa-link" in without
    finally:
        server.shutdown()
        server.server_close()
    with pytest.raises(ValueError, match="estimator_token_file"):
        RecorderSettings(estimator_token_file=tmp_path / "missing")


def test_signed_messages_are_recorded_as_json_every_reader_can_parse(tmp_path):
    from services.security.provisioning import init_keys
    from services.security.signing import Signer

    keys = tmp_path / "keys"
    init_keys(keys, ["r1"])
    signer = Signer.load(keys, "robot-r1")
    sink = sink_in(tmp_path / "rec")
    _, messages = telemetry(20)
    for i, (key, payload) in enumerate(messages):
        sink.write(key, signer.seal(payload), 1_000 + i)
    sink.close()
    with open(sink.files[0], "rb") as handle:
        recorded = [m for _, c, m in make_reader(handle).iter_messages() if "/robot/" in c.topic]
    assert len(recorded) == len(messages)
    assert all(json.loads(m.data)["robot_id"] == "r1" for m in recorded)
