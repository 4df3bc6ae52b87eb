"""Figures for the benchmarks (matplotlib, Agg backend). Presentation only: the algorithms
never import this module."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from pcsa_link.algorithms import colour_of
from pcsa_link.bench.consistency import ConsistencyResult
from pcsa_link.bench.pf import PFBenchResult
from pcsa_link.bench.scale import ScaleResult
from pcsa_link.bench.slam import SeedResult, SLAMBenchResult
from pcsa_link.world.scenario import Scenario

__all__ = ["plot_anees", "plot_pf_benchmark", "plot_scale_benchmark", "plot_slam_benchmark"]


def _save(fig: Figure, path: Path, dpi: int = 120) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_pf_benchmark(result: PFBenchResult, directory: Path) -> dict[str, Path]:
    """Write the §5.1 figures as PNG into ``directory``; returns {figure name: path}."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = {
        "rmse_vs_n": directory / "pf_fig2_rmse_vs_n.png",
        "ess_over_time": directory / "pf_table3_ess_over_time.png",
        "snapshots": directory / "pf_fig5_particle_spread.png",
        "rmse_distribution": directory / "pf_rmse_distribution.png",
    }
    _rmse_vs_n(result, paths["rmse_vs_n"])
    _ess_over_time(result, paths["ess_over_time"])
    _snapshots(result, paths["snapshots"])
    _rmse_distribution(result, paths["rmse_distribution"])
    return paths


