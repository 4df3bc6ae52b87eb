"""``pcsa-link bench link``: the latency the link emulator adds, and its highest sustained rate.

The Zenoh routers run in this process; the link service runs as its own process with a
``perfect`` profile (no configured delay), exactly as it runs in the stack.

Two routers, a ground and a robot network, and the link the only path between them, one
route per key (``--routes N``: N routes, the messages spread over them). A client of one
router publishes stamped messages at a fixed rate, a client of the other receives them, keys
unchanged, uplink and then downlink; the baseline is the same messages sent by a second client
of the receiver's router (one router hop, no link). The latency the link adds is the
through-link percentile minus the baseline's. Both ends read the same monotonic clock.
"""

from __future__ import annotations

import argparse
import logging
import struct
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.bench.page import write_outputs
from services.common.processes import free_port, stop_processes, wait_until_answers
from services.common.settings import zenoh_client_config
from services.hub.settings import HubSettings

__all__ = ["add_link_bench_parser", "run_bench_link"]

log = logging.getLogger("pcsa_link.bench")
_STAMP = struct.Struct("<Qq")  # sequence, send time in ns (monotonic)


@dataclass
class RateResult:
    rate: float
    sent: int
    achieved_rate: float
    link_received: int
    direct_received: int
    link_ms: dict[str, float]
    direct_ms: dict[str, float]

    @property
    def delivered_fraction(self) -> float:
        return self.link_received / self.sent if self.sent else 0.0

    def added_ms(self, q: str) -> float:
        return self.link_ms[q] - self.direct_ms[q]

    def to_dict(self) -> dict[str, Any]:
        return {
            "rate": self.rate,
            "sent": self.sent,
            "achieved_rate": self.achieved_rate,
            "link_received": self.link_received,
            "direct_received": self.direct_received,
            "link_ms": self.link_ms,
            "direct_ms": self.direct_ms,
            "added_ms": {q: self.added_ms(q) for q in self.link_ms},
        }


class _Collector:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latencies: dict[str, list[float]] = {"link": [], "direct": []}

    def callback(self, path: str) -> Any:
        store = self.latencies[path]

        def on_sample(sample: Any) -> None:
            now = time.monotonic_ns()
            _, sent = _STAMP.unpack_from(sample.payload.to_bytes())
            with self.lock:
                store.append((now - sent) / 1e6)

        return on_sample


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p99": float("nan")}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99))}


@dataclass
class Paths:
    """Where the bench sends and receives: through the link (``keys`` round-robin, one per
    route) and, as the baseline, on a direct path of one router hop."""

    sender: Any  # the session publishing through the link
    receiver: Any  # the session receiving on the far side
    keys: list[tuple[str, str]]  # (published, received) key of each route
    direct: tuple[Any, str]  # (a session on the receiver's router, a key the link ignores)


def _run_rate(paths: Paths, rate: float, seconds: float, payload_size: int) -> RateResult:
    collector = _Collector()
    direct_session, direct_key = paths.direct
    subscribers = [
        paths.receiver.declare_subscriber(received, collector.callback("link"))
        for _, received in paths.keys
    ] + [paths.receiver.declare_subscriber(direct_key, collector.callback("direct"))]
    throughs = [paths.sender.declare_publisher(published) for published, _ in paths.keys]
    direct = direct_session.declare_publisher(direct_key)
    deadline = time.monotonic() + 30.0
    while not (
        all(t.matching_status.matching for t in throughs) and direct.matching_status.matching
    ):
        if time.monotonic() > deadline:
            raise RuntimeError("the link service never subscribed to the bench's keys")
        time.sleep(0.01)
    padding = bytes(max(0, payload_size - _STAMP.size))
    period = 1.0 / rate
    count = int(rate * seconds)
    start = time.monotonic()
    for seq in range(count):
        due = start + seq * period
        wait = due - time.monotonic()
        if wait > 0:
            # a real sleep, never a spin: a spinning sender holds the GIL and delays the
            # receive callbacks of this same process, which would then measure itself
            time.sleep(wait)
        stamp = _STAMP.pack(seq, time.monotonic_ns())
        throughs[seq % len(throughs)].put(stamp + padding)
        direct.put(stamp + padding)
    elapsed = time.monotonic() - start
    drain = time.monotonic() + 2.0
    while time.monotonic() < drain:
        with collector.lock:
            if len(collector.latencies["link"]) >= count:
                break
        time.sleep(0.01)
    for subscriber in subscribers:
        subscriber.undeclare()
    for publisher in [*throughs, direct]:
        publisher.undeclare()
    with collector.lock:
        link, direct_lat = list(collector.latencies["link"]), list(collector.latencies["direct"])
    return RateResult(
        rate,
        count,
        count / elapsed,
        len(link),
        len(direct_lat),
        _percentiles(link),
        _percentiles(direct_lat),
    )


