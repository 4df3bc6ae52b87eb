"""``pcsa-link up``: the whole stack on this machine, in the foreground, one readable log.

Starts a Zenoh hub on loopback, then the link emulator, the robot simulator, the estimator and
the teleop autopilot, each as its own process running the same ``pcsa-link <service>`` code
that docker compose runs. Their logs are merged, each line prefixed with the service's name.
Ctrl-C (or SIGTERM) stops them all, the operator's side first. If any service dies, the rest
are stopped and ``up`` exits non-zero.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, ClassVar

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from pcsa_link.algorithms import SLAMAlgorithm
from services.settings import LinkPresetName, ScenarioName, ServiceSettings
from services.shell import stop_event

__all__ = ["UpSettings", "add_up_parser", "busy_ports", "main", "service_commands"]

log = logging.getLogger("pcsa_link.up")


class UpSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PCSA_UP_", extra="forbid")
    section: ClassVar[str] = "up"

    robot_id: str = Field("r1", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    scenario: ScenarioName = "bailey-webmap"
    algorithm: SLAMAlgorithm = SLAMAlgorithm.PCSA
    particles: int = Field(100, ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    uplink: LinkPresetName = "perfect"  # commands
    downlink: LinkPresetName = "perfect"  # telemetry
    time_scale: float = Field(1.0, gt=0.0, le=100.0)
    loops: int | None = Field(None, ge=1, description="override the scenario's loop count")
    host: str = Field("127.0.0.1", description="address the HTTP APIs bind to")
    api_port: int = Field(8000, ge=1, le=65535, description="estimator API")
    link_port: int = Field(8001, ge=1, le=65535, description="link control API")
    hub_port: int = Field(7447, ge=1, le=65535, description="Zenoh hub on 127.0.0.1")
    auto_rearm: bool = Field(True, description="the autopilot re-arms after comms lost")
    exit_when_done: bool = Field(False, description="stop the stack when the course is done")
    record: Path | None = Field(None, description="record every message into MCAP files here")


def service_commands(settings: UpSettings) -> list[tuple[str, list[str]]]:
    """(name, pcsa-link arguments) of each service, in start order."""
    hub = f"tcp/127.0.0.1:{settings.hub_port}"
    connect = ["--zenoh-connect", hub]
    common = ["--robot-id", settings.robot_id, "--scenario", settings.scenario]
    scale = ["--time-scale", str(settings.time_scale)]
    loops = ["--loops", str(settings.loops)] if settings.loops else []
    teleop = ["teleop", *common, *scale, *loops, *connect]
    teleop.append("--auto-rearm" if settings.auto_rearm else "--no-auto-rearm")
    if settings.exit_when_done:
        teleop.append("--exit-when-done")
    recorder = []
    if settings.record is not None:
        recorder = [
            (
                "recorder",
                ["record", "--output", str(settings.record), *connect,
                 "--estimator-url", f"http://127.0.0.1:{settings.api_port}",
                 "--link-url", f"http://127.0.0.1:{settings.link_port}"],
            )
        ]  # fmt: skip
    return [
        ("hub", ["hub", "--listen", hub]),
        (
            "link",
            [
                "link",
                "--host",
                settings.host,
                "--port",
                str(settings.link_port),
                "--uplink",
                settings.uplink,
                "--downlink",
                settings.downlink,
                *connect,
            ],
        ),
        (
            "estimator",
            [
                "estimator",
                "--host",
                settings.host,
                "--port",
                str(settings.api_port),
                "--scenario",
                settings.scenario,
                "--algorithm",
                str(settings.algorithm),
                "--particles",
                str(settings.particles),
                "--seed",
                str(settings.seed),
                *connect,
            ],
        ),
        *recorder,
        ("robot", ["robot", *common, *scale, "--seed", str(settings.seed), *connect]),
        ("teleop", teleop),
    ]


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
            out.write(f"{name:<9} | {line}")
            out.flush()


def _wait_for_port(port: int, timeout: float, child: _Child) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if child.process.poll() is not None:
            raise RuntimeError(f"{child.name} exited with {child.process.returncode}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"{child.name} did not open port {port} within {timeout} s")


def _wait_for_file(directory: Path, since: float, timeout: float, child: _Child) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if child.process.poll() is not None:
            raise RuntimeError(f"{child.name} exited with {child.process.returncode}")
        if any(p.stat().st_mtime >= since - 1 for p in directory.glob("*.mcap")):
            return
        time.sleep(0.05)
    raise RuntimeError(f"{child.name} did not open a file in {directory} within {timeout} s")


def _stop(children: list[_Child]) -> None:
    for child in reversed(children):  # the operator first, the hub last
        if child.process.poll() is None:
            child.process.send_signal(signal.SIGTERM)
            try:
                child.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in 10 s: killed", child.name)
                child.process.kill()
                child.process.wait()
    for child in children:  # every line the services wrote reaches the log before we exit
        child.reader.join(timeout=10)


def busy_ports(settings: UpSettings) -> list[tuple[int, str, str, str]]:
    """(port, host, what, option) of each port the stack would listen on that something else
    already listens on. Checked before anything starts, so that ``up`` never joins a foreign
    hub or mistakes another program's port for its own service being ready."""
    wanted = [
        (settings.hub_port, "127.0.0.1", "the Zenoh hub", "--hub-port"),
        (settings.link_port, settings.host, "the link control API", "--link-port"),
        (settings.api_port, settings.host, "the estimator API", "--api-port"),
    ]
    busy = []
    for port, host, what, option in wanted:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
            # as the servers do: a port in TIME_WAIT is free, one with a listener is not
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, port))
            except OSError:
                busy.append((port, host, what, option))
    return busy