def _rmse_vs_n(result: PFBenchResult, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for algorithm in result.config.curve_algorithms:
        counts = result.particle_counts(algorithm)
        cis = [result.rmse(algorithm, n) for n in counts]
        means = np.array([c.mean for c in cis])
        half = np.array([c.half_width for c in cis])
        ax.errorbar(
            counts,
            means,
            yerr=half,
            marker="o",
            capsize=3,
            label=algorithm.value,
            color=colour_of(algorithm),
        )
    ax.set_xscale("log")
    ax.set_xlabel("particles N")
    ax.set_ylabel("RMSE (eq. 16), mean ± 95% CI")
    ax.set_title(f"Growth model ({result.config.form.value}): RMSE against N")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(fig, path, dpi=120)


def _ess_over_time(result: PFBenchResult, path: Path) -> None:
    n = result.config.ess_particles
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for algorithm in result.config.algorithms:
        cell = result.cells[(algorithm, n)]
        t = np.arange(1, cell.ess_curve.size + 1)
        top.plot(t, cell.ess_curve, label=algorithm.value, color=colour_of(algorithm))
        bottom.plot(t, cell.spread_curve, label=algorithm.value, color=colour_of(algorithm))
    top.set_ylabel(f"N_eff (eq. 4), N = {n}")
    top.set_title("Effective particle number and particle spread, mean over runs")
    bottom.set_ylabel("weighted std of particles")
    bottom.set_xlabel("t")
    top.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    _save(fig, path, dpi=120)


def _snapshots(result: PFBenchResult, path: Path) -> None:
    times = result.config.snapshot_times
    algorithms = [
        a for a in result.config.algorithms if any(s.algorithm is a for s in result.snapshots)
    ]
    fig, axes = plt.subplots(
        len(algorithms),
        len(times),
        figsize=(3.2 * len(times), 2.0 * len(algorithms)),
        squeeze=False,
        sharey="row",
    )
    for row, algorithm in enumerate(algorithms):
        for col, t in enumerate(times):
            ax = axes[row][col]
            for snap in result.snapshots:
                if snap.algorithm is algorithm and snap.t == t:
                    ax.hist(snap.states, bins=30, weights=snap.weights, color=colour_of(algorithm))
                    ax.axvline(snap.truth, color="black", linestyle="--", linewidth=1)
            if row == 0:
                ax.set_title(f"t = {t}")
            if col == 0:
                ax.set_ylabel(algorithm.value, fontsize=8)
    fig.suptitle(
        f"Weighted particle histograms, run 0, N = {result.config.snapshot_particles} "
        "(dashed: true state)"
    )
    _save(fig, path, dpi=110)


def _rmse_distribution(result: PFBenchResult, path: Path) -> None:
    n = max(result.config.particles)
    algorithms = result.config.algorithms
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.boxplot([result.cells[(a, n)].rmse for a in algorithms], showmeans=True)
    ax.set_xticks(range(1, len(algorithms) + 1), [a.value for a in algorithms], rotation=20)
    ax.set_ylabel("RMSE per run")
    ax.set_title(f"RMSE over {result.config.runs} runs, N = {n}")
    ax.grid(True, axis="y", alpha=0.3)
    _save(fig, path, dpi=120)


def plot_slam_benchmark(result: SLAMBenchResult, directory: Path) -> dict[str, Path]:
    """Figures 7–10 and the accuracy sweeps, per scenario; returns {name: path}."""
    directory.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for name in result.config.scenarios:
        seed0 = result.seed_zero(name)
        scenario = result.scenarios[name]
        paths[f"{name}/trajectories"] = _slam_trajectories(
            seed0, scenario, directory / f"slam_{name}_trajectories.png"
        )
        paths[f"{name}/error_over_time"] = _slam_error_over_time(
            seed0, directory / f"slam_{name}_error_over_time.png"
        )
        paths[f"{name}/error_distribution"] = _slam_error_distribution(
            result, name, directory / f"slam_{name}_error_distribution.png"
        )
        if result.config.sweep_seeds >= 2:
            paths[f"{name}/particle_sweep"] = _slam_sweep(
                result, name, directory / f"slam_{name}_particle_sweep.png"
            )
    return paths


def _slam_trajectories(seed0: SeedResult, scenario: Scenario, path: Path) -> Path:
    algorithms = list(seed0.traces)
    cols = min(3, len(algorithms))
    rows = (len(algorithms) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.4 * rows), squeeze=False)
    truth = seed0.truth
    assert truth is not None
    lm = scenario.landmark_array
    for ax, algorithm in zip(axes.flat, algorithms, strict=False):
        trace = seed0.traces[algorithm]
        ax.plot(truth[:, 0], truth[:, 1], color="0.4", linewidth=1, label="true path")
        ax.plot(
            trace.estimates[:, 0],
            trace.estimates[:, 1],
            color=colour_of(algorithm),
            linewidth=1,
            label="estimate",
        )
        ax.scatter(lm[:, 0], lm[:, 1], marker="*", s=40, color="tab:green", label="true landmarks")
        if trace.landmark_means.size:
            ax.scatter(
                trace.landmark_means[:, 0],
                trace.landmark_means[:, 1],
                s=12,
                color="tab:red",
                label="estimated landmarks",
            )
        ax.set_title(algorithm.value)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(algorithms) :]:
        ax.axis("off")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{scenario.name}, seed 0: true and estimated paths and landmarks (m)")
    _save(fig, path, dpi=110)
    return path


def _slam_error_over_time(seed0: SeedResult, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    for algorithm, trace in seed0.traces.items():
        assert seed0.truth is not None
        err = np.hypot(*(trace.estimates[:, :2] - seed0.truth[1:, :2]).T)
        t = np.arange(1, err.size + 1) * seed0.dt
        ax.plot(t, err, linewidth=0.8, label=algorithm.value, color=colour_of(algorithm))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error ρ (m), eq. 19")
    ax.set_title(f"{seed0.scenario}, seed 0: localisation error over time")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path, dpi=120)
    return path


def _slam_error_distribution(result: SLAMBenchResult, name: str, path: Path) -> Path:
    algorithms = result.config.algorithms
    n = result.config.particles
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.boxplot([result.values(name, a, n, "mean_error") for a in algorithms], showmeans=True)
    ax.set_xticks(
        range(1, len(algorithms) + 1), [a.value for a in algorithms], rotation=15, fontsize=8
    )
    ax.set_ylabel("mean position error per seed (m)")
    ax.set_title(f"{name}: distribution over {result.config.seeds} seeds, N = {n}")
    ax.grid(True, axis="y", alpha=0.3)
    _save(fig, path, dpi=120)
    return path


