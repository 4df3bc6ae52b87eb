"""``pcsa-link bench fleet``: how many robots this machine estimates in real time, what each
costs, how fast the pose API answers while they drive, and how long a failover takes.

For each fleet size N (``--robots``), the whole stack runs with ``pcsa-link up --robots N
--shards K`` at 1× (mutual TLS, signed messages, as a user runs it). After ``--warmup`` s it
measures for ``--seconds`` s:

- keeping up: every ``--sample`` s, each robot's lag (its newest true time, from the
  simulator's truth, minus the telemetry time of its newest estimate at the front). A fleet
  keeps up when every robot's 99th-percentile lag is under ``--max-lag`` s;
- the filters: time per scan update (p50/p99, from each robot's stats) and the CPU real-time
  factor, medians over robots;
- CPU and memory: each process's CPU time over the window (/proc) and resident memory;
- the pose API under load: Debian's ``wrk`` (``-t1 -c8 --latency``) on
  ``/robots/r1/pose`` of the front for ``--wrk-seconds`` while the fleet drives.

Then, at ``--failover-robots`` robots (by default the largest fleet that kept up: a fleet
falling behind would time its own lag, not the takeover), ``--failovers`` times: SIGKILL
estimator-2 and time each of its robots until the front serves an estimate made by the shard
that took it over (``up`` restarts the dead shard; it reclaims its robots before the next
kill).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing
import os
import signal
import statistics
import time
from pathlib import Path
from typing import Any

import httpx2

from pcsa_link.io import load_scenario
from services.bench.page import write_outputs
from services.bench.procfs import cpu_seconds, per_service, rss_mb, stack_processes, thread_seconds
from services.bench.record import message_stream
from services.bench.stack import RunningStack, profile_args, running_up, wrk_load
from services.bench.transport import signing_cost
from services.common.options import add_profile_option, simulated_profile
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings

__all__ = ["add_fleet_bench_parser", "run_bench_fleet"]

log = logging.getLogger("pcsa_link.bench")


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))] if ordered else float("nan")


class _Truths:
    """The newest simulated time of each robot, from pcsa/*/truth/pose."""

    def __init__(self) -> None:
        self.latest: dict[str, float] = {}

    def on(self, sample: Any) -> None:
        robot_id = str(sample.key_expr).split("/")[1]
        try:
            stamp = float(json.loads(sample.payload.to_bytes())["stamp"])
        except (ValueError, KeyError, TypeError):
            return
        self.latest[robot_id] = max(stamp, self.latest.get(robot_id, 0.0))


def _route_samples(stack: RunningStack) -> dict[str, int]:
    """Samples that arrived on each of the link's routes so far (``GET /routes``)."""
    try:
        routes = httpx2.get(f"{stack.link_url}/routes", timeout=5.0).json()
    except (httpx2.HTTPError, ValueError):
        return {}
    return {f"{r['direction']} {r['key_expr']}": int(r["counts"]["samples"]) for r in routes}


SIMULATOR_KEEPS_UP = 0.95  # simulated s per wall s every robot's simulator must reach


# the A/B comparisons: what runs against what, and the flag of ``up`` that differs
AB = {
    "batch": ("separate", "batched", "--batch"),
    "commands": ("tagged", "signed", "--signed-commands"),
}


def _fleet_args(args: argparse.Namespace, robots: int, flags: tuple[str, ...] = ()) -> list[str]:
    return [
        "--robots",
        str(robots),
        "--shards",
        str(args.shards),
        "--scenario",
        args.scenario,
        "--particles",
        str(args.particles),
        "--algorithm",
        args.algorithm,
        "--time-scale",
        "1",
        *profile_args(args.robot_profile),
        *(["--batch"] if args.batch and "--batch" not in flags else []),
        *flags,
    ]


def _watch(
    stack: RunningStack, robots: int, args: argparse.Namespace, load: bool = True
) -> dict[str, Any]:
    import zenoh

    truths = _Truths()
    ids = [f"r{k}" for k in range(1, robots + 1)]
    with zenoh.open(zenoh.Config.from_json5(stack.zenoh_config())) as session:
        subscriber: Any = session.declare_subscriber("pcsa/*/truth/pose", truths.on)
        time.sleep(args.warmup)
        processes = stack_processes(stack.process.pid)  # type: ignore[union-attr]
        cpu0 = {pid: cpu_seconds(pid) for pid in processes}
        threads0 = {pid: thread_seconds(pid) for pid in processes}
        routes0 = _route_samples(stack)
        started = time.monotonic()
        truth_start = dict(truths.latest)  # the simulator's own time: does it keep up too?
        lags: dict[str, list[float]] = {r: [] for r in ids}
        with httpx2.Client(base_url=stack.base, timeout=5.0) as client:
            while time.monotonic() - started < args.seconds:
                for robot_id in ids:
                    pose = client.get(f"/robots/{robot_id}/pose")
                    if pose.status_code == 200 and robot_id in truths.latest:
                        lags[robot_id].append(truths.latest[robot_id] - pose.json()["stamp"])
                time.sleep(args.sample)
            window = time.monotonic() - started
            sim_rtf = [
                (truths.latest[r] - truth_start[r]) / window
                for r in ids
                if r in truth_start and r in truths.latest
            ]
            cpu = {name: 0.0 for name in sorted(set(processes.values()))}
            for pid, name in processes.items():
                cpu[name] += (cpu_seconds(pid) - cpu0[pid]) / window
            threads = per_service(processes, threads0, window)
            routes = {
                key: (count - routes0.get(key, 0)) / window / robots
                for key, count in _route_samples(stack).items()
            }
            rss = {name: 0.0 for name in cpu}
            for pid, name in processes.items():
                rss[name] += rss_mb(pid)
            stats = [client.get(f"/robots/{r}/stats").json() for r in ids]
        wrk = wrk_load(f"{stack.base}/robots/r1/pose", args.wrk_seconds) if load else None
        subscriber.undeclare()
    p99 = {r: _pct(v, 99) for r, v in lags.items()}
    served = all(lags.values())
    # a simulator slower than real time would hide any lag: it must keep up as well
    simulated_in_time = len(sim_rtf) == robots and min(sim_rtf) >= SIMULATOR_KEEPS_UP
    return {
        "robots": robots,
        "keeps_up": served and simulated_in_time and max(p99.values()) < args.max_lag,
        "simulator_rtf_min": min(sim_rtf, default=float("nan")),
        "simulator_rtf_median": statistics.median(sim_rtf or [float("nan")]),
        "lag_p50_s": statistics.median([x for v in lags.values() for x in v] or [float("nan")]),
        "lag_p99_s": max(p99.values()),
        "lag_max_s": max((max(v) for v in lags.values() if v), default=float("nan")),
        "update_p50_ms": statistics.median(s["update_latency_ms"]["p50"] or 0 for s in stats),
        "update_p99_ms": statistics.median(s["update_latency_ms"]["p99"] or 0 for s in stats),
        "cpu_rtf": statistics.median(s["cpu_real_time_factor"] or 0 for s in stats),
        "cpu_cores": cpu,
        "cpu_threads": threads,  # per service: cores by thread class (_thread_seconds)
        "link_samples_per_robot_s": routes,  # per route of the link, per robot
        "rss_mb": rss,
        "wrk": wrk,
    }


