"""A whole stack started with ``pcsa-link up`` for a benchmark: free ports, its own keys.

``with running_up(["--scenario", "yard-loop"]) as stack:`` starts it, waits until the
estimator is ready and gives the ports, the URLs, the key directory (``None`` with
``secure=False``: ``--insecure``) and a Zenoh client config that joins its hub; on leaving it
stops the stack (SIGTERM, SIGKILL after 30 s) and keeps its log in ``stack.log``.
"""

from __future__ import annotations

import logging
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from pcsa_link.world.fleet import fleet_ids
from services.common.processes import free_api_port, free_port, stop_processes, wait_until_answers
from services.common.settings import zenoh_client_config
from services.security.provisioning import init_keys

log = logging.getLogger("pcsa_link.bench")

__all__ = ["RunningStack", "profile_args", "running_up", "wrk_load"]


@dataclass
class RunningStack:
    hub: int
    api: int
    link: int
    keys: Path | None
    robot_hub: int = 0  # the robot network's hub (the other is the ground's)
    process: subprocess.Popen[bytes] | None = None
    log: str = ""
    returncode: int | None = None
    _output: object = field(default=None, repr=False)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.api}"

    @property
    def link_url(self) -> str:
        return f"http://127.0.0.1:{self.link}"

    def zenoh_config(self, identity: str = "observer", network: str = "ground") -> str:
        """A client config that joins this stack's hub of ``network`` (``ground`` or
        ``robot``) as ``identity`` (mutual TLS when secure)."""
        scheme = "tcp" if self.keys is None else "tls"
        tls = None if self.keys is None else self.keys / "tls"
        port = self.hub if network == "ground" else self.robot_hub
        return zenoh_client_config(
            "client", [f"{scheme}/127.0.0.1:{port}"], tls=tls, identity=identity
        )


@contextmanager
def running_up(args: list[str], secure: bool = True, robots: int = 1) -> Iterator[RunningStack]:
    """``robots``: the fleet's size (``--robots`` in ``args``), for its keys."""
    keys = None
    if secure:
        keys = Path(tempfile.mkdtemp(prefix="pcsa-bench-keys-"))  # ours: we may join the hub
        init_keys(keys, fleet_ids(robots) if robots > 1 else ["r1"])
    stack = RunningStack(free_port(), free_api_port(), free_port(), keys, free_port())
    command = [
        sys.executable,
        "-m",
        "services.common.cli",
        "up",
        "--hub-port",
        str(stack.hub),
        "--robot-hub-port",
        str(stack.robot_hub),
        "--api-port",
        str(stack.api),
        "--link-port",
        str(stack.link),
        "--foxglove-port",
        "0",  # no Foxglove server unless the benchmark asks for one
        *(["--keys", str(keys)] if keys else ["--insecure"]),
        *args,
    ]
    with tempfile.TemporaryFile() as output:
        stack.process = subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT)
        try:
            wait_until_answers(f"{stack.base}/readyz", stack.process, 60.0, "pcsa-link up")
            yield stack
        finally:
            stop_processes([stack.process], 30.0)
            stack.returncode = stack.process.returncode
            output.seek(0)
            stack.log = output.read().decode(errors="replace")
            if keys is not None:
                shutil.rmtree(keys, ignore_errors=True)


def profile_args(robot_profile: str | None) -> list[str]:
    """``up``'s ``--robot-profile`` option for a bench's, when one is given."""
    return [] if robot_profile is None else ["--robot-profile", robot_profile]


def wrk_load(url: str, seconds: float) -> dict[str, float] | None:
    """Requests per second and latency percentiles (ms) of ``url`` under Debian's ``wrk``
    (``-t1 -c8 --latency``: one thread, eight keep-alive connections); None without wrk."""
    if shutil.which("wrk") is None:
        log.warning("wrk is not installed (apt-get install wrk): no pose API load figures")
        return None
    text = subprocess.run(
        ["wrk", "-t1", "-c8", f"-d{seconds:g}s", "--latency", url],
        capture_output=True,
        text=True,
        check=True,
        timeout=seconds + 30,
    ).stdout
    units = {"us": 1e-3, "ms": 1.0, "s": 1e3}
    result = {"requests_per_s": float(re.search(r"Requests/sec:\s+([\d.]+)", text).group(1))}  # type: ignore[union-attr]
    for q in ("50", "90", "99"):
        match = re.search(rf"^\s+{q}%\s+([\d.]+)(us|ms|s)\s*$", text, re.MULTILINE)
        if match:
            result[f"p{q}_ms"] = float(match.group(1)) * units[match.group(2)]
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", text)
    result["non_2xx"] = float(errors.group(1)) if errors else 0.0
    return result
