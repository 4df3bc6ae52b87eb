import json
import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from pcsa_link.io import load_scenario
from pcsa_link.world.simulation import simulate_run
from protocols.codec import encode
from protocols.messages import GroundTruth, LandmarkScan, Observation, Odometry, PoseEstimate
from services.estimator.api import create_app
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.estimator.worker import EstimatorService

SCENARIO = "yard-loop"


def settings(**changes):
    return EstimatorSettings(scenario=SCENARIO, particles=20, **{"insecure": True, **changes})


def telemetry(steps, seed=0, robot_id="r1", session=1):
    """(key, payload) of a simulated run's odometry and scans, in the order the robot sends."""
    run = simulate_run(load_scenario(SCENARIO), np.random.default_rng(seed))
    scans = run.scans_by_step()
    out = []
    for k in range(steps):
        odom = Odometry(
            robot_id=robot_id,
            session=session,
            seq=k,
            stamp=(k + 1) * run.dt,
            speed=float(run.measured_speeds[k]),
            steer=float(run.measured_steers[k]),
            dt=run.dt,
        )
        out.append((f"pcsa/{robot_id}/robot/odom", encode(odom)))
        scan = scans.get(k + 1)
        if scan is not None:
            observations = [
                Observation(landmark_id=int(i), range=float(z[0]), bearing=float(z[1]))
                for i, z in zip(scan.landmark_ids, scan.measurements, strict=True)
            ]
            message = LandmarkScan(
                robot_id=robot_id,
                session=session,
                seq=len([s for s in scans if s <= k + 1]) - 1,
                stamp=(k + 1) * run.dt,
                observations=observations,
            )
            out.append((f"pcsa/{robot_id}/robot/scan", encode(message)))
    return run, out


@pytest.fixture
def served():
    core = EstimatorCore(settings())
    service = EstimatorService(core)
    with TestClient(create_app(core.settings, service)) as client:  # the lifespan starts it
        yield core, service, client


def test_not_ready_until_telemetry_then_pose_map_trajectory_and_stats(served):
    core, _, client = served
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code == 503
    assert client.get("/robots/r1/pose").status_code == 404
    run, messages = telemetry(200)
    for key, payload in messages:
        core.process(key, payload)
    assert client.get("/readyz").json() == {"status": "ready", "robots": ["r1"]}
    pose = PoseEstimate.model_validate(client.get("/robots/r1/pose").json())
    assert pose.stamp == pytest.approx(200 * run.dt)
    assert math.hypot(pose.x - run.true_poses[200, 0], pose.y - run.true_poses[200, 1]) < 1.0
    assert pose.age is not None and pose.age >= 0
    cov = np.array(pose.covariance)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-12)
    landmarks = client.get("/robots/r1/map").json()["landmarks"]
    assert len(landmarks) > 0 and {"id", "x", "y", "covariance"} <= set(landmarks[0])
    trajectory = client.get("/robots/r1/trajectory").json()["poses"]
    assert len(trajectory) == 200
    assert len(client.get("/robots/r1/trajectory?since=2.5").json()["poses"]) == 101
    assert len(client.get("/robots/r1/trajectory?max_points=10").json()["poses"]) == 10
    stats = client.get("/robots/r1/stats").json()
    assert stats["messages"]["odom"]["applied"] == 200
    assert stats["update_latency_ms"]["count"] == stats["messages"]["scan"]["applied"] > 0
    assert stats["joined_mid_run"] is False
    assert client.get("/robots").json() == [{"robot_id": "r1", "stamp": pose.stamp}]


def test_bad_requests_get_4xx_with_a_reason(served):
    core, _, client = served
    for key, payload in telemetry(20)[1]:
        core.process(key, payload)
    response = client.get("/robots/nobody/pose")
    assert response.status_code == 404 and "nobody" in response.json()["detail"]
    assert client.get("/robots/bad%20id/pose").status_code == 422
    response = client.get("/robots/r1/trajectory?max_points=0")
    assert response.status_code == 422 and "max_points" in json.dumps(response.json())
    assert client.get("/robots/r1/trajectory?since=-1").status_code == 422


