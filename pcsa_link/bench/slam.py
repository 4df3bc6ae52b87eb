"""The paper's §5.2 experiment: FastSLAM 1.0 / 2.0 and the GFA, PCSA and resample-move
variants on the paper's scenario, over many seeds with common random numbers.

Pure: the caller passes the clock and chooses how to parallelise (``run_slam_seed`` is one
independent task per scenario and seed). Seed r of a scenario simulates its world from
``SeedSequence([seed, r, 0])``; every algorithm filters that same run with the filter stream
``SeedSequence([seed, r, 1, N])``.

Metrics over every control step k of the run (the paper compares "8000 sampling moments";
we use the whole run, both loops): position error ρ_k = ‖p̂_k − p_k‖ (eq. 19), its mean and
variance, RMSE in x and in y, and the landmark RMSE over the landmarks observed, at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray

from pcsa_link.algorithms import SLAMAlgorithm, estimator_models, make_slam
from pcsa_link.bench.slam_run import RunMetrics, TrajectoryTrace, filter_run
from pcsa_link.seeding import rng_for
from pcsa_link.slam.fastslam import Association
from pcsa_link.stats import MeanCI, PairedComparison, mean_ci, paired_comparison
from pcsa_link.validation import parse_enum, require_at_least
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.scenario import Scenario
from pcsa_link.world.simulation import simulate_run

__all__ = [
    "BASELINE",
    "RunMetrics",
    "SLAMBenchConfig",
    "SLAMBenchResult",
    "SeedResult",
    "TrajectoryTrace",
    "filter_run",
    "run_slam_seed",
    "summarise",
]

FloatArray = NDArray[np.float64]
Clock = Callable[[], float]


BASELINE = SLAMAlgorithm.FASTSLAM2


@dataclass(frozen=True)
class SLAMBenchConfig:
    # the text beside each type is its --help in ``pcsa-link bench slam``
    scenarios: Annotated[tuple[str, ...], "scenario names or JSON files"] = (
        "bailey-webmap",
        "paper-table4",
    )
    seeds: Annotated[int, "seeds per scenario"] = 30
    particles: Annotated[int, "particles N"] = 100
    algorithms: Annotated[tuple[SLAMAlgorithm, ...], "algorithms"] = tuple(SLAMAlgorithm)
    sweep_particles: Annotated[tuple[int, ...], "particle counts of the accuracy sweep"] = (
        10, 30, 100, 300, 1000,
    )  # fmt: skip
    sweep_seeds: Annotated[int, "seeds of the accuracy sweep (0 to skip it)"] = 5
    sweep_algorithms: Annotated[tuple[SLAMAlgorithm, ...], "algorithms of the sweep"] = (
        SLAMAlgorithm.FASTSLAM2,
        SLAMAlgorithm.PCSA,
    )
    association: Annotated[Association, "data association"] = Association.KNOWN
    observe_every: Annotated[
        int, "control steps between scans (0: the scenario's; Bailey's code effectively 9)"
    ] = 0
    seed: Annotated[int, "master seed"] = 52000
    robot_profile: Annotated[
        str | None,
        "a robot profile (a name in profiles/, a TOML or JSON file, inline JSON): the "
        "estimators' motion model, noise, start covariance and known-landmark gate replace "
        "the scenario's (a bicycle's: the simulator drives the scenario's bicycle)",
    ] = None

    def __post_init__(self) -> None:
        require_at_least(self.seeds, 2, "seeds")
        require_at_least(self.sweep_seeds, 0, "sweep_seeds")
        require_at_least(self.particles, 1, "particles")
        require_at_least(self.observe_every, 0, "observe_every")
        for n in self.sweep_particles:
            require_at_least(n, 1, "sweep_particles")
        if not self.scenarios:
            raise ValueError("scenarios must name at least one scenario")
        algorithms = tuple(parse_enum(SLAMAlgorithm, a, "algorithm") for a in self.algorithms)
        if BASELINE not in algorithms:
            raise ValueError(
                "algorithms must include 'fastslam2', the baseline of the paired tests"
            )
        object.__setattr__(self, "algorithms", algorithms)
        sweep = tuple(parse_enum(SLAMAlgorithm, a, "algorithm") for a in self.sweep_algorithms)
        object.__setattr__(self, "sweep_algorithms", sweep)
        object.__setattr__(
            self, "association", parse_enum(Association, self.association, "association")
        )

    def tasks(self) -> list[tuple[str, int]]:
        """(scenario, seed index) pairs: each an independent unit of work."""
        return [(s, r) for s in self.scenarios for r in range(max(self.seeds, self.sweep_seeds))]

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenarios": list(self.scenarios),
            "seeds": self.seeds,
            "particles": self.particles,
            "algorithms": [a.value for a in self.algorithms],
            "sweep_particles": list(self.sweep_particles),
            "sweep_seeds": self.sweep_seeds,
            "sweep_algorithms": [a.value for a in self.sweep_algorithms],
            "association": self.association.value,
            "observe_every": self.observe_every,
            "seed": self.seed,
            "robot_profile": self.robot_profile,
        }


@dataclass
class SeedResult:
    scenario: str
    seed_index: int
    completed: bool
    metrics: dict[tuple[SLAMAlgorithm, int], RunMetrics]
    # with unknown association: each main algorithm again with known association, same run
    # and filter stream, to pair against
    known_metrics: dict[SLAMAlgorithm, RunMetrics] = field(default_factory=dict)
    # the main run's traces (N = config.particles), kept for seed 0 only
    traces: dict[SLAMAlgorithm, TrajectoryTrace] = field(default_factory=dict)
    truth: FloatArray | None = None  # (K + 1, 3) true poses, seed 0 only
    dt: float = 0.0


def run_slam_seed(
    config: SLAMBenchConfig,
    scenario: Scenario,
    seed_index: int,
    clock: Clock,
    profile: RobotProfile | None = None,
) -> SeedResult:
    """Every algorithm (and every sweep point) on one simulated run of one scenario; the
    estimators built from ``profile`` (``config.robot_profile``, loaded) if one is given."""
    run = simulate_run(scenario, rng_for(config.seed, seed_index, 0))
    models = estimator_models(scenario, profile)
    cells: list[tuple[SLAMAlgorithm, int]] = []
    if seed_index < config.seeds:
        cells += [(a, config.particles) for a in config.algorithms]
    if seed_index < config.sweep_seeds:
        cells += [
            (a, n)
            for n in config.sweep_particles
            for a in config.sweep_algorithms
            if (a, n) not in cells
        ]
    result = SeedResult(scenario.name, seed_index, run.completed, {}, dt=run.dt)
    for algorithm, n in cells:
        slam = make_slam(
            algorithm, models, n, rng_for(config.seed, seed_index, 1, n), config.association
        )
        metrics, trace = filter_run(slam, run, scenario, clock)
        result.metrics[(algorithm, n)] = metrics
        if seed_index == 0 and n == config.particles:
            result.traces[algorithm] = trace
    if config.association is Association.UNKNOWN and seed_index < config.seeds:
        n = config.particles
        for algorithm in config.algorithms:
            slam = make_slam(
                algorithm, models, n, rng_for(config.seed, seed_index, 1, n), Association.KNOWN
            )
            result.known_metrics[algorithm] = filter_run(slam, run, scenario, clock)[0]
    if seed_index == 0:
        result.truth = run.true_poses
    return result


@dataclass
class SLAMBenchResult:
    config: SLAMBenchConfig
    scenarios: dict[str, Scenario]
    seeds: list[SeedResult]

    def values(
        self,
        scenario: str,
        algorithm: SLAMAlgorithm,
        n: int,
        metric: str,
        first_seeds: int | None = None,
    ) -> FloatArray:
        """One metric over the seeds that ran (algorithm, n), in seed order; only the first
        ``first_seeds`` seeds if given."""
        rows = [
            getattr(s.metrics[(algorithm, n)], metric)
            for s in sorted(self.seeds, key=lambda s: s.seed_index)
            if s.scenario == scenario
            and (algorithm, n) in s.metrics
            and (first_seeds is None or s.seed_index < first_seeds)
        ]
        return np.array(rows, dtype=np.float64)

    def summary(self, scenario: str, algorithm: SLAMAlgorithm, n: int, metric: str) -> MeanCI:
        return mean_ci(self.values(scenario, algorithm, n, metric))

    def sweep_values(
        self, scenario: str, algorithm: SLAMAlgorithm, n: int, metric: str
    ) -> FloatArray:
        """A metric of the particle sweep: the same first ``sweep_seeds`` seeds at every N."""
        return self.values(scenario, algorithm, n, metric, self.config.sweep_seeds)

    def sweep_summary(self, scenario: str, algorithm: SLAMAlgorithm, n: int, metric: str) -> MeanCI:
        return mean_ci(self.sweep_values(scenario, algorithm, n, metric))

    def versus_baseline(
        self, scenario: str, algorithm: SLAMAlgorithm, metric: str
    ) -> PairedComparison:
        n = self.config.particles
        return paired_comparison(
            self.values(scenario, algorithm, n, metric), self.values(scenario, BASELINE, n, metric)
        )

    def known_values(self, scenario: str, algorithm: SLAMAlgorithm, metric: str) -> FloatArray:
        """A metric of the known-association reference runs (unknown-association benches)."""
        rows = [
            getattr(s.known_metrics[algorithm], metric)
            for s in sorted(self.seeds, key=lambda s: s.seed_index)
            if s.scenario == scenario and algorithm in s.known_metrics
        ]
        return np.array(rows, dtype=np.float64)

    def versus_known(
        self, scenario: str, algorithm: SLAMAlgorithm, metric: str
    ) -> PairedComparison:
        """Unknown against known association, seed by seed (unknown − known)."""
        return paired_comparison(
            self.values(scenario, algorithm, self.config.particles, metric),
            self.known_values(scenario, algorithm, metric),
        )

    def landmark_count_errors(self, scenario: str, algorithm: SLAMAlgorithm) -> NDArray[np.intp]:
        """Landmarks mapped − seen at the end of each seed's run (N = config.particles)."""
        values = self.values(scenario, algorithm, self.config.particles, "landmark_count_error")
        return values.astype(np.intp)

    def landmark_count_summary(
        self, scenario: str, algorithm: SLAMAlgorithm
    ) -> tuple[list[tuple[int, int]], float]:
        """(mapped − seen value, seeds with it) in increasing value, and the fraction of seeds
        within one landmark of the number seen."""
        errors = self.landmark_count_errors(scenario, algorithm)
        values, counts = np.unique(errors, return_counts=True)
        histogram = [(int(v), int(c)) for v, c in zip(values, counts, strict=True)]
        return histogram, float(np.mean(np.abs(errors) <= 1))

    def seed_zero(self, scenario: str) -> SeedResult:
        return next(s for s in self.seeds if s.scenario == scenario and s.seed_index == 0)

    def _estimators_dict(self, name: str) -> dict[str, dict[str, Any]]:
        """Per algorithm: the aligned error, the NEES band share, the smoothed error if any."""
        n = self.config.particles
        estimators = {}
        for a in self.config.algorithms:
            row: dict[str, Any] = {
                "aligned_error": self.summary(name, a, n, "aligned_error").to_dict(),
                "nees_inside": float(np.mean(self.values(name, a, n, "nees_inside"))),
            }
            smoothed = self.values(name, a, n, "smoothed_error")
            if np.all(np.isfinite(smoothed)):
                row["smoothed_error"] = mean_ci(smoothed).to_dict()
            estimators[a.value] = row
        return estimators

    def to_dict(self) -> dict[str, Any]:
        metrics = (
            "mean_error",
            "error_variance",
            "rmse_x",
            "rmse_y",
            "landmark_rmse",
            "real_time_factor",
            "ms_per_step",
        )
        out: dict[str, Any] = {"config": self.config.to_dict(), "scenarios": {}}
        for name in self.config.scenarios:
            n = self.config.particles
            table = {
                a.value: {m: self.summary(name, a, n, m).to_dict() for m in metrics}
                for a in self.config.algorithms
            }
            paired = {
                a.value: {
                    m: self.versus_baseline(name, a, m).to_dict()
                    for m in ("mean_error", "rmse_x", "rmse_y", "landmark_rmse")
                }
                for a in self.config.algorithms
                if a is not BASELINE
            }
            sweep = (
                {
                    a.value: {
                        str(k): {
                            "mean_error": self.sweep_summary(name, a, k, "mean_error").to_dict(),
                            "ms_per_step": float(
                                np.median(self.sweep_values(name, a, k, "ms_per_step"))
                            ),
                        }
                        for k in self.config.sweep_particles
                    }
                    for a in self.config.sweep_algorithms
                }
                if self.config.sweep_seeds >= 2
                else {}
            )
            completed = [s.completed for s in self.seeds if s.scenario == name]
            per_seed = {
                a.value: self.values(name, a, n, "mean_error").tolist()
                for a in self.config.algorithms
            }
            per_seed_aligned = {
                a.value: self.values(name, a, n, "aligned_error").tolist()
                for a in self.config.algorithms
            }
            association: dict[str, Any] = {}
            for a in self.config.algorithms:
                association[a.value] = {
                    "mapped_minus_seen": self.landmark_count_errors(name, a).tolist(),
                    "within_one": self.landmark_count_summary(name, a)[1],
                }
                if self.config.association is Association.UNKNOWN:
                    association[a.value]["paired_vs_known"] = {
                        m: self.versus_known(name, a, m).to_dict()
                        for m in ("mean_error", "landmark_rmse")
                    }
            estimators = self._estimators_dict(name)
            out["scenarios"][name] = {
                "course_completed": all(completed),
                "online_smoothed_aligned_nees": estimators,
                "landmark_count": association,
                "table5_6": table,
                "paired_vs_fastslam2": paired,
                "particle_sweep": sweep,
                "per_seed_mean_error": per_seed,
                "per_seed_aligned_error": per_seed_aligned,
            }
        return out


def summarise(
    config: SLAMBenchConfig, scenarios: dict[str, Scenario], seeds: Sequence[SeedResult]
) -> SLAMBenchResult:
    return SLAMBenchResult(config, scenarios, list(seeds))
