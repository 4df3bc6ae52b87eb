"""The fleet's service pieces without Zenoh: shard routing and takeover, the shards' answers,
the front's pose cache, and what ``up`` starts for a fleet."""

import json

import pytest
from fastapi.testclient import TestClient

from pcsa_link.world.fleet import owner
from protocols.codec import encode
from services.bringup.commands import service_commands
from services.bringup.settings import UpSettings
from services.estimator.core import EstimatorCore
from services.estimator.queries import answer
from services.estimator.shard import ShardRouter
from services.estimator.worker import EstimatorService
from services.front.main import Front, PoseCache, create_front_app
from services.front.settings import FrontSettings
from tests.services.test_estimator_api import settings, telemetry

SHARDS = ["estimator-1", "estimator-2"]


def _robot_of(shard, candidates=("r1", "r2", "r3", "r4", "r5", "r6")):
    return next(r for r in candidates if owner(r, SHARDS) == shard)


def test_a_lone_shard_serves_everything_and_a_new_one_only_once_announced():
    router = ShardRouter("estimator-1")
    assert router.owns("r1") and router.owns("r2")  # nobody else is alive
    router.change(joined="estimator-2")
    assert router.live() == {"estimator-2"}  # not announced yet: the other serves all
    assert not router.owns("r1")
    router.announce()
    assert router.live() == set(SHARDS)
    assert all(router.owns(r) == (owner(r, SHARDS) == "estimator-1") for r in ("r1", "r2", "r3"))
    router.change(left="estimator-2")
    assert router.owns("r1") and router.owns("r2")


def test_a_shard_passes_on_its_robots_telemetry_and_every_robots_keys_only():
    changes = []
    router = ShardRouter("estimator-1", on_change=lambda: changes.append(1))
    router.announce()
    router.change(joined="estimator-2")
    theirs, ours = _robot_of("estimator-2"), _robot_of("estimator-1")
    changes.clear()
    assert router.route(f"pcsa/{ours}/robot/odom")  # ours: to the filter
    assert not router.route(f"pcsa/{theirs}/robot/odom")  # in flight from before a handover
    assert not router.route(f"pcsa/{theirs}/truth/pose")
    assert router.route(f"pcsa/{theirs}/robot/key")  # it may take any robot over
    assert router.robots == {ours, theirs} and router.served() == {ours}
    assert len(changes) == 2  # each new robot once: the worker may open its feed
    router.change(left="estimator-2")
    assert router.served() == {ours, theirs}


class _Feeds:
    """RobotFeeds without Zenoh: each publisher's cache, its last ``depth`` samples; and
    ``stray`` replies on other keys in every answer (a cache's reply may come on any key)."""

    def __init__(self, messages, depth, stray=()):
        self.caches = {}
        for key, payload in messages:
            self.caches.setdefault(key, []).append((key, payload))
        self.depth, self.stray, self.synced, self.asked = depth, list(stray), [], []

    def history(self, robots):
        self.asked.extend(robots)
        return {r: [m for key, kept in self.caches.items() if f"/{r}/" in key
                    for m in kept[-self.depth:]] + self.stray for r in robots}  # fmt: skip

    def sync(self, served):
        opened = sorted(set(served) - set().union(*self.synced))
        self.synced.append(set(served))
        return opened


def test_a_taken_over_robot_resumes_from_the_checkpoint_and_its_publishers_history(tmp_path):
    """Shard 2 served a robot and checkpointed it; when shard 2 goes, shard 1 asks the
    robot's publishers for their caches (per publisher, oldest first: every odometry message,
    then every scan) and ends exactly where one filter over the whole stream would be, with
    the live messages that repeat the history skipped, not counted."""
    _, messages = telemetry(400)
    robot = "r1"
    whole = EstimatorCore(settings())
    for key, payload in messages:
        whole.process(key, payload)
    second = EstimatorCore(settings(state_dir=tmp_path, shard="estimator-2"))
    for key, payload in messages[:250]:
        second.process(key, payload)
    second.checkpoint(force=True)
    router = ShardRouter("estimator-1")
    router.change(joined="estimator-2")
    router.announce()
    # what the caches hold at the takeover; and another robot's telemetry (a session the
    # checkpoint has not seen), replying too: applied, it would move r1's filter off the whole's
    _, stray = telemetry(60, robot_id="r9", session=7)
    feeds = _Feeds(messages[:300], depth=80, stray=stray)
    first = EstimatorService(
        EstimatorCore(settings(state_dir=tmp_path, shard="estimator-1")), router, feeds
    )
    if owner(robot, SHARDS) != "estimator-2":  # make the premise hold whatever the hash
        router.others, router.announced = {"estimator-2"}, False
        router._owned.clear()
    assert not router.route(f"pcsa/{robot}/robot/odom")  # shard 2's: not for this one
    router.change(left="estimator-2")
    first.start()
    for key, payload in messages[280:]:  # live from before the history's end: 20 repeats
        first.submit(key, payload)
    assert first.wait_idle(30.0)
    first.stop()
    assert feeds.asked == [robot] and {robot} in feeds.synced
    track = first.core.robots[robot]
    assert track.restored and track.took_over_from == "estimator-2"
    assert track.history_replayed == sum(1 for k, _ in messages[250:300] if "/robot/" in k)
    stats = first.core.snapshots[robot].stats
    for kind in ("odom", "scan"):
        assert stats.messages[kind].lost == 0 and stats.messages[kind].duplicate == 0
    assert stats.stamp == whole.snapshots[robot].stats.stamp
    assert first.core.snapshots[robot].pose.x == whole.snapshots[robot].pose.x
    assert stats.history_replayed == track.history_replayed


