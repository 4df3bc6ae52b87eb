"""``pcsa-link import mrclam``: a real robots' run as our recordings, read back with the
``mcap`` library's own reader, replayed through the live estimator's core and scored against
Vicon."""

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pcsa_link.io.mrclam import load_mrclam
from protocols.codec import encode
from protocols.keys import robot_key
from protocols.messages import Odometry
from services.common.cli import main
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.recording.replay import replay_recording

EXCERPT = Path(__file__).resolve().parents[1] / "data" / "mrclam-excerpt"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = tmp_path_factory.mktemp("imported")
    assert (
        main(["import", "mrclam", str(EXCERPT), "--robots", "1,3", "--output-dir", str(out)]) == 0
    )
    return out


def test_each_robot_gets_a_recording_the_mcap_reader_opens(imported):
    run = load_mrclam(EXCERPT, [1])
    with (imported / "r1.mcap").open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert topics == {"pcsa/r1/robot/odom", "pcsa/r1/robot/scan", "pcsa/r1/truth/pose"}
        odometry, ids = [], set()
        for _, channel, message in reader.iter_messages():
            data = json.loads(message.data)
            if channel.topic.endswith("odom"):
                odometry.append((data["stamp"], data["speed"], data["turn_rate"], data["dt"]))
            elif channel.topic.endswith("scan"):
                ids |= {o["landmark_id"] for o in data["observations"]}
    assert ids <= set(range(6, 21))  # landmarks only: the other robots' barcodes dropped
    robot = run.robots[1]
    # each message carries the command logged at the start of the period that ends at its stamp
    first = odometry[0]
    assert first[0] == pytest.approx(robot.odometry[1, 0])
    assert first[1:3] == pytest.approx(tuple(robot.odometry[0, 1:]))
    assert first[3] == pytest.approx(robot.odometry[1, 0] - robot.odometry[0, 0])
    profile = json.loads(metadata["estimator"]["robot_profile"])
    assert profile["start_pose"] == pytest.approx(list(robot.truth[0, 1:]))
    assert json.loads(metadata["mrclam"]["dropped"])["robot"] == robot.dropped["robot"]


def test_replay_scores_the_real_robot_against_vicon(imported):
    settings = EstimatorSettings(
        algorithm="isam2",
        robot_profile=json.loads(_metadata(imported / "r1.mcap"))["robot_profile"],
        publish_estimates=False,
        insecure=True,
    )
    result = replay_recording(imported / "r1.mcap", settings).summary()["robots"]["r1"]
    assert result["compared_with_truth"] > 100
    # iSAM2 on three minutes of a real robot, from its Vicon start: well inside a metre
    assert result["rmse"] < 1.0


def _metadata(path):
    with path.open("rb") as stream:
        for record in make_reader(stream).iter_metadata():
            if record.name == "estimator":
                return json.dumps(record.metadata)
    raise AssertionError("no estimator metadata")