def _slam_sweep(result: SLAMBenchResult, name: str, path: Path) -> Path:
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for algorithm in result.config.sweep_algorithms:
        ns = list(result.config.sweep_particles)
        cis = [result.sweep_summary(name, algorithm, k, "mean_error") for k in ns]
        ms = [float(np.median(result.sweep_values(name, algorithm, k, "ms_per_step"))) for k in ns]
        colour = colour_of(algorithm)
        means = [c.mean for c in cis]
        left.errorbar(
            ns,
            means,
            yerr=[c.half_width for c in cis],
            marker="o",
            capsize=3,
            label=algorithm.value,
            color=colour,
        )
        right.plot(ms, means, marker="o", label=algorithm.value, color=colour)
        for k, x, y in zip(ns, ms, means, strict=True):
            right.annotate(f"N={k}", (x, y), fontsize=7)
    left.set_xscale("log")
    left.set_xlabel("particles N")
    left.set_ylabel("mean position error (m), mean ± 95% CI")
    right.set_xscale("log")
    right.set_xlabel("filter time per control step (ms, median over seeds)")
    right.set_ylabel("mean position error (m)")
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"{name}: accuracy against particle count and against cost "
        f"({result.config.sweep_seeds} seeds)"
    )
    _save(fig, path, dpi=120)
    return path


def plot_scale_benchmark(result: ScaleResult, directory: Path) -> dict[str, Path]:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "slam_scale.png"
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for algorithm in result.config.sweep_algorithms:
        colour = colour_of(algorithm)
        ns = [n for (a, n) in result.n_growth if a is algorithm]
        axes[0].plot(
            ns,
            [result.n_growth[(algorithm, n)][0].ms_per_update for n in ns],
            marker="o",
            color=colour,
            label=f"{algorithm.value}: update",
        )
        axes[0].plot(
            ns,
            [result.n_growth[(algorithm, n)][0].us_per_predict / 1e3 for n in ns],
            marker="s",
            linestyle="--",
            color=colour,
            label=f"{algorithm.value}: predict",
        )
        axes[1].plot(
            ns,
            [result.n_growth[(algorithm, n)][1] / 2**20 for n in ns],
            marker="o",
            color=colour,
            label=algorithm.value,
        )
        ms = [m for (a, m) in result.m_growth if a is algorithm]
        axes[2].plot(
            ms,
            [result.m_growth[(algorithm, m)][0].ms_per_update for m in ms],
            marker="o",
            color=colour,
            label=algorithm.value,
        )
    axes[0].set(
        xscale="log",
        yscale="log",
        xlabel="particles N",
        ylabel="ms",
        title="time per update and per prediction",
    )
    axes[1].set(
        xscale="log", yscale="log", xlabel="particles N", ylabel="MiB", title="peak traced memory"
    )
    axes[2].set(
        xscale="log",
        yscale="log",
        xlabel="landmarks M (generated map)",
        ylabel="ms per update",
        title=f"N = {result.config.particles}",
    )
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    _save(fig, path, dpi=120)
    return {"scale": path}


def plot_anees(figure: tuple[str, dict[str, ConsistencyResult]], path: Path) -> dict[str, Path]:
    """ANEES over time, one line per labelled run (``"fastslam2, N = 100"``, ``"isam2"``), of
    ``figure = (title, runs)``, into the file ``path``."""
    title, results = figure
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, result in results.items():
        ax.plot(result.times, result.anees, linewidth=1, label=label)
    first = next(iter(results.values()))
    ax.axhspan(
        first.low,
        first.high,
        color="tab:green",
        alpha=0.2,
        label=f"χ² interval, {first.seeds} seeds",
    )
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pose ANEES (3 dof)")
    ax.set_title(f"Consistency of {title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(fig, path, dpi=120)
    return {"anees": path}
