"""What security costs a command, apart from everything else the stack runs: the hub's
(``transport_latency``) and the signatures' (``signing_cost``).

``transport_latency`` starts our two hubs (``pcsa-link hub``, the ground network's and the
robot network's, each its own process) once on plain TCP and once with mutual TLS and access
control, alternately in ``blocks``, and sends commands along the path a real one takes: the
operator's session publishes ``robot/cmd`` on the ground hub, the link's session there
re-publishes each through its session on the robot hub, the robot's session receives it;
each session presents its own certificate. One command in flight at a time, ``rate`` a second
(50 by default: faster than the teleop's 20, still one at a time), 300-byte payloads (a
signed command's size). The figure is the time from the operator's put to the robot's
callback: two hub traversals and one re-publish, all that ``bench live`` measures as
"command accepted" but the signing, the emulator's queue and the other services' load.
"""

from __future__ import annotations

import json
import logging
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from protocols.codec import encode
from protocols.messages import MotionCommand
from services.common.processes import free_port, stop_processes
from services.common.settings import zenoh_client_config
from services.security.provisioning import init_keys
from services.security.sessions import SessionKeys, SessionSealer, load_opener, load_recipient
from services.security.signing import Signer, Verifier

__all__ = ["security_costs", "signing_cost", "transport_latency"]

log = logging.getLogger("pcsa_link.bench")

_CMD = "pcsa/r1/robot/cmd"  # one key on both networks


def _hub(
    keys: Path, secure: bool, network: str
) -> tuple[subprocess.Popen[bytes], str, Path | None]:
    port = free_port()
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    tls = keys / "tls" if secure else None
    source = ["--listen", endpoint, "--network", network, *(["--tls", str(tls)] if tls else [])]
    process = subprocess.Popen(
        [sys.executable, "-m", "services.common.cli", "hub", *source],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return process, endpoint, tls


def _session(endpoint: str, tls: Path | None, identity: str, deadline: float) -> Any:
    import zenoh

    config = json.loads(zenoh_client_config("client", [endpoint], tls=tls, identity=identity))
    config["connect"]["timeout_ms"] = 1000
    while True:  # the hub process may still be starting
        try:
            return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def _block(keys: Path, secure: bool, messages: int, rate: float) -> list[float]:
    """Latencies (ms) of ``messages`` commands through the hubs started for this block."""
    (ground, ground_end, tls), (robot_hub, robot_end, _) = (
        _hub(keys, secure, network) for network in ("ground", "robot")
    )
    sessions: list[Any] = []
    try:
        deadline = time.monotonic() + 20.0
        operator, link_ground = (
            _session(ground_end, tls, identity, deadline) for identity in ("operator", "link")
        )
        link_robot, robot = (
            _session(robot_end, tls, identity, deadline) for identity in ("link", "robot-r1")
        )
        sessions += [operator, link_ground, link_robot, robot]
        forward = link_robot.declare_publisher(_CMD)
        link_ground.declare_subscriber(_CMD, lambda sample: forward.put(sample.payload.to_bytes()))
        latencies: list[float] = []
        arrived = threading.Event()

        def on_command(sample: Any) -> None:
            sent = float(sample.payload.to_bytes()[:24])
            latencies.append((time.perf_counter() - sent) * 1e3)
            arrived.set()

        robot.declare_subscriber(_CMD, on_command)
        publisher = operator.declare_publisher(_CMD)
        while not (publisher.matching_status.matching and forward.matching_status.matching):
            if time.monotonic() > deadline:
                raise RuntimeError("the transport bench's sessions never matched on the hub")
            time.sleep(0.01)
        for _ in range(messages):
            arrived.clear()
            publisher.put(f"{time.perf_counter():24.9f}".encode() + b"x" * 276)
            if not arrived.wait(2.0):
                raise RuntimeError("a command did not cross the hub within 2 s")
            time.sleep(1.0 / rate)
        return latencies
    finally:
        for session in sessions:
            session.close()
        stop_processes([ground, robot_hub], 10.0)


def transport_latency(messages: int = 600, rate: float = 50.0, blocks: int = 3) -> dict[str, Any]:
    """p50/p99 (ms) per block and pooled, plain TCP against mutual TLS with access control."""
    pooled: dict[str, list[float]] = {"tls": [], "tcp": []}
    per_block: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="pcsa-bench-transport-") as directory:
        keys = Path(directory)
        init_keys(keys, ["r1"])
        for index in range(blocks):
            for name in ("tls", "tcp") if index % 2 == 0 else ("tcp", "tls"):
                latencies = _block(keys, name == "tls", messages, rate)
                pooled[name] += latencies
                per_block.append({"security": float(name == "tls"), **_quantiles(latencies)})
    return {
        "messages_per_block": messages,
        "rate": rate,
        "blocks": blocks,
        "per_block": per_block,
        "tls": _quantiles(pooled["tls"]),
        "tcp": _quantiles(pooled["tcp"]),
    }


