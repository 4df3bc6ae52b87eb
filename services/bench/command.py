"""``pcsa-link bench pf|slam|scale|nees``: the shells around the library's harnesses
(``bench link`` lives in ``services/bench/link.py``).

The shell owns the clock (``time.perf_counter``), the memory probe (tracemalloc), the worker
processes, the progress bar, stdout and the files; the library only computes.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import logging
import os
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pcsa_link.algorithms import SLAM_ALGORITHMS, SLAMAlgorithm
from pcsa_link.bench.consistency import pose_anees
from pcsa_link.bench.pf import PFBenchConfig, run_pf_benchmark
from pcsa_link.bench.scale import ScaleConfig, run_scale_benchmark
from pcsa_link.bench.slam import (
    SeedResult,
    SLAMBenchConfig,
    run_slam_seed,
    summarise,
)
from pcsa_link.io import builtin_scenarios, load_scenario, write_tum
from pcsa_link.present.tables import (
    format_nees_line,
    format_pf_tables,
    format_scale_tables,
    format_slam_tables,
)
from pcsa_link.validation import parse_enum
from services.bench.chaos import add_chaos_bench_parser
from services.bench.fleet import add_fleet_bench_parser
from services.bench.link import add_link_bench_parser
from services.bench.live import add_live_bench_parser
from services.bench.page import write_outputs
from services.bench.real import add_real_bench_parser
from services.bench.record import add_record_bench_parser
from services.bench.view import add_view_bench_parser
from services.common.options import (
    add_config_options,
    add_profile_option,
    config_from_args,
    int_list,
    name_list,
    simulated_profile,
)

__all__ = [
    "add_bench_parser",
    "run_bench_nees",
    "run_bench_pf",
    "run_bench_scale",
    "run_bench_slam",
]

log = logging.getLogger("pcsa_link.bench")


def add_bench_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    bench = subparsers.add_parser(
        "bench",
        help="run the paper's experiments (pf: §5.1, slam: §5.2) and the filters' speed "
        "(scale) and consistency (nees) benchmarks",
        description="Benchmarks that rerun the paper's experiments honestly: many seeds, "
        "confidence intervals, paired tests on common random numbers.",
    )
    kinds = bench.add_subparsers(
        dest="bench_kind",
        required=True,
        metavar="{pf,slam,scale,nees,link,live,record,chaos,view,fleet,real}",
    )
    pf = kinds.add_parser(
        "pf",
        help="PF, GFA-PF, PCSA-PF and resample-move on the univariate growth model (§5.1)",
        description="Tables 1–3 and Figures 2 and 5 of the paper's §5.1: RMSE against N with "
        "95% CIs and paired tests against PF, median time per run, effective particle number "
        "over time and particle spread.",
    )
    add_config_options(pf, PFBenchConfig)
    pf.add_argument("--json", type=Path, metavar="FILE", help="write all results as JSON")
    pf.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures into DIR")
    pf.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="write a Markdown results page (needs --plot for its figures)",
    )
    pf.add_argument("--no-progress", action="store_true", help="no progress bar")
    pf.set_defaults(handler=run_bench_pf)
    _add_slam_parser(kinds)
    _add_scale_parser(kinds)
    _add_nees_parser(kinds)

    add_link_bench_parser(kinds)
    add_live_bench_parser(kinds)
    add_record_bench_parser(kinds)
    add_chaos_bench_parser(kinds)
    add_view_bench_parser(kinds)
    add_fleet_bench_parser(kinds)
    add_real_bench_parser(kinds)


def run_bench_pf(args: argparse.Namespace) -> int:
    config = config_from_args(PFBenchConfig, args)
    total = sum(config.runs_for(n) for _, n in config.cells())
    log.info("bench pf: %d filter runs (%s model, seed %d)", total, config.form.value, config.seed)
    with tqdm(total=total, unit="run", disable=args.no_progress or None, file=sys.stderr) as bar:

        def progress(done: int, _total: int) -> None:
            bar.update(done - bar.n)

        result = run_pf_benchmark(config, clock=time.perf_counter, progress=progress)

    print(format_pf_tables(result))
    write_outputs(
        args,
        result,
        json_data=result.to_dict(),
        plot="pcsa_link.present.figures:plot_pf_benchmark",
        render="pcsa_link.present.pf_page:pf_results_markdown",
    )
    return 0


def _add_slam_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    slam = kinds.add_parser(
        "slam",
        help="FastSLAM 1.0/2.0, GFA, PCSA and resample-move on the paper's scenario (§5.2)",
        description="Tables 5 and 6 and Figures 7-10 of the paper's §5.2 over many seeds: mean "
        "position error (eq. 19) and its variance, RMSE x and y, landmark RMSE, 95% CIs, paired "
        "tests against FastSLAM 2.0 on common random numbers; accuracy against particle count "
        "and time per step; TUM trajectories for evo. Built-in scenarios: "
        + ", ".join(builtin_scenarios())
        + ".",
    )
    add_config_options(slam, SLAMBenchConfig)
    slam.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="processes running seeds in parallel (1 for undisturbed timings; default: "
        "%(default)s)",
    )
    slam.add_argument("--json", type=Path, metavar="FILE", help="write all results as JSON")
    slam.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures into DIR")
    slam.add_argument(
        "--tum",
        type=Path,
        metavar="DIR",
        help="write seed 0's true and estimated trajectories (TUM) into DIR",
    )
    slam.add_argument("--report", type=Path, metavar="FILE", help="write a Markdown results page")
    slam.add_argument("--no-progress", action="store_true", help="no progress bar")
    slam.set_defaults(handler=run_bench_slam)


def run_bench_slam(args: argparse.Namespace) -> int:
    config = config_from_args(SLAMBenchConfig, args)
    if args.workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {args.workers}")
    scenarios = {}
    for name in config.scenarios:
        scenario = load_scenario(name)
        if config.observe_every:  # the same course, scanned every observe_every-th step
            scenario = scenario.model_copy(update={"observe_every": config.observe_every})
        scenarios[scenario.name] = scenario
    config = dataclasses.replace(config, scenarios=tuple(scenarios))  # names as loaded
    profile = simulated_profile(config.robot_profile, scenarios.values())
    tasks = [(scenarios[s], r) for s, r in config.tasks()]
    log.info(
        "bench slam: %d simulated runs on %s, %d worker(s)",
        len(tasks),
        ", ".join(scenarios),
        args.workers,
    )
    seeds: list[SeedResult] = []
    with tqdm(
        total=len(tasks), unit="run", disable=args.no_progress or None, file=sys.stderr
    ) as bar:
        if args.workers == 1:
            for scenario, r in tasks:
                seeds.append(run_slam_seed(config, scenario, r, time.perf_counter, profile))
                bar.update(1)
                _log_done(seeds[-1], len(seeds), len(tasks))
        else:
            with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
                futures = [
                    pool.submit(run_slam_seed, config, scenario, r, time.perf_counter, profile)
                    for scenario, r in tasks
                ]
                for future in concurrent.futures.as_completed(futures):
                    seeds.append(future.result())
                    bar.update(1)
                    _log_done(seeds[-1], len(seeds), len(tasks))
    result = summarise(config, scenarios, seeds)
    print(format_slam_tables(result))
    if args.tum:
        for name in config.scenarios:
            seed0 = result.seed_zero(name)
            assert seed0.truth is not None
            times = seed0.dt * np.arange(seed0.truth.shape[0])
            write_tum(args.tum / f"{name}_truth.tum", times[1:], seed0.truth[1:])
            for algorithm, trace in seed0.traces.items():
                write_tum(args.tum / f"{name}_{algorithm.value}.tum", times[1:], trace.estimates)
        log.info("wrote TUM trajectories into %s", args.tum)
    write_outputs(
        args,
        result,
        json_data=result.to_dict(),
        plot="pcsa_link.present.figures:plot_slam_benchmark",
        render="pcsa_link.present.slam_page:slam_results_markdown",
    )
    return 0


def _log_done(seed: SeedResult, done: int, total: int) -> None:
    log.info("%d/%d: %s seed %d done", done, total, seed.scenario, seed.seed_index)


def _add_scale_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    scale = kinds.add_parser(
        "scale",
        help="real-time factor of each SLAM filter, cost growth with N and M, peak memory",
        description="Speed and scale of the SLAM filters on one core: the real-time factor "
        "(simulated seconds per wall second) of each filter over the whole course (median of "
        "--repeats runs), and time per update, time per prediction and peak memory "
        "(tracemalloc) as the particle count N and the number of landmarks M grow (a "
        "generated map). Run it on an otherwise idle machine.",
    )
    scale.add_argument(
        "--scenario", default="bailey-webmap", help="scenario name or file (default: %(default)s)"
    )
    add_config_options(scale, ScaleConfig)
    scale.add_argument("--json", type=Path, metavar="FILE", help="write all results as JSON")
    scale.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures into DIR")
    scale.add_argument("--report", type=Path, metavar="FILE", help="write a Markdown page")
    scale.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_profile_option(scale)
    scale.set_defaults(handler=run_bench_scale)


def _peak_bytes(work: Callable[[], object]) -> int:
    """Peak traced allocation (numpy arrays included) while ``work`` runs."""
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        work()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def run_bench_scale(args: argparse.Namespace) -> int:
    config = config_from_args(ScaleConfig, args)
    scenario = load_scenario(args.scenario)
    profile = simulated_profile(args.robot_profile, [scenario])
    steps = len(config.algorithms) + len(config.sweep_algorithms) * (
        len(config.n_sweep) + len(config.m_sweep)
    )
    with tqdm(total=steps, disable=args.no_progress or None, file=sys.stderr) as bar:

        def progress(label: str) -> None:
            bar.set_postfix_str(label)
            bar.update(1)

        result = run_scale_benchmark(
            config, scenario, time.perf_counter, _peak_bytes, progress, profile
        )
    print(format_scale_tables(result))
    write_outputs(
        args,
        result,
        json_data=result.to_dict(),
        plot="pcsa_link.present.figures:plot_scale_benchmark",
        render="pcsa_link.present.pages:scale_results_markdown",
    )
    return 0


def _add_nees_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    nees = kinds.add_parser(
        "nees",
        help="filter consistency: the pose ANEES over seeds against its chi-square interval",
        description="The average normalised estimation error squared of the pose after each "
        "scan, over --seeds runs, against the two-sided chi-square interval a consistent "
        "filter stays in.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    nees.add_argument("--scenario", default="bailey-webmap")
    nees.add_argument(
        "--algorithm",
        type=_slam_algorithms,
        default=(SLAMAlgorithm.FASTSLAM2,),
        help="one or more, comma-separated: " + ", ".join(a.value for a in SLAMAlgorithm),
    )
    nees.add_argument(
        "--particles",
        type=int_list,
        default=(100, 1000),
        help="particle counts, comma-separated (the particle filters only)",
    )
    nees.add_argument("--seeds", type=int, default=20)
    nees.add_argument("--horizon", type=float, default=60.0, help="simulated seconds")
    nees.add_argument("--level", type=float, default=0.99, help="interval probability")
    nees.add_argument("--seed", type=int, default=0)
    add_profile_option(nees)
    nees.add_argument("--plot", type=Path, metavar="FILE", help="write a PNG of ANEES over time")
    nees.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="write the printed lines (and the figure) as a Markdown page",
    )
    nees.set_defaults(handler=run_bench_nees)


def _slam_algorithms(text: str) -> tuple[SLAMAlgorithm, ...]:
    return tuple(parse_enum(SLAMAlgorithm, name, "algorithm") for name in name_list(text))


def run_bench_nees(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    profile = simulated_profile(args.robot_profile, [scenario])
    results = {}
    lines = []
    for algorithm in args.algorithm:
        # a Gaussian estimator has no particle count: it runs once
        counts = args.particles if SLAM_ALGORITHMS[algorithm].particles else args.particles[:1]
        for n in counts:
            result = pose_anees(
                scenario, algorithm, n, args.seeds, args.horizon, args.seed, args.level, profile
            )
            particles = SLAM_ALGORITHMS[algorithm].particles
            results[f"{algorithm.value}, N = {n}" if particles else algorithm.value] = result
            lines.append(
                format_nees_line(
                    algorithm, n if particles else None, args.horizon, args.level, result
                )
            )
            print(lines[-1])
    title = ", ".join(a.value for a in args.algorithm) + f" on {scenario.name}"
    if profile is not None:
        title += f", robot profile {profile.name}"
    write_outputs(
        args,
        (title, results),
        plot="pcsa_link.present.figures:plot_anees",
        render="pcsa_link.present.pages:nees_markdown",
        page_data=(title, lines),
    )
    return 0
