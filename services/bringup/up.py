"""``pcsa-link up``: the whole stack on this machine, in the foreground, one readable log.

Starts two Zenoh hubs on loopback, the ground network's (``--hub-port``) and the robot
network's (``--robot-hub-port``), then the link emulator (the only path between them), the
estimator (and its live map at ``/``), the Foxglove server (``--foxglove-port``, 0 for none),
the robot simulator (on the robot hub alone) and the teleop autopilot, each as its own process
running the same ``pcsa-link <service>`` code that docker compose runs. Their logs are merged,
each line prefixed with the service's name. Ctrl-C (or SIGTERM) stops them all, the operator's
side first (teleop, then the robot, then the rest together, the hubs last).

A fleet: ``--robots N`` (ids ``r1`` … ``rN``, each from its own start on the course, all in
one simulator, one teleop and one link process); ``--shards K`` splits it among K estimator
shards behind the pose API front on ``--api-port`` (``services.bringup.commands``).

Secure by default: unless given ``--keys DIR`` (or ``--insecure``), ``up`` makes fresh keys in
its private run directory (0700, deleted at exit): the hubs listen on mutual TLS and let each
service's certificate publish and subscribe only its own keys; the teleop signs its commands,
the robot its telemetry, and the robot and the estimator refuse what does not verify.

The robot is kept safe first: an estimator (or shard), a front, a recorder or the Foxglove
server that dies is restarted (after 1, 2, 4 … s, at most ``max_restarts`` times in a
minute): the estimator resumes from its checkpoint (``--state-dir``, a directory of this run
by default), the recorder starts a new file. Any other service that dies, or one restarted
too often, stops the stack and ``up`` exits non-zero.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import IO

from pcsa_link.world.fleet import fleet_ids
from protocols.keys import shard_names
from services.bringup.commands import restartable, service_commands
from services.bringup.play import played_recordings
from services.bringup.settings import UpSettings, port_field
from services.common.cli import add_settings_arguments, settings_from_args
from services.common.processes import listening, stop_processes, wait_until
from services.common.shell import stop_event
from services.recording.foxglove import answers_foxglove
from services.security.provisioning import init_keys

__all__ = ["add_up_parser", "busy_ports", "main"]

log = logging.getLogger("pcsa_link.up")


def _die_with_parent() -> Callable[[], None] | None:
    """For each child, run between fork and exec: on Linux, ask the kernel for SIGTERM when
    ``up`` dies, however it dies (SIGKILL, an OOM kill, a CI time-out), so that no service
    outlives it holding the stack's ports. libc is loaded here, in the parent, so the child
    only makes one C call (no import, no lock, with ``up``'s reader threads running). None
    elsewhere: there ``up`` stops its children on Ctrl-C and SIGTERM only."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    pr_set_pdeathsig = 1

    def set_parent_death_signal() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return set_parent_death_signal


@dataclass
class _Child:
    name: str
    process: subprocess.Popen[str]
    reader: threading.Thread = field(init=False)


def _pump(name: str, stream: IO[str], out: IO[str], lock: threading.Lock) -> None:
    for line in stream:
        with lock:
            out.write(f"{name:<11} | {line}")
            out.flush()


def _recording(directory: Path, since: float) -> bool:
    """Whether the recorder has started a file: an MCAP recording, or a ROS 2 bag's."""
    files = [*directory.glob("*.mcap"), *directory.glob("*/*.mcap")]
    return any(p.stat().st_mtime >= since - 1 for p in files)


def _ready(ready: Callable[[], bool], child: _Child, what: str) -> None:
    try:
        wait_until(ready, 30.0, f"{child.name} {what}", process=child.process)
    except (RuntimeError, TimeoutError) as error:
        raise RuntimeError(f"{child.name}: {error}") from None


def _stop(children: list[_Child]) -> None:
    """SIGTERM in stages, each awaited (SIGKILL after 10 s): the operator, then the robot, then
    the estimator, recorder and link together, the hub last."""
    order = ["teleop", "robot"]
    stages = [[c for c in children if c.name == name] for name in order]
    hubs = ("hub", "robot-hub")
    stages.append([c for c in children if c.name not in (*order, *hubs)])
    stages.append([c for c in children if c.name in hubs])
    for stage in stages:
        for i in stop_processes([c.process for c in stage], 10.0):
            log.warning("%s did not stop in 10 s: killed", stage[i].name)
    for child in children:  # every line the services wrote reaches the log before we exit
        child.reader.join(timeout=10)


_LISTENERS = {  # service → what listens there
    "hub": "the ground network's Zenoh hub",
    "robot-hub": "the robot network's Zenoh hub",
    "link": "the link control API",
    "estimator": "the estimator API",
    "api": "the pose API front",
    "foxglove": "the Foxglove server",
}


def busy_ports(settings: UpSettings) -> list[tuple[int, str, str, str]]:
    """(port, host, what, option) of each port the stack would listen on that something else
    already listens on. Checked before anything starts, so that ``up`` never joins a foreign
    hub or mistakes another program's port for its own service being ready."""
    busy = []
    for service, port in settings.listening_ports().items():
        what = _LISTENERS.get(service, f"{service}'s API (api_port + {port - settings.api_port})")
        option = "--" + port_field(service).replace("_", "-")
        host = "127.0.0.1" if service in ("hub", "robot-hub") else settings.host
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
            # as the servers do: a port in TIME_WAIT is free, one with a listener is not
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, port))
            except OSError:
                busy.append((port, host, what, option))
    return busy