def test_a_takeover_whose_history_falls_short_bridges_the_gap_and_counts_it_lost(tmp_path):
    """Caches too short for the time since the checkpoint: what they no longer hold is lost,
    counted and bridged, as for any gap."""
    _, messages = telemetry(400)
    odometry = [m for m in messages if m[0].endswith("/odom")]
    second = EstimatorCore(settings(state_dir=tmp_path, shard="estimator-2"))
    for key, payload in odometry[:250]:
        second.process(key, payload)
    second.checkpoint(force=True)
    router = ShardRouter("estimator-1")  # alone: it serves every robot
    first = EstimatorService(
        EstimatorCore(settings(state_dir=tmp_path, shard="estimator-1")),
        router,
        _Feeds(odometry[:300], depth=10),
    )
    first.start()
    first.submit(*odometry[300])
    assert first.wait_idle(30.0)
    first.stop()
    counts = first.core.snapshots["r1"].stats.messages["odom"]
    assert first.core.robots["r1"].history_replayed == 10
    assert counts.lost == 300 - 10 - 250 and counts.duplicate == 0


def test_a_shard_hands_over_a_robot_with_its_checkpoint_when_it_is_no_longer_its(tmp_path):
    core = EstimatorCore(settings(state_dir=tmp_path, shard="estimator-1"))
    router = ShardRouter("estimator-1")
    service = EstimatorService(core, router)
    service.start()
    for key, payload in telemetry(100)[1]:
        service.submit(key, payload)
    assert service.wait_idle(10.0) and "r1" in core.robots
    # a shard that joins and to which rendezvous hashing gives r1
    other = next(
        f"estimator-{k}"
        for k in range(2, 100)
        if owner("r1", ["estimator-1", f"estimator-{k}"]) != "estimator-1"
    )
    router.announce()
    router.change(joined=other)  # r1 is the other's now
    assert service.wait_idle(10.0)
    assert "r1" not in core.robots and "r1" not in core.snapshots
    assert (tmp_path / "robots" / "r1.ckpt").exists()
    service.stop()


def test_a_shard_answers_as_its_http_api_does():
    core = EstimatorCore(settings())
    for key, payload in telemetry(200)[1]:
        core.process(key, payload)
    status, body = answer(core.snapshots, "r1", "pose", {})
    assert status == 200 and json.loads(body)["robot_id"] == "r1"
    status, body = answer(core.snapshots, "r1", "trajectory", {"max_points": "5"})
    assert status == 200 and len(json.loads(body)["poses"]) == 5
    status, body = answer(core.snapshots, "r1", "trajectory", {"kind": "smoothed"})
    assert status == 404 and "is a filter" in json.loads(body)["detail"]
    status, body = answer(core.snapshots, "r1", "trajectory", {"max_points": "0"})
    assert status == 422
    assert answer(core.snapshots, "r1", "map", {"x": "1"})[0] == 422
    assert answer(core.snapshots, "r1", "nothing", {})[0] == 404
    assert answer(core.snapshots, "r9", "pose", {}) is None  # not served here: no reply


def _pose(robot_id="r1", stamp=1.0, wall=100.0):
    from protocols.messages import PoseEstimate

    return PoseEstimate(
        robot_id=robot_id,
        stamp=stamp,
        wall_time=wall,
        x=1.0,
        y=2.0,
        heading=0.5,
        covariance=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
        algorithm="pcsa-fastslam2",
        n_particles=100,
        effective_sample_size=50.0,
    )


