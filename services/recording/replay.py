"""``pcsa-link replay``, ``recover`` and ``export``: working with recordings offline.

``replay FILE.mcap`` feeds the telemetry recorded on the ground network (``pcsa/*/robot/odom``
and ``…/scan``, ``pcsa/*/ground/…`` in files recorded before the two networks; in the order
the recorder received them) into the estimator's own code
(``services.estimator.EstimatorCore``) as fast as it can, and prints the accuracy against the
recorded ground truth. The algorithm, particle count and seed default to the live estimator's
(from the recording's metadata) and can be changed, so one recording compares algorithms. With
the live settings every estimate the live estimator published is reproduced exactly; the
command checks and says so. ``--realtime`` publishes the recording back onto Zenoh instead,
at its original pace. A ROS 2 bag (``record --protocol ros2``) replays through the estimator's
ROS 2 face instead (``services.recording.rosbag``).
"""

from __future__ import annotations

import argparse
import fnmatch
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pcsa_link.io import (
    read_recording,
    recording_metadata,
    recording_summary,
    recover_recording,
    write_csv,
    write_json,
    write_tum,
)
from protocols.codec import DecodeError, decode
from protocols.keys import parse_robot_key, robot_id_of
from protocols.messages import (
    GroundTruth,
    LandmarkScan,
    MotionCommand,
    Odometry,
    PoseEstimate,
    RobotStatus,
)
from services.common.settings import zenoh_client_config
from services.common.shell import Publishers, stop_event
from services.estimator.core import EstimatorCore
from services.estimator.settings import EstimatorSettings
from services.recording.outcome import (
    ReplayResult,
    RobotReplay,
    feed,
    result_of,
    stamp_key,
    unbatched,
)
from services.recording.rosbag import bag_metadata, is_rosbag, replay_rosbag

__all__ = ["ReplayResult", "add_recording_parsers", "export_recording", "replay_recording"]

log = logging.getLogger("pcsa_link.replay")


def live_settings(path: Path) -> dict[str, str]:
    """The estimator settings the recording's metadata holds (empty if it holds none)."""
    metadata = bag_metadata(path) if is_rosbag(path) else recording_metadata(path)
    return metadata.get("estimator", {})


def ground_side(path: Path) -> str:
    """The key chunk of the ground network's copy of each robot key in the recording:
    ``robot`` (one key on both networks), or ``ground`` in a file recorded before the two
    networks (issue 24), which also holds the robot side's copy under ``robot``."""
    topics = recording_summary(path)["topics"]
    return "ground" if any(t.split("/")[2:3] == ["ground"] for t in topics) else "robot"


def _on_ground(topic: str, side: str) -> bool:
    return topic.split("/")[2:3] == [side]


def replay_recording(
    path: Path,
    settings: EstimatorSettings,
    *,
    clock: Callable[[], float] = time.perf_counter,
    progress: bool = False,
) -> ReplayResult:
    """Our recording's telemetry (or a ROS 2 bag's: ``replay_rosbag``) through the
    estimator's core, as fast as it goes."""
    if is_rosbag(path):
        return replay_rosbag(path, settings, clock=clock, progress=progress)
    total = recording_summary(path)["messages"]
    side = ground_side(path)
    log_time = [0]
    core = EstimatorCore(settings, clock=clock, wall=lambda: log_time[0] / 1e9)
    robots: dict[str, RobotReplay] = {}
    messages = 0
    start = clock()
    recorded = tqdm(read_recording(path), total=total, disable=not progress, unit="msg")
    for message in unbatched(recorded):
        robot_id = robot_id_of(message.topic)
        if robot_id is None:
            continue
        replay = robots.get(robot_id)
        if replay is None:
            replay = robots[robot_id] = RobotReplay(robot_id)
        parsed = parse_robot_key(message.topic)
        if parsed is not None and parsed[1] in ("odom", "scan") and _on_ground(message.topic, side):
            log_time[0] = message.log_time
            feed(core, replay, message.topic, message.data, odometry=parsed[1] == "odom")
            messages += 1
        elif message.topic.endswith("/truth/pose"):
            try:
                truth = decode(message.data, GroundTruth)
            except DecodeError:
                continue
            replay.truth[stamp_key(truth.stamp)] = (truth.x, truth.y, truth.heading)
        elif message.topic.endswith("/estimate/pose"):
            try:
                live = decode(message.data, PoseEstimate)
            except DecodeError:
                continue
            replay.live.append((live.stamp, live.x, live.y, live.heading))
    return result_of(core, settings, robots, clock() - start, messages)


def publish_realtime(path: Path, connect: list[str], patterns: list[str], speed: float) -> int:
    """Publish the recording's messages onto Zenoh at their recorded pace."""
    import zenoh

    stop = stop_event()
    sent = 0
    with zenoh.open(zenoh.Config.from_json5(zenoh_client_config("client", connect))) as session:
        publishers = Publishers(session)
        start_wall = time.monotonic()
        first: int | None = None
        for message in read_recording(path):
            if "/foxglove/" in message.topic:
                continue
            if patterns and not any(fnmatch.fnmatch(message.topic, p) for p in patterns):
                continue
            if first is None:
                first = message.log_time
            due = start_wall + (message.log_time - first) / 1e9 / speed
            if stop.wait(max(0.0, due - time.monotonic())):
                break
            publishers.put(message.topic, message.data)
            sent += 1
    log.info("published %d messages", sent)
    return sent