def _quantiles(values: list[float]) -> dict[str, float]:
    cuts = statistics.quantiles(values, n=100)
    return {"p50": cuts[49], "p99": cuts[98], "n": float(len(values))}


def _timed(repeats: int, make: Any, check: Any) -> tuple[float, float]:
    """Median µs of ``make()`` and of ``check()``, interleaved ``repeats`` times."""
    made, checked = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        make()
        middle = time.perf_counter()
        check()
        made.append(middle - start)
        checked.append(time.perf_counter() - middle)
    return statistics.median(made) * 1e6, statistics.median(checked) * 1e6


def signing_cost(repeats: int = 2000) -> dict[str, float]:
    """Median µs to sign and to verify one typical command (Ed25519), and to tag and check
    one under a session key (HMAC-SHA256: the robot's telemetry), over ``repeats`` of each."""
    with tempfile.TemporaryDirectory() as directory:
        keys = Path(directory)
        init_keys(keys, ["r1"], shards=[])
        signer, verifier = Signer.load(keys, "operator"), Verifier.load(keys, "operator")
        robot = Signer.load(keys, "robot-r1")
        recipient = load_recipient(keys)
        assert recipient is not None  # keys init made it
        sealer = SessionSealer(robot, recipient, "r1", 1, 0.0)
        session_keys = SessionKeys(Verifier.load(keys, "robot-"), load_opener(keys))
        start = time.perf_counter()
        session_keys.accept("r1", sealer.handshake)
        handshake_us = (time.perf_counter() - start) * 1e6
    message = encode(
        MotionCommand(robot_id="r1", session=1, seq=1, stamp=1.7e9, speed=3.0, steer=0.1)
    )
    sealed, tagged = signer.seal(message), sealer.seal(message)
    sign, verify = _timed(repeats, lambda: signer.seal(message), lambda: verifier.open(sealed))
    tag, check = _timed(
        repeats, lambda: sealer.seal(message), lambda: session_keys.open("r1", tagged)
    )
    return {
        "sign_us": sign,
        "verify_us": verify,
        "bytes_added": len(sealed) - len(message),
        "tag_us": tag,
        "check_us": check,
        "tag_bytes_added": len(tagged) - len(message),
        "handshake_accept_us": handshake_us,  # once per robot per key, not per message
    }


def security_costs(security: str, hub_commands: int) -> dict[str, Any]:
    """``bench live --security``'s extras: the hub alone, TLS against TCP (``both``), and the
    signatures' cost (unless ``off``)."""
    out: dict[str, Any] = {}
    if security == "both" and hub_commands > 0:
        log.info("the hub alone: plain TCP against mutual TLS and access control")
        out["transport"] = transport_latency(hub_commands)
        print(
            "hub alone, command p50/p99 (ms): "
            + ", ".join(
                f"{name} {out['transport'][name]['p50']:.3f}/{out['transport'][name]['p99']:.3f}"
                for name in ("tls", "tcp")
            )
        )
    if security != "off":
        out["signing"] = signing_cost()
        print("signing: " + json.dumps({k: round(v, 2) for k, v in out["signing"].items()}))
    return out
