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
from pcsa_link.filter import run_filter
from pcsa_link.models import GrowthForm, GrowthModel, simulate
from pcsa_link.seeding import rng_for
from pcsa_link.stats import MeanCI, PairedComparison, mean_ci, paired_comparison
from pcsa_link.validation import parse_enum, require_at_least
from pcsa_link.weights import normalised_weights

__all__ = [
    "PAPER_ALGORITHMS",
    "PFBenchConfig",
    "PFBenchResult",
    "Snapshot",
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
        10, 30, 50, 80, 100, 200, 300, 500,
    )  # fmt: skip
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
        10, 40, 75,
    )  # fmt: skip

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
    """Every cell of ``config.cells()``, each over its runs, on common random numbers."""
    model = GrowthModel(form=config.form)
    cells = config.cells()
    total = sum(config.runs_for(n) for _, n in cells)
    max_runs = max(config.runs_for(n) for _, n in cells)
    datasets = [simulate(model, config.steps, rng_for(config.seed, r, 0)) for r in range(max_runs)]
    done = 0
    results: dict[tuple[PFAlgorithm, int], CellResult] = {}
    snapshots: list[Snapshot] = []
    for algorithm, n in cells:
        runs = config.runs_for(n)
        rmse, seconds, mean_ess = np.empty(runs), np.empty(runs), np.empty(runs)
        ess_sum, spread_sum = np.zeros(config.steps), np.zeros(config.steps)
        resamples = 0
        accept_sum, accept_count = 0.0, 0
        for r in range(runs):
            truth, observations = datasets[r]
            rng = rng_for(config.seed, r, 1, n)
            particle_filter = make_filter(algorithm, model, n, rng)
            observer = None
            if r == 0 and n == config.snapshot_particles:
                observer = _snapshot_observer(algorithm, truth, config.snapshot_times, snapshots)
            start = clock()
            run = run_filter(particle_filter, observations, observer)
            seconds[r] = clock() - start
            rmse[r] = float(np.sqrt(np.mean((run.estimates[:, 0] - truth[1:, 0]) ** 2)))  # eq. 16
            mean_ess[r] = float(run.ess.mean())
            ess_sum += run.ess
            spread_sum += run.spread[:, 0]
            resamples += run.resample_count
            if np.isfinite(run.acceptance):
                accept_sum += run.acceptance
                accept_count += 1
            done += 1
            if progress is not None:
                progress(done, total)
        results[(algorithm, n)] = CellResult(
            rmse=rmse,
            seconds=seconds,
            mean_ess=mean_ess,
            ess_curve=ess_sum / runs,
            spread_curve=spread_sum / runs,
            resample_rate=resamples / (runs * config.steps),
            acceptance=accept_sum / accept_count if accept_count else float("nan"),
        )
    return PFBenchResult(config, results, snapshots)


def _snapshot_observer(
    algorithm: PFAlgorithm,
    truth: FloatArray,
    times: Sequence[int],
    sink: list[Snapshot],
) -> Callable[[int, FloatArray, FloatArray], None]:
    wanted = set(times)

    def observe(t: int, states: FloatArray, log_weights: FloatArray) -> None:
        if t in wanted:
            weights = normalised_weights(log_weights)
            sink.append(Snapshot(algorithm, t, float(truth[t, 0]), states[:, 0].copy(), weights))

    return observe