class _Stack:
    """The services of one ``up``: started in order, watched, restarted or stopped."""

    def __init__(self, settings: UpSettings, run_dir: Path) -> None:
        self.settings = settings
        keys = settings.keys
        if keys is None and not settings.insecure:  # secure by default, with no set-up
            keys = run_dir / "keys"
            shards = shard_names(settings.shards) if settings.shards > 1 else []
            init_keys(keys, robot_ids(settings), shards=shards)
        state = settings.state_dir or run_dir / "state"
        self.secure = keys is not None and not settings.insecure
        self.commands = dict(service_commands(settings, state, keys))
        self.children: list[_Child] = []
        self.lock = threading.Lock()
        self.restarts: dict[str, list[float]] = {
            name: [] for name in self.commands if restartable(name)
        }
        self._die_with_parent = _die_with_parent()
        self._env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self._told = False  # that every played recording has ended

    def launch(self, name: str) -> _Child:
        process = subprocess.Popen(
            [sys.executable, "-m", "services.common.cli", *self.commands[name]],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=self._env,
            start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
            preexec_fn=self._die_with_parent,
        )
        child = _Child(name, process)
        assert process.stdout is not None
        child.reader = threading.Thread(
            target=_pump, args=(name, process.stdout, sys.stdout, self.lock), daemon=True
        )
        child.reader.start()
        return child

    def start(self) -> None:
        """Every service in order, each ready before the next starts: the robot's first
        message finds the link, the estimator and the recorder listening."""
        s, launched = self.settings, time.time()
        ports = s.listening_ports()
        for name in self.commands:
            child = self.launch(name)
            self.children.append(child)
            if name == "foxglove":  # a WebSocket handshake: a bare TCP probe is logged an ERROR
                ready = partial(answers_foxglove, ports[name])
                _ready(ready, child, f"to answer a Foxglove handshake on port {ports[name]}")
            elif name in ports:
                ready, what = partial(listening, ports[name]), f"to open port {ports[name]}"
                _ready(ready, child, what)
            elif name == "recorder" and s.record is not None:
                ready, what = partial(_recording, s.record, launched), f"to write in {s.record}"
                _ready(ready, child, what)

    def watch(self, stop: threading.Event) -> int:
        """Until Ctrl-C or a failure: restart what may be restarted; the exit code."""
        pending: dict[str, float] = {}  # restartable service → when to start it again
        while not stop.wait(0.2):
            now = time.monotonic()
            for name, when in list(pending.items()):
                if now >= when:
                    del pending[name]
                    index = next(i for i, c in enumerate(self.children) if c.name == name)
                    self.children[index] = self.launch(name)
            for child in self.children:
                code = child.process.poll()
                if code is None or child.name in pending:
                    continue
                if child.name == "teleop" and self.settings.exit_when_done and code == 0:
                    log.info("the course is done: stopping the stack")
                    return 0
                if self._is_player(child.name) and code == 0:  # a played recording ended
                    if self._played_all():
                        return 0
                    continue
                if not self._may_restart(child.name, now):
                    log.error("%s exited with %s: stopping the stack", child.name, code)
                    return 1
                delay = 2.0 ** (len(self.restarts[child.name]) - 1)
                log.error(
                    "%s exited with %s: restarting it in %.0f s (%d in the last minute)",
                    child.name,
                    code,
                    delay,
                    len(self.restarts[child.name]),
                )
                pending[child.name] = now + delay
        return 0

    def _is_player(self, name: str) -> bool:
        """Whether the child plays a recording (``up --play``: robot-r1 …)."""
        return self.settings.play is not None and self.commands[name][0] == "robot"

    def _played_all(self) -> bool:
        """After a played recording ended: whether the stack's work is done (every recording
        played, and ``exit_when_done``); the stack keeps serving the estimates otherwise."""
        players = [c for c in self.children if self._is_player(c.name)]
        if any(c.process.poll() is None for c in players) or self._told:
            return False
        if self.settings.exit_when_done:
            log.info("every recording has been played: stopping the stack")
            return True
        self._told = True
        log.info("every recording has been played; the estimates stay up until Ctrl-C")
        return False

    def _may_restart(self, name: str, now: float) -> bool:
        if name not in self.restarts:
            return False
        recent = [t for t in self.restarts[name] if now - t < 60.0]
        if len(recent) >= self.settings.max_restarts:
            log.error("%s was restarted %d times in a minute: giving up", name, len(recent))
            return False
        self.restarts[name] = [*recent, now]
        return True

    def announce(self) -> None:
        s = self.settings
        base = f"http://{s.host}:{s.api_port}"
        rid = robot_ids(s)[0]
        pages = [f"http://{s.host}:{s.shard_port(i)}/" for i in range(s.shards)]
        fleet = f" ({s.robots} robots: curl {base}/robots)" if s.robots > 1 else ""
        with self.lock:
            print(
                "\npcsa-link is up:\n"
                f"  live map   {base + '/' if s.shards == 1 else ' '.join(pages)}{fleet}\n"
                f"  pose       curl {base}/robots/{rid}/pose\n"
                f"  map        curl {base}/robots/{rid}/map\n"
                f"  stats      curl {base}/robots/{rid}/stats\n"
                f"  API docs   {base}/docs\n"
                f"  link       curl http://{s.host}:{s.link_port}/links\n"
                + (f"  Foxglove   ws://{s.host}:{s.foxglove_port}\n" if s.foxglove_port else "")
                + f"  Zenoh hubs ground {self.commands['hub'][2]}, robot "
                f"{self.commands['robot-hub'][2]}"
                f"{' (mutual TLS: certificates in the run directory)' if self.secure else ''}\n"
                "Ctrl-C stops everything.\n",
                flush=True,
            )