def test_the_front_serves_the_newest_pose_with_its_age_and_counts_garbage():
    cache = PoseCache()
    cache.offer("pcsa/r1/estimate/pose", encode(_pose(stamp=2.0)))
    cache.offer("pcsa/r1/estimate/pose", encode(_pose(stamp=1.0)))  # older: a handover's
    cache.offer("pcsa/r2/estimate/pose", encode(_pose(robot_id="r1")))  # wrong robot
    cache.offer("pcsa/r1/estimate/pose", b"{not json")
    assert cache.malformed == 2 and set(cache.poses) == {"r1"}
    served = json.loads(cache.served("r1", now=100.25))
    assert served["stamp"] == 2.0 and served["age"] == pytest.approx(0.25)
    assert cache.served("r2", now=100.0) is None


def test_the_front_api_answers_from_its_cache_and_says_when_no_shard_serves():
    class NoShards:
        def get(self, selector, timeout):
            return []

        def declare_subscriber(self, key, handler):
            return None

    front = Front(NoShards(), FrontSettings())
    front.cache.offer("pcsa/r1/estimate/pose", encode(_pose()))
    client = TestClient(create_front_app(front))
    assert client.get("/robots").json() == [{"robot_id": "r1", "stamp": 1.0}]
    assert client.get("/robots/r1/pose").json()["x"] == 1.0
    missing = client.get("/robots/r7/pose")
    assert missing.status_code == 404 and "r1" in missing.json()["detail"]
    no_shard = client.get("/robots/r1/map")
    assert no_shard.status_code == 404 and "no estimator shard" in no_shard.json()["detail"]
    assert client.get("/robots/r1/trajectory?kind=sideways").status_code == 422
    assert client.get("/readyz").status_code == 503  # the estimate is from long ago


def test_up_starts_a_sharded_fleet_behind_the_front(tmp_path):
    fleet = UpSettings(robots=8, shards=2, fronts=2, api_port=9000)
    commands = dict(service_commands(fleet, state_dir=tmp_path))
    assert [n for n in commands if n.startswith(("estimator", "api"))] == [
        "estimator-1",
        "estimator-2",
        "api",
        "api-2",
    ]
    for i, name in enumerate(["estimator-1", "estimator-2"]):
        command = commands[name]
        assert command[command.index("--shard") + 1] == name
        assert command[command.index("--port") + 1] == str(9010 + i)
        assert command[command.index("--max-robots") + 1] == "16"
        # a state directory of its own: the shards share none
        assert command[command.index("--state-dir") + 1] == str(tmp_path / name)
    assert "--reuse-port" in commands["api"] and "9000" in commands["api"]
    for name in ("robot", "teleop"):
        assert commands[name][commands[name].index("--robots") + 1] == "8"
    single = dict(service_commands(UpSettings()))
    assert "api" not in single and "--shard" not in single["estimator"]


def test_a_checkpoint_further_along_is_never_replaced_by_an_older_one(tmp_path):
    from services.estimator.checkpoint import read_checkpoint

    messages = telemetry(300)[1]
    ahead = EstimatorCore(settings(state_dir=tmp_path, shard="estimator-2"))
    behind = EstimatorCore(settings(state_dir=tmp_path, shard="estimator-1"))
    for key, payload in messages[:100]:
        behind.process(key, payload)
    for key, payload in messages:
        ahead.process(key, payload)
    assert ahead.checkpoint(force=True)
    behind.release("r1")  # the old owner, late: its checkpoint is older
    saved = read_checkpoint(tmp_path, ahead.settings.identity(), "r1")
    assert saved.shard == "estimator-2"
    assert saved.estimator.stamp == ahead.robots["r1"].estimator.stamp


