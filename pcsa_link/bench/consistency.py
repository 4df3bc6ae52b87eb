"""Filter consistency: the average normalised estimation error squared (ANEES) over seeds.

NEES_k = (x_k − x̂_k)ᵀ·P̂_k⁻¹·(x_k − x̂_k) for the pose (3 degrees of freedom) after each scan,
with x̂ and P̂ the particle cloud's mean and covariance. Averaged over S independent seeds, a
consistent filter's ANEES lies within the two-sided χ²(3S)/S interval (Bar-Shalom, Li &
Kirubarajan 2001, §5.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.algorithms import SLAMAlgorithm, estimator_models, make_slam
from pcsa_link.runs import ScanNEES, drive
from pcsa_link.seeding import rng_for
from pcsa_link.validation import require_at_least, require_in_range
from pcsa_link.world.profile import RobotProfile
from pcsa_link.world.scenario import Scenario
from pcsa_link.world.simulation import simulate_run

__all__ = ["ConsistencyResult", "pose_anees"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ConsistencyResult:
    times: FloatArray  # (K,) seconds of each scan
    anees: FloatArray  # (K,) ANEES after each scan
    low: float  # the χ² interval for the average over ``seeds``
    high: float
    seeds: int

    def fraction_within(self, first: int | None = None) -> float:
        values = self.anees[:first]
        return float(np.mean((values >= self.low) & (values <= self.high)))


def pose_anees(
    scenario: Scenario,
    algorithm: SLAMAlgorithm | str,
    n_particles: int,
    seeds: int,
    horizon: float,
    seed: int = 0,
    level: float = 0.99,
    profile: RobotProfile | None = None,
) -> ConsistencyResult:
    """ANEES of the pose after every scan during the first ``horizon`` seconds of each run
    (the estimator built from ``profile`` in place of the scenario's models, if given)."""
    require_at_least(seeds, 1, "seeds")
    require_in_range(level, 0.0, 1.0, "level", low_open=True)
    models = estimator_models(scenario, profile)
    values = []
    times: list[float] = []
    for r in range(seeds):
        run = simulate_run(scenario, rng_for(seed, r, 0))
        slam = make_slam(algorithm, models, n_particles, rng_for(seed, r, 1))
        nees = ScanNEES(run.true_poses)
        drive(slam, run, nees, steps=round(horizon / run.dt))
        values.append(nees.values)
        times = nees.times
    length = min(len(v) for v in values)
    anees = np.mean([v[:length] for v in values], axis=0)
    tail = (1.0 - level) / 2.0
    from scipy import stats  # imported where used: it is slow to import

    low, high = stats.chi2.ppf([tail, 1.0 - tail], 3 * seeds) / seeds
    return ConsistencyResult(np.array(times[:length]), anees, float(low), float(high), seeds)
