"""A fleet over Zenoh, real processes: one simulator hosting N robots, one teleop, one link, two
estimator shards (each with a state directory of its own, no path shared; in one test each in a
network namespace of its own), and the pose API front; the robots on the robot
network's hub, the ground side on the ground network's, the link the only path between them;
or with the ground network on two meshed sites (the link on one's hub, the ground services on
the other's: every message also crosses the router-to-router hop), with mutual TLS and access
control as deployed (the configs ``keys init`` writes)."""

import atexit
import itertools
import json
import math
import os
import shutil
import signal
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import httpx2
import pytest
import zenoh

from pcsa_link.world.fleet import fleet_ids, owner
from protocols.keys import estimate_key, robot_key, teleop_key, truth_key
from protocols.messages import GroundTruth, PoseEstimate, RobotStatus, TeleopStatus
from services.common.processes import free_port
from services.common.settings import zenoh_client_config
from services.estimator.checkpoint import checkpoint_path, read_header
from services.security.provisioning import init_keys
from services.security.tls import write_router_config
from tests.integration import netns
from tests.integration.conftest import Observer, Service, wait_for

pytestmark = pytest.mark.integration

FLEET = 8
KEYS = Path(tempfile.mkdtemp(prefix="pcsa-test-fleet-keys-"))
init_keys(KEYS, fleet_ids(FLEET))
atexit.register(shutil.rmtree, KEYS, ignore_errors=True)  # also when no test here is selected
SHARDS = ["estimator-1", "estimator-2"]


COURSE_WALL_SECONDS = 49.0 / 2.0  # yard-loop at 2×


