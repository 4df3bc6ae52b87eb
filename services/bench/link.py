"""``pcsa-link bench link``: the latency the link emulator adds, and its highest sustained rate.

A Zenoh router runs in this process; the link service runs as its own process with a
``perfect`` profile (no configured delay), exactly as it runs in the stack. A publisher here
sends stamped messages on ``pcsa/bench/ground/cmd`` at a fixed rate and a subscriber here
receives them on ``pcsa/bench/robot/cmd``; the same messages are also sent on a key the link
does not bridge, straight to the subscriber, as the baseline. The latency the emulator adds is
the through-link percentile minus the direct one. Both ends read the same monotonic clock.
"""

from __future__ import annotations

import argparse
import json
import logging
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.bench.page import write_outputs
from services.common.processes import free_port, stop_processes, wait_until_answers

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


def _run_rate(session: Any, rate: float, seconds: float, payload_size: int) -> RateResult:
    collector = _Collector()
    subscribers = [
        session.declare_subscriber("pcsa/bench/robot/cmd", collector.callback("link")),
        session.declare_subscriber("pcsa/bench/direct/cmd", collector.callback("direct")),
    ]
    through = session.declare_publisher("pcsa/bench/ground/cmd")
    direct = session.declare_publisher("pcsa/bench/direct/cmd")
    deadline = time.monotonic() + 10.0
    while not (through.matching_status.matching and direct.matching_status.matching):
        if time.monotonic() > deadline:
            raise RuntimeError("the link service never subscribed to pcsa/*/ground/cmd")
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
        through.put(stamp + padding)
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
        description="Runs a Zenoh router here and the link service as its own process, then "
        "sends stamped messages through the link and, as the baseline, straight to the "
        "receiver, at each rate. Run it on an otherwise idle machine.",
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
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_link)


def _rates(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"rates must be comma-separated numbers, got {text!r}") from None


def run_bench_link(args: argparse.Namespace) -> int:
    import zenoh

    rates, ramp = _rates(args.rates), _rates(args.ramp)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    api_port = free_port()
    router = json.dumps(
        {
            "mode": "router",
            "listen": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
    )
    with zenoh.open(zenoh.Config.from_json5(router)) as session:
        service = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.common.cli",
                "link",
                "--port",
                str(api_port),
                "--connect",
                endpoint,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_until_answers(
                f"http://127.0.0.1:{api_port}/healthz", service, 30.0, "the link service"
            )
            measured = []
            for rate in rates:
                measured.append(_run_rate(session, rate, args.seconds, args.payload))
                _print_rate(measured[-1])
            sustained = 0.0
            ramp_results = []
            for rate in ramp:
                result = _run_rate(session, rate, args.seconds, args.payload)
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
        finally:
            stop_processes([service], 15.0)
    print(
        f"highest sustained rate tried: {sustained:.0f} messages/s "
        "(≥ 99% delivered, sender on pace, p99 < 50 ms)"
    )
    data = {
        "rates": [r.to_dict() for r in measured],
        "ramp": [r.to_dict() for r in ramp_results],
        "highest_sustained_rate": sustained,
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
