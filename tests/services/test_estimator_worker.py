"""The estimator's worker, snapshots and caps: what issue 14 asked of the package."""

import threading
import time

import pytest
from fastapi.testclient import TestClient

from protocols.codec import encode
from protocols.messages import LandmarkScan, Observation
from services.estimator.api import create_app
from services.estimator.checkpoint import checkpoint_path
from services.estimator.core import EstimatorCore
from services.estimator.snapshot import TrajectoryBuffer
from services.estimator.worker import EstimatorService
from tests.services.test_estimator_api import settings, telemetry


def test_a_worker_that_never_started_is_not_healthy_nor_ready():
    service = EstimatorService(EstimatorCore(settings()))
    client = TestClient(create_app(service.core.settings, service))  # no lifespan: not started
    for key, payload in telemetry(60)[1]:
        service.core.process(key, payload)
    health = client.get("/healthz")
    assert health.status_code == 503 and health.json()["worker"] == "not started"
    ready = client.get("/readyz")
    assert ready.status_code == 503 and ready.json()["robots"] == ["r1"]


def test_the_lifespan_owns_the_worker_and_a_stopped_worker_reads_stopped():
    service = EstimatorService(EstimatorCore(settings()))
    with TestClient(create_app(service.core.settings, service)) as client:
        assert client.get("/healthz").json() == {
            "status": "ok",
            "worker": "running",
            "worker_errors": 0,
            "last_error": None,
        }
    assert service.state == "stopped"
    assert TestClient(create_app(service.core.settings, service)).get("/healthz").status_code == 503


def test_a_message_that_raises_is_counted_and_the_worker_goes_on(monkeypatch):
    core = EstimatorCore(settings())
    service = EstimatorService(core)
    real = core.process
    calls = []

    def flaky(key, payload):
        calls.append(key)
        if len(calls) == 3:
            raise FloatingPointError("boom")
        real(key, payload)

    monkeypatch.setattr(core, "process", flaky)
    with TestClient(create_app(core.settings, service)) as client:
        for key, payload in telemetry(40)[1]:
            service.submit(key, payload)
        assert service.wait_idle(10.0)
        health = client.get("/healthz").json()
        assert health["status"] == "ok" and health["worker_errors"] == 1
        assert "FloatingPointError: boom" in health["last_error"]
        stats = client.get("/robots/r1/stats").json()
        assert stats["messages"]["odom"]["applied"] == 39  # all but the one that raised
        assert client.get("/stats").json()["worker_errors"] == 1


def test_stop_writes_no_checkpoint_while_the_worker_is_still_busy(tmp_path):
    core = EstimatorCore(settings(state_dir=tmp_path))
    service = EstimatorService(core)
    release = threading.Event()
    real = core.process

    def stuck(key, payload):
        release.wait(30)
        real(key, payload)

    core.process = stuck
    service.start()
    service.submit(*telemetry(1)[1][0])
    service.stop(timeout=0.2)
    assert not (tmp_path / "robots" / "r1.ckpt").exists()
    release.set()
    assert service.wait_idle(10.0)
    service.stop()
    assert (tmp_path / "robots" / "r1.ckpt").exists()


def test_snapshots_are_never_torn_while_the_worker_updates():
    core = EstimatorCore(settings())
    service = EstimatorService(core)
    torn = []
    done = threading.Event()

    def reader():
        while not done.is_set():
            snapshot = core.snapshots.get("r1")
            if snapshot is None or snapshot.pose is None:
                continue
            poses = list(snapshot.trajectory)
            if poses[-1][0] != snapshot.pose.stamp or snapshot.stats.stamp != snapshot.pose.stamp:
                torn.append(snapshot.version)

    thread = threading.Thread(target=reader)
    with TestClient(create_app(core.settings, service)):
        thread.start()
        for key, payload in telemetry(400)[1]:
            service.submit(key, payload)
        assert service.wait_idle(20.0)
        done.set()
        thread.join()
    assert core.snapshots["r1"].version > 100
    assert torn == []


def test_the_trajectory_buffer_keeps_exactly_the_newest_poses():
    buffer = TrajectoryBuffer(limit=2500)
    views = []
    for k in range(6000):
        buffer.append((float(k), 0.0, 0.0, 0.0))
        if k in (10, 2600, 5999):
            views.append(buffer.view())
    assert [p[0] for p in views[0]] == [float(k) for k in range(11)]
    assert [p[0] for p in views[1]] == [float(k) for k in range(101, 2601)]
    assert [p[0] for p in views[2]] == [float(k) for k in range(3500, 6000)]
    assert len(views[2]) == 2500
    assert [p[0] for p in views[0]] == [float(k) for k in range(11)]  # an old view unchanged


def scan(seq, ids, stamp, robot_id="r1"):
    observations = [Observation(landmark_id=i, range=5.0, bearing=0.1) for i in ids]
    message = LandmarkScan(
        robot_id=robot_id, session=1, seq=seq, stamp=stamp, observations=observations
    )
    return f"pcsa/{robot_id}/robot/scan", encode(message)