def add_link_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "link",
        help="latency the link emulator adds (p50, p99) and its highest sustained rate",
        description="Runs the Zenoh routers here and the link service as its own process, "
        "then sends stamped messages through the link and, as the baseline, over one router "
        "hop that does not cross the link, at each rate. Run it on an otherwise idle machine.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--rates", default="100,1000,5000", help="messages per second")
    parser.add_argument(
        "--ramp",
        default="2000,5000,10000,20000,40000",
        help="rates tried for the highest sustained rate",
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each rate")
    parser.add_argument("--payload", type=int, default=64, help="message size in bytes")
    parser.add_argument(
        "--routes", type=int, default=1, help="routes (messages spread round-robin over them)"
    )
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_link)


def _rates(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"rates must be comma-separated numbers, got {text!r}") from None


def _client(endpoint: str) -> str:
    return zenoh_client_config("client", [endpoint])


def _start_link(stack: ExitStack, args: list[str]) -> None:
    api_port = free_port()
    service = subprocess.Popen(
        [sys.executable, "-m", "services.common.cli", "link", "--port", str(api_port), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    stack.callback(stop_processes, [service], 15.0)
    wait_until_answers(f"http://127.0.0.1:{api_port}/healthz", service, 60.0, "the link service")


def _two_networks(stack: ExitStack, routes: int) -> dict[str, Paths]:
    """Two routers, the link between them, one route per key both ways; the baseline is a
    second client of the receiver's router (one router hop, no link)."""
    import zenoh

    def open_session(config: str) -> Any:
        return stack.enter_context(zenoh.open(zenoh.Config.from_json5(config)))

    ends = {side: f"tcp/127.0.0.1:{free_port()}" for side in ("ground", "robot")}
    for endpoint in ends.values():
        # a plain router as pcsa-link hub makes it (no environment: the bench's own ports)
        open_session(HubSettings.model_construct(listen=[endpoint]).zenoh_config_json())
    specs = [f"uplink=bench/{i}/cmd" for i in range(routes)]
    specs += [f"downlink=bench/{i}/odom" for i in range(routes)]
    link_args = ["--ground-connect", ends["ground"], "--robot-connect", ends["robot"]]
    _start_link(stack, [*link_args, *(a for spec in specs for a in ("--route", spec))])
    ground, robot = open_session(_client(ends["ground"])), open_session(_client(ends["robot"]))
    ground_2, robot_2 = open_session(_client(ends["ground"])), open_session(_client(ends["robot"]))
    up = [(f"bench/{i}/cmd",) * 2 for i in range(routes)]
    down = [(f"bench/{i}/odom",) * 2 for i in range(routes)]
    return {
        "uplink": Paths(ground, robot, up, (robot_2, "bench/direct/up")),
        "downlink": Paths(robot, ground, down, (ground_2, "bench/direct/down")),
    }


def _measure(paths: Paths, args: argparse.Namespace) -> dict[str, Any]:
    measured = [_run_rate(paths, rate, args.seconds, args.payload) for rate in _rates(args.rates)]
    for result in measured:
        _print_rate(result)
    sustained = 0.0
    ramp_results = []
    for rate in _rates(args.ramp):
        result = _run_rate(paths, rate, args.seconds, args.payload)
        ramp_results.append(result)
        _print_rate(result)
        ok = (
            result.delivered_fraction >= 0.99
            and result.achieved_rate >= 0.95 * rate
            and result.link_ms["p99"] < 50.0
        )
        if not ok:
            break
        sustained = rate
    print(
        f"highest sustained rate tried: {sustained:.0f} messages/s "
        "(≥ 99% delivered, sender on pace, p99 < 50 ms)"
    )
    return {
        "rates": [r.to_dict() for r in measured],
        "ramp": [r.to_dict() for r in ramp_results],
        "highest_sustained_rate": sustained,
    }


def run_bench_link(args: argparse.Namespace) -> int:
    _rates(args.rates), _rates(args.ramp)  # a bad list stops here, before anything starts
    with ExitStack() as stack:
        paths = _two_networks(stack, args.routes)
        directions = {}
        for direction, path in paths.items():
            print(f"== {direction}: {args.routes} route(s) between two routers")
            directions[direction] = _measure(path, args)
    first = next(iter(directions.values()))
    data = {
        **first,  # the first direction's figures at the top, as the page has always shown
        "directions": directions,
        "networks": "two",
        "routes": args.routes,
        "payload_bytes": args.payload,
        "seconds_per_rate": args.seconds,
    }
    write_outputs(args, data, render="pcsa_link.present.service_pages:link_markdown")
    return 0


def _print_rate(r: RateResult) -> None:
    print(
        f"{r.rate:8.0f} msg/s (sent at {r.achieved_rate:8.0f}): through the link "
        f"p50 {r.link_ms['p50']:6.3f} ms p99 {r.link_ms['p99']:7.3f} ms, direct "
        f"p50 {r.direct_ms['p50']:6.3f} ms p99 {r.direct_ms['p99']:7.3f} ms; added "
        f"p50 {r.added_ms('p50'):6.3f} ms p99 {r.added_ms('p99'):7.3f} ms; "
        f"delivered {100 * r.delivered_fraction:.1f}%"
    )
