"""Real robots' data: the MRCLAM reader on the shipped excerpt, robot profiles, the timestamped
run driver, the known-landmark gate, and every estimator on the excerpt against Vicon."""

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from pcsa_link.algorithms import SLAMAlgorithm, make_slam
from pcsa_link.bench.real import RealRobotData, run_real, truth_at
from pcsa_link.io import load_profile
from pcsa_link.io.mrclam import load_mrclam, write_mrclam_excerpt
from pcsa_link.motion.diff_drive import DiffDriveModel
from pcsa_link.runs import TimedInput, drive_timed, group_scans
from pcsa_link.slam.gating import KnownGate
from pcsa_link.world.profile import RobotProfile

EXCERPT = Path(__file__).resolve().parent / "data" / "mrclam-excerpt"


@pytest.fixture(scope="module")
def run():
    return load_mrclam(EXCERPT, [1, 2, 3])


def test_the_reader_maps_barcodes_to_landmarks_and_drops_the_robots(run):
    assert sorted(run.landmarks) == list(range(6, 21))
    for robot in run.robots.values():
        assert set(robot.landmark_ids.tolist()) <= set(range(6, 21))
        assert robot.dropped["robot"] > 0  # the robots see each other's barcodes
        assert np.all(np.diff(robot.odometry[:, 0]) >= 0)
        assert robot.truth[0, 0] >= 0.0 and robot.duration > 100.0
    # the barcode column really is translated: robot 1's first sighting is of barcode 90
    first = run.robots[1].landmark_ids[0]
    assert first == 15  # Barcodes.dat: subject 15 carries barcode 90


def test_a_folder_that_is_not_a_run_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"Barcodes\.dat"):
        load_mrclam(tmp_path)
    with pytest.raises(ValueError, match="robots 1–5"):
        load_mrclam(EXCERPT, [7])


def test_an_excerpt_of_the_excerpt_keeps_the_format(tmp_path, run):
    write_mrclam_excerpt(EXCERPT, tmp_path, [1], 30.0, truth_every=2)
    small = load_mrclam(tmp_path, [1])
    assert small.robots[1].odometry[-1, 0] <= 30.0 + 1e-6
    assert small.robots[1].truth.shape[0] < run.robots[1].truth.shape[0] / 2


def test_a_profile_loads_and_names_its_bad_fields(tmp_path):
    profile = load_profile("mrclam")
    assert profile.motion == "diff-drive" and profile.landmark_ids == list(range(6, 21))
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nstart_covariance = [[1.0, 2.0], [2.0, 1.0]]\n')
    with pytest.raises(ValueError, match="start_covariance"):
        load_profile(bad)
    with pytest.raises(ValueError, match="built-in profiles: bailey-gated, mrclam"):
        load_profile("no-such-profile")


def test_the_timed_driver_applies_a_scan_at_its_own_stamp():
    profile = RobotProfile(name="t", gate=None)
    slam = make_slam("dead-reckoning", profile, 1, np.random.default_rng(0))
    odometry = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, math.pi / 2], [2.0, 0.0, 0.0]])
    scans = [
        (0.5, np.array([[1.0, 0.0]]), np.array([7])),
        (1.5, np.zeros((0, 2)), np.zeros(0, dtype=np.intp)),
    ]
    out = drive_timed(slam, TimedInput(odometry, scans, 0.0), record_every=10.0)
    assert out.times == [0.0, 0.5, 1.5]  # each scan, and the start (record_every is long)
    at = dict(zip(out.times, out.poses, strict=True))
    np.testing.assert_allclose(at[0.5], [0.5, 0.0, 0.0], atol=1e-12)  # half-way, not at 1 s
    np.testing.assert_allclose(at[1.5], [1.0, 0.0, math.pi / 4], atol=1e-12)  # turning