def robot_ids(settings: UpSettings) -> list[str]:
    """The robots of this stack: the played recordings', the fleet's, or the one robot."""
    if settings.play is not None:
        return [rid for rid, _ in played_recordings(settings.play)]
    return fleet_ids(settings.robots) if settings.robots > 1 else [settings.robot_id]


def main(settings: UpSettings) -> int:
    # the scenario and the presets were checked when the settings were built
    busy = busy_ports(settings)
    if busy:
        for port, host, what, option in busy:
            log.error(
                "port %d on %s (%s) is in use: another pcsa-link stack or another program holds "
                "it; stop it or choose another port with %s",
                port,
                host,
                what,
                option,
            )
        return 2
    stop = stop_event()
    with tempfile.TemporaryDirectory(prefix="pcsa-link-up-") as run_dir:
        stack = _Stack(settings, Path(run_dir))
        code = 1
        try:
            stack.start()
            stack.announce()
            code = stack.watch(stop)
        except RuntimeError as error:
            log.error("%s: stopping the stack", error)
        finally:
            _stop(stack.children)
    log.info("stopped")
    return code


def add_up_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:

    parser = subparsers.add_parser(
        "up",
        help="the whole stack on this machine: hub, link, robot, estimator, teleop",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
    )
    add_settings_arguments(parser, UpSettings)
    parser.set_defaults(handler=lambda args: main(settings_from_args(UpSettings, args)))
