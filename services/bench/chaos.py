"""``pcsa-link bench chaos``: a running stack fuzzed on every API and every Zenoh key.

Starts the whole stack with ``pcsa-link up`` (free ports, a clean link) and, while the robot
drives, in three phases:

1. Zenoh: every garbage payload and every hostile valid message of ``chaos_cases`` on every
   key, ``--rounds`` times; then ``--settle`` seconds of driving;
2. the estimator's API fuzzed from its OpenAPI document (schemathesis, ``--examples`` seeded
   cases per operation; the endless pose stream left out);
3. the link's API likewise (it changes the link on purpose), then ``POST /reset`` and
   ``--settle`` seconds of driving.

Throughout, a monitor asks ``/readyz`` and the pose ten times a second: time during which the
estimator said ready while its pose was older than ``stale_after`` is stale data served as
fresh. At the end it prints, per phase: cases tried, 5xx responses, processes that died,
workers restarted, seconds of stale data served as fresh and real telemetry lost (with the link
perfect: phases 1 and 2), and checks that every process lives, health is green, the robot
drives on the real teleop and the estimate is within its normal error of the truth.
"""

from __future__ import annotations

import argparse
import logging
import math
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import httpx2

from pcsa_link.io import load_scenario
from protocols.codec import DecodeError, decode
from protocols.keys import robot_key, truth_key
from protocols.messages import GroundTruth, RobotStatus
from services.bench.chaos_cases import zenoh_cases
from services.bench.page import write_outputs
from services.bench.stack import RunningStack, profile_args, running_up
from services.common.options import add_profile_option, simulated_profile

__all__ = ["add_chaos_bench_parser", "run_bench_chaos"]

log = logging.getLogger("pcsa_link.bench")
HEALTH = ("/healthz", "/readyz")


class _Monitor:
    """Polls readiness and the pose; adds up the time stale data was served as fresh."""

    def __init__(self, base: str, stale_after: float) -> None:
        self.base, self.stale_after = base, stale_after
        self.stale_seconds = 0.0
        self.server_errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx2.Client(timeout=2.0) as client:
            last = time.monotonic()
            while not self._stop.wait(0.1):
                now = time.monotonic()
                try:
                    ready = client.get(f"{self.base}/readyz").status_code == 200
                    pose = client.get(f"{self.base}/robots/r1/pose")
                except httpx2.HTTPError:
                    last = now
                    continue
                if pose.status_code >= 500:
                    self.server_errors += 1
                elif ready and pose.status_code == 200 and pose.json()["age"] > self.stale_after:
                    self.stale_seconds += now - last
                last = now

    def __enter__(self) -> _Monitor:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()


class _Last:
    """The last message of each subscribed key, decoded."""

    def __init__(self) -> None:
        self.truth: dict[float, GroundTruth] = {}
        self.status: RobotStatus | None = None

    def on_truth(self, sample: Any) -> None:
        try:
            truth = decode(sample.payload.to_bytes(), GroundTruth)
        except DecodeError:
            return  # our own fuzz, on the same key
        self.truth[round(truth.stamp, 6)] = truth

    def on_status(self, sample: Any) -> None:
        try:
            self.status = decode(sample.payload.to_bytes(), RobotStatus)
        except DecodeError:
            return


def _fuzz_api(url: str, examples: int, exclude: tuple[str, ...] = ()) -> dict[str, int]:
    """Seeded schemathesis cases against a live API: tried, 5xx (the health endpoints' 503,
    their designed answer when not ready, counted apart)."""
    import hypothesis
    import schemathesis

    schema: Any = schemathesis.openapi.from_url(f"{url}/openapi.json")
    for path in exclude:
        schema = schema.exclude(path=path)
    counts = {"tried": 0, "server_errors": 0, "health_503": 0}
    for result in schema.get_all_operations():
        operation: Any = result.ok()

        @hypothesis.settings(
            max_examples=examples,
            deadline=None,
            derandomize=True,
            database=None,
            phases=[hypothesis.Phase.generate],
            suppress_health_check=list(hypothesis.HealthCheck),
        )
        @hypothesis.given(case=operation.as_strategy())
        def run(case: Any) -> None:
            counts["tried"] += 1
            status = case.call(base_url=url, timeout=5).status_code
            if status == 503 and case.path in HEALTH:
                counts["health_503"] += 1
            elif status >= 500:
                counts["server_errors"] += 1

        run()
    return counts