def test_the_gate_counts_and_names_a_suspect():
    gate = KnownGate(13.8)
    for _ in range(10):
        keep = gate.judge(np.array([6, 9]), np.array([1.0, 40.0]))
        assert keep.tolist() == [True, False]
    assert gate.total_rejected == 10
    (suspect,) = gate.suspects()
    assert suspect["landmark_id"] == 9 and suspect["rejected_share"] == 1.0
    assert suspect["mean_rejected_nis"] == pytest.approx(40.0)


@pytest.mark.parametrize("algorithm", ["ekf-slam", "isam2", "fastslam2"])
def test_a_mislabelled_landmark_is_rejected_and_reported(algorithm):
    """A landmark seen from the origin at 5 m ahead, then 'seen' 3 m to the side under the
    same id (a mislabel): the gate refuses the second kind, and says so."""
    profile = RobotProfile(
        name="t", range_noise=0.05, bearing_noise=0.01, turn_density=0.01, gate=13.8
    )
    slam = make_slam(algorithm, profile, 30, np.random.default_rng(1))
    good, bad = np.array([[5.0, 0.0]]), np.array([[3.0, math.pi / 2]])
    reports = []
    for k in range(24):
        slam.predict(0.0, 0.0, 0.1)
        reports.append(slam.update(bad if k >= 12 and k % 3 else good, np.array([6])))
    assert sum(r.rejected for r in reports) == 8
    (estimate,) = slam.landmark_estimates()
    np.testing.assert_allclose(estimate.mean, [5.0, 0.0], atol=0.05)
    (suspect,) = slam.known_gate.suspects()
    assert suspect["landmark_id"] == 6 and suspect["rejected"] == 8


def test_without_a_gate_the_mislabel_goes_into_the_map():
    profile = RobotProfile(name="t", range_noise=0.05, bearing_noise=0.01, gate=None)
    slam = make_slam("ekf-slam", profile, 1, np.random.default_rng(1))
    for k in range(24):
        z = np.array([[3.0, math.pi / 2]]) if k >= 12 and k % 3 else np.array([[5.0, 0.0]])
        slam.update(z, np.array([6]))
    (estimate,) = slam.landmark_estimates()
    assert np.hypot(*(estimate.mean - [5.0, 0.0])) > 0.5


@pytest.fixture(scope="module")
def robot_one(run):
    robot = run.robots[1]
    scans = group_scans(robot.measurements[:, 0], robot.measurements[:, 1:], robot.landmark_ids)
    _, x, y, heading = robot.truth[0]
    profile = load_profile("mrclam").model_copy(update={"start_pose": (x, y, heading)})
    return RealRobotData(robot.odometry, scans, robot.truth, run.landmarks), profile


def test_grouped_scans_keep_every_measurement_in_time_order(run):
    robot = run.robots[2]
    scans = group_scans(robot.measurements[:, 0], robot.measurements[:, 1:], robot.landmark_ids)
    assert sum(s[1].shape[0] for s in scans) == robot.measurements.shape[0]
    assert all(a[0] < b[0] for a, b in itertools.pairwise(scans))


def test_truth_is_interpolated_with_the_heading_unwrapped():
    truth = np.array([[0.0, 0.0, 0.0, 3.1], [1.0, 1.0, 2.0, -3.1]])
    ((x, y, heading),) = truth_at(truth, np.array([0.5]))
    assert (x, y) == (0.5, 1.0)
    assert abs(abs(heading) - math.pi) < 1e-9  # through ±π, not through 0


