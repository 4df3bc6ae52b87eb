"""The text tables the benchmark commands print, one renderer per result type."""

from __future__ import annotations

import numpy as np

from pcsa_link.algorithms import PFAlgorithm, SLAMAlgorithm
from pcsa_link.bench.consistency import ConsistencyResult
from pcsa_link.bench.pf import PFBenchResult
from pcsa_link.bench.scale import ScaleResult
from pcsa_link.bench.slam import BASELINE, SLAMBenchResult
from pcsa_link.slam.fastslam import Association

__all__ = [
    "format_nees_line",
    "format_pf_tables",
    "format_scale_tables",
    "format_slam_tables",
]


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
            if a is BASELINE:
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


def format_nees_line(
    algorithm: SLAMAlgorithm,
    n: int | None,
    horizon: float,
    level: float,
    result: ConsistencyResult,
) -> str:
    """One particle count of ``bench nees``: the interval, the share of scans inside it, when
    the ANEES first left it and where it ended."""
    inside = (result.anees >= result.low) & (result.anees <= result.high)
    leaves = result.times[np.argmax(~inside)] if (~inside).any() else None
    return (
        f"{algorithm.value}{'' if n is None else f' N={n}'}: {result.seeds} seeds, "
        f"{result.anees.size} scans in "
        f"{horizon:.0f} s; {100 * level:.0f}% interval "
        f"[{result.low:.2f}, {result.high:.2f}]; inside at "
        f"{100 * result.fraction_within():.0f}% of scans; first outside at "
        f"{'never' if leaves is None else f'{leaves:.1f} s'}; ANEES at the end "
        f"{result.anees[-1]:.1f}"
    )
