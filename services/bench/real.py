"""``pcsa-link bench real DIR``: the estimators on a real robots' run (an MRCLAM run folder).

Each robot's recorded odometry and landmark observations go through each algorithm, driven by
their own stamps; the online estimate is scored against Vicon. The particle filters run once
per seed (``--seeds``: seeds 0…N−1) and are reported as the mean over seeds with the spread
(sample standard deviation); the Gaussian estimators draw nothing and run once. The robot
profile (``--robot-profile``, default ``mrclam``) gives the noise; each robot starts at its
first ground-truth pose, with the profile's start covariance.

Data: the MRCLAM runs (Leung, Halpern, Barfoot, Liu, IJRR 2011) from the dataset's page
(README, "Real robots' data"); ``tests/data/mrclam-excerpt`` is a 3-minute excerpt of run 6.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import time
import typing
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pcsa_link.algorithms import SLAM_ALGORITHMS, SLAMAlgorithm
from pcsa_link.bench.real import RealRobotData, blind_stretch, run_real
from pcsa_link.io import load_profile, write_json
from pcsa_link.io.mrclam import MrclamRun, load_mrclam
from pcsa_link.runs import group_scans
from pcsa_link.world.profile import RobotProfile
from services.bench.page import write_outputs
from services.common.options import add_profile_option, enum_list, int_list

__all__ = ["add_real_bench_parser", "run_bench_real"]

log = logging.getLogger("pcsa_link.bench")

DEFAULT_ALGORITHMS = "isam2,ekf-slam,fastslam2,pcsa-fastslam2,dead-reckoning"
FIGURES = ("position_rmse", "mean_error", "aligned_rmse", "landmark_rmse",
           "landmark_rmse_aligned", "smoothed_rmse", "real_time_factor", "rejected")  # fmt: skip


def robot_data(run: MrclamRun, robot: int) -> RealRobotData:
    data = run.robots[robot]
    scans = group_scans(data.measurements[:, 0], data.measurements[:, 1:], data.landmark_ids)
    return RealRobotData(data.odometry, scans, data.truth, run.landmarks)


def robot_profile(profile: RobotProfile, run: MrclamRun, robot: int) -> RobotProfile:
    """The profile with the robot's first ground-truth pose as its start."""
    return profile.model_copy(update={"start_pose": run.robots[robot].start_pose})


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One algorithm on one robot: the figures (the mean over seeds, with ``*_spread``)."""
    out: dict[str, Any] = {"seeds": [r["seed"] for r in rows] if len(rows) > 1 else None}
    for name in FIGURES:
        values = [r[name] for r in rows if r.get(name) is not None]
        if not values:
            continue
        out[name] = float(np.mean(values))
        if len(values) > 1:
            out[f"{name}_spread"] = float(np.std(values, ddof=1))
    out["landmarks"] = rows[0]["landmarks"]
    out["suspect_landmarks"] = rows[0]["suspect_landmarks"]
    return out


def run_sweep(args: argparse.Namespace, profile: RobotProfile, run: MrclamRun) -> int:
    """``--vary``: every combination of the values given, each profile through the
    algorithms on every robot (seed 0); the mean online RMSE over the robots, best first."""
    names = [name for name, _ in args.vary]
    rows = []
    grid = list(itertools.product(*(values for _, values in args.vary)))
    datas = {r: robot_data(run, r) for r in args.robots}
    for combination in tqdm(grid, desc="profiles", disable=args.no_progress):
        varied = profile.model_copy(update=dict(zip(names, combination, strict=True)))
        RobotProfile.model_validate(varied.model_dump())  # a bad value names its field
        rmse = {
            algorithm.value: [
                run_real(datas[r], robot_profile(varied, run, r), algorithm, 0,
                         args.particles, time.perf_counter)["position_rmse"]
                for r in args.robots
            ]
            for algorithm in args.algorithms
        }  # fmt: skip
        rows.append({"profile": dict(zip(names, combination, strict=True)), "rmse": rmse,
                     "mean_rmse": {a: float(np.mean(v)) for a, v in rmse.items()}})  # fmt: skip
    first = args.algorithms[0].value
    rows.sort(key=lambda row: row["mean_rmse"][first])
    print(f"{run.name}: mean online position RMSE over robots {list(args.robots)} (seed 0)")
    for row in rows:
        settings = ", ".join(f"{k} = {v:g}" for k, v in row["profile"].items())
        means = ", ".join(f"{a} {v:.3f}" for a, v in row["mean_rmse"].items())
        print(f"  {settings}: {means}")
    if args.json is not None:
        write_json(args.json, {"run": run.name, "robots": list(args.robots), "sweep": rows})
        log.info("wrote %s", args.json)
    return 0


def vary(text: str) -> tuple[str, tuple[float, ...]]:
    """``--vary turn_density=0.02,0.05``: a profile field and the values to try."""
    name, _, values = text.partition("=")
    numeric = [
        f
        for f, info in RobotProfile.model_fields.items()
        if info.annotation is float or float in typing.get_args(info.annotation)
    ]
    if name not in numeric or not values:
        fields = ", ".join(numeric)
        raise argparse.ArgumentTypeError(f"expected FIELD=V1,V2,… with FIELD one of {fields}")
    try:
        return name, tuple(float(v) for v in values.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: values must be numbers, got {values}") from None


def run_bench_real(args: argparse.Namespace) -> int:
    profile = load_profile(args.robot_profile)
    run = load_mrclam(args.directory, list(args.robots))
    if args.vary:
        return run_sweep(args, profile, run)
    jobs = []
    for robot in args.robots:
        for algorithm in args.algorithms:
            seeds = range(args.seeds) if SLAM_ALGORITHMS[algorithm].particles else range(1)
            jobs += [(robot, algorithm, seed) for seed in seeds]
    seconds = sum(run.robots[r].duration for r, _, _ in jobs)
    bar = tqdm(total=round(seconds), unit="s", desc="robot-seconds", disable=args.no_progress)
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    paths: dict[str, dict[str, dict[str, Any]]] = {}
    datas = {r: robot_data(run, r) for r in args.robots}
    for robot, algorithm, seed in jobs:
        done = [0.0]

        def progress(now: float, done: list[float] = done) -> None:
            if now - done[0] >= 1.0:
                bar.update(round(now - done[0]))
                done[0] += round(now - done[0])

        row = run_real(
            datas[robot],
            robot_profile(profile, run, robot),
            algorithm,
            seed,
            args.particles,
            time.perf_counter,
            progress,
            keep_path=seed == 0,
        )
        if "path" in row:  # for the figures, not the JSON
            paths.setdefault(str(robot), {})[algorithm.value] = row.pop("path")
        results.setdefault(str(robot), {}).setdefault(algorithm.value, []).append(row)
    bar.close()
    summary = {
        robot: {name: summarise(rows) for name, rows in by_algorithm.items()}
        for robot, by_algorithm in results.items()
    }
    print(format_table(summary, run))
    data = {
        "config": {
            "run": run.name,
            "robots": list(args.robots),
            "algorithms": [a.value for a in args.algorithms],
            "seeds": args.seeds,
            "particles": args.particles,
            "profile": profile.model_dump(mode="json"),
        },
        "dropped": {str(r): run.robots[r].dropped for r in args.robots},
        "robots": summary,
        "runs": results,
    }
    scan_times = {str(r): np.array([s[0] for s in datas[r].scans]) for r in args.robots}
    data["blind"] = {
        robot: {name: blind_stretch(scan_times[robot], path) for name, path in by.items()}
        for robot, by in paths.items()
    }
    figures = {
        "run": run.name,
        "paths": paths,
        "truth": {str(r): run.robots[r].truth for r in args.robots},
        "scan_times": scan_times,
        "landmarks": run.landmarks,
    }
    write_outputs(
        args,
        figures,
        render="pcsa_link.present.real_page:real_markdown",
        plot="pcsa_link.present.real_page:plot_real",
        json_data=data,  # the figures' own arrays stay out of the JSON
        page_data=data,
    )
    return 0


def _fmt(value: float | None, spread: float | None = None) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.3f}" + (f" ± {spread:.3f}" if spread is not None else "")


def format_table(summary: dict[str, dict[str, Any]], run: MrclamRun) -> str:
    lines = [
        f"{run.name}: online position RMSE, aligned RMSE, landmark RMSE raw / aligned (m), RTF",
        f"{'robot':>5}  {'algorithm':<22} {'RMSE':>15} {'aligned':>8} {'lm raw':>7} "
        f"{'lm al.':>7} {'RTF':>7} {'rejected':>8}  suspect",
    ]
    for robot, by_algorithm in summary.items():
        for name, s in by_algorithm.items():
            suspects = ",".join(str(x["landmark_id"]) for x in s["suspect_landmarks"]) or "—"
            lines.append(
                f"{robot:>5}  {name:<22} "
                f"{_fmt(s['position_rmse'], s.get('position_rmse_spread')):>15} "
                f"{_fmt(s['aligned_rmse']):>8} {_fmt(s.get('landmark_rmse')):>7} "
                f"{_fmt(s.get('landmark_rmse_aligned')):>7} {s['real_time_factor']:>6.0f}× "
                f"{s['rejected']:>8.0f}  {suspects}"
            )
    return "\n".join(lines)


def add_real_bench_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = kinds.add_parser(
        "real",
        help="the estimators on a real robots' run (MRCLAM), scored against Vicon",
        description=(__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("directory", type=Path, metavar="DIR", help="an MRCLAM run folder")
    parser.add_argument("--robots", type=int_list, default=(1, 2, 3, 4, 5), metavar="IDS")
    parser.add_argument(
        "--algorithms",
        type=enum_list(SLAMAlgorithm),
        default=enum_list(SLAMAlgorithm)(DEFAULT_ALGORITHMS),
        metavar="NAMES",
    )
    parser.add_argument("--seeds", type=int, default=5, help="seeds per particle filter")
    parser.add_argument("--particles", type=int, default=100)
    add_profile_option(parser, default="mrclam")
    parser.add_argument(
        "--vary",
        type=vary,
        action="append",
        metavar="FIELD=V1,V2",
        help="tune: run every combination of these profile values (repeatable) and rank them "
        "by the first algorithm's mean RMSE; tune on one run, report on another",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="write all results as JSON")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures into DIR")
    parser.add_argument("--report", type=Path, metavar="FILE", help="write a Markdown results page")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run_bench_real)
