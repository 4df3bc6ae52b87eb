"""``pcsa-link bench live``: the live system's speed, measured inside a running stack.

Each repeat starts the whole stack with ``pcsa-link up`` (free ports, a clean link), joins its
Zenoh hub from here and, after a warm-up, measures for ``--seconds``:

- command latency: for each command, the robot's ground truth reports the sender's stamp,
  when the robot accepted it (``cmd_received``: through teleop, Zenoh, the link, Zenoh and
  decoding) and the first control period it drove with it (``wall_time``: plus the wait for
  that period's tick, up to one control period);
- the estimator's real-time factor (simulated seconds filtered per second of filter time) and
  update latency, from ``GET /robots/{id}/stats``, read before the wrk load below (which
  shares the estimator's process and would slow its filter);
- ``GET /robots/{id}/pose`` latency at ``--rate`` requests per second from one keep-alive
  client (requests are sent on schedule; a late response delays the next one, which is
  counted in the achieved rate);
- time across the link: the robot's clock runs ``--robot-clock-shift`` s ahead of the
  operator's, and the offset it reports in its status (learnt from the stamps and echoes) is
  compared with that truth, as is the one-way command delay it reports with the delay the
  ground truth measured. ``--clock both`` runs each repeat once learning the offset and once
  with the robot told the clocks agree (no shift, ``--clock-offset-bound 0``: today's
  behaviour without the estimate), for the command latency with and without it.
- ROS 2 mode: ``--protocol both`` also starts each repeat's stack with ``--protocol ros2``
  (Twists, Odometry and the estimate on ``rmw_zenoh``'s keys, unsigned, the clocks bounded by
  ``up``), for the command latency and the estimator's real-time factor side by side.

Every figure is the median over the repeats; the page lists each repeat too.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import statistics
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx2
import numpy as np

from pcsa_link.io import load_scenario
from protocols.codec import DecodeError, decode
from protocols.envelope import EnvelopeError, split
from protocols.keys import robot_key, truth_key
from protocols.messages import GroundTruth, RobotStatus
from services.bench.page import write_outputs
from services.bench.stack import profile_args, running_up, wrk_load
from services.bench.transport import security_costs
from services.common.options import add_profile_option, simulated_profile

__all__ = ["LiveRepeat", "add_live_bench_parser", "run_bench_live"]

log = logging.getLogger("pcsa_link.bench")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


@dataclass
class LiveRepeat:
    commands: int
    transport_ms_p50: float
    transport_ms_p99: float
    applied_ms_p50: float
    applied_ms_p99: float
    estimator_rtf: float
    update_ms_p50: float
    update_ms_p99: float
    requests: int
    failed_requests: int
    achieved_rate: float
    pose_ms_p50: float
    pose_ms_p99: float
    # the pose under load: wrk -t1 -c8 for --wrk-seconds (NaN: not measured)
    load_requests_per_s: float = math.nan
    load_ms_p50: float = math.nan
    load_ms_p99: float = math.nan
    # time across the link: what the robot reported against the truth (NaN: not learnt)
    clock_shift_s: float = 0.0
    offset_error_ms: float = math.nan  # reported offset − the true one, at the end
    offset_uncertainty_ms: float = math.nan
    reported_delay_ms_p50: float = math.nan  # the robot's estimate of the uplink delay
    delay_error_ms: float = math.nan  # that − the true delay p50 (transport_ms_p50)


class _Truths:
    def __init__(self) -> None:
        self.first: dict[int, GroundTruth] = {}
        self.lock = threading.Lock()
        self.recording = False
        self.status: RobotStatus | None = None
        self.clock_error: float | None = None  # the robot's clock − the true time, last seen

    def on_status(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        try:
            envelope = split(payload)  # the robot signs it; the bench only reads it
            status = decode(payload if envelope is None else envelope.message, RobotStatus)
        except (DecodeError, EnvelopeError):
            return
        with self.lock:
            self.status = status

    def on(self, sample: Any) -> None:
        try:
            truth = decode(sample.payload.to_bytes(), GroundTruth)
        except DecodeError:
            return
        self.clock_error = truth.clock_error
        if truth.cmd_seq is None or not self.recording:
            return
        with self.lock:
            self.first.setdefault(truth.cmd_seq, truth)


def _http_load(url: str, rate: float, seconds: float) -> tuple[list[float], int, float]:
    latencies, failed = [], 0
    with httpx2.Client(timeout=2.0) as client:
        start = time.perf_counter()
        i = 0
        while True:
            due = start + i / rate
            now = time.perf_counter()
            if due - start >= seconds:
                break
            if due > now:
                time.sleep(due - now)  # pacing the load generator to its schedule
            sent = time.perf_counter()
            try:
                ok = client.get(url).status_code == 200
            except httpx2.HTTPError:
                ok = False
            if ok:
                latencies.append((time.perf_counter() - sent) * 1e3)
            else:
                failed += 1
            i += 1
        elapsed = time.perf_counter() - start
    return latencies, failed, i / elapsed


def _clock_figures(truths: _Truths, shift: float | None, true_delay: float) -> dict[str, float]:
    """What the robot's last status said of the operator's clock, against the truth
    (``shift``: the robot's clock shift; None: the clocks were trusted, nothing learnt)."""
    figures: dict[str, float] = {"clock_shift_s": shift or 0.0}
    status, error = truths.status, truths.clock_error
    if shift is None or status is None or error is None or status.clock_offset is None:
        return figures
    figures.update(
        offset_error_ms=(status.clock_offset - error) * 1e3,
        offset_uncertainty_ms=(status.clock_uncertainty or 0.0) * 1e3,
    )
    if status.uplink_delay_p50 is not None:
        reported = status.uplink_delay_p50 * 1e3
        figures.update(reported_delay_ms_p50=reported, delay_error_ms=reported - true_delay)
    return figures


def _up_options(
    args: argparse.Namespace, index: int, shift: float, learn: bool, ros2: bool
) -> list[str]:
    """``up``'s options for one repeat: the robot's clock shifted and learnt, trusted, or ROS
    2 mode's (bounded by up)."""
    clock = (["--robot-clock-shift", str(shift)] if learn and shift else []) + (
        ["--protocol", "ros2"] if ros2 else [] if learn else ["--clock-offset-bound", "0"]
    )
    return [
        *("--scenario", args.scenario, "--algorithm", args.algorithm),
        *("--particles", str(args.particles), "--time-scale", str(args.time_scale)),
        *("--seed", str(index), *clock, *profile_args(args.robot_profile)),
    ]


def _one_repeat(
    args: argparse.Namespace,
    index: int,
    secure: bool = True,
    learn: bool = True,
    ros2: bool = False,
) -> LiveRepeat:
    """One stack; ``learn``: the robot's clock shifted and its offset learnt, else the robot
    told the clocks agree (no shift); ``ros2``: in ROS 2 mode, whose clocks ``up`` bounds
    (0.1 s: nothing to learn from, no shift)."""
    import zenoh

    learn = learn and not ros2
    shift = args.robot_clock_shift if learn else 0.0
    with running_up(_up_options(args, index, shift, learn, ros2), secure) as stack:
        truths = _Truths()
        with zenoh.open(zenoh.Config.from_json5(stack.zenoh_config())) as session:
            subscriber: Any = session.declare_subscriber(truth_key("r1"), truths.on)
            statuses: Any = session.declare_subscriber(robot_key("r1", "status"), truths.on_status)
            time.sleep(args.warmup)  # the stack settles before measuring
            truths.recording = True
            latencies, failed, achieved = _http_load(
                f"{stack.base}/robots/r1/pose", args.rate, args.seconds
            )
            truths.recording = False
            subscriber.undeclare()
            statuses.undeclare()
            # the filter's figures before wrk loads the same process (it would slow them)
            stats = httpx2.get(f"{stack.base}/robots/r1/stats", timeout=5.0).json()
            load = (
                wrk_load(f"{stack.base}/robots/r1/pose", args.wrk_seconds)
                if args.wrk_seconds > 0
                else None
            )
    if stack.returncode not in (0, -signal.SIGTERM):
        raise RuntimeError(f"pcsa-link up failed:\n{stack.log[-3000:]}")
    firsts = list(truths.first.values())
    transport = [
        (t.cmd_received - t.cmd_stamp) * 1e3
        for t in firsts
        if t.cmd_received is not None and t.cmd_stamp is not None
    ]
    applied = [(t.wall_time - t.cmd_stamp) * 1e3 for t in firsts if t.cmd_stamp is not None]
    update = stats["update_latency_ms"]
    return LiveRepeat(
        **_clock_figures(truths, shift if learn else None, _pct(transport, 50)),
        commands=len(firsts),
        transport_ms_p50=_pct(transport, 50),
        transport_ms_p99=_pct(transport, 99),
        applied_ms_p50=_pct(applied, 50),
        applied_ms_p99=_pct(applied, 99),
        estimator_rtf=float(stats["real_time_factor"]),
        update_ms_p50=float(update["p50"]),
        update_ms_p99=float(update["p99"]),
        requests=len(latencies) + failed,
        failed_requests=failed,
        achieved_rate=achieved,
        pose_ms_p50=_pct(latencies, 50),
        pose_ms_p99=_pct(latencies, 99),
        **(
            {}
            if load is None
            else {
                "load_requests_per_s": load["requests_per_s"],
                "load_ms_p50": load.get("p50_ms", math.nan),
                "load_ms_p99": load.get("p99_ms", math.nan),
            }
        ),
    )


def add_live_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "live",
        help="the running stack: command latency, estimator real-time factor, pose API latency",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--repeats", type=int, default=3, help="stacks started, one after another")
    parser.add_argument("--seconds", type=float, default=20.0, help="measured time per repeat")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds before measuring")
    parser.add_argument("--rate", type=float, default=200.0, help="pose requests per second")
    parser.add_argument(
        "--wrk-seconds",
        type=float,
        default=10.0,
        help="then the pose under load for this long: Debian's wrk -t1 -c8 (apt-get install "
        "wrk; 0: not measured)",
    )
    parser.add_argument("--scenario", default="bailey-webmap")
    parser.add_argument("--algorithm", default="pcsa-fastslam2")
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--time-scale", dest="time_scale", type=float, default=1.0)
    add_profile_option(parser)
    parser.add_argument(
        "--robot-clock-shift",
        dest="robot_clock_shift",
        type=float,
        default=2.0,
        help="the robot's clock runs this many s ahead of the operator's (learnt, reported, "
        "compared with this truth)",
    )
    parser.add_argument(
        "--clock",
        choices=["learn", "trust", "both"],
        default="learn",
        help="learn the offset (the default), trust the clocks (no shift, the robot told "
        "they agree), or both side by side",
    )
    parser.add_argument(
        "--security",
        choices=["on", "off", "both"],
        default="on",
        help="signed commands and telemetry (the default), none, or both side by side (each "
        "repeat runs once with and once without, interleaved)",
    )
    parser.add_argument(
        "--hub-commands",
        dest="hub_commands",
        type=int,
        default=600,
        help="with --security both: commands per block through the hub alone, plain TCP "
        "against mutual TLS and access control, 3 blocks each (0: not measured)",
    )
    parser.add_argument(
        "--protocol",
        choices=["pcsa", "ros2", "both"],
        default="pcsa",
        help="our messages (the default), ROS 2's on rmw_zenoh's keys (unsigned, TLS and "
        "access control on, the clocks bounded by up), or both side by side",
    )
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_live)