def _router(listen, connect=(), also=()):
    config = {
        "mode": "router",
        "listen": {"endpoints": [listen, *also]},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def _client(endpoint, tls=None):
    return zenoh.open(zenoh.Config.from_json5(zenoh_client_config("client", [endpoint], tls=tls)))


@contextmanager
def _two_networks(also=()):
    """(robot network's hub, ground network's hub, a session on the ground's): plain TCP;
    the ground's hub also listens on ``also``."""
    robot_side, ground_side = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    with _router(robot_side), _router(ground_side, also=also), _client(ground_side) as session:
        yield robot_side, ground_side, session


class Fleet:
    """The fleet's processes; ``robot_side`` and ``ground_side`` are the hubs each side joins;
    the link joins ``robot_side`` and ``link_ground`` (the ground side's hub, or another hub
    of the ground network)."""

    def __init__(
        self,
        robot_side,
        ground_side,
        session,
        robots,
        state_dir,
        time_scale=2.0,
        tls=None,
        link_ground=None,
        places=None,
    ):
        """``places``: shard → (its network namespace, the ground hub's endpoint from there),
        for the shards that run in one."""
        self.robots = fleet_ids(robots)
        self.places = places or {}
        self.hosts = {s: space.ip for s, (space, _) in self.places.items()}
        self.sides = {"robot": robot_side, "ground": ground_side}
        self.tls = ["--zenoh-tls", str(tls)] if tls else []
        link = ["--ground-connect", link_ground or ground_side, "--robot-connect", robot_side]
        if tls:
            link += ["--ground-tls", str(tls), "--robot-tls", str(tls)]
        self.state_dir = state_dir
        self.services = {}
        self.ports = {name: free_port() for name in ["link", "api", *SHARDS]}
        common = self.common = ["--scenario", "yard-loop", "--keys", str(KEYS)]
        self.observer = Observer(
            session,
            [(truth_key(r), GroundTruth) for r in self.robots]
            + [(robot_key(r, "status"), RobotStatus) for r in self.robots]
            + [(teleop_key(r), TeleopStatus) for r in self.robots]
            + [(estimate_key(r, "pose"), PoseEstimate) for r in self.robots],
        )
        url = f"http://127.0.0.1:{self.ports['link']}/healthz"
        try:  # one that does not start stops those started before it
            self.services["link"] = Service(["link", "--port", str(self.ports["link"]), *link], url)
            for shard in SHARDS:
                self.start_shard(shard, common)
            self._start("api", "ground", ["api", "--port", str(self.ports["api"])], "/healthz")
            fleet = ["--robots", str(robots), "--time-scale", str(time_scale), *common]
            self._start("robot", "robot", ["robot", *fleet], None)
            teleop = ["teleop", *fleet, "--loops", "1", "--auto-rearm"]
            self._start("teleop", "ground", teleop, None)
            wait_for(lambda: len(self.get("/robots").json()) == robots, 30.0, "every robot served")
        except BaseException:
            self.stop()
            raise

    def _start(self, name, side, args, health):
        url = f"http://127.0.0.1:{self.ports[name]}{health}" if health else None
        connect = ["--zenoh-connect", self.sides[side], *self.tls]
        self.services[name] = Service([*args, *connect], url)

    def start_shard(self, shard, common, state_dir=None):
        """A shard with a state directory of its own (``state_dir``, default one under the
        test's directory named after it)."""
        state_dir = state_dir or self.state_dir / shard
        args = ["estimator", "--port", str(self.ports[shard]), "--particles", "50", *common]
        args += ["--shard", shard, "--state-dir", str(state_dir), "--checkpoint-every", "1"]
        if shard not in self.places:
            self._start(shard, "ground", args, "/healthz")
            return
        space, hub = self.places[shard]
        args += ["--host", space.ip, "--zenoh-connect", hub, *self.tls]
        url = f"http://{space.ip}:{self.ports[shard]}/healthz"
        self.services[shard] = Service(args, url, prefix=space.prefix())

    def get(self, path, service="api"):
        host = self.hosts.get(service, "127.0.0.1")
        return httpx2.get(f"http://{host}:{self.ports[service]}{path}", timeout=5.0)

    def logged(self, shards, word):
        """The lines these shards logged that contain ``word``, for an assertion's message."""
        return [
            line for s in shards for line in self.services[s].output().splitlines() if word in line
        ]

    def served_by(self, shard):
        return set(self.get("/stats", shard).json()["robots"])

    def position_error(self, robot_id, within=1e-6):
        """The front's pose of the robot against the simulator's truth at the same stamp (or
        the nearest within ``within`` s of it); None if no such truth was received (yet)."""
        pose = self.get(f"/robots/{robot_id}/pose").json()
        near = [
            (abs(truth.stamp - pose["stamp"]), math.hypot(truth.x - pose["x"], truth.y - pose["y"]))
            for _, truth in self.observer.get(truth_key(robot_id))
            if abs(truth.stamp - pose["stamp"]) < within
        ]
        return min(near)[1] if near else None

    def estimate_errors(self, robot_id):
        """Every estimate the shards published for the robot (what the front serves) against
        the simulator's truth at the same stamp."""
        truths = {round(m.stamp, 6): m for _, m in self.observer.get(truth_key(robot_id))}
        return [
            math.hypot(truth.x - pose.x, truth.y - pose.y)
            for _, pose in self.observer.get(estimate_key(robot_id, "pose"))
            if (truth := truths.get(round(pose.stamp, 6))) is not None
        ]

    def caught_up(self):
        """Every shard has worked through its queue (once the robots stopped)."""
        return all(self.get("/stats", service=s).json()["queue_depth"] == 0 for s in SHARDS)

    def alive(self):
        return {name: s.process.poll() is None for name, s in self.services.items()}

    def stop(self):
        for name in ("teleop", "robot", "api", *SHARDS, "link"):
            if name in self.services:
                self.services[name].stop()
        for subscriber in self.observer.subscribers:
            subscriber.undeclare()


@pytest.fixture(params=["two networks", "two networks, the ground's on two meshed sites, mTLS"])
def topology(request):
    """(robot side, ground side, an observer's session on the ground side, TLS directory,
    the ground hub the link joins)."""
    if request.param == "two networks":
        with _two_networks() as (robot_side, ground_side, session):
            yield robot_side, ground_side, session, None, ground_side
        return
    with _mtls_networks(two_sites=True) as sides:
        yield sides


@contextmanager
def _mtls_networks(two_sites):
    """Hubs on mutual TLS with access control, as ``up`` runs them: (robot side, ground side,
    an observer's session on the ground side, TLS directory, the ground hub the link joins);
    with ``two_sites`` the ground's on two meshed hubs, the link joining the first."""
    robot_side, link_ground, ground_side = (f"tls/127.0.0.1:{free_port()}" for _ in range(3))
    if not two_sites:
        ground_side = link_ground
    port = robot_side.rsplit(":", 1)[1]
    names = [f"{site}-{port}.json5" for site in ("robot", "link-ground", "ground-site")]
    write_router_config(KEYS, robot_side, name=names[0], network="robot")
    write_router_config(KEYS, link_ground, name=names[1])
    if two_sites:
        write_router_config(KEYS, ground_side, connect=link_ground, name=names[2])
    hubs = [
        Service(["hub", "--zenoh-config", str(KEYS / name)], None)
        for name in names[: 3 if two_sites else 2]
    ]
    try:
        session = None
        deadline = time.monotonic() + 20
        while session is None:
            try:
                session = _client(ground_side, KEYS / "tls")
            except zenoh.ZError:
                assert time.monotonic() < deadline, [h.output() for h in hubs]
                time.sleep(0.2)
        with session:
            yield robot_side, ground_side, session, KEYS / "tls", link_ground
    finally:
        for hub in hubs:
            hub.stop()


@pytest.fixture
def fleet(tmp_path):
    fleets = []

    def make(*sides, **options):
        fleets.append(
            Fleet(*sides, robots=options.pop("robots", FLEET), state_dir=tmp_path, **options)
        )
        return fleets[-1]

    yield make
    for f in fleets:
        f.stop()


class _Numbered:
    """The numbers zenoh.ext's publishers gave the samples a session saw on ``key``, per
    publisher: a gap here was lost before the ground network handed them to its subscribers."""

    def __init__(self, session, key):
        self.numbers = {}
        self.subscriber = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        info = sample.source_info
        if info is not None:
            self.numbers.setdefault(str(info.source_id), []).append(info.source_sn)

    def gaps(self):
        return {
            source: [(a, b) for a, b in itertools.pairwise(sn) if b != a + 1]
            for source, sn in dict(self.numbers).items()
        }


def test_eight_robots_drive_their_courses_and_every_pose_is_served_within_its_error(
    topology, fleet
):
    robot_side, ground_side, session, tls, link_ground = topology
    witness = _Numbered(session, robot_key("r3", "odom"))  # where a lost one went missing
    # at 1×: eight robots' filters on two shards keep up on a slow machine of 2 cores too
    f = fleet(robot_side, ground_side, session, tls=tls, time_scale=1.0, link_ground=link_ground)

    def done():
        assert all(f.alive().values()), f.alive()
        statuses = [f.observer.last(teleop_key(r)) for r in f.robots]
        return all(s is not None and s.done for s in statuses)

    wait_for(done, 4 * COURSE_WALL_SECONDS + 60, "every robot's course done", interval=0.2)
    for name in ("teleop", "robot"):  # the telemetry ends: a shard behind works through it
        f.services[name].stop()
    wait_for(f.caught_up, 180.0, "the shards to work through their queues", interval=0.5)
    # every estimate published (what the front serves) against the truth at its stamp
    errors = {r: f.estimate_errors(r) for r in f.robots}
    for robot_id in f.robots:  # and the front serves one of the newest
        before = f.observer.last(estimate_key(robot_id, "pose")).stamp
        served = f.get(f"/robots/{robot_id}/pose").json()
        published = {p.stamp: p.x for _, p in f.observer.get(estimate_key(robot_id, "pose"))}
        assert published.get(served["stamp"]) == served["x"], robot_id
        assert served["stamp"] >= before - 1.0, (robot_id, served["stamp"], before)
        # the truth of its stamp, or of the period beside it: the robot stopped between its last
        # odometry and truth, or a hub dropped that truth to this observer (it goes best-effort)
        error = f.position_error(robot_id, within=1.5 / 40)
        truths = [m.stamp for _, m in f.observer.get(truth_key(robot_id))[-3:]]
        assert error is not None and error <= 1.5, (robot_id, error, served["stamp"], truths)
    # every robot drove its own course from its own start, and was estimated all along
    starts = {
        (round(m[1].x), round(m[1].y)) for r in f.robots for m in f.observer.get(truth_key(r))[:1]
    }
    assert len(starts) == FLEET
    # A live run's filter is a random draw (the teleop's timing moves the truth), and with 50
    # particles it drifts between loop closures: the largest error of one robot's run was
    # 0.15-1.63 m (mean 0.49) in 96 robot-runs of this test, 12 runs on a 2-core machine;
    # r2's were the largest (mean 0.86, 1.54 once in CI). What no draw comes near: 3 m
    # anywhere, or a median over 1 m. The final pose, after its loop closed: within 1.5 m
    # above (0.46 m at most in those runs).
    for robot_id in f.robots:
        assert len(errors[robot_id]) > 20, robot_id
        assert max(errors[robot_id]) <= 3.0, (robot_id, max(errors[robot_id]))
        assert statistics.median(errors[robot_id]) <= 1.0, robot_id
        landmarks = f.get(f"/robots/{robot_id}/map").json()["landmarks"]
        assert len(landmarks) == 16, robot_id  # every landmark of the yard mapped
    # the shards split the fleet, every robot served by exactly one
    served = [f.served_by(shard) for shard in SHARDS]
    assert served[0] | served[1] == set(f.robots) and not served[0] & served[1]
    assert served == [{r for r in f.robots if owner(r, SHARDS) == s} for s in SHARDS]
    assert sorted(f.get("/shards").json()) == SHARDS
    stats = f.get("/robots/r3/stats").json()
    # what its shard said of it: if one is lost, when (its feed's opening, or mid-run), and
    # whether the ground network's other subscriber (this test's) saw it
    said = f.logged(SHARDS, " r3")
    assert stats["shard"] == owner("r3", SHARDS)
    seen = (witness.gaps(), {s: len(n) for s, n in witness.numbers.items()})
    assert sum(map(len, witness.numbers.values())) > 100, seen  # the link kept their numbers
    assert stats["messages"]["odom"]["lost"] == 0, (stats["messages"], seen, said)


@contextmanager
def _placed(placement):
    """The two networks (robot side, ground side, an observer's session, TLS directory), and
    where each shard runs: all on this host's loopback (plain hubs, or on mutual TLS with
    access control, as ``up`` runs them), or each in a network namespace of its own, reaching
    the ground hub over its own veth pair only."""
    if placement == "loopback":
        with _two_networks() as sides:
            yield (*sides, None), None
        return
    if placement == "loopback, mTLS and access control":
        with _mtls_networks(two_sites=False) as (*sides, tls, _):
            yield (*sides, tls), None
        return
    why = netns.unavailable()
    if why is not None:
        pytest.skip(why)
    with netns.namespaces(len(SHARDS)) as spaces:
        port = free_port()
        hubs = [f"tcp/{space.host_ip}:{port}" for space in spaces]
        with _two_networks(also=hubs) as sides:
            yield (*sides, None), dict(zip(SHARDS, zip(spaces, hubs, strict=True), strict=True))


def _held_checkpoint(directory, robot_id):
    path = checkpoint_path(directory, robot_id)
    return read_header(path.read_bytes()) if path.exists() else None


@pytest.mark.parametrize(
    "placement", ["loopback", "loopback, mTLS and access control", "network namespaces"]
)
def test_a_killed_shards_robots_are_taken_over_with_no_shared_disk_within_5_s(
    fleet, tmp_path, placement
):
    """Each shard keeps its own directory; the survivor holds the dead one's checkpoints only
    because they came over Zenoh, signed; a replacement with an empty directory fetches them."""
    with _placed(placement) as ((robot_side, ground_side, session, tls), places):
        f = fleet(robot_side, ground_side, session, robots=4, tls=tls, places=places)
        victims = {r for r in f.robots if owner(r, SHARDS) == "estimator-2"}
        assert victims and victims != set(f.robots)  # both shards serve some robots
        settled = lambda: (  # noqa: E731
            f.served_by("estimator-2") == victims
            and f.served_by("estimator-1") == set(f.robots) - victims
        )
        wait_for(settled, 15.0, "the split settled")
        for shard in SHARDS:  # each shard receives its own robots' telemetry only
            assert f.get("/stats", shard).json()["subscribed"] == sorted(f.served_by(shard))
        # each shard holds the other's checkpoints, and only because they came over Zenoh
        writer = {r: owner(r, SHARDS) for r in f.robots}
        holder = {"estimator-1": "estimator-2", "estimator-2": "estimator-1"}
        wait_for(
            lambda: all(
                (h := _held_checkpoint(tmp_path / holder[w], r)) is not None and h.shard == w
                for r, w in writer.items()
            ),
            10.0,
            "each shard's checkpoints held by the other",
        )
        sent = f.get("/stats", "estimator-1").json()["checkpoints"]["sent"]
        survivor = tmp_path / "estimator-1"
        before = {r: f.get(f"/robots/{r}/pose").json()["stamp"] for r in victims}
        os.kill(f.services["estimator-2"].process.pid, signal.SIGKILL)
        killed = time.monotonic()
        listed = []

        def taken_over():
            listed.append({r["robot_id"] for r in f.get("/robots").json()})
            for robot_id in victims:
                stats = f.get(f"/robots/{robot_id}/stats")
                if stats.status_code != 200 or stats.json()["shard"] != "estimator-1":
                    return False
            return all(
                f.get(f"/robots/{r}/pose").json()["stamp"] > before[r] + 0.5 for r in victims
            )

        wait_for(taken_over, 10.0, "the dead shard's robots estimated again", interval=0.05)
        failover = time.monotonic() - killed
        assert failover < 5.0, failover
        assert all(robots == set(f.robots) for robots in listed)  # no robot ever left /robots
        for robot_id in victims:
            stats = f.get(f"/robots/{robot_id}/stats").json()
            assert stats["restored"] and stats["took_over_from"] == "estimator-2"
            # resumed from the checkpoint, then the robot's publishers' history: nothing lost
            assert stats["history_replayed"] > 0, stats
            assert stats["messages"]["odom"]["lost"] == 0, stats
        assert f.get("/shards").json() == ["estimator-1"]
        assert f.get("/stats", "estimator-1").json()["subscribed"] == sorted(f.robots)
        # the survivor goes on sending checkpoints, now of the robots it took over too
        exchange = lambda: f.get("/stats", "estimator-1").json()["checkpoints"]  # noqa: E731
        wait_for(
            lambda: (
                exchange()["sent"] > sent
                and all(_held_checkpoint(survivor, r).shard == "estimator-1" for r in victims)
            ),
            5.0,
            "the survivor's own checkpoints of the robots it took over",
        )
        exchanged = exchange()
        assert exchanged["accepted"] >= len(victims), exchanged
        assert set(exchanged["refused"]) <= {"older"}, exchanged  # nothing forged here
        # and the estimates stay good after the takeover
        wait_for(
            lambda: all((e := f.position_error(r)) is not None and e <= 1.5 for r in victims),
            10.0,
            "the taken-over robots' poses within their error",
        )
        # a replacement for estimator-2 on a machine with an empty disk: it fetches the
        # checkpoints from estimator-1 and takes its robots back, nothing lost
        f.services["estimator-2"].stop()
        f.start_shard("estimator-2", f.common, state_dir=tmp_path / "replacement")
        wait_for(settled, 20.0, "the replacement serving its robots again")
        fetched = f.get("/stats", "estimator-2").json()["checkpoints"]
        assert fetched["accepted"] >= len(f.robots) - len(victims), fetched
        for robot_id in victims:
            stats = f.get(f"/robots/{robot_id}/stats").json()
            assert stats.get("shard") == "estimator-2" and stats["restored"], stats
            assert stats["history_replayed"] > 0, stats  # its keys and telemetry from history
            assert stats["messages"]["odom"]["lost"] == 0, stats


def test_a_robots_own_link_profile_affects_that_robot_only(fleet):
    with _two_networks() as (robot_side, ground_side, session):
        f = fleet(robot_side, ground_side, session, robots=3)
        link = f"http://127.0.0.1:{f.ports['link']}"
        cut = {"loss": {"kind": "random", "probability": 1.0}}
        assert httpx2.put(f"{link}/robots/r2/links/uplink", json=cut).status_code == 200
        cut_at = time.monotonic()
        # r2 hears no command and brakes to a stop; r1 and r3 drive on
        wait_for(
            lambda: (t := f.observer.last(truth_key("r2"))) is not None and t.speed == 0.0,
            10.0,
            "r2 to stop",
        )
        wait_for(
            lambda: all(f.observer.get(truth_key(r))[-1][0] > cut_at + 3.0 for r in f.robots),
            10.0,
            "3 s of the fleet driving with r2 cut off",
        )
        for robot_id in f.robots:
            after = [m.speed for t, m in f.observer.get(truth_key(robot_id)) if t > cut_at + 1.5]
            if robot_id == "r2":
                assert max(after) == 0.0
            else:
                assert min(after) > 1.0, robot_id
        assert httpx2.get(f"{link}/robots/r2/links/uplink/stats").json()["dropped"]["loss"] > 0
        assert httpx2.get(f"{link}/robots/r1/links/uplink/stats").status_code == 404  # shared
        # back on the shared link, the autopilot re-arms it and it drives again
        assert httpx2.delete(f"{link}/robots/r2/links/uplink").status_code == 200
        wait_for(
            lambda: (t := f.observer.last(truth_key("r2"))) is not None and t.speed > 1.0,
            15.0,
            "r2 to drive again",
        )
