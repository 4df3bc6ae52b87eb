"""``pcsa-link bench pf|slam|scale|nees``: the shells around the library's harnesses
(``bench link`` lives in ``services/bench_link.py``).

The shell owns the clock (``time.perf_counter``), the memory probe (tracemalloc), the worker
processes, the progress bar, stdout and the files; the library only computes.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import logging
import os
import platform
import shlex
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pcsa_link.algorithms import PFAlgorithm, SLAMAlgorithm
from pcsa_link.bench_pf import PFBenchConfig, PFBenchResult, run_pf_benchmark
from pcsa_link.bench_scale import ScaleConfig, ScaleResult, run_scale_benchmark
from pcsa_link.bench_slam import (
    SeedResult,
    SLAMBenchConfig,
    SLAMBenchResult,
    run_slam_seed,
    summarise,
)
from pcsa_link.consistency import pose_anees
from pcsa_link.fastslam import Association
from pcsa_link.io import builtin_scenarios, load_scenario, write_json, write_tum
from pcsa_link.models import GrowthForm
from pcsa_link.reproducibility import ACCURACY_REPRODUCIBILITY

__all__ = [
    "add_bench_parser",
    "run_bench_nees",
    "run_bench_pf",
    "run_bench_scale",
    "run_bench_slam",
]

log = logging.getLogger("pcsa_link.bench")


def _int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def _enum_list(kind: type[PFAlgorithm] | type[SLAMAlgorithm]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        valid = [a.value for a in kind]
        names = tuple(v.strip() for v in text.split(",") if v.strip())
        unknown = [n for n in names if n not in valid]
        if unknown:
            raise argparse.ArgumentTypeError(
                f"unknown algorithm(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
            )
        return tuple(kind(n) for n in names)

    return parse


def _name_list(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def add_bench_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    bench = subparsers.add_parser(
        "bench",
        help="run the paper's experiments (pf: §5.1, slam: §5.2) and the filters' speed "
        "(scale) and consistency (nees) benchmarks",
        description="Benchmarks that rerun the paper's experiments honestly: many seeds, "
        "confidence intervals, paired tests on common random numbers.",
    )
    kinds = bench.add_subparsers(
        dest="bench_kind", required=True, metavar="{pf,slam,scale,nees,link,live,record}"
    )
    pf = kinds.add_parser(
        "pf",
        help="PF, GFA-PF, PCSA-PF and resample-move on the univariate growth model (§5.1)",
        description="Tables 1–3 and Figures 2 and 5 of the paper's §5.1: RMSE against N with "
        "95% CIs and paired tests against PF, median time per run, effective particle number "
        "over time and particle spread.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    defaults = PFBenchConfig()
    pf.add_argument(
        "--form",
        choices=[f.value for f in GrowthForm],
        default=defaults.form.value,
        help="growth model: the standard one or eq. 15 as the paper prints it",
    )
    pf.add_argument(
        "--runs", type=int, default=defaults.runs, help="Monte Carlo runs per Table 1 cell"
    )
    pf.add_argument(
        "--particles",
        type=_int_list,
        default=defaults.particles,
        help="particle counts of Table 1, comma-separated",
    )
    pf.add_argument(
        "--curve-particles",
        type=_int_list,
        default=defaults.curve_particles,
        help="particle counts of Fig. 2 (RMSE against N)",
    )
    pf.add_argument(
        "--curve-runs",
        type=int,
        default=defaults.curve_runs,
        help="runs for Fig. 2 points that are not in Table 1",
    )
    pf.add_argument("--steps", type=int, default=defaults.steps, help="time steps T per run")
    pf.add_argument("--seed", type=int, default=defaults.seed, help="master seed")
    pf.add_argument(
        "--algorithms",
        type=_enum_list(PFAlgorithm),
        default=defaults.algorithms,
        help="comma-separated subset of: " + ", ".join(a.value for a in PFAlgorithm),
    )
    pf.add_argument(
        "--ess-particles",
        type=int,
        default=defaults.ess_particles,
        help="N for Table 3 (effective particle number)",
    )
    pf.add_argument(
        "--snapshot-particles",
        type=int,
        default=defaults.snapshot_particles,
        help="N for Fig. 5 (particle spread)",
    )
    pf.add_argument(
        "--snapshot-times",
        type=_int_list,
        default=defaults.snapshot_times,
        help="time steps at which Fig. 5 shows the particles",
    )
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
    from services.bench_link import add_link_bench_parser
    from services.bench_live import add_live_bench_parser
    from services.bench_record import add_record_bench_parser

    add_link_bench_parser(kinds)
    add_live_bench_parser(kinds)
    add_record_bench_parser(kinds)


def run_bench_pf(args: argparse.Namespace) -> int:
    config = PFBenchConfig(
        form=GrowthForm(args.form),
        runs=args.runs,
        particles=args.particles,
        curve_particles=args.curve_particles,
        curve_runs=args.curve_runs,
        steps=args.steps,
        seed=args.seed,
        algorithms=args.algorithms,
        ess_particles=args.ess_particles,
        snapshot_particles=args.snapshot_particles,
        snapshot_times=args.snapshot_times,
    )
    total = sum(config.runs_for(n) for _, n in config.cells())
    log.info("bench pf: %d filter runs (%s model, seed %d)", total, config.form.value, config.seed)
    with tqdm(total=total, unit="run", disable=args.no_progress or None, file=sys.stderr) as bar:

        def progress(done: int, _total: int) -> None:
            bar.update(done - bar.n)

        result = run_pf_benchmark(config, clock=time.perf_counter, progress=progress)

    print(format_pf_tables(result))
    if args.json:
        write_json(args.json, result.to_dict())
        log.info("wrote %s", args.json)
    figures: dict[str, Path] = {}
    if args.plot:
        from pcsa_link.plots import plot_pf_benchmark

        figures = plot_pf_benchmark(result, args.plot)
        log.info("wrote %d figures into %s", len(figures), args.plot)
    if args.report:
        from pcsa_link.reports import pf_results_markdown

        _write_report(args.report, figures, pf_results_markdown, result)
    return 0


def _write_report(
    path: Path, figures: dict[str, Path], render: Callable[..., str], result: Any
) -> None:
    base = path.parent.resolve()
    relative = {k: Path(os.path.relpath(p.resolve(), base)) for k, p in figures.items()}
    command = "pcsa-link " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render(result, relative, command, _machine()))
    log.info("wrote %s", path)


def _machine() -> str:
    return f"{platform.machine()} Linux, {os.cpu_count()} cores, Python {platform.python_version()}"


def format_pf_tables(result: PFBenchResult) -> str:
    cfg = result.config
    ns = cfg.particles
    width = max(len(a.value) for a in cfg.algorithms) + 2
    out = [
        f"Table 1: RMSE (mean ± 95% CI over {cfg.runs} runs, "
        f"{cfg.form.value} model, seed {cfg.seed})"
    ]
    out.append("algorithm".ljust(width) + "".join(f"N={n}".rjust(17) for n in ns))
    for a in cfg.algorithms:
        out.append(a.value.ljust(width) + "".join(str(result.rmse(a, n)).rjust(17) for n in ns))
    out.append("")
    out.append("Paired difference against PF (candidate − PF; p of the paired t-test)")
    for a in cfg.algorithms:
        if a is PFAlgorithm.PF:
            continue
        cells = []
        for n in ns:
            c = result.versus_pf(a, n)
            cells.append(f"{c.difference.mean:+.3f} p={c.t_pvalue:.2g}".rjust(17))
        out.append(a.value.ljust(width) + "".join(cells))
    out.append("")
    out.append("Table 2: median time per run (ms)")
    for a in cfg.algorithms:
        out.append(
            a.value.ljust(width) + "".join(f"{result.median_ms(a, n):.2f}".rjust(17) for n in ns)
        )
    out.append("")
    out.append(f"Table 3: mean effective particle number, N = {cfg.ess_particles}")
    for a in cfg.algorithms:
        out.append(a.value.ljust(width) + str(result.mean_ess(a, cfg.ess_particles)).rjust(17))
    return "\n".join(out)


def _add_slam_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    defaults = SLAMBenchConfig()
    slam = kinds.add_parser(
        "slam",
        help="FastSLAM 1.0/2.0, GFA, PCSA and resample-move on the paper's scenario (§5.2)",
        description="Tables 5 and 6 and Figures 7-10 of the paper's §5.2 over many seeds: mean "
        "position error (eq. 19) and its variance, RMSE x and y, landmark RMSE, 95% CIs, paired "
        "tests against FastSLAM 2.0 on common random numbers; accuracy against particle count "
        "and time per step; TUM trajectories for evo.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    slam.add_argument(
        "--scenarios",
        type=_name_list,
        default=defaults.scenarios,
        help="comma-separated scenario names or JSON files; built-in: "
        + ", ".join(builtin_scenarios()),
    )
    slam.add_argument("--seeds", type=int, default=defaults.seeds, help="seeds per scenario")
    slam.add_argument("--particles", type=int, default=defaults.particles, help="particles N")
    slam.add_argument(
        "--algorithms",
        type=_enum_list(SLAMAlgorithm),
        default=defaults.algorithms,
        help="comma-separated subset of: " + ", ".join(a.value for a in SLAMAlgorithm),
    )
    slam.add_argument(
        "--sweep-particles",
        type=_int_list,
        default=defaults.sweep_particles,
        help="particle counts of the accuracy sweep",
    )
    slam.add_argument(
        "--sweep-seeds",
        type=int,
        default=defaults.sweep_seeds,
        help="seeds of the accuracy sweep (0 to skip it)",
    )
    slam.add_argument(
        "--sweep-algorithms",
        type=_enum_list(SLAMAlgorithm),
        default=defaults.sweep_algorithms,
        help="algorithms of the sweep",
    )
    slam.add_argument(
        "--association",
        choices=[a.value for a in Association],
        default=defaults.association.value,
        help="data association",
    )
    slam.add_argument("--seed", type=int, default=defaults.seed, help="master seed")
    slam.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="processes running seeds in parallel (1 for undisturbed timings)",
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
    config = SLAMBenchConfig(
        scenarios=args.scenarios,
        seeds=args.seeds,
        particles=args.particles,
        algorithms=args.algorithms,
        sweep_particles=args.sweep_particles,
        sweep_seeds=args.sweep_seeds,
        sweep_algorithms=args.sweep_algorithms,
        association=Association(args.association),
        seed=args.seed,
    )
    if args.workers < 1:
        raise ValueError(f"workers must be ≥ 1, got {args.workers}")
    scenarios = {}
    for name in config.scenarios:
        scenario = load_scenario(name)
        scenarios[scenario.name] = scenario
    config = dataclasses.replace(config, scenarios=tuple(scenarios))  # names as loaded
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
                seeds.append(run_slam_seed(config, scenario, r, time.perf_counter))
                bar.update(1)
                _log_done(seeds[-1], len(seeds), len(tasks))
        else:
            with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
                futures = [
                    pool.submit(run_slam_seed, config, scenario, r, time.perf_counter)
                    for scenario, r in tasks
                ]
                for future in concurrent.futures.as_completed(futures):
                    seeds.append(future.result())
                    bar.update(1)
                    _log_done(seeds[-1], len(seeds), len(tasks))
    result = summarise(config, scenarios, seeds)
    print(format_slam_tables(result))
    if args.json:
        write_json(args.json, result.to_dict())
        log.info("wrote %s", args.json)
    if args.tum:
        for name in config.scenarios:
            seed0 = result.seed_zero(name)
            assert seed0.truth is not None
            times = seed0.dt * np.arange(seed0.truth.shape[0])
            write_tum(args.tum / f"{name}_truth.tum", times[1:], seed0.truth[1:])
            for algorithm, trace in seed0.traces.items():
                write_tum(args.tum / f"{name}_{algorithm.value}.tum", times[1:], trace.estimates)
        log.info("wrote TUM trajectories into %s", args.tum)
    figures: dict[str, Path] = {}
    if args.plot:
        from pcsa_link.plots import plot_slam_benchmark

        figures = plot_slam_benchmark(result, args.plot)
        log.info("wrote %d figures into %s", len(figures), args.plot)
    if args.report:
        from pcsa_link.reports import slam_results_markdown

        _write_report(args.report, figures, slam_results_markdown, result)
    return 0


def _log_done(seed: SeedResult, done: int, total: int) -> None:
    log.info("%d/%d: %s seed %d done", done, total, seed.scenario, seed.seed_index)


def format_slam_tables(result: SLAMBenchResult) -> str:
    cfg = result.config
    n = cfg.particles
    width = max(len(a.value) for a in cfg.algorithms) + 2
    metrics = ("mean_error", "error_variance", "rmse_x", "rmse_y", "landmark_rmse")
    out = []
    for name in cfg.scenarios:
        out.append(f"{name}: mean ± 95% CI over {cfg.seeds} seeds, N = {n}, seed {cfg.seed}")
        out.append(
            "algorithm".ljust(width)
            + "".join(m.rjust(17) for m in metrics)
            + "ms/step".rjust(10)
            + "RTF".rjust(8)
        )
        for a in cfg.algorithms:
            cells = "".join(str(result.summary(name, a, n, m)).rjust(17) for m in metrics)
            ms = float(np.median(result.values(name, a, n, "ms_per_step")))
            rtf = float(np.median(result.values(name, a, n, "real_time_factor")))
            out.append(a.value.ljust(width) + cells + f"{ms:10.3f}{rtf:7.0f}x")
        out.append("paired mean-error difference against fastslam2 (p of the paired t-test)")
        for a in cfg.algorithms:
            if a.value == "fastslam2":
                continue
            c = result.versus_baseline(name, a, "mean_error")
            out.append(a.value.ljust(width) + f"{c.difference} m  p={c.t_pvalue:.2g}".rjust(30))
        out.append("landmarks mapped − seen at the end, over seeds (value×seeds)")
        for a in cfg.algorithms:
            histogram, within = result.landmark_count_summary(name, a)
            spread = " ".join(f"{v:+d}×{c}" for v, c in histogram)
            out.append(a.value.ljust(width) + f"  |·| ≤ 1 in {100 * within:.0f}%:  {spread}")
        if cfg.association is Association.UNKNOWN:
            out.append("unknown − known association, paired on the same seeds (p of the t-test)")
            for a in cfg.algorithms:
                c = result.versus_known(name, a, "mean_error")
                out.append(
                    a.value.ljust(width)
                    + f"mean error {c.difference} m  p={c.t_pvalue:.2g}  unknown better in "
                    + f"{c.wins} of {c.n} seeds"
                )
        out.append("")
    return "\n".join(out)


def _add_scale_parser(kinds: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    defaults = ScaleConfig()
    scale = kinds.add_parser(
        "scale",
        help="real-time factor of each SLAM filter, cost growth with N and M, peak memory",
        description="Speed and scale of the SLAM filters on one core: the real-time factor "
        "(simulated seconds per wall second) of each filter over the whole course (median of "
        "--repeats runs), and time per update, time per prediction and peak memory "
        "(tracemalloc) as the particle count N and the number of landmarks M grow (a "
        "generated map). Run it on an otherwise idle machine.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    scale.add_argument("--scenario", default="bailey-webmap", help="scenario name or file")
    scale.add_argument(
        "--algorithms",
        type=_enum_list(SLAMAlgorithm),
        default=defaults.algorithms,
        help="algorithms for the real-time factor",
    )
    scale.add_argument("--particles", type=int, default=defaults.particles)
    scale.add_argument("--repeats", type=int, default=defaults.repeats)
    scale.add_argument(
        "--n-sweep", type=_int_list, default=defaults.n_sweep, help="particle counts"
    )
    scale.add_argument(
        "--m-sweep",
        type=_int_list,
        default=defaults.m_sweep,
        help="landmark counts of the generated maps",
    )
    scale.add_argument(
        "--sweep-algorithms", type=_enum_list(SLAMAlgorithm), default=defaults.sweep_algorithms
    )
    scale.add_argument(
        "--sweep-duration",
        type=float,
        default=defaults.sweep_duration,
        help="simulated seconds of the course for the sweeps",
    )
    scale.add_argument("--seed", type=int, default=defaults.seed)
    scale.add_argument("--json", type=Path, metavar="FILE")
    scale.add_argument("--plot", type=Path, metavar="DIR")
    scale.add_argument("--report", type=Path, metavar="FILE")
    scale.add_argument("--no-progress", action="store_true")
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
    config = ScaleConfig(
        algorithms=args.algorithms,
        particles=args.particles,
        repeats=args.repeats,
        n_sweep=args.n_sweep,
        m_sweep=args.m_sweep,
        sweep_algorithms=args.sweep_algorithms,
        sweep_duration=args.sweep_duration,
        seed=args.seed,
    )
    scenario = load_scenario(args.scenario)
    steps = len(config.algorithms) + len(config.sweep_algorithms) * (
        len(config.n_sweep) + len(config.m_sweep)
    )
    with tqdm(total=steps, disable=args.no_progress or None, file=sys.stderr) as bar:

        def progress(label: str) -> None:
            bar.set_postfix_str(label)
            bar.update(1)

        result = run_scale_benchmark(config, scenario, time.perf_counter, _peak_bytes, progress)
    print(format_scale_tables(result))
    if args.json:
        write_json(args.json, result.to_dict())
        log.info("wrote %s", args.json)
    figures: dict[str, Path] = {}
    if args.plot:
        from pcsa_link.plots import plot_scale_benchmark

        figures = plot_scale_benchmark(result, args.plot)
    if args.report:
        from pcsa_link.reports import scale_results_markdown

        _write_report(args.report, figures, scale_results_markdown, result)
    return 0


def format_scale_tables(result: ScaleResult) -> str:
    out = [
        f"Real-time factor on {result.scenario}, N = {result.config.particles}, one core "
        f"(median of {result.config.repeats})"
    ]
    for algorithm in result.real_time:
        runs = result.real_time[algorithm]
        share = np.median([c.update_s / c.total_s for c in runs])
        out.append(
            f"  {algorithm.value:22s} {result.median_rtf(algorithm):7.1f}x   "
            f"updates take {100 * share:.0f}% of the time"
        )
    out.append(f"Cost against N (first {result.config.sweep_duration:.0f} s of the course)")
    for (algorithm, n), (cost, peak) in result.n_growth.items():
        out.append(
            f"  {algorithm.value:22s} N={n:<6d} {cost.ms_per_update:8.2f} ms/update "
            f"{cost.us_per_predict:8.1f} us/predict  peak {peak / 2**20:7.1f} MiB"
        )
    out.append("Cost against M (generated maps)")
    for (algorithm, m), (cost, peak, seen) in result.m_growth.items():
        out.append(
            f"  {algorithm.value:22s} M={m:<6d} {cost.ms_per_update:8.2f} ms/update "
            f"({seen:.1f} landmarks per scan)  peak {peak / 2**20:7.1f} MiB"
        )
    return "\n".join(out)


def _nees_page(
    data: tuple[str, list[str]], figures: dict[str, Path], command: str, machine: str
) -> str:
    title, lines = data
    page = [
        f"# Consistency of {title}",
        "",
        f"Generated by `{command}` on {machine}. The pose ANEES (3 degrees of freedom) after "
        "each scan, averaged over the seeds, against the two-sided chi-square interval a "
        "consistent filter stays inside (`pcsa_link/consistency.py`).",
        "",
        ACCURACY_REPRODUCIBILITY,
        "",
        *[f"- {line}" for line in lines],
        "",
        *[f"![ANEES over time]({path.as_posix()})" for path in figures.values()],
        "",
    ]
    return "\n".join(page)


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
        type=SLAMAlgorithm,
        default=SLAMAlgorithm.FASTSLAM2,
        choices=list(SLAMAlgorithm),
    )
    nees.add_argument(
        "--particles", type=_int_list, default=(100, 1000), help="particle counts, comma-separated"
    )
    nees.add_argument("--seeds", type=int, default=20)
    nees.add_argument("--horizon", type=float, default=60.0, help="simulated seconds")
    nees.add_argument("--level", type=float, default=0.99, help="interval probability")
    nees.add_argument("--seed", type=int, default=0)
    nees.add_argument("--plot", type=Path, metavar="FILE", help="write a PNG of ANEES over time")
    nees.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="write the printed lines (and the figure) as a Markdown page",
    )
    nees.set_defaults(handler=run_bench_nees)


def run_bench_nees(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    results = {}
    lines = []
    for n in args.particles:
        result = pose_anees(
            scenario, args.algorithm, n, args.seeds, args.horizon, args.seed, args.level
        )
        results[n] = result
        inside = (result.anees >= result.low) & (result.anees <= result.high)
        leaves = result.times[np.argmax(~inside)] if (~inside).any() else None
        lines.append(
            f"{args.algorithm.value} N={n}: {args.seeds} seeds, {result.anees.size} scans in "
            f"{args.horizon:.0f} s; {100 * args.level:.0f}% interval "
            f"[{result.low:.2f}, {result.high:.2f}]; inside at "
            f"{100 * result.fraction_within():.0f}% of scans; first outside at "
            f"{'never' if leaves is None else f'{leaves:.1f} s'}; ANEES at the end "
            f"{result.anees[-1]:.1f}"
        )
        print(lines[-1])
    if args.plot:
        from pcsa_link.plots import plot_anees

        plot_anees(results, args.plot, f"{args.algorithm.value} on {scenario.name}")
        log.info("wrote %s", args.plot)
    if args.report:
        title = f"{args.algorithm.value} on {scenario.name}"
        figures = {"anees": args.plot} if args.plot else {}
        _write_report(args.report, figures, _nees_page, (title, lines))
    return 0