@pytest.mark.parametrize("max_landmarks", [30, 2048])
def test_a_flood_of_made_up_landmark_ids_cannot_grow_the_map_past_the_caps(max_landmarks):
    core = EstimatorCore(settings(max_landmarks=max_landmarks))
    for key, payload in telemetry(40)[1]:  # a real start
        core.process(key, payload)
    before = core.snapshots["r1"].stats
    seq, now = before.messages["scan"].applied, before.stamp  # at the filter's time: applied
    core.process(*scan(seq, range(10_000, 10_000 + 4096), now))  # one scan of 4,096 ids: refused
    assert core.robots["r1"].estimator.slam.landmark_means.shape[1] < 4096
    stats = core.snapshots["r1"].stats
    assert stats.observations_refused == 4096
    assert core.malformed.counts["scan"] == 1
    for k in range(1, 40):  # scans of 200 new ids each, within the per-scan cap
        core.process(*scan(seq + k, range(20_000 + 200 * k, 20_200 + 200 * k), now))
    assert core.robots["r1"].estimator.pending_scans == 0
    assert len(core.robots["r1"].estimator.slam.known_slots) == max_landmarks
    assert core.snapshots["r1"].stats.observations_refused > 4096


def test_readyz_is_503_with_the_reason_once_the_estimate_is_stale():
    clock = [1000.0]
    core = EstimatorCore(settings(stale_after=2.0), wall=lambda: clock[0])
    service = EstimatorService(core)
    with TestClient(create_app(core.settings, service)) as client:
        for key, payload in telemetry(60)[1]:
            core.process(key, payload)
        clock[0] = time.time()  # estimates made now
        for key, payload in telemetry(61)[1][-1:]:
            core.process(key, payload)
        assert client.get("/readyz").status_code == 200
        clock[0] = time.time() - 30.0  # the last telemetry applied 30 s ago
        core.process(*telemetry(62)[1][-1])
        ready = client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["status"].startswith("stale")
        assert "r1 (3" in ready.json()["status"]
        age = client.get("/robots/r1/pose").json()["age"]
        assert age >= 29.0  # the pose says how old its last applied telemetry is


def test_the_queue_holds_at_most_its_bytes_whatever_the_flood():
    service = EstimatorService(EstimatorCore(settings(queue_bytes=2**20)))  # not started
    big = b"x" * 300_000
    for _ in range(10):
        service.submit("pcsa/r1/robot/scan", big)
    assert service.queue.qsize() == 3 and service.queued_bytes == 900_000
    assert service.overflow == 7
    service.start()
    assert service.wait_idle(10.0)
    assert service.queued_bytes == 0 and service.core.malformed.counts["scan"] == 3
    service.stop()


def test_a_checkpoint_that_cannot_be_written_is_counted_and_the_estimator_goes_on(
    tmp_path, monkeypatch
):
    """Regression (issue 14): an unwritable state directory killed the worker at its first
    checkpoint. Now the failure is counted and the filter goes on."""
    import services.estimator.core as core_module

    def full_disk(*_args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(core_module, "write_checkpoint", full_disk)
    core = EstimatorCore(settings(state_dir=tmp_path, checkpoint_every=0.01))
    service = EstimatorService(core)
    with TestClient(create_app(core.settings, service)) as client:
        for key, payload in telemetry(80)[1]:
            service.submit(key, payload)
            time.sleep(0.001)
        assert service.wait_idle(10.0)
        health = client.get("/healthz").json()
        assert health["status"] == "ok" and health["worker_errors"] >= 1
        assert "No space left on device" in health["last_error"]
        assert client.get("/robots/r1/stats").json()["messages"]["odom"]["applied"] > 40


def test_a_checkpoint_due_with_no_robot_yet_waits_for_the_first_robot_not_a_period(tmp_path):
    """Regression: a shard's first message was often a key or a truth, tracking no robot; the
    checkpoint due then spent its period writing nothing, and the first robot's checkpoint
    came a whole period late (a fleet test killed the other shard inside that period)."""
    now = [0.0]
    core = EstimatorCore(settings(state_dir=tmp_path, checkpoint_every=1.0), clock=lambda: now[0])
    now[0] = 1.5
    assert not core.checkpoint()  # due, but nothing to write
    steps = telemetry(5)[1]
    core.process(*steps[0])
    now[0] = 1.6
    assert core.checkpoint() and checkpoint_path(tmp_path, "r1").exists()
    now[0] = 2.0
    core.process(*steps[1])
    assert not core.checkpoint()  # within the period that write began
    now[0] = 2.7
    assert core.checkpoint()


def test_with_a_read_token_the_api_needs_it_and_health_stays_open(monkeypatch):
    monkeypatch.setenv("PCSA_ESTIMATOR_TOKEN", "read-me")
    core = EstimatorCore(settings())
    for key, payload in telemetry(60)[1]:
        core.process(key, payload)
    with TestClient(create_app(core.settings, EstimatorService(core))) as client:
        refused = client.get("/robots/r1/pose")
        assert refused.status_code == 401
        assert refused.headers["www-authenticate"] == 'Bearer realm="pcsa-link estimator"'
        assert client.get("/stats").status_code == 401
        assert client.get("/healthz").status_code == 200  # liveness and readiness stay open
        assert client.get("/readyz").status_code == 200
        good = {"Authorization": "Bearer read-me"}
        assert client.get("/robots/r1/pose", headers=good).status_code == 200
        assert (
            client.get("/robots/r1/pose", headers={"Authorization": "Bearer nope"}).status_code
            == 401
        )