def add_chaos_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "chaos",
        help="fuzz a running stack on every API and Zenoh key; print what broke (aim: nothing)",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scenario", default="yard-loop", help="(default: %(default)s)")
    add_profile_option(parser)
    parser.add_argument(
        "--examples",
        type=int,
        default=25,
        help="fuzz cases per API operation (default: %(default)s)",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="times every Zenoh case is sent (default: %(default)s)",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=8.0,
        help="s of driving after each fuzz phase (default: %(default)s)",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    parser.add_argument("--report", type=Path, metavar="FILE", help="write a Markdown page")
    parser.set_defaults(handler=run_bench_chaos)


def run_bench_chaos(args: argparse.Namespace) -> int:
    if args.examples < 1 or args.rounds < 1 or args.settle <= 0:
        raise ValueError("--examples ≥ 1, --rounds ≥ 1 and --settle > 0 are needed")
    simulated_profile(args.robot_profile, [load_scenario(args.scenario)])
    with running_up(["--scenario", args.scenario, *profile_args(args.robot_profile)]) as stack:
        data = _phases(args, stack)
    text = stack.log
    data["died"] = text.count(" exited with ")
    data["up_restarts"] = text.count(": restarting it in ")
    _print(data)
    write_outputs(args, data, render="pcsa_link.present.service_pages:chaos_markdown")
    return 0 if data["verdict"]["ok"] else 1


def _phases(args: argparse.Namespace, stack: RunningStack) -> dict[str, Any]:
    import zenoh

    last = _Last()
    up, base, link_url = stack.process, stack.base, stack.link_url
    assert up is not None
    # a certificate allowed to publish anywhere: the insider only the signatures stop
    ground = zenoh.Config.from_json5(stack.zenoh_config("fuzzer"))
    robot = zenoh.Config.from_json5(stack.zenoh_config("fuzzer", "robot"))
    phases: dict[str, dict[str, Any]] = {}
    with (
        zenoh.open(ground) as session,
        zenoh.open(robot) as robot_session,
        _Monitor(base, 2.0) as monitor,
    ):
        subscribers = [
            session.declare_subscriber(truth_key("r1"), last.on_truth),
            session.declare_subscriber(robot_key("r1", "status"), last.on_status),
        ]
        lost = _odom_lost(base)
        cases = zenoh_cases("r1", time.time())
        # each key on both networks: the robot's side and the ground's
        publishers = {
            (network, key): s.declare_publisher(key)
            for _, key, _ in cases
            for network, s in (("ground", session), ("robot", robot_session))
        }
        time.sleep(1.0)  # the publishers' routes reach the services
        per_key: dict[str, int] = {}
        for _ in range(args.rounds):
            for _, key, payload in cases:
                for network in ("ground", "robot"):
                    publishers[(network, key)].put(payload)
                    per_key[key] = per_key.get(key, 0) + 1
        time.sleep(args.settle)
        phases["zenoh"] = {
            "tried": sum(per_key.values()),
            "per_key": per_key,
            "lost": _odom_lost(base) - lost,
        }
        lost = _odom_lost(base)
        phases["estimator API"] = _fuzz_api(
            base, args.examples, ("/robots/{robot_id}/pose/stream",)
        )
        phases["estimator API"]["lost"] = _odom_lost(base) - lost
        phases["link API"] = _fuzz_api(link_url, args.examples)  # changes the link on purpose
        httpx2.post(f"{link_url}/reset", timeout=5.0)
        time.sleep(args.settle)
        verdict = _verdict(up, base, link_url, last)  # while the truth still comes in
        for subscriber in subscribers:
            subscriber.undeclare()  # type: ignore[no-untyped-call]
        stale, monitor_errors = monitor.stale_seconds, monitor.server_errors
    return {
        "config": {k: getattr(args, k) for k in ("scenario", "examples", "rounds", "settle")},
        "phases": phases,
        "stale_seconds": stale,
        "monitor_server_errors": monitor_errors,
        "restarts": _restarts(base, link_url),
        "verdict": verdict,
    }


def _odom_lost(base: str) -> int:
    stats = httpx2.get(f"{base}/robots/r1/stats", timeout=5.0).json()
    return int(stats["messages"]["odom"]["lost"] + stats["messages"]["scan"]["lost"])


def _restarts(base: str, link_url: str) -> dict[str, int]:
    link = httpx2.get(f"{link_url}/healthz", timeout=5.0).json().get("restarts", {})
    estimator = httpx2.get(f"{base}/stats", timeout=5.0).json()["worker_errors"]
    return {"link delivery loop": sum(link.values()), "estimator messages skipped": estimator}


def _verdict(up: subprocess.Popen[bytes], base: str, link_url: str, last: _Last) -> dict[str, Any]:
    pose = httpx2.get(f"{base}/robots/r1/pose", timeout=5.0).json()
    deadline = time.monotonic() + 2.0  # the true pose of that instant may still be on its way
    while round(pose["stamp"], 6) not in last.truth and time.monotonic() < deadline:
        time.sleep(0.05)
    truth = last.truth.get(round(pose["stamp"], 6))
    error = math.hypot(pose["x"] - truth.x, pose["y"] - truth.y) if truth else math.inf
    checks = {
        "up and every service running": up.poll() is None,
        "estimator healthy and ready": httpx2.get(f"{base}/readyz", timeout=5.0).status_code == 200,
        "link healthy": httpx2.get(f"{link_url}/healthz", timeout=5.0).status_code == 200,
        "robot driving on the real teleop": last.status is not None
        and last.status.state == "driving",
        "estimate within 1.5 m of the truth": error <= 1.5,
    }
    return {"checks": checks, "pose_error_m": error, "ok": all(checks.values())}


def _print(data: dict[str, Any]) -> None:
    for name, phase in data["phases"].items():
        print(
            f"{name:14s} tried {phase['tried']:6d}  5xx {phase.get('server_errors', 0):3d}  "
            f"real telemetry lost {phase.get('lost', '-')}"
        )
    print(
        f"processes died {data['died']}, workers restarted {data['restarts']}, "
        f"stale data served as fresh {data['stale_seconds']:.1f} s"
    )
    for check, passed in data["verdict"]["checks"].items():
        print(f"  {'ok ' if passed else 'NO '} {check}")