def export_recording(path: Path, out: Path) -> dict[str, int]:
    """TUM trajectories (truth and live estimate, per robot) and CSV tables of every type."""
    rows: dict[str, list[list[Any]]] = {}
    headers = {
        "truth": ["log_time", "stamp", "x", "y", "heading", "speed", "steer", "cmd_seq"],
        "estimate": ["log_time", "stamp", "x", "y", "heading", "var_x", "var_y", "var_heading",
                     "effective_sample_size"],
        "odom": ["log_time", "seq", "stamp", "speed", "steer", "dt"],
        "scan": ["log_time", "seq", "stamp", "landmark_id", "range", "bearing"],
        "status": ["log_time", "stamp", "state", "commands_applied", "dropped_duplicate",
                   "dropped_out_of_order", "dropped_stale", "link_quality"],
        "commands": ["log_time", "seq", "stamp", "speed", "steer", "estop", "rearm"],
    }  # fmt: skip
    side = ground_side(path)
    for message in unbatched(read_recording(path)):
        robot_id = robot_id_of(message.topic) or "unknown"
        if parse_robot_key(message.topic) is not None and not _on_ground(message.topic, side):
            continue  # an older file's robot-side copy
        topic, t = message.topic, message.log_time
        row: list[Any]
        try:
            if topic.endswith("/truth/pose"):
                m = decode(message.data, GroundTruth)
                row = [t, m.stamp, m.x, m.y, m.heading, m.speed, m.steer, m.cmd_seq]
                rows.setdefault(f"truth_{robot_id}", []).append(row)
            elif topic.endswith("/estimate/pose"):
                e = decode(message.data, PoseEstimate)
                c = e.covariance
                row = [t, e.stamp, e.x, e.y, e.heading, c[0][0], c[1][1], c[2][2],
                       e.effective_sample_size]  # fmt: skip
                rows.setdefault(f"estimate_{robot_id}", []).append(row)
            elif topic.endswith("/odom"):
                o = decode(message.data, Odometry)
                row = [t, o.seq, o.stamp, o.speed, o.steer, o.dt]
                rows.setdefault(f"odom_{robot_id}", []).append(row)
            elif topic.endswith("/scan"):
                s = decode(message.data, LandmarkScan)
                for ob in s.observations:
                    row = [t, s.seq, s.stamp, ob.landmark_id, ob.range, ob.bearing]
                    rows.setdefault(f"scan_{robot_id}", []).append(row)
            elif topic.endswith("/status") and parse_robot_key(topic) is not None:
                st = decode(message.data, RobotStatus)
                row = [t, st.stamp, str(st.state), st.commands_applied, st.dropped_duplicate,
                       st.dropped_out_of_order, st.dropped_stale, st.link_quality]  # fmt: skip
                rows.setdefault(f"status_{robot_id}", []).append(row)
            elif topic.endswith("/cmd"):
                cmd = decode(message.data, MotionCommand)
                row = [t, cmd.seq, cmd.stamp, cmd.speed, cmd.steer, cmd.estop, cmd.rearm]
                rows.setdefault(f"commands_{robot_id}", []).append(row)
        except DecodeError:
            continue
    written = {}
    for name, table in sorted(rows.items()):
        kind = name.split("_", 1)[0]
        written[f"{name}.csv"] = write_csv(out / f"{name}.csv", headers[kind], table)
        if kind in ("truth", "estimate"):
            data = np.array([[r[1], r[2], r[3], r[4]] for r in table])
            write_tum(out / f"{name}.tum", data[:, 0], data[:, 1:4])
            written[f"{name}.tum"] = len(table)
    return written


# -- command line -----------------------------------------------------------------------