def _ab(args: argparse.Namespace, what: str, sizes: list[int]) -> list[dict[str, Any]]:
    """``AB[what]``: the fleet without the flag against with it, ``--ab-repeats`` runs of each
    at every size of ``sizes``, alternating which comes first (a drift of the machine falls on
    both). Batched against one message each; signed commands against tagged ones."""
    without, with_flag, flag = AB[what]
    out = []
    for robots in sizes:
        runs: dict[str, list[dict[str, Any]]] = {without: [], with_flag: []}
        for repeat in range(args.ab_repeats):
            for on in (False, True) if repeat % 2 == 0 else (True, False):
                name = with_flag if on else without
                log.info("bench fleet A/B: %d robots, %s, run %d", robots, name, repeat + 1)
                flags = (flag,) if on else ()
                with running_up(_fleet_args(args, robots, flags), robots=robots) as stack:
                    result = _watch(stack, robots, args, load=False)
                runs[name].append(
                    {
                        "stack_cores": sum(result["cpu_cores"].values()),
                        "cpu_cores": result["cpu_cores"],
                        "keeps_up": result["keeps_up"],
                        "simulator_rtf_min": result["simulator_rtf_min"],
                        "lag_p99_s": result["lag_p99_s"],
                    }
                )
        medians = {k: statistics.median(r["stack_cores"] for r in v) for k, v in runs.items()}
        out.append({"robots": robots, **runs, "median_stack_cores": medians,
                    "ratio": medians[with_flag] / medians[without]})  # fmt: skip
    return out