def _print_repeat(
    r: LiveRepeat, index: int, secure: bool, learn: bool, protocol: str = "ours"
) -> None:
    print(
        f"repeat {index + 1} ({protocol}, security {'on' if secure else 'off'}, clocks "
        f"{'learnt' if learn else 'trusted'}): command accepted "
        f"p50 {r.transport_ms_p50:.2f} ms p99 {r.transport_ms_p99:.2f} ms, driven p50 "
        f"{r.applied_ms_p50:.2f} ms p99 {r.applied_ms_p99:.2f} ms ({r.commands} "
        f"commands); estimator RTF {r.estimator_rtf:.1f}×, update p50 "
        f"{r.update_ms_p50:.2f} ms p99 {r.update_ms_p99:.2f} ms; GET pose p50 "
        f"{r.pose_ms_p50:.2f} ms p99 {r.pose_ms_p99:.2f} ms at {r.achieved_rate:.0f} "
        f"req/s ({r.failed_requests} failed); under wrk {r.load_requests_per_s:.0f} req/s, "
        f"p50 {r.load_ms_p50:.2f} ms p99 {r.load_ms_p99:.2f} ms"
        + (
            f"; robot clock {r.clock_shift_s:+g} s: offset error {r.offset_error_ms:+.2f}"
            f" ms (± {r.offset_uncertainty_ms:.2f} ms stated), uplink delay reported "
            f"{r.reported_delay_ms_p50:.2f} ms, true {r.transport_ms_p50:.2f} ms"
            if learn
            else ""
        ),
        flush=True,
    )


