"""The paper's §5.1 experiment and beyond: PF, GFA-PF, PCSA-PF and resample-move on the
univariate growth model, over many Monte Carlo runs with common random numbers.

Pure: the caller passes the clock used to time filter runs (``clock``) and an optional
progress callback, so this module neither reads a clock nor prints.

Common random numbers: run r simulates its data from ``SeedSequence([seed, r, 0])`` and every
algorithm at every N filters that same data; each filter draws from
``SeedSequence([seed, r, 1, N])``, the same stream for every algorithm, so differences between
algorithms are differences of method, not of luck.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray

from pcsa_link.algorithms import PFAlgorithm, make_filter
from pcsa_link.pf.filter import FilterRun, run_filter
from pcsa_link.pf.models import GrowthForm, GrowthModel, simulate
from pcsa_link.pf.weights import normalised_weights
from pcsa_link.seeding import rng_for
from pcsa_link.stats import MeanCI, PairedComparison, mean_ci, paired_comparison
from pcsa_link.validation import parse_enum, require_at_least

__all__ = [
    "PAPER_ALGORITHMS",
    "PFBenchConfig",
    "PFBenchResult",
    "Snapshot",
    "batch_size",
    "run_pf_benchmark",
]

FloatArray = NDArray[np.float64]
Clock = Callable[[], float]
Progress = Callable[[int, int], None]  # (done, total)


PAPER_ALGORITHMS = (PFAlgorithm.PF, PFAlgorithm.GFA, PFAlgorithm.PCSA, PFAlgorithm.RESAMPLE_MOVE)


@dataclass(frozen=True)
class PFBenchConfig:
    # the text beside each type is its --help in ``pcsa-link bench pf``
    form: Annotated[
        GrowthForm, "growth model: the standard one or eq. 15 as the paper prints it"
    ] = GrowthForm.STANDARD
    runs: Annotated[int, "Monte Carlo runs per Table 1 cell"] = 200
    particles: Annotated[tuple[int, ...], "particle counts of Table 1"] = (30, 50, 80, 100)
    curve_particles: Annotated[tuple[int, ...], "particle counts of Fig. 2 (RMSE against N)"] = (
        10,
        30,
        50,
        80,
        100,
        200,
        300,
        500,
    )
    curve_runs: Annotated[int, "runs for the Fig. 2 points not in Table 1"] = 50
    steps: Annotated[int, "time steps T per run"] = 100
    seed: Annotated[int, "master seed"] = 20240
    algorithms: Annotated[tuple[PFAlgorithm, ...], "algorithms (pf is the baseline)"] = tuple(
        PFAlgorithm
    )
    curve_algorithms: Annotated[tuple[PFAlgorithm, ...], "algorithms of Fig. 2"] = PAPER_ALGORITHMS
    ess_particles: Annotated[int, "N for Table 3 (effective particle number)"] = 100
    snapshot_particles: Annotated[int, "N for Fig. 5 (particle spread)"] = 80
    snapshot_times: Annotated[tuple[int, ...], "time steps at which Fig. 5 shows them"] = (
        10,
        40,
        75,
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "form", parse_enum(GrowthForm, self.form, "form"))
        require_at_least(self.runs, 2, "runs")
        require_at_least(self.curve_runs, 2, "curve_runs")
        require_at_least(self.steps, 1, "steps")
        for n in (*self.particles, *self.curve_particles, self.ess_particles):
            require_at_least(n, 1, "particles")
        algorithms = tuple(parse_enum(PFAlgorithm, a, "algorithm") for a in self.algorithms)
        object.__setattr__(self, "algorithms", algorithms)
        curve = tuple(parse_enum(PFAlgorithm, a, "algorithm") for a in self.curve_algorithms)
        object.__setattr__(self, "curve_algorithms", tuple(a for a in curve if a in algorithms))
        if PFAlgorithm.PF not in algorithms:
            raise ValueError("algorithms must include 'pf', the baseline of every paired test")
        for t in self.snapshot_times:
            if not 1 <= t <= self.steps:
                raise ValueError(f"snapshot_times must lie in [1, {self.steps}], got {t}")

    def runs_for(self, n_particles: int) -> int:
        return self.runs if n_particles in self.particles else self.curve_runs

    def cells(self) -> list[tuple[PFAlgorithm, int]]:
        """Every (algorithm, N) the benchmark runs."""
        cells = [(a, n) for n in self.particles for a in self.algorithms]
        cells += [
            (a, n)
            for n in self.curve_particles
            if n not in self.particles
            for a in self.curve_algorithms
        ]
        extra = [self.ess_particles, self.snapshot_particles]
        cells += [(a, n) for n in extra for a in self.algorithms if (a, n) not in cells]
        return cells

    def to_dict(self) -> dict[str, Any]:
        return {
            "form": self.form.value,
            "runs": self.runs,
            "particles": list(self.particles),
            "curve_particles": list(self.curve_particles),
            "curve_runs": self.curve_runs,
            "steps": self.steps,
            "seed": self.seed,
            "algorithms": [a.value for a in self.algorithms],
            "curve_algorithms": [a.value for a in self.curve_algorithms],
            "ess_particles": self.ess_particles,
            "snapshot_particles": self.snapshot_particles,
            "snapshot_times": list(self.snapshot_times),
        }


@dataclass(frozen=True)
class Snapshot:
    """Particles of run 0 at time t (Fig. 5)."""

    algorithm: PFAlgorithm
    t: int
    truth: float
    states: FloatArray  # (N,)
    weights: FloatArray  # (N,)


@dataclass
class CellResult:
    rmse: FloatArray  # (runs,)
    seconds: FloatArray  # (runs,)
    mean_ess: FloatArray  # (runs,) ESS averaged over t
    ess_curve: FloatArray  # (T,) ESS averaged over runs
    spread_curve: FloatArray  # (T,) particle standard deviation averaged over runs
    resample_rate: float  # resampling steps / T, averaged over runs
    acceptance: float  # fraction of proposed moves kept


@dataclass
class PFBenchResult:
    config: PFBenchConfig
    cells: dict[tuple[PFAlgorithm, int], CellResult]
    snapshots: list[Snapshot] = field(default_factory=list)

    def rmse(self, algorithm: PFAlgorithm, n: int) -> MeanCI:
        return mean_ci(self.cells[(algorithm, n)].rmse)

    def versus_pf(self, algorithm: PFAlgorithm, n: int) -> PairedComparison:
        return paired_comparison(
            self.cells[(algorithm, n)].rmse, self.cells[(PFAlgorithm.PF, n)].rmse
        )

    def median_ms(self, algorithm: PFAlgorithm, n: int) -> float:
        return float(np.median(self.cells[(algorithm, n)].seconds) * 1e3)

    def mean_ess(self, algorithm: PFAlgorithm, n: int) -> MeanCI:
        return mean_ci(self.cells[(algorithm, n)].mean_ess)

    def particle_counts(self, algorithm: PFAlgorithm) -> list[int]:
        return sorted(n for (a, n) in self.cells if a is algorithm)

    def to_dict(self) -> dict[str, Any]:
        cfg = self.config
        table1 = {
            a.value: {str(n): self.rmse(a, n).to_dict() for n in cfg.particles}
            for a in cfg.algorithms
        }
        paired = {
            a.value: {str(n): self.versus_pf(a, n).to_dict() for n in cfg.particles}
            for a in cfg.algorithms
            if a is not PFAlgorithm.PF
        }
        times = {
            a.value: {str(n): self.median_ms(a, n) for n in cfg.particles} for a in cfg.algorithms
        }
        curve = {
            a.value: {str(n): self.rmse(a, n).to_dict() for n in self.particle_counts(a)}
            for a in cfg.curve_algorithms
        }
        n_ess = cfg.ess_particles
        ess = {
            a.value: {
                "mean": self.mean_ess(a, n_ess).to_dict(),
                "first_runs": self.cells[(a, n_ess)].mean_ess[:10].tolist(),
                "over_time": self.cells[(a, n_ess)].ess_curve.tolist(),
                "spread_over_time": self.cells[(a, n_ess)].spread_curve.tolist(),
                "resample_rate": self.cells[(a, n_ess)].resample_rate,
                "move_acceptance": self.cells[(a, n_ess)].acceptance,
            }
            for a in cfg.algorithms
        }
        snapshots = [
            {
                "algorithm": s.algorithm.value,
                "t": s.t,
                "truth": s.truth,
                "states": s.states.tolist(),
                "weights": s.weights.tolist(),
            }
            for s in self.snapshots
        ]
        return {
            "config": cfg.to_dict(),
            "table1_rmse": table1,
            "paired_vs_pf": paired,
            "table2_median_ms": times,
            "fig2_rmse_vs_n": curve,
            "table3_ess": ess,
            "fig5_snapshots": snapshots,
        }


def run_pf_benchmark(
    config: PFBenchConfig, clock: Clock, progress: Progress | None = None
) -> PFBenchResult:
    """Every cell of ``config.cells()``, each over its runs, on common random numbers.

    The runs of a cell are filtered together, as one array of particle sets (in batches of
    at most ``batch_size`` runs): every run has its own simulated data (the same for every
    algorithm) and its own particles; the filter's draws come from one generator per batch,
    seeded by the batch and N (the same for every algorithm). A run's time is its batch's wall
    time divided by the runs in it."""
    model = GrowthModel(form=config.form)
    cells = config.cells()
    total = sum(config.runs_for(n) for _, n in cells)
    max_runs = max(config.runs_for(n) for _, n in cells)
    datasets = [simulate(model, config.steps, rng_for(config.seed, r, 0)) for r in range(max_runs)]
    truths = np.stack([d[0][1:, 0] for d in datasets])  # (runs, T)
    observations = np.stack([d[1] for d in datasets])  # (runs, T, k)
    done = 0
    results: dict[tuple[PFAlgorithm, int], CellResult] = {}
    snapshots: list[Snapshot] = []
    for algorithm, n in cells:
        runs = config.runs_for(n)
        seconds = np.empty(runs)
        outcomes = []
        for first in range(0, runs, batch_size(n)):
            last = min(runs, first + batch_size(n))
            rng = rng_for(config.seed, first, 1, n)
            particle_filter = make_filter(algorithm, model, n, rng, runs=last - first)
            observer = None
            if first == 0 and n == config.snapshot_particles:
                observer = _snapshot_observer(
                    algorithm, datasets[0][0], config.snapshot_times, snapshots
                )
            start = clock()
            outcomes.append(run_filter(particle_filter, observations[first:last], observer))
            seconds[first:last] = (clock() - start) / (last - first)
            done += last - first
            if progress is not None:
                progress(done, total)
        results[(algorithm, n)] = _cell(outcomes, truths[:runs], seconds, config.steps)
    return PFBenchResult(config, results, snapshots)


def batch_size(n_particles: int) -> int:
    """Runs filtered at once: as many as keep a batch near 20,000 particles (and GFA's
    pairwise distances, runs·N², near 5 million)."""
    return max(1, min(20_000 // n_particles, 5_000_000 // n_particles**2))


def _cell(
    outcomes: list[FilterRun], truths: FloatArray, seconds: FloatArray, steps: int
) -> CellResult:
    estimates = np.concatenate([o.estimates[..., 0] for o in outcomes])  # (runs, T)
    ess = np.concatenate([o.ess for o in outcomes])  # (runs, T)
    spread = np.concatenate([o.spread[..., 0] for o in outcomes])
    resamples = np.concatenate([o.resample_count for o in outcomes])
    acceptance = np.concatenate([o.acceptance for o in outcomes])
    finite = acceptance[np.isfinite(acceptance)]
    return CellResult(
        rmse=np.sqrt(np.mean((estimates - truths) ** 2, axis=1)),  # eq. 16
        seconds=seconds,
        mean_ess=ess.mean(axis=1),
        ess_curve=ess.mean(axis=0),
        spread_curve=spread.mean(axis=0),
        resample_rate=float(resamples.sum() / (estimates.shape[0] * steps)),
        acceptance=float(finite.mean()) if finite.size else float("nan"),
    )


def _snapshot_observer(
    algorithm: PFAlgorithm,
    truth: FloatArray,
    times: Sequence[int],
    sink: list[Snapshot],
) -> Callable[[int, FloatArray, FloatArray], None]:
    wanted = set(times)

    def observe(t: int, states: FloatArray, log_weights: FloatArray) -> None:
        if t in wanted:
            weights = normalised_weights(log_weights[0])  # the batch's first run
            sink.append(Snapshot(algorithm, t, float(truth[t, 0]), states[0, :, 0].copy(), weights))

    return observe