def test_the_replay_command_takes_the_profile_the_recording_carries(imported, capsys):
    assert main(["replay", str(imported / "r3.mcap"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "with isam2" in out and "r3: position error against the recorded truth" in out


def test_a_bad_robot_profile_stops_the_estimator_with_the_field_named():
    with pytest.raises(ValueError, match="robot_profile"):
        EstimatorSettings(robot_profile="no-such-profile", insecure=True)


def test_a_diff_drive_estimator_drops_odometry_without_a_turn_rate():
    settings = EstimatorSettings(robot_profile="mrclam", algorithm="ekf-slam", insecure=True)
    core = EstimatorCore(settings)
    message = Odometry(robot_id="r1", session=1, seq=0, stamp=0.1, speed=0.2, steer=0.1, dt=0.1)
    core.process(robot_key("r1", "odom"), encode(message))
    assert core.malformed.total() == 1 and "r1" not in core.robots
    turning = message.model_copy(update={"turn_rate": 0.5})
    core.process(robot_key("r1", "odom"), encode(turning))
    track = core.robots["r1"]
    assert track.estimator.odometry.counts.applied == 1
    np.testing.assert_allclose(track.estimator.slam.pose_mean()[2], 0.05, atol=1e-12)


def test_a_played_recording_is_the_robot_it_holds_at_its_pace_and_signed(imported, tmp_path):
    from services.robot.player import load_played_robot
    from services.security.provisioning import init_keys
    from services.security.signing import Signer, Verifier

    init_keys(tmp_path / "keys", ["r3"])
    signer = Signer.load(tmp_path / "keys", "robot-r3")
    recorded = load_played_robot(imported / "r3.mcap")
    assert recorded.robot_id == "r3"
    first = recorded.first_stamp
    due = recorded.due(3.0, 10.0, 77, signer, 1.8e9)  # 3 s at 10×: 30 s of data
    stamps = [m[0] for m in recorded.messages[: recorded.next]]
    assert stamps and max(stamps) <= first + 30.0 < recorded.messages[recorded.next][0]
    verifier = Verifier.load(tmp_path / "keys", "robot-")
    keys = {key for key, _ in due}
    assert keys == {"pcsa/r3/robot/odom", "pcsa/r3/robot/scan", "pcsa/r3/truth/pose"}
    for key, payload in due:
        if key.endswith("truth/pose"):
            truth = json.loads(payload)
            assert truth["session"] == 77 and truth["wall_time"] == 1.8e9  # unsigned, now
            continue
        identity, body = verifier.open(payload)
        assert identity == "robot-r3" and json.loads(body)["session"] == 77
    assert recorded.due(3.0, 10.0, 77, signer, 1.8e9) == []  # nothing twice


def test_play_refuses_a_recording_of_several_robots_or_the_wrong_robot(imported, tmp_path):
    from pcsa_link.io import McapRecorder, read_recording
    from services.robot.main import main as robot_main
    from services.robot.player import load_played_robot
    from services.robot.settings import RobotSettings

    both = tmp_path / "both.mcap"
    recorder = McapRecorder(both)
    for name in ("r1", "r3"):
        for n, message in enumerate(read_recording(imported / f"{name}.mcap")):
            recorder.write(message.topic, None, None, message.data, message.log_time)
            if n > 50:
                break
    recorder.close()
    with pytest.raises(ValueError, match="holds: r1, r3"):
        load_played_robot(both)
    wrong = RobotSettings(play=imported / "r3.mcap", robot_id="r1", insecure=True)
    with pytest.raises(ValueError, match="--robot-id r3"):
        robot_main(wrong)


MISLABEL_PROFILE = '{"name": "t", "range_noise": 0.05, "bearing_noise": 0.01, "turn_density": 0.01}'


def mislabelled_telemetry():
    """A robot standing still 5 m from landmark 6 for 2.4 s, one scan per odometry message;
    from the 13th scan on, two in three name 6 for something at 3 m to its left."""
    from protocols.messages import LandmarkScan, Observation

    out = []
    for k in range(24):
        stamp = 0.1 * (k + 1)
        odom = Odometry(robot_id="r1", session=1, seq=k, stamp=stamp, speed=0.0, steer=0.0,
                        dt=0.1, turn_rate=0.0)  # fmt: skip
        out.append((robot_key("r1", "odom"), encode(odom)))
        seen = (3.0, 1.5707963) if k >= 12 and k % 3 else (5.0, 0.0)  # a mislabel, often
        scan = LandmarkScan(robot_id="r1", session=1, seq=k, stamp=stamp,
                            observations=[Observation(landmark_id=6, range=seen[0],
                                                      bearing=seen[1])])  # fmt: skip
        out.append((robot_key("r1", "scan"), encode(scan)))
    return out


def test_the_map_names_a_landmark_whose_observations_keep_failing_the_gate():
    from protocols.messages import LandmarkMap

    settings = EstimatorSettings(
        robot_profile=MISLABEL_PROFILE, algorithm="ekf-slam", insecure=True
    )
    core = EstimatorCore(settings)
    for key, payload in mislabelled_telemetry():
        core.process(key, payload)
    landmarks = core.robots["r1"].landmarks
    assert isinstance(landmarks, LandmarkMap)
    assert landmarks.rejected_observations == 8
    (suspect,) = landmarks.suspect_landmarks
    assert suspect.landmark_id == 6 and suspect.rejected == 8 and suspect.tested == 23
    (only,) = landmarks.landmarks
    assert abs(only.x - 5.0) < 0.05 and abs(only.y) < 0.05  # the map kept the true one


def test_up_play_gives_the_estimator_the_carried_or_the_chosen_profile_with_each_start(
    imported, tmp_path
):
    from pcsa_link.io import load_profile
    from services.bringup.commands import children
    from services.bringup.settings import UpSettings

    def estimator_profile(**options):
        made = children(UpSettings(play=imported, **options), state_dir=tmp_path)
        assert {name for name, _, _ in made} >= {"robot-r1", "robot-r3"}
        assert "teleop" not in {name for name, _, _ in made}
        (estimator,) = [child for name, _, child in made if name == "estimator"]
        return load_profile(estimator.robot_profile)

    carried = estimator_profile()
    run = load_mrclam(EXCERPT, [1, 3])
    for rid, robot in (("r1", 1), ("r3", 3)):
        np.testing.assert_allclose(carried.starts[rid], run.robots[robot].start_pose, atol=1e-9)
    chosen = estimator_profile(robot_profile='{"name": "mine", "turn_density": 0.3}')
    assert chosen.name == "mine" and chosen.turn_density == 0.3
    assert chosen.starts == carried.starts  # the recordings' own starts, whatever the noise