@pytest.mark.parametrize(
    "algorithm", ["isam2", "ekf-slam", "fastslam2", "pcsa-fastslam2", "dead-reckoning"]
)
def test_every_estimator_runs_the_real_robot_and_is_scored(robot_one, algorithm):
    data, profile = robot_one
    result = run_real(data, profile, algorithm, 0, 30, time.perf_counter)
    # a real robot over three minutes: every estimator keeps within a few metres of Vicon
    # (the arena is 15 m × 8 m), and a mapping one finds the landmarks it saw
    assert result["position_rmse"] < 3.0
    assert result["aligned_rmse"] <= result["position_rmse"] + 1e-12
    if algorithm != SLAMAlgorithm.DEAD_RECKONING:
        assert result["landmarks"] >= 5
        assert result["landmark_rmse_aligned"] <= result["landmark_rmse"] + 1e-12
    if algorithm == SLAMAlgorithm.ISAM2:
        assert "smoothed_rmse" in result
    assert result["real_time_factor"] > 0


def test_bench_real_prints_and_writes_the_figures_per_robot_and_algorithm(tmp_path, capsys):
    from services.common.cli import main

    out = tmp_path / "real.json"
    code = main(
        ["bench", "real", str(EXCERPT), "--robots", "1,3", "--algorithms", "isam2,fastslam2",
         "--seeds", "2", "--particles", "20", "--json", str(out), "--no-progress"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(out.read_text())
    assert sorted(data["robots"]) == ["1", "3"]
    isam2, fastslam = data["robots"]["1"]["isam2"], data["robots"]["1"]["fastslam2"]
    for key in ("position_rmse", "mean_error", "aligned_rmse", "landmark_rmse",
                "landmark_rmse_aligned", "real_time_factor"):  # fmt: skip
        assert math.isfinite(isam2[key]) and math.isfinite(fastslam[key])
    assert fastslam["seeds"] == [0, 1] and "position_rmse_spread" in fastslam
    runs = data["runs"]["1"]["fastslam2"]
    assert fastslam["position_rmse"] == pytest.approx(np.mean([r["position_rmse"] for r in runs]))
    assert data["dropped"]["1"]["robot"] > 0
    printed = capsys.readouterr().out
    assert "isam2" in printed and "fastslam2" in printed and " ± " in printed


def test_bench_real_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    from services.common.cli import main

    with pytest.raises(SystemExit) as stopped:
        main(["bench", "real", str(tmp_path), "--no-progress"])
    assert stopped.value.code == 2
    assert "is this an MRCLAM run folder?" in capsys.readouterr().err


def _simulated_diff_drive_run(seconds=150.0, seed=5):
    """A differential-drive robot on a circle among 12 landmarks, its odometry at 67 Hz with
    exactly the profile's noise densities, a camera-like sensor (4 m, ±0.6 rad) every 20th
    odometry message: the model is right, so only the estimators differ."""
    rng = np.random.default_rng(seed)
    profile = RobotProfile(name="sim", start_pose=(0.0, -3.0, 0.0), gate=13.8)
    model = profile.motion_model()
    landmarks = {
        i: (3 * math.cos(a), 3 * math.sin(a))
        for i, a in enumerate(np.linspace(0, 2 * math.pi, 12, endpoint=False))
    }
    dt, pose = 1 / 67, profile.start
    odometry, truth, scans = [], [], []
    for k in range(int(seconds / dt)):
        t = k * dt
        truth.append([t, *pose])
        odometry.append([t, 0.2 + rng.normal() * 0.05 / math.sqrt(dt),
                         0.2 / 3 + rng.normal() * 0.1 / math.sqrt(dt)])  # fmt: skip
        pose = model.step(pose[None], 0.2, 0.2 / 3, dt)[0]
        if k % 20:
            continue
        z, ids = [], []
        for i, (x, y) in landmarks.items():
            r = math.hypot(x - pose[0], y - pose[1])
            b = math.remainder(math.atan2(y - pose[1], x - pose[0]) - pose[2], 2 * math.pi)
            if r < 4 and abs(b) < 0.6:
                z.append([r + rng.normal() * 0.1, b + rng.normal() * 0.05])
                ids.append(i)
        if z:
            scans.append((t + dt, np.array(z), np.array(ids)))
    return RealRobotData(np.array(odometry), scans, np.array(truth), landmarks), profile


def test_every_estimator_takes_the_diff_drive_model_and_beats_dead_reckoning():
    data, profile = _simulated_diff_drive_run()
    floor = run_real(data, profile, "dead-reckoning", 0, 1, time.perf_counter)
    for algorithm in ("ekf-slam", "isam2", "fastslam2", "pcsa-fastslam2"):
        result = run_real(data, profile, algorithm, 0, 50, time.perf_counter)
        assert result["position_rmse"] < 0.5 * floor["position_rmse"], (algorithm, result)
        assert result["landmark_rmse"] < 0.6, (algorithm, result)


def test_bench_real_sweeps_profile_values_and_ranks_them(tmp_path, capsys):
    from services.common.cli import main

    out = tmp_path / "sweep.json"
    code = main(
        ["bench", "real", str(EXCERPT), "--robots", "1", "--algorithms", "ekf-slam",
         "--vary", "range_noise=0.1,0.3", "--vary", "gate=9,13.8", "--json", str(out),
         "--no-progress"]
    )  # fmt: skip
    assert code == 0
    rows = json.loads(out.read_text())["sweep"]
    assert len(rows) == 4
    means = [row["mean_rmse"]["ekf-slam"] for row in rows]
    assert means == sorted(means)  # best first
    assert {(r["profile"]["range_noise"], r["profile"]["gate"]) for r in rows} == {
        (0.1, 9.0),
        (0.1, 13.8),
        (0.3, 9.0),
        (0.3, 13.8),
    }
    assert "range_noise = 0.1, gate = 9" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["bench", "real", str(EXCERPT), "--vary", "name=1"])  # not a number field


def test_the_longest_blind_stretch_and_what_it_did_to_the_errors():
    from pcsa_link.bench.real import blind_stretch

    path = {
        "times": np.arange(0.0, 10.0, 0.5),
        "errors": np.arange(0.0, 10.0, 0.5) * 0.1,  # grows 0.1 m a second
        "heading_errors": np.zeros(20),
    }
    stretch = blind_stretch(np.array([0.0, 1.0, 2.0, 7.0, 8.0]), path)
    assert stretch["start"] == 2.0 and stretch["seconds"] == 5.0
    assert stretch["position_error_before"] == pytest.approx(0.2)
    assert stretch["position_error_after"] == pytest.approx(0.65)  # the last estimate before 7 s
    assert blind_stretch(np.array([3.0]), path) is None


@pytest.mark.parametrize("algorithm", ["ekf-slam", "isam2", "fastslam2", "dead-reckoning"])
def test_a_checkpointed_estimator_keeps_its_motion_model_and_its_gate(algorithm):
    import pickle

    profile = RobotProfile(name="t", range_noise=0.05, bearing_noise=0.01, turn_density=0.01)
    slam = make_slam(algorithm, profile, 20, np.random.default_rng(1))
    for k in range(14):
        slam.predict(0.1, 0.2, 0.1)
        slam.update(np.array([[3.0, 1.5]]) if k >= 12 else np.array([[5.0, 0.0]]), np.array([6]))
    restored = pickle.loads(pickle.dumps(slam))
    restored.predict(0.1, 0.2, 0.1)
    slam.predict(0.1, 0.2, 0.1)
    # the same diff-drive prediction (turning at 0.2 rad/s), not the bicycle's; a restored
    # smoother solves its graph afresh in one batch, so it agrees to round-off of that
    model = restored.vehicle if algorithm == "fastslam2" else restored.motion
    assert isinstance(model, DiffDriveModel)
    tolerance = 1e-2 if algorithm == "isam2" else 1e-9
    np.testing.assert_allclose(restored.pose_mean(), slam.pose_mean(), atol=tolerance)
    if algorithm != "dead-reckoning":
        assert restored.known_gate.tested == slam.known_gate.tested == {6: 13}
        assert restored.known_gate.rejected == slam.known_gate.rejected
