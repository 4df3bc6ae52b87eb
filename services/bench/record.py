"""``pcsa-link bench record``: recorder throughput and replay speed.

The message stream is a live run's, built in-process: the robot simulator (``RobotNode``)
driven by the autopilot on the scenario, the estimator's core filtering its telemetry and
publishing estimates, every message on every key the recorder sees in the stack (commands and
telemetry on both sides of the link, truth, status, estimates). Then:

- recorder throughput: the recorder's whole write path (decode and validate each message,
  derive the Foxglove channels, chunk, compress, write) over the stream, as fast as it goes:
  messages per second and megabytes of payload per second, the median of ``--repeats``;
- replay speed: ``pcsa-link replay``'s path over the resulting file, as a multiple of the
  recording's simulated duration, the median of ``--repeats``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from pcsa_link.io import load_scenario
from protocols.codec import encode
from protocols.keys import robot_key
from protocols.messages import MotionCommand
from services.bench.page import write_outputs
from services.common.options import add_profile_option, simulated_profile
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.recording.recorder import RecordingSink
from services.recording.replay import replay_recording
from services.recording.settings import RecorderSettings
from services.robot.node import RobotNode
from services.robot.settings import RobotSettings
from services.teleop.main import Autopilot

__all__ = ["add_record_bench_parser", "message_stream", "run_bench_record"]

log = logging.getLogger("pcsa_link.bench")


def message_stream(
    scenario: str,
    seconds: float,
    algorithm: str,
    particles: int,
    robot_profile: str | None = None,
) -> tuple[list[tuple[str, bytes]], float]:
    """(key, payload) of a simulated live run, in the order a recorder would receive them,
    and its simulated duration (the estimates from ``robot_profile``'s models, if given)."""
    node = RobotNode(RobotSettings(scenario=scenario, insecure=True), session_id=1)
    pilot = Autopilot(node.scenario)
    stream: list[tuple[str, bytes]] = []
    core = EstimatorCore(
        EstimatorSettings(
            scenario=scenario,
            algorithm=algorithm,
            particles=particles,
            insecure=True,
            robot_profile=robot_profile,
        ),
        clock=lambda: node.robot.time,  # estimates published at 20 Hz of the run's time
        publish=lambda key, payload: stream.append((key, payload)),
    )
    steps = int(seconds / node.scenario.control_period)
    now = 1.8e9
    for k in range(steps):
        pose = node.robot.pose
        pilot.set_pose(float(pose[0]), float(pose[1]), float(pose[2]))
        drive = pilot.command(0.0, node.scenario.control_period)
        assert drive is not None
        command = encode(
            MotionCommand(
                robot_id="r1", session=1, seq=k, stamp=now, speed=drive.speed, steer=drive.steer
            )
        )
        # what a recorder on the ground network records, the link perfect (one key on both)
        stream.append((robot_key("r1", "cmd"), command))
        node.on_command(command, now)
        for key, payload in node.step(now):
            stream.append((key, payload))
            if "/robot/" in key:
                core.process(key, payload)
        if k % 8 == 0:
            stream.append((robot_key("r1", "status"), node.status(now)))
        now += node.period
    return stream, steps * node.scenario.control_period


def _record(stream: list[tuple[str, bytes]], directory: Path) -> tuple[float, Path]:
    sink = RecordingSink(RecorderSettings(output=directory, name="bench"), {})
    start = time.perf_counter()
    for i, (key, payload) in enumerate(stream):
        sink.write(key, payload, 1_800_000_000_000_000_000 + i * 1_000_000)
        if i % 2000 == 1999:
            sink.flush()  # the live recorder flushes once a second (~2000 messages here)
    sink.close()
    return time.perf_counter() - start, sink.files[0]


def add_record_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "record",
        help="recorder throughput (messages and MB per second) and replay speed",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--scenario", default="bailey-webmap")
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated run length")
    parser.add_argument("--algorithm", default="pcsa-fastslam2")
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    add_profile_option(parser)
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--report", type=Path, metavar="FILE")
    parser.set_defaults(handler=run_bench_record)


def run_bench_record(args: argparse.Namespace) -> int:
    if args.repeats < 1 or args.seconds <= 0:
        raise ValueError("--repeats ≥ 1 and --seconds > 0 are needed")
    simulated_profile(args.robot_profile, [load_scenario(args.scenario)])
    log.info("building a %g s run's message stream", args.seconds)
    stream, duration = message_stream(
        args.scenario, args.seconds, args.algorithm, args.particles, args.robot_profile
    )
    payload_mb = sum(len(p) for _, p in stream) / 1e6
    record_seconds, replay_seconds = [], []
    file_mb = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            directory = Path(tmp) / str(repeat)
            seconds, path = _record(stream, directory)
            record_seconds.append(seconds)
            file_mb = path.stat().st_size / 1e6
            print(
                f"record {repeat + 1}: {len(stream)} messages ({payload_mb:.2f} MB) in "
                f"{seconds:.3f} s: {len(stream) / seconds:,.0f} msg/s, "
                f"{payload_mb / seconds:.2f} MB/s; file {file_mb:.2f} MB",
                flush=True,
            )
        settings = EstimatorSettings(
            scenario=args.scenario, algorithm=args.algorithm, particles=args.particles,
            publish_estimates=False, insecure=True, robot_profile=args.robot_profile,
        )  # fmt: skip
        for repeat in range(args.repeats):
            result = replay_recording(path, settings)
            replay_seconds.append(result.seconds)
            print(
                f"replay {repeat + 1}: {duration:.1f} simulated s in {result.seconds:.2f} s: "
                f"{duration / result.seconds:.1f}× real time",
                flush=True,
            )
    record_median = statistics.median(record_seconds)
    replay_median = statistics.median(replay_seconds)
    data: dict[str, Any] = {
        "config": {
            k: getattr(args, k)
            for k in ("scenario", "seconds", "algorithm", "particles", "repeats", "robot_profile")
        },
        "messages": len(stream),
        "payload_mb": payload_mb,
        "file_mb": file_mb,
        "simulated_seconds": duration,
        "record_seconds": record_seconds,
        "replay_seconds": replay_seconds,
        "record_messages_per_second": len(stream) / record_median,
        "record_mb_per_second": payload_mb / record_median,
        "replay_real_time_factor": duration / replay_median,
        "live_message_rate": len(stream) / duration,
    }
    print(
        f"median: recorder {data['record_messages_per_second']:,.0f} msg/s "
        f"({data['record_mb_per_second']:.2f} MB/s; the live stack produces "
        f"{data['live_message_rate']:.0f} msg/s at 1×), replay "
        f"{data['replay_real_time_factor']:.1f}× real time"
    )
    write_outputs(args, data, render="pcsa_link.present.service_pages:record_markdown")
    return 0