def test_malformed_telemetry_is_counted_and_dropped(served):
    core, _, client = served
    _, messages = telemetry(50)
    for key, payload in messages[:10]:
        core.process(key, payload)
    core.process("pcsa/r1/robot/odom", b"\xff\x00garbage")
    core.process("pcsa/r1/robot/scan", b'{"schema_version": 1}')
    core.process("pcsa/r2/robot/odom", messages[0][1])  # r1's message on r2's key
    for key, payload in messages[10:]:
        core.process(key, payload)
    stats = client.get("/stats").json()
    assert stats["malformed"] == {"odom": 2, "scan": 1}
    assert client.get("/robots/r1/stats").json()["messages"]["odom"]["applied"] == 50
    assert "r2" not in stats["robots"]


def test_one_filter_per_robot_and_the_robot_limit(served):
    core = EstimatorCore(settings(max_robots=2))
    for rid in ("a", "b", "c"):
        for key, payload in telemetry(5, robot_id=rid)[1]:
            core.process(key, payload)
    assert core.robot_ids() == ["a", "b"]
    assert core.rejected_robots > 0
    assert core.robots["a"].estimator.slam is not core.robots["b"].estimator.slam


def test_same_seed_same_estimates_and_seeds_differ_per_robot():
    def final(seed, robot_id="r1"):
        core = EstimatorCore(settings(seed=seed))
        for key, payload in telemetry(120, robot_id=robot_id)[1]:
            core.process(key, payload)
        return core.robots[robot_id].estimator.slam.poses.copy()

    np.testing.assert_array_equal(final(4), final(4))
    assert not np.array_equal(final(4), final(5))
    assert not np.array_equal(final(4, "r1"), final(4, "r9"))


def test_metrics_are_prometheus_text(served):
    core, _, client = served
    for key, payload in telemetry(30)[1]:
        core.process(key, payload)
    core.process("pcsa/r1/robot/odom", b"junk")
    text = client.get("/metrics").text
    assert 'pcsa_estimator_messages_total{kind="odom",outcome="applied",robot="r1"} 30.0' in text
    assert 'pcsa_estimator_malformed_total{kind="odom"} 1.0' in text
    assert "pcsa_estimator_effective_sample_size{" in text


def test_pose_stream_sends_server_sent_events(served):
    core, _, client = served
    for key, payload in telemetry(10)[1]:
        core.process(key, payload)
    with client.stream("GET", "/robots/r1/pose/stream?max_events=1") as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        lines = [line for line in response.iter_lines() if line.startswith("data:")]
    assert len(lines) == 1
    streamed = PoseEstimate.model_validate_json(lines[0][5:])
    assert streamed.robot_id == "r1"
    # the same fields with the same meaning as GET pose: age is the wall seconds since made
    polled = PoseEstimate.model_validate(client.get("/robots/r1/pose").json())
    assert streamed.age is not None and polled.age is not None
    assert 0.0 <= streamed.age <= polled.age
    assert streamed.model_dump(exclude={"age"}) == polled.model_dump(exclude={"age"})
    response = client.get("/robots/nobody/pose/stream?max_events=1")
    assert response.status_code == 404 and "nobody" in response.json()["detail"]


def test_worker_thread_processes_the_queue(served):
    _, service, client = served
    for key, payload in telemetry(40)[1]:
        service.submit(key, payload)
    assert service.wait_idle(10.0)
    assert client.get("/robots/r1/stats").json()["messages"]["odom"]["applied"] == 40


