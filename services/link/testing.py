"""The link between two Zenoh networks of your own, for your application's tests: two routers
on free loopback ports and ``pcsa-link link`` between them, nothing else of our stack.

    from services.link.testing import two_networks

    with two_networks(routes=["uplink=demo/cmd_vel", "downlink=demo/odom"]) as net:
        ground = zenoh.open(net.client_config("ground"))  # your ground station's side
        robot = zenoh.open(net.client_config("robot"))  # your robot's side
        net.link.set(uplink={"loss": {"kind": "random", "probability": 0.5}, "seed": 1})
        ...

The same as a pytest fixture: ``two_networks`` in ``services.link.pytest_plugin``. Each
process is a child of the caller, stopped (and reaped) when the block ends, also on error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from services.common.processes import (
    free_port,
    listening,
    stop_processes,
    wait_until,
    wait_until_answers,
)
from services.link.client import LinkControl

__all__ = ["TwoNetworks", "two_networks"]


@dataclass
class TwoNetworks:
    """The two routers' endpoints, the link's control API and its client."""

    ground: str  # the ground network's router: tcp/127.0.0.1:PORT
    robot: str  # the robot network's router
    url: str  # the link's control API
    link: LinkControl
    processes: dict[str, subprocess.Popen[bytes]]
    log_dir: Path  # each process's output, NAME.log

    def client_config(self, side: str) -> str:
        """A Zenoh client config (JSON) for ``zenoh.Config.from_json5``, on ``side``
        (``ground`` or ``robot``), multicast scouting off."""
        endpoint = {"ground": self.ground, "robot": self.robot}[side]
        return json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [endpoint]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )

    def stop_link(self, timeout: float = 15.0) -> None:
        """Stop the link alone (the routers stay): nothing crosses any more."""
        stop_processes([self.processes["link"]], timeout)

    def logs(self) -> str:
        return "\n".join(
            f"--- {name}\n{(self.log_dir / f'{name}.log').read_text(errors='replace')}"
            for name in self.processes
        )


@contextmanager
def two_networks(
    routes: Sequence[str] = (),
    uplink: str = "perfect",
    downlink: str = "perfect",
    lease: float = 10.0,
    timeout: float = 60.0,
    extra: Sequence[str] = (),
) -> Iterator[TwoNetworks]:
    """Two routers and the link between them; ``routes`` (``DIRECTION[:PROFILE]=KEYEXPR``,
    none: our stack's keys), the presets in force, the liveliness lease, and any other
    ``pcsa-link link`` options in ``extra``."""
    command = [sys.executable, "-m", "services.common.cli"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("PCSA_CONFIG", None)  # the caller's config file is not the link's
    processes: dict[str, subprocess.Popen[bytes]] = {}
    with ExitStack() as stack:
        log_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="pcsa-link-")))
        stack.callback(lambda: stop_processes(list(processes.values()), 15.0))

        def start(name: str, args: list[str]) -> subprocess.Popen[bytes]:
            out = stack.enter_context((log_dir / f"{name}.log").open("wb"))
            processes[name] = subprocess.Popen(
                [*command, *args], env=env, stdout=out, stderr=subprocess.STDOUT
            )
            return processes[name]

        ports = {"ground": free_port(), "robot": free_port()}
        for side, port in ports.items():
            hub = start(f"{side}-router", ["hub", "--listen", f"tcp/127.0.0.1:{port}"])
            wait_until(partial(listening, port), timeout, f"the {side} router", process=hub)
        api = free_port()
        endpoints = {side: f"tcp/127.0.0.1:{port}" for side, port in ports.items()}
        args = ["link", "--port", str(api), "--uplink", uplink, "--downlink", downlink]
        args += ["--ground-connect", endpoints["ground"], "--robot-connect", endpoints["robot"]]
        args += ["--liveliness-lease", str(lease), *extra]
        for route in routes:
            args += ["--route", route]
        url = f"http://127.0.0.1:{api}"
        wait_until_answers(f"{url}/healthz", start("link", args), timeout, "the link")
        link = stack.enter_context(LinkControl(url))
        yield TwoNetworks(endpoints["ground"], endpoints["robot"], url, link, processes, log_dir)