def run_bench_live(args: argparse.Namespace) -> int:
    if args.repeats < 1 or args.seconds <= 0 or args.rate <= 0 or args.hub_commands < 0:
        raise ValueError(
            "--repeats ≥ 1, --seconds > 0, --rate > 0 and --hub-commands ≥ 0 are needed"
        )
    simulated_profile(args.robot_profile, [load_scenario(args.scenario)])
    repeats: list[LiveRepeat] = []
    insecure_repeats: list[LiveRepeat] = []
    trusted_repeats: list[LiveRepeat] = []
    ros2_repeats: list[LiveRepeat] = []
    modes = {"on": [True], "off": [False], "both": [True, False]}[args.security]
    clocks = {"learn": [True], "trust": [False], "both": [True, False]}[args.clock]
    runs = [(s, learn) for s in modes for learn in clocks if learn == clocks[0] or s == modes[0]]
    for index in range(args.repeats):
        if args.protocol != "pcsa":  # ROS 2 mode's run (first, or alone with ros2)
            log.info("repeat %d of %d in ROS 2 mode: starting the stack", index + 1, args.repeats)
            r = _one_repeat(args, index, modes[0], ros2=True)
            (ros2_repeats if args.protocol == "both" else repeats).append(r)
            _print_repeat(r, index, modes[0], False, "ROS 2")
            if args.protocol == "ros2":
                continue
        for secure, learn in runs:
            log.info(
                "repeat %d of %d, security %s, clocks %s: starting the stack",
                index + 1,
                args.repeats,
                "on" if secure else "off",
                "learnt" if learn else "trusted",
            )
            r = _one_repeat(args, index, secure, learn)
            if learn != clocks[0]:
                trusted_repeats.append(r)
            else:
                (repeats if secure == modes[0] else insecure_repeats).append(r)
            _print_repeat(r, index, secure, learn)
    median = {
        name: statistics.median(float(getattr(r, name)) for r in repeats)
        for name in asdict(repeats[0])
    }
    print("median over repeats: " + json.dumps({k: round(v, 3) for k, v in median.items()}))
    config = {
        k: getattr(args, k)
        for k in (
            "repeats",
            "seconds",
            "warmup",
            "rate",
            "scenario",
            "algorithm",
            "particles",
            "time_scale",
            "hub_commands",
            "wrk_seconds",
            "robot_clock_shift",
            "robot_profile",
        )
    }
    config["security"], config["clock"] = args.security, args.clock
    config["protocol"] = args.protocol
    data: dict[str, Any] = {
        "config": config,
        "repeats": [asdict(r) for r in repeats],
        "median": median,
    }
    extras = (("insecure", insecure_repeats), ("trusted", trusted_repeats), ("ros2", ros2_repeats))
    for name, extra in extras:
        if extra:
            data[f"{name}_repeats"] = [asdict(r) for r in extra]
            data[f"{name}_median"] = {
                field: statistics.median(float(getattr(r, field)) for r in extra)
                for field in asdict(extra[0])
            }
    if ros2_repeats:
        ros = data["ros2_median"]
        print("ROS 2 mode against ours (medians): " + ", ".join(
            f"{k} {ros[k]:.2f} / {median[k]:.2f} = {ros[k] / median[k]:.2f}×"
            for k in ("transport_ms_p50", "applied_ms_p50", "estimator_rtf")))  # fmt: skip
    data.update(security_costs(args.security, args.hub_commands))
    write_outputs(args, data, render="pcsa_link.present.service_pages:live_markdown")
    return 0