def test_openapi_lists_the_design_endpoints(served):
    paths = served[2].get("/openapi.json").json()["paths"]
    for path in (
        "/healthz",
        "/readyz",
        "/robots",
        "/robots/{robot_id}/pose",
        "/robots/{robot_id}/map",
        "/robots/{robot_id}/trajectory",
        "/robots/{robot_id}/stats",
        "/metrics",
        "/robots/{robot_id}/pose/stream",
    ):
        assert path in paths


def test_a_checkpointed_estimator_resumes_exactly_where_it_stopped(tmp_path):
    _, messages = telemetry(300)
    whole = EstimatorCore(settings(state_dir=None))
    for key, payload in messages:
        whole.process(key, payload)
    first = EstimatorCore(settings(state_dir=tmp_path))
    for key, payload in messages[:150]:
        first.process(key, payload)
    assert first.checkpoint(force=True)
    resumed = EstimatorCore(settings(state_dir=tmp_path))  # a restart
    assert resumed.robots["r1"].restored
    for key, payload in messages[150:]:
        resumed.process(key, payload)
    np.testing.assert_array_equal(
        resumed.robots["r1"].estimator.slam.poses, whole.robots["r1"].estimator.slam.poses
    )
    stats = resumed.snapshots["r1"].stats
    assert stats.restored and not stats.joined_mid_run
    assert stats.messages["odom"].lost == 0


def test_a_checkpoint_from_other_settings_or_damaged_is_ignored(tmp_path):
    core = EstimatorCore(settings(state_dir=tmp_path))
    for key, payload in telemetry(20)[1]:
        core.process(key, payload)
    core.checkpoint(force=True)
    assert EstimatorCore(settings(state_dir=tmp_path, seed=9)).robots == {}
    (tmp_path / "robots" / "r1.ckpt").write_bytes(b"not a pickle")
    assert EstimatorCore(settings(state_dir=tmp_path)).robots == {}


@pytest.mark.parametrize("algorithm", ["ekf-slam", "isam2", "dead-reckoning"])
def test_the_live_estimator_runs_every_estimator_by_name(algorithm):
    core = EstimatorCore(settings(algorithm=algorithm, smoothed_every=1e-6))  # every scan
    service = EstimatorService(core)
    run, messages = telemetry(400)
    with TestClient(create_app(core.settings, service)) as client:
        for key, payload in messages:
            core.process(key, payload)
        pose = PoseEstimate.model_validate(client.get("/robots/r1/pose").json())
        assert pose.algorithm == algorithm and pose.n_particles == 1
        truth = run.true_poses[400]
        assert math.hypot(pose.x - truth[0], pose.y - truth[1]) < 2.0
        assert np.all(np.linalg.eigvalsh(np.array(pose.covariance)) > 0)
        stats = client.get("/robots/r1/stats").json()
        assert stats["particles"] == 1 and stats["smoothed"] == (algorithm == "isam2")
        online = client.get("/robots/r1/trajectory").json()
        assert online["kind"] == "online" and len(online["poses"]) == 400
        smoothed = client.get("/robots/r1/trajectory?kind=smoothed")
        if algorithm != "isam2":
            assert smoothed.status_code == 404 and "filter" in smoothed.json()["detail"]
            return
        body = smoothed.json()
        assert body["kind"] == "smoothed" and body["algorithm"] == "isam2"
        stamps = np.array([p[0] for p in body["poses"]])
        # one pose per scan from time zero, on the telemetry's clock (0.2 s apart)
        assert stamps[0] == pytest.approx(0.0) and np.all(np.diff(stamps) > 0)
        assert len(stamps) == 1 + stats["messages"]["scan"]["applied"]
        index = np.rint(stamps / run.dt).astype(int)
        positions = np.array([p[1:3] for p in body["poses"]])
        assert np.hypot(*(positions - run.true_poses[index, :2]).T).mean() < 1.0


def test_a_filter_has_no_smoothed_trajectory(served):
    core, _, client = served
    for key, payload in telemetry(50)[1]:
        core.process(key, payload)
    response = client.get("/robots/r1/trajectory?kind=smoothed")
    assert response.status_code == 404 and "never revises its past" in response.json()["detail"]
    assert client.get("/robots/r1/trajectory?kind=sideways").status_code == 422


