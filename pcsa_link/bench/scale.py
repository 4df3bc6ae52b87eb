"""Speed and scale of the SLAM filters: real-time factor, cost growth with the particle count N
and the map size M, peak memory, and where the time goes.

Pure: the caller passes the clock and a memory probe (``probe(work) -> peak bytes`` of running
``work``), so this module reads neither. Timings come from a pass without the probe (tracing
allocations slows them); the peak memory from a second pass under it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray

from pcsa_link.algorithms import SLAMAlgorithm, estimator_models, make_slam
from pcsa_link.runs import Costs, drive
from pcsa_link.seeding import rng_for
from pcsa_link.slam.interface import SLAMFilter
from pcsa_link.validation import require_at_least
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.scenario import Scenario
from pcsa_link.world.simulation import SimulatedRun, simulate_run

__all__ = [
    "CostBreakdown",
    "ScaleConfig",
    "ScaleResult",
    "generated_map",
    "profile_run",
    "run_scale_benchmark",
]

FloatArray = NDArray[np.float64]
Clock = Callable[[], float]
MemoryProbe = Callable[[Callable[[], object]], int]


@dataclass(frozen=True)
class CostBreakdown:
    """Wall time of one filter over one run, split by the work done."""

    predict_s: float
    update_s: float
    estimate_s: float
    steps: int
    updates: int
    duration: float  # simulated seconds

    @property
    def total_s(self) -> float:
        return self.predict_s + self.update_s + self.estimate_s

    @property
    def real_time_factor(self) -> float:
        return self.duration / self.total_s if self.total_s > 0 else float("inf")

    @property
    def ms_per_update(self) -> float:
        return 1e3 * self.update_s / max(self.updates, 1)

    @property
    def us_per_predict(self) -> float:
        return 1e6 * self.predict_s / max(self.steps, 1)

    def to_dict(self) -> dict[str, float]:
        return {
            "predict_s": self.predict_s,
            "update_s": self.update_s,
            "estimate_s": self.estimate_s,
            "steps": self.steps,
            "updates": self.updates,
            "duration": self.duration,
            "real_time_factor": self.real_time_factor,
            "ms_per_update": self.ms_per_update,
            "us_per_predict": self.us_per_predict,
        }


def profile_run(slam: SLAMFilter, run: SimulatedRun, clock: Clock) -> CostBreakdown:
    """Step ``slam`` through ``run``, timing prediction, scan updates and estimates apart."""
    costs = Costs(clock)
    drive(slam, run, costs, clock=clock)
    return CostBreakdown(
        costs.predict_seconds,
        costs.update_seconds,
        costs.estimate_seconds,
        run.steps,
        costs.updates,
        run.duration,
    )


def generated_map(scenario: Scenario, landmarks: int, rng: np.random.Generator) -> Scenario:
    """``scenario`` with ``landmarks`` landmarks drawn uniformly over its course's bounding box
    grown by the sensor range: M grows, the course and everything else stay."""
    require_at_least(landmarks, 1, "landmarks")
    course = np.vstack([scenario.waypoint_array, scenario.start[None, :2]])
    low = course.min(axis=0) - scenario.sensor_range
    high = course.max(axis=0) + scenario.sensor_range
    points = low + (high - low) * rng.random((landmarks, 2))
    return scenario.model_copy(
        update={
            "name": f"{scenario.name}-m{landmarks}",
            "landmarks": [(float(x), float(y)) for x, y in points],
        }
    )


@dataclass(frozen=True)
class ScaleConfig:
    # the text beside each type is its --help in ``pcsa-link bench scale``
    algorithms: Annotated[tuple[SLAMAlgorithm, ...], "algorithms for the real-time factor"] = tuple(
        SLAMAlgorithm
    )
    particles: Annotated[int, "particles N for the real-time factor"] = 100
    repeats: Annotated[int, "runs per real-time factor (the median is reported)"] = 3
    n_sweep: Annotated[tuple[int, ...], "particle counts"] = (100, 300, 1000, 3000, 5000)
    m_sweep: Annotated[tuple[int, ...], "landmark counts of the generated maps"] = (
        35,
        100,
        300,
        1000,
    )
    sweep_algorithms: Annotated[tuple[SLAMAlgorithm, ...], "algorithms of the sweeps"] = (
        SLAMAlgorithm.FASTSLAM2,
        SLAMAlgorithm.PCSA,
    )
    sweep_duration: Annotated[float, "simulated seconds of the course for the sweeps"] = 60.0
    seed: Annotated[int, "master seed"] = 7100

    def __post_init__(self) -> None:
        require_at_least(self.repeats, 1, "repeats")
        for n in (self.particles, *self.n_sweep, *self.m_sweep):
            require_at_least(n, 1, "sizes")
        if self.sweep_duration <= 0:
            raise ValueError(f"sweep_duration must be > 0 s, got {self.sweep_duration}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "algorithms": [a.value for a in self.algorithms],
            "particles": self.particles,
            "repeats": self.repeats,
            "n_sweep": list(self.n_sweep),
            "m_sweep": list(self.m_sweep),
            "sweep_algorithms": [a.value for a in self.sweep_algorithms],
            "sweep_duration": self.sweep_duration,
            "seed": self.seed,
        }


@dataclass
class ScaleResult:
    config: ScaleConfig
    scenario: str
    real_time: dict[SLAMAlgorithm, list[CostBreakdown]] = field(default_factory=dict)
    n_growth: dict[tuple[SLAMAlgorithm, int], tuple[CostBreakdown, int]] = field(
        default_factory=dict
    )
    m_growth: dict[tuple[SLAMAlgorithm, int], tuple[CostBreakdown, int, float]] = field(
        default_factory=dict
    )  # (cost, peak bytes, landmarks seen per scan)

    def median_rtf(self, algorithm: SLAMAlgorithm) -> float:
        return float(np.median([c.real_time_factor for c in self.real_time[algorithm]]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "scenario": self.scenario,
            "real_time": {
                a.value: {"median_rtf": self.median_rtf(a), "runs": [c.to_dict() for c in runs]}
                for a, runs in self.real_time.items()
            },
            "n_growth": {
                f"{a.value}/{n}": {**cost.to_dict(), "peak_bytes": peak}
                for (a, n), (cost, peak) in self.n_growth.items()
            },
            "m_growth": {
                f"{a.value}/{m}": {**cost.to_dict(), "peak_bytes": peak, "seen_per_scan": seen}
                for (a, m), (cost, peak, seen) in self.m_growth.items()
            },
        }


def run_scale_benchmark(
    config: ScaleConfig,
    scenario: Scenario,
    clock: Clock,
    probe: MemoryProbe,
    progress: Callable[[str], None] | None = None,
    profile: RobotProfile | None = None,
) -> ScaleResult:
    """``profile``: the estimators built from a robot profile in place of each world's
    models (the M sweep's generated maps included)."""
    result = ScaleResult(config, scenario.name)
    estimator_models(scenario, profile)  # a profile the simulator cannot feed stops here
    full = simulate_run(scenario, rng_for(config.seed, 0))
    for algorithm in config.algorithms:
        result.real_time[algorithm] = [
            _fresh_run(
                algorithm, scenario, config.particles, (config.seed, 1, r), full, clock, profile
            )
            for r in range(config.repeats)
        ]
        if progress:
            progress(f"real time: {algorithm.value}")
    short = scenario.model_copy(update={"max_duration": config.sweep_duration})
    short_run = simulate_run(short, rng_for(config.seed, 2))
    for algorithm in config.sweep_algorithms:
        for n in config.n_sweep:
            work = partial(
                _fresh_run, algorithm, short, n, (config.seed, 3, n), short_run, clock, profile
            )
            cost, peak = work(), probe(work)
            result.n_growth[(algorithm, n)] = (cost, peak)
            if progress:
                progress(f"N = {n}: {algorithm.value}")
        for m in config.m_sweep:
            world = generated_map(short, m, rng_for(config.seed, 4, m))
            world_run = simulate_run(world, rng_for(config.seed, 5, m))
            seen = float(np.mean([s.landmark_ids.size for s in world_run.scans]))
            entropy = (config.seed, 6, m)
            work = partial(
                _fresh_run, algorithm, world, config.particles, entropy, world_run, clock, profile
            )
            cost, peak = work(), probe(work)
            result.m_growth[(algorithm, m)] = (cost, peak, seen)
            if progress:
                progress(f"M = {m}: {algorithm.value}")
    return result


def _fresh_run(
    algorithm: SLAMAlgorithm,
    scenario: Scenario,
    n_particles: int,
    entropy: tuple[int, ...],
    run: SimulatedRun,
    clock: Clock,
    profile: RobotProfile | None = None,
) -> CostBreakdown:
    models = estimator_models(scenario, profile)
    return profile_run(make_slam(algorithm, models, n_particles, rng_for(*entropy)), run, clock)