def test_the_fronts_fast_pose_path_answers_as_the_route_and_keeps_the_token():
    from pydantic import SecretStr

    class NoShards:
        def get(self, selector, timeout):
            return []

        def declare_subscriber(self, key, handler):
            return None

    front = Front(NoShards(), FrontSettings(token=SecretStr("s3cret")))
    front.cache.offer("pcsa/r1/estimate/pose", encode(_pose(wall=1e12)))  # made "now"
    client = TestClient(create_front_app(front))
    assert client.get("/robots/r1/pose").status_code == 401  # no token: the route's 401
    wrong = client.get("/robots/r1/pose", headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and "Bearer" in wrong.headers["www-authenticate"]
    good = client.get("/robots/r1/pose", headers={"Authorization": "Bearer s3cret"})
    assert good.status_code == 200 and good.headers["content-type"] == "application/json"
    body = good.json()
    assert body["robot_id"] == "r1" and body["age"] == 0.0  # made in the future: age 0
    from protocols.messages import PoseEstimate

    PoseEstimate.model_validate(body)  # what the route documents
    unknown = client.get("/robots/r2/pose", headers={"Authorization": "Bearer s3cret"})
    assert unknown.status_code == 404  # not cached: the route answers


def test_an_estimate_period_thins_the_odometry_estimates_but_never_a_scans():
    _, messages = telemetry(200)
    every, thinned = EstimatorCore(settings()), EstimatorCore(settings(estimate_period=0.05))
    for key, payload in messages:
        every.process(key, payload)
        thinned.process(key, payload)
    full = list(every.snapshots["r1"].trajectory)
    some = list(thinned.snapshots["r1"].trajectory)
    assert len(full) == 200 and 100 <= len(some) <= 130  # every 2nd odometry, and each scan
    scans = {round(json.loads(p)["stamp"], 9) for k, p in messages if k.endswith("/scan")}
    assert scans <= {round(pose[0], 9) for pose in some}
    # the filter itself is the same: each estimate from odometry alone is the full run's (at
    # a scan's time the full run kept the one before the scan, the thinned one the one after)
    assert {p for p in some if round(p[0], 9) not in scans} <= set(full)


def test_the_fleet_page_reports_what_was_measured(tmp_path):
    from pcsa_link.present.fleet_page import fleet_markdown, plot_fleet

    def fleet(robots, keeps_up, estimators):
        return {
            "robots": robots,
            "keeps_up": keeps_up,
            "simulator_rtf_min": 0.99 if keeps_up else 0.6,
            "simulator_rtf_median": 1.0,
            "lag_p50_s": 0.05,
            "lag_p99_s": 0.2 if keeps_up else 2.0,
            "lag_max_s": 0.3,
            "update_p50_ms": 1.0,
            "update_p99_ms": 5.0,
            "cpu_rtf": 150.0,
            "cpu_cores": {
                "hub": 0.1,
                "link": 0.1,
                "robot": 0.2,
                "teleop": 0.1,
                "estimator-1": estimators / 2,
                "estimator-2": estimators / 2,
                "api": 0.0,
            },
            "rss_mb": {"hub": 80.0, "estimator-1": 200.0 + robots, "estimator-2": 200.0 + robots},
            # the robot's callbacks 0.5 % of a core per robot, its main thread 0.25 %
            "cpu_threads": {
                "robot": {"main": 0.0025 * robots, "callbacks": 0.005 * robots, "zenoh": 0.01},
                "estimator-1": {"main": 0.0, "callbacks": 0.01 * robots, "zenoh": 0.0},
                "estimator-2": {"main": 0.0, "callbacks": 0.01 * robots, "zenoh": 0.0},
            },
            "link_samples_per_robot_s": {"downlink pcsa/*/robot/odom": 40.0, "uplink x": 0.0},
            "wrk": {
                "requests_per_s": 5000.0,
                "p50_ms": 0.5,
                "p90_ms": 2.0,
                "p99_ms": 9.0,
                "non_2xx": 0.0,
            },
        }

    data = {
        "config": {
            "shards": 2,
            "scenario": "bailey-webmap",
            "algorithm": "pcsa-fastslam2",
            "particles": 100,
            "warmup": 15,
            "seconds": 30,
            "max_lag": 0.5,
            "wrk_seconds": 10,
            "failovers": 2,
            "failover_robots": 16,
        },
        "fleets": [fleet(8, True, 0.4), fleet(16, True, 0.8), fleet(32, False, 1.2)],
        "failover_s": [1.0, 1.5, 2.0],
        "failovers": [
            {
                "robots": 2,
                "not_taken_over": 0,
                "robot_seconds": [1.0, 1.5],
                "seconds": 1.5,
                "odom_lost": 0,
            },
            {
                "robots": 1,
                "not_taken_over": 1,
                "robot_seconds": [],
                "seconds": None,
                "odom_lost": None,
            },
        ],
        "filter_alone": {
            "simulated_s": 45.0,
            "filter_cpu_rtf": 100.0,
            "core_cpu_rtf": 60.0,
            "filter_cpu_rtf_two_at_once": 90.0,
            "filter_cpu_rtf_paced": 50.0,
        },
    }
    ab = [
        {"stack_cores": c, "keeps_up": c < 1.0, "cpu_cores": {"robot": c / 4, "teleop": c / 8}}
        for c in (0.9, 1.1, 1.0)
    ]
    data["batch_ab"] = [
        {
            "robots": 16,
            "separate": ab,
            "batched": [{**r, "stack_cores": r["stack_cores"] * 0.8} for r in ab],
            "median_stack_cores": {"separate": 1.0, "batched": 0.8},
            "ratio": 0.8,
        }
    ]
    signed = [{**r, "cpu_cores": {"robot": 0.5, "teleop": 0.25}} for r in ab]
    data["commands_ab"] = [
        {
            "robots": 16,
            "tagged": ab,
            "signed": signed,
            "median_stack_cores": {"tagged": 1.0, "signed": 1.0},
            "ratio": 1.0,
        }
    ]
    figures = plot_fleet(data, tmp_path)
    assert figures["fleet"].stat().st_size > 10_000
    page = fleet_markdown(data, figures, "pcsa-link bench fleet", "a machine")
    assert "Largest fleet estimated in real time: 16 robots" in page
    assert "| 32 | no | 0.60× / 1.00× |" in page and "| 16 | yes | 0.99× / 1.00× |" in page
    assert "median 1.50 s, max 2.00 s" in page
    assert "At 16 robots, estimator-2" in page  # a size given: no reason printed
    chosen = {**data, "config": {**data["config"], "failover_robots_chosen": True}}
    chosen_page = fleet_markdown(chosen, figures, "pcsa-link bench fleet", "a machine")
    assert "At 16 robots (the largest fleet that kept up), " in chosen_page
    chosen["config"]["failover_robots"] = 8
    chosen["fleets"] = [{**f, "keeps_up": False} for f in data["fleets"]]
    chosen_page = fleet_markdown(chosen, figures, "pcsa-link bench fleet", "a machine")
    assert "At 8 robots (no fleet kept up: the smallest), " in chosen_page
    assert "| 1 | 2 | 2 | 1.50 | 0 |" in page and "| 2 | 1 | 0 | — | — |" in page
    assert "Median over the kills: 1.50 s." in page
    # the slope between the fleets that kept up (8 and 16; 32 did not): +0.4 cores, +16 MB
    assert "between 8 and 16 (the fleets that kept up) costs 5.0% of a core and 2.0 MB" in page
    assert "at 50× by CPU time" in page and "| 8 | 5000 |" in page
    # per robot, between the two fleets that kept up (8 and 16), by thread class
    assert "added between 8 and 16 robots" in page
    assert "| robot | 0.25 | 0.50 | 0.00 | 0.75 |" in page
    assert "| estimators | 0.00 | 2.00 | 0.00 | 2.00 |" in page and "**2.75**" in page
    assert "| `downlink pcsa/*/robot/odom` | 40.0 |" in page and "uplink x" not in page
    # the robot and teleop together: the median of c/4 + c/8 over 0.9, 1.1, 1.0 is 0.375
    batch = "| 16 | 0.90, 1.10, 1.00 | 0.72, 0.88, 0.80 | 1.00 | 0.80 | 0.80 | 0.375 / 0.375 |"
    assert f"{batch} 1 of 3, 1 of 3 |" in page
    assert "## Commands under a command key against commands each signed" in page
    assert "| 1.00 | 1.00 | 1.00 | 0.375 / 0.750 | 1 of 3, 1 of 3 |" in page


def test_a_flood_of_invented_robots_cannot_grow_what_a_shard_knows_without_bound():
    router = ShardRouter("estimator-1", max_robots=4)
    router.announce()
    router.change(joined="estimator-2")
    invented = [f"x{i}" for i in range(200)]
    for robot_id in invented:
        router.route(f"pcsa/{robot_id}/robot/odom")
    assert router.robots == set(invented[:4]) and len(router._owned) <= 4
    assert router.served() <= set(invented[:4])


def test_the_front_answers_a_malformed_shard_error_with_a_502():
    class Reply:
        ok = None

        class err:
            class payload:
                @staticmethod
                def to_bytes():
                    return b"not json"

    class Garbage:
        def get(self, selector, timeout):
            return [Reply()]

        def declare_subscriber(self, key, handler):
            return None

    client = TestClient(create_front_app(Front(Garbage(), FrontSettings())))
    response = client.get("/robots/r1/stats")
    assert response.status_code == 502 and "malformed" in response.json()["detail"]


def test_bench_fleet_refuses_an_ab_comparison_of_no_runs_before_starting_anything(capsys):
    from services.common.cli import main

    for ab in ("--ab-batch", "--ab-commands"):
        with pytest.raises(SystemExit) as stopped:
            main(["bench", "fleet", "--robots", "2", ab, "4", "--ab-repeats", "0"])
        assert stopped.value.code == 2
        assert "--ab-repeats must be ≥ 1 with an A/B, got 0" in capsys.readouterr().err
