"""Real processes over real Zenoh on loopback, on free ports."""

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import httpx2
import pytest
import zenoh

from protocols.codec import DecodeError, decode
from protocols.keys import robot_key, teleop_key, truth_key
from protocols.messages import GroundTruth, MotionCommand, RobotStatus, TeleopStatus
from services.common.processes import free_port, stop_processes
from services.common.processes import wait_until as wait_for
from services.security.provisioning import init_keys

KEYS = Path(tempfile.mkdtemp(prefix="pcsa-test-keys-"))  # one key set for the whole run
init_keys(KEYS, ["r1"])
# the run's keys go with the process, however this module came in: as the conftest, or
# imported by a test elsewhere for its helpers (no pytest hook of a plain import is called)
atexit.register(shutil.rmtree, KEYS, ignore_errors=True)


@contextmanager
def _router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = json.dumps(
        {
            "mode": "router",
            "listen": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
    )
    with zenoh.open(zenoh.Config.from_json5(config)):
        yield endpoint


@contextmanager
def _client(endpoint):
    config = json.dumps(
        {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
    )
    with zenoh.open(zenoh.Config.from_json5(config)) as session:
        yield session


@pytest.fixture
def zenoh_hub():
    """The ground network's Zenoh router on a free loopback port; yields its endpoint."""
    with _router() as endpoint:
        yield endpoint


@pytest.fixture
def robot_hub():
    """The robot network's Zenoh router (not meshed with the ground's: the link joins them)."""
    with _router() as endpoint:
        yield endpoint


@pytest.fixture
def zenoh_client(zenoh_hub):
    """A session on the ground network."""
    with _client(zenoh_hub) as session:
        yield session


@pytest.fixture
def robot_client(robot_hub):
    """A session on the robot network."""
    with _client(robot_hub) as session:
        yield session


class Service:
    """A ``pcsa-link`` subcommand as a process; its output goes to a file (a pipe nobody
    reads would fill up and block the service)."""

    def __init__(self, args: list[str], health_url: str | None, prefix: list[str] = ()):
        """``prefix``: what runs the process (``ip netns exec NAME``, say)."""
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (lives as long as self)
        self.process = subprocess.Popen(
            [*prefix, sys.executable, "-m", "services.common.cli", *args],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        if health_url:

            def healthy() -> bool:
                if self.process.poll() is not None:
                    raise AssertionError(f"service exited: {self.output()}")
                try:
                    return httpx2.get(health_url, timeout=0.5).status_code == 200
                except httpx2.HTTPError:
                    return False

            try:
                wait_for(healthy, 30.0, f"{health_url} to answer")
            except BaseException:
                self.stop()
                raise

    def output(self) -> str:
        self.log.seek(0)
        return self.log.read()

    def stop(self) -> int:
        try:
            stop_processes([self.process], 15.0)
            return self.process.returncode
        finally:
            self.log.close()


def link_args(ground, robot):
    return ["--ground-connect", ground, "--robot-connect", robot]


@pytest.fixture
def link_service(zenoh_hub, robot_hub):
    port = free_port()
    service = Service(
        ["link", "--port", str(port), *link_args(zenoh_hub, robot_hub)],
        f"http://127.0.0.1:{port}/healthz",
    )
    service.url = f"http://127.0.0.1:{port}"
    yield service
    service.stop()


class Observer:
    """Decodes and keeps every message on some keys, with the monotonic time it arrived.
    ``elsewhere``: more keys, on another session (the robot network's)."""

    def __init__(self, session, keys_and_models, elsewhere=None, elsewhere_keys=()):
        self.lock = threading.Lock()
        watched = [(session, k, m) for k, m in keys_and_models]
        watched += [(elsewhere, k, m) for k, m in elsewhere_keys]
        self.messages = {key: [] for _, key, _ in watched}
        self.subscribers = [
            where.declare_subscriber(key, self._handler(key, model))
            for where, key, model in watched
        ]

    def _handler(self, key, model):
        def on(sample):
            try:
                message = decode(sample.payload.to_bytes(), model)
            except DecodeError:
                return  # tests publish garbage on these keys too
            with self.lock:
                self.messages[key].append((time.monotonic(), message))

        return on

    def watch(self, where, key, stored_as, convert):
        """Also keep, under ``stored_as``, what ``convert`` makes of each payload on ``key``
        (ROS 2 mode's messages as ours, so one test reads both protocols)."""
        self.messages.setdefault(stored_as, [])

        def on(sample):
            try:
                message = convert(sample.payload.to_bytes())
            except ValueError:
                return
            with self.lock:
                self.messages[stored_as].append((time.monotonic(), message))

        self.subscribers.append(where.declare_subscriber(key, on))

    def get(self, key):
        with self.lock:
            return list(self.messages[key])

    def last(self, key):
        with self.lock:
            return self.messages[key][-1][1] if self.messages[key] else None


class Stack:
    """link, estimator, robot and teleop as processes, free ports: the robot on the robot
    network's hub, the estimator and the teleop on the ground network's, the link between."""

    def __init__(
        self,
        hub,
        session,
        robot_hub,
        robot_session,
        scenario="yard-loop",
        time_scale=4.0,
        teleop_args=(),
        robot_args=(),
        estimator_args=(),
        keys=None,
        protocol="pcsa",
    ):
        self.hub, self.robot_hub = hub, robot_hub
        # ROS 2 mode: every service speaks it, the clocks bounded as up bounds them
        self.protocol = ["--protocol", protocol] if protocol != "pcsa" else []
        clocks = ["--clock-offset-bound", "0.1"] if protocol != "pcsa" else []
        # signed commands and telemetry, as a deployment runs them (--insecure: keys=False)
        self.security = ["--insecure"] if keys is False else ["--keys", str(keys or KEYS)]
        self.scenario = scenario
        self.time_scale = time_scale
        self.link_url = f"http://127.0.0.1:{free_port()}"
        self.api_url = f"http://127.0.0.1:{free_port()}"
        self.services = {}
        self.robot_args = [*self.protocol, *clocks, *robot_args]
        self.teleop_args = [*self.protocol, *clocks, *teleop_args]
        self.estimator_args = [*self.protocol, *estimator_args]
        self.observer = Observer(
            session,
            [
                (truth_key("r1"), GroundTruth),
                (robot_key("r1", "status"), RobotStatus),
                (teleop_key("r1"), TeleopStatus),
            ],
            robot_session,
            [(robot_key("r1", "cmd"), MotionCommand)],  # what the link delivered to the robot
        )
        if protocol != "pcsa":
            _watch_ros2(self.observer, session, robot_session)
        link = ["link", "--port", self.link_url.rsplit(":", 1)[1], *link_args(hub, robot_hub),
                *self.protocol]  # fmt: skip
        self.services["link"] = Service(link, None)
        self.start_estimator()
        self._wait_healthy("link", self.link_url)
        self._wait_healthy("estimator", self.api_url)

    def _start(self, name, args, hub=None):
        self.services[name] = Service([*args, "--zenoh-connect", hub or self.hub], None)

    def _wait_healthy(self, name, url):
        process = self.services[name].process

        def healthy():
            if process.poll() is not None:
                raise AssertionError(f"{name} exited: {self.services[name].output()}")
            try:
                return httpx2.get(f"{url}/healthz", timeout=0.5).status_code == 200
            except httpx2.HTTPError:
                return False

        wait_for(healthy, 30.0, f"{name} to answer")

    def start_estimator(self, wait=False):
        if "estimator" in self.services:
            self.services["estimator"].stop()
        self._start(
            "estimator",
            [
                "estimator",
                "--port",
                self.api_url.rsplit(":", 1)[1],
                "--scenario",
                self.scenario,
                "--particles",
                "50",
                *self.security,
                *self.estimator_args,
            ],
        )
        if wait:
            self._wait_healthy("estimator", self.api_url)

    def drive(self):
        """Start the robot and the teleop autopilot; return once the robot is moving."""
        scale = ["--time-scale", str(self.time_scale), "--scenario", self.scenario]
        robot = ["robot", *scale, *self.security, *self.robot_args]
        self._start("robot", robot, hub=self.robot_hub)
        self._start("teleop", ["teleop", *scale, *self.security, *self.teleop_args])
        wait_for(lambda: self.speed() > 0.5, 30.0, "the robot to drive")

    def speed(self):
        truth = self.observer.last(truth_key("r1"))
        return truth.speed if truth else 0.0

    def get(self, path):
        return httpx2.get(f"{self.api_url}{path}", timeout=5.0)

    def alive(self):
        return {name: s.process.poll() is None for name, s in self.services.items()}

    def wait_course_done(self, timeout):
        def done():
            status = self.observer.last(teleop_key("r1"))
            dead = [n for n, ok in self.alive().items() if not ok]
            assert not dead, f"services died: {dead}\n" + "\n".join(
                f"--- {n}:\n{self.services[n].output()[-3000:]}" for n in dead
            )
            return status is not None and status.done

        wait_for(done, timeout, "the course to be done", interval=0.1)

    def stop(self):
        for name in ("teleop", "robot", "estimator", "link"):
            if name in self.services:
                self.services[name].stop()
        for subscriber in self.observer.subscribers:
            subscriber.undeclare()


def _watch_ros2(observer, ground, robot):
    """ROS 2 mode's status (the robot's DiagnosticArray, on the ground network) and commands
    (the Twists the link delivered, on the robot's), kept where our protocol's are."""
    from protocols.ros2 import TOPICS, subscription_key
    from services.ros2.convert import status_from_diagnostics
    from services.ros2.wire import decode_ros

    def status(payload):
        message = decode_ros(payload, TOPICS["status"].type)
        return status_from_diagnostics(message, "r1", time.time())

    diagnostics = subscription_key(0, "r1", "diagnostics", TOPICS["status"].type)
    observer.watch(ground, diagnostics, robot_key("r1", "status"), status)
    twists = subscription_key(0, "r1", "cmd_vel", TOPICS["cmd"].type)
    observer.watch(robot, twists, robot_key("r1", "cmd"),
                   lambda payload: decode_ros(payload, TOPICS["cmd"].type))  # fmt: skip


@pytest.fixture
def stack(zenoh_hub, zenoh_client, robot_hub, robot_client):
    stacks = []

    def make(**options):
        stacks.append(Stack(zenoh_hub, zenoh_client, robot_hub, robot_client, **options))
        return stacks[-1]

    yield make
    for s in stacks:
        s.stop()