def test_particles_and_the_true_path_for_the_live_map(served):
    core, _, client = served
    run, messages = telemetry(100)
    for key, payload in messages[:60]:
        core.process(key, payload)
    assert client.get("/robots/r1/stats").json()["has_truth"] is False
    assert client.get("/robots/r1/trajectory?kind=truth").status_code == 404
    for k in range(100):  # the simulator's truth, as the robot publishes it
        truth = GroundTruth(
            robot_id="r1", session=1, seq=k, stamp=(k + 1) * run.dt, wall_time=1.0,
            x=float(run.true_poses[k + 1, 0]), y=float(run.true_poses[k + 1, 1]),
            heading=float(run.true_poses[k + 1, 2]), speed=3.0, steer=0.0,
        )  # fmt: skip
        core.process("pcsa/r1/truth/pose", encode(truth))
    for key, payload in messages[60:]:  # the next estimates publish it
        core.process(key, payload)
    truth_path = client.get("/robots/r1/trajectory?kind=truth").json()
    assert truth_path["kind"] == "truth" and 0 < len(truth_path["poses"]) <= 100
    steps = np.hypot(*np.diff(np.array(truth_path["poses"])[:, 1:3], axis=0).T)
    assert np.all(steps >= 0.05 - 1e-9)  # kept every 5 cm
    body = client.get("/robots/r1/particles").json()
    assert len(body["particles"]) == 20 and body["columns"][3] == "weight"
    assert sum(p[3] for p in body["particles"]) == pytest.approx(1.0)
    core.process("pcsa/r1/truth/pose", b"{not json")  # counted, dropped
    assert client.get("/stats").json()["malformed"].get("truth") == 1


def test_a_gaussian_estimator_has_no_particles():
    core = EstimatorCore(settings(algorithm="ekf-slam"))
    with TestClient(create_app(core.settings, EstimatorService(core))) as client:
        for key, payload in telemetry(50)[1]:
            core.process(key, payload)
        response = client.get("/robots/r1/particles")
        assert response.status_code == 404 and "covariance" in response.json()["detail"]


def test_the_live_estimator_refuses_isam2_without_landmark_ids():
    with pytest.raises(ValueError, match="isam2 takes known landmark ids only"):
        settings(algorithm="isam2", association="unknown")


def test_the_pose_is_served_by_one_path_with_the_bytes_the_model_gives(served, monkeypatch):
    """GET /robots/{id}/pose goes through the fast path (the route never runs for a robot
    with an estimate), and its body is byte for byte the model's JSON with its age, as the
    route gave it before the fast path, at any age pydantic might format differently."""
    import services.estimator.api as api

    core, _, client = served
    for key, payload in telemetry(120)[1]:
        core.process(key, payload)
    snapshot = core.snapshots["r1"]
    wall = snapshot.pose.wall_time
    for later in (0.0, 5e-5, 0.123456789, 3.0, 12345.678):
        now = wall + later
        expected = snapshot.pose.model_copy(update={"age": now - wall}).model_dump_json()
        assert snapshot.served_pose(now) == expected.encode()
    assert (
        snapshot.served_pose(wall - 1.0)
        == snapshot.pose.model_copy(update={"age": 0.0}).model_dump_json().encode()
    )  # a clock behind the estimate's: age 0, never negative
    monkeypatch.setattr(api, "pose", None)  # were the route to run, it would fail
    response = client.get("/robots/r1/pose")
    assert response.status_code == 200 and response.headers["content-type"] == "application/json"
    served_pose = PoseEstimate.model_validate_json(response.content)
    assert served_pose.model_copy(update={"age": None}) == snapshot.pose
    assert client.get("/robots/r9/pose").status_code == 404  # the app answers the rest