def _odom_lost(client: httpx2.Client, robots: list[str]) -> int:
    return sum(client.get(f"/robots/{r}/stats").json()["messages"]["odom"]["lost"] for r in robots)


def _failover(stack: RunningStack, robots: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Per SIGKILL of estimator-2: seconds from its death to each of its robots' next
    estimate by the shard that took it over, and the odometry its robots lost meanwhile."""
    kills: list[dict[str, Any]] = []
    ids = [f"r{k}" for k in range(1, robots + 1)]
    with httpx2.Client(base_url=stack.base, timeout=5.0) as client:
        for attempt in range(args.failovers):
            time.sleep(args.warmup)  # the restarted shard has reclaimed its robots
            shards = {r: client.get(f"/robots/{r}/stats").json().get("shard") for r in ids}
            victims = [r for r, s in shards.items() if s == "estimator-2"]
            assert stack.process is not None
            pid = next(
                p for p, n in stack_processes(stack.process.pid).items() if n == "estimator-2"
            )
            before = {r: client.get(f"/robots/{r}/pose").json()["stamp"] for r in victims}
            lost_before = _odom_lost(client, victims)
            os.kill(pid, signal.SIGKILL)
            killed, pending, times = time.monotonic(), set(victims), []
            while pending and time.monotonic() - killed < 30.0:
                for robot_id in list(pending):
                    stats = client.get(f"/robots/{robot_id}/stats")
                    if stats.status_code != 200 or stats.json()["shard"] == "estimator-2":
                        continue
                    if client.get(f"/robots/{robot_id}/pose").json()["stamp"] > before[robot_id]:
                        times.append(time.monotonic() - killed)
                        pending.discard(robot_id)
                time.sleep(0.02)
            lost = _odom_lost(client, [r for r in victims if r not in pending]) - lost_before
            kills.append(
                {
                    "robots": len(victims),
                    "not_taken_over": len(pending),
                    "robot_seconds": times,
                    "seconds": max(times) if times and not pending else None,
                    "odom_lost": lost if not pending else None,
                }
            )
            log.info(
                "failover %d: %d robots taken over in %.2f s, %d not; %s odometry lost",
                attempt + 1,
                len(victims) - len(pending),
                max(times, default=math.nan),
                len(pending),
                kills[-1]["odom_lost"],
            )
    return kills


def _filter_alone(args: argparse.Namespace) -> dict[str, float]:
    """The filter on robot r1's first ``warmup + seconds`` of telemetry offline, alone and as
    two copies at once on the two cores (what contention alone does to its CPU time)."""
    alone = _offline_core(args)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pair = pool.map(_offline_core, [args, args])
    return {
        **alone,
        "filter_cpu_rtf_two_at_once": statistics.median(p["filter_cpu_rtf"] for p in pair),
        "filter_cpu_rtf_paced": _offline_core(args, pace=True)["filter_cpu_rtf"],
    }


def _offline_core(args: argparse.Namespace, pace: bool = False) -> dict[str, float]:
    """The estimator core in this process over a simulated run's telemetry: the filter's CPU
    real-time factor, and the whole core's (decoding, bookkeeping, estimates, snapshots).
    ``pace``: at the real-time pace, a control period's sleep after each odometry message
    (the first 10 s only), as a live estimator of one robot at 1× idles between messages."""

    seconds = min(args.warmup + args.seconds, 10.0) if pace else args.warmup + args.seconds
    stream, simulated = message_stream(
        args.scenario, seconds, args.algorithm, args.particles, args.robot_profile
    )

    period = load_scenario(args.scenario).control_period
    ground = [(k, p) for k, p in stream if "/robot/" in k and not k.endswith("/cmd")]
    core = EstimatorCore(
        EstimatorSettings(
            scenario=args.scenario,
            algorithm=args.algorithm,
            particles=args.particles,
            estimate_period=0.05,  # as up runs a fleet's estimators
            robot_profile=args.robot_profile,
            insecure=True,
        )
    )
    started = time.thread_time()
    for key, payload in ground:
        core.process(key, payload)
        if pace and key.endswith("/odom"):
            time.sleep(period)
    whole = time.thread_time() - started
    stats = core.snapshots["r1"].stats
    return {
        "simulated_s": simulated,
        "filter_cpu_rtf": float(stats.cpu_real_time_factor or 0.0),
        "core_cpu_rtf": simulated / whole,
    }


def run_bench_fleet(args: argparse.Namespace) -> int:
    if args.shards < 2 and args.failovers:
        raise ValueError("--failovers needs --shards ≥ 2")
    if (args.ab_batch or args.ab_commands) and args.ab_repeats < 1:
        raise ValueError(f"--ab-repeats must be ≥ 1 with an A/B, got {args.ab_repeats}")
    simulated_profile(args.robot_profile, [load_scenario(args.scenario)])
    sizes = sorted(args.robots)
    results = []
    for robots in sizes:
        log.info("bench fleet: %d robots, %d shards", robots, args.shards)
        with running_up(_fleet_args(args, robots), robots=robots) as stack:
            result = _watch(stack, robots, args)
        log.info(
            "%d robots: %s (lag p99 %.2f s), %.2f cores, %.0f MB",
            robots,
            "keeps up" if result["keeps_up"] else "falls behind",
            result["lag_p99_s"],
            sum(result["cpu_cores"].values()),
            sum(result["rss_mb"].values()),
        )
        results.append(result)
    failover: list[dict[str, Any]] = []
    args.failover_robots_chosen = not args.failover_robots
    if not args.failover_robots:
        kept = [r["robots"] for r in results if r["keeps_up"]]
        args.failover_robots = max(kept, default=sizes[0])
    if args.failovers:
        with running_up(
            _fleet_args(args, args.failover_robots), robots=args.failover_robots
        ) as stack:
            failover = _failover(stack, args.failover_robots, args)
    data = {
        "batch_ab": _ab(args, "batch", args.ab_batch),
        "commands_ab": _ab(args, "commands", args.ab_commands),
        "filter_alone": _filter_alone(args),
        "trust_per_message": signing_cost(),  # µs: Ed25519 against a session key's HMAC
        "config": {
            k: v for k, v in vars(args).items() if k not in ("handler", "json", "report", "plot")
        },
        "fleets": results,
        "failovers": failover,
        # per kill, until the last of its robots is estimated again (None: one never was)
        "failover_seconds": [k["seconds"] for k in failover],
        "failover_s": [t for k in failover for t in k["robot_seconds"]],  # per robot
    }
    print(json.dumps(data, indent=2))
    write_outputs(
        args,
        data,
        render="pcsa_link.present.fleet_page:fleet_markdown",
        plot="pcsa_link.present.fleet_page:plot_fleet",
    )
    return 0


def add_fleet_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "fleet",
        help="robots estimated in real time, cost per robot, pose API load, failover time",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--robots", type=int, nargs="+", default=[8, 16, 24, 32, 40])
    parser.add_argument("--shards", type=int, default=2)
    parser.add_argument("--scenario", default="bailey-webmap")
    parser.add_argument("--algorithm", default="pcsa-fastslam2")
    parser.add_argument("--particles", type=int, default=100)
    add_profile_option(parser)
    parser.add_argument("--warmup", type=float, default=15.0, help="s before measuring")
    parser.add_argument("--seconds", type=float, default=30.0, help="s measured")
    parser.add_argument("--sample", type=float, default=0.5, help="s between lag samples")
    parser.add_argument("--max-lag", type=float, default=0.5, help="s: keeping up")
    parser.add_argument("--wrk-seconds", type=float, default=10.0)
    parser.add_argument(
        "--batch",
        action="store_true",
        help="the robots batch their telemetry: one frame per control period (up --batch)",
    )
    parser.add_argument(
        "--ab-batch",
        type=int,
        nargs="*",
        default=[],
        metavar="ROBOTS",
        help="also compare batched with separate telemetry at these fleet sizes, "
        "--ab-repeats runs each, alternating (the stack's CPU, medians and their ratio)",
    )
    parser.add_argument(
        "--ab-commands",
        type=int,
        nargs="*",
        default=[],
        metavar="ROBOTS",
        help="also compare commands tagged under a command key with commands each signed "
        "(up --signed-commands) at these fleet sizes, as --ab-batch",
    )
    parser.add_argument("--ab-repeats", type=int, default=3)
    parser.add_argument("--failovers", type=int, default=3)
    parser.add_argument(
        "--failover-robots",
        type=int,
        default=0,
        help="the fleet whose shard is killed; default (0): the largest fleet that kept up, "
        "or the smallest tried if none did",
    )
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--plot", type=Path, metavar="DIR")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_fleet)