def main(settings: UpSettings) -> int:
    # the scenario and the presets were checked when the settings were built
    busy = busy_ports(settings)
    if busy:
        for port, host, what, option in busy:
            log.error(
                "port %d on %s (%s) is in use: another pcsa-link stack or another program holds "
                "it; stop it or choose another port with %s",
                port, host, what, option,
            )  # fmt: skip
        return 2
    die_with_parent = _die_with_parent()
    stop = stop_event()
    lock = threading.Lock()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    children: list[_Child] = []
    code = 0
    launched = time.time()
    try:
        for name, args in service_commands(settings):
            process = subprocess.Popen(
                [sys.executable, "-m", "services.cli", *args],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                env=env,
                start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
                preexec_fn=die_with_parent,
            )
            child = _Child(name, process)
            assert process.stdout is not None
            child.reader = threading.Thread(
                target=_pump, args=(name, process.stdout, sys.stdout, lock), daemon=True
            )
            child.reader.start()
            children.append(child)
            # each service is ready before the next starts: the robot's first message finds
            # the link, the estimator and the recorder listening
            ports = {"hub": settings.hub_port, "link": settings.link_port,
                     "estimator": settings.api_port}  # fmt: skip
            if name in ports:
                _wait_for_port(ports[name], 30.0, child)
            elif name == "recorder" and settings.record is not None:
                _wait_for_file(settings.record, launched, 30.0, child)
        base = f"http://{settings.host}:{settings.api_port}"
        with lock:
            print(
                "\npcsa-link is up:\n"
                f"  pose       curl {base}/robots/{settings.robot_id}/pose\n"
                f"  map        curl {base}/robots/{settings.robot_id}/map\n"
                f"  stats      curl {base}/robots/{settings.robot_id}/stats\n"
                f"  API docs   {base}/docs\n"
                f"  link       curl http://{settings.host}:{settings.link_port}/links\n"
                f"  Zenoh hub  tcp/127.0.0.1:{settings.hub_port}\n"
                "Ctrl-C stops everything.\n",
                flush=True,
            )
        teleop = children[-1]
        while not stop.wait(0.2):
            dead = [c for c in children if c.process.poll() is not None]
            if not dead:
                continue
            if dead == [teleop] and settings.exit_when_done and teleop.process.returncode == 0:
                log.info("the course is done: stopping the stack")
                break
            for child in dead:
                log.error(
                    "%s exited with %s: stopping the stack", child.name, child.process.returncode
                )
            code = 1
            break
    except RuntimeError as error:
        log.error("%s: stopping the stack", error)
        code = 1
    finally:
        _stop(children)
    log.info("stopped")
    return code


def add_up_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from services.cli import add_settings_arguments, settings_from_args

    parser = subparsers.add_parser(
        "up",
        help="the whole stack on this machine: hub, link, robot, estimator, teleop",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
    )
    add_settings_arguments(parser, UpSettings)
    parser.set_defaults(handler=lambda args: main(settings_from_args(UpSettings, args)))