def _run_replay(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if args.realtime and is_rosbag(path):
        raise ValueError(
            f"{path} is a ROS 2 bag: play it onto a ROS 2 network with `ros2 bag play`; "
            "--realtime publishes our recordings"
        )
    if args.realtime:
        publish_realtime(path, args.connect or ["tcp/127.0.0.1:7447"], args.only or [],
                         args.speed)  # fmt: skip
        return 0
    recorded = live_settings(path)
    fields = EstimatorSettings.IDENTITY_FIELDS
    chosen: dict[str, Any] = {k: recorded[k] for k in fields if k in recorded}
    for name in fields:
        if getattr(args, name) is not None:
            chosen[name] = getattr(args, name)
    profile = args.robot_profile or recorded.get("robot_profile")  # an import carries its own
    if profile:
        chosen["robot_profile"] = profile
    if not recorded:
        log.warning("%s holds no estimator settings; using the defaults and your options", path)
    # offline, from our own recording: the telemetry is read, not verified (its signatures
    # were checked live)
    settings = EstimatorSettings(**chosen, publish_estimates=False, insecure=True)
    result = replay_recording(path, settings, progress=not args.no_progress)
    summary = result.summary()
    same = all(str(recorded.get(k)) == str(v) for k, v in result.settings.items()) and bool(
        recorded
    )
    print(
        f"replayed {result.messages} telemetry messages of {path} with {settings.algorithm}, "
        f"{settings.particles} particles, seed {settings.seed} in {result.seconds:.2f} s "
        f"({result.real_time_factor:.1f}× real time)"
    )
    for robot_id, r in summary["robots"].items():
        if r["mean_error"] is not None:
            print(
                f"  {robot_id}: position error against the recorded truth over "
                f"{r['compared_with_truth']} steps: mean {r['mean_error']:.3f} m, RMSE "
                f"{r['rmse']:.3f} m, max {r['max_error']:.3f} m, final {r['final_error']:.3f} m"
            )
        if r.get("rejected_observations"):
            suspects = ", ".join(
                f"{x['landmark_id']} ({x['rejected']} of {x['tested']})"
                for x in r["suspect_landmarks"]
            )
            print(
                f"  {robot_id}: the known-landmark gate refused {r['rejected_observations']} "
                f"observations; suspect landmarks: {suspects or 'none'}"
            )
        if r["live_estimates"]:
            verdict = (
                "the live run's settings"
                if same
                else "settings that differ from the live run's, so differences are expected"
            )
            print(
                f"  {robot_id}: {r['live_reproduced']} of {r['live_estimates']} live estimates "
                f"reproduced exactly ({verdict})"
            )
    if args.json:
        write_json(Path(args.json), summary)
    if args.tum:
        for robot_id, replay in result.robots.items():
            if replay.estimates:
                data = np.array(replay.estimates)
                write_tum(Path(args.tum) / f"replay_{robot_id}.tum", data[:, 0], data[:, 1:4])
    return 0


def _run_recover(args: argparse.Namespace) -> int:
    report = recover_recording(Path(args.broken), Path(args.fixed))
    state = "was complete" if report.complete else f"ended early ({report.error})"
    print(f"{args.broken} {state}; kept {report.kept} messages in {args.fixed}")
    for topic, count in report.topics.items():
        print(f"  {topic}: {count}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    if is_rosbag(Path(args.file)):
        raise ValueError(f"{args.file} is a ROS 2 bag: export reads our recordings (rosbags "
                         "and ros2 bag read bags)")  # fmt: skip
    written = export_recording(Path(args.file), Path(args.out))
    for name, count in written.items():
        print(f"{Path(args.out) / name}: {count} rows")
    if not written:
        print("nothing to export: the recording holds no pcsa-link messages")
    return 0


def add_recording_parsers(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    replay = subparsers.add_parser(
        "replay",
        help="feed a recording's telemetry into a filter offline and score it, or republish it",
        description=(__doc__ or "").split("\n\n", 1)[1],
    )
    replay.add_argument(
        "file", metavar="FILE.mcap", help="our recording, or a ROS 2 bag (its directory or .mcap)"
    )
    replay.add_argument("--algorithm", help="default: the live estimator's")
    replay.add_argument("--particles", type=int, help="default: the live estimator's")
    replay.add_argument("--seed", type=int, help="default: the live estimator's")
    replay.add_argument("--scenario", help="default: the live estimator's")
    replay.add_argument("--association", choices=["known", "unknown"])
    replay.add_argument(
        "--robot-profile",
        dest="robot_profile",
        help="a real robot's profile (default: the one the recording carries, if any)",
    )
    replay.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    replay.add_argument("--tum", metavar="DIR", help="write the replayed trajectory (TUM)")
    replay.add_argument("--no-progress", action="store_true")
    replay.add_argument(
        "--realtime", action="store_true", help="publish onto Zenoh at the original pace"
    )
    replay.add_argument("--speed", type=float, default=1.0, help="with --realtime: pace factor")
    replay.add_argument(
        "--only", action="append", metavar="PATTERN", help="with --realtime: topics to publish"
    )
    replay.add_argument("--connect", action="append", metavar="ENDPOINT")
    replay.set_defaults(handler=_run_replay)
    recover = subparsers.add_parser(
        "recover",
        help="rebuild a complete, indexed MCAP file from a truncated one",
        description="Reads every complete record of BROKEN (a recorder killed mid-write "
        "leaves its last chunk incomplete and no index) and writes them to FIXED.",
    )
    recover.add_argument("broken", metavar="BROKEN.mcap")
    recover.add_argument("fixed", metavar="FIXED.mcap")
    recover.set_defaults(handler=_run_recover)
    export = subparsers.add_parser(
        "export",
        help="TUM trajectories and CSV tables from a recording",
        description="Writes truth_<id>.tum and estimate_<id>.tum (for evo_ape tum …) and a CSV "
        "table per message type and robot into --out.",
    )
    export.add_argument("file", metavar="FILE.mcap")
    export.add_argument("--out", default="export", help="output directory")
    export.set_defaults(handler=_run_export)
