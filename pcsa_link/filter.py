"""Sequential importance resampling over any ``StateSpaceModel``, one ``step()`` per observation.

Order of one step at time t (bootstrap proposal q = p(x_t | x_{t-1})):
1. propagate every particle through the transition;
2. weight: log w_i ← log w_i + log p(y_t | x_i) (eq. 2 with q = prior);
3. a move step that acts on the weighted set (PCSA, GFA), if configured: it compares the weight
   at a moved state with the current one on the same (unnormalised) scale; then normalise
   (eq. 3);
4. estimate x̂_t = Σ w_i x_i (eq. 5) and the effective sample size (eq. 4);
5. resample according to the policy (always / N_eff < threshold·N / never);
6. a move step that follows resampling (resample-move), if configured.

Steps 3–6 are ``moves.move_and_resample``, the schedule FastSLAM follows too. The filter
does not log, time or plot itself: callers watch it through ``StepRecord`` and an
optional observer (``particles``' collectors in spirit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.models import StateSpaceModel
from pcsa_link.moves import MoveContext, MoveStep, move_and_resample
from pcsa_link.resampling import ResamplingRule
from pcsa_link.validation import require_at_least
from pcsa_link.weights import ess_of_weights, normalise

__all__ = ["FilterRun", "ParticleFilter", "StepObserver", "StepRecord", "run_filter"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


@dataclass(frozen=True)
class StepRecord:
    t: int
    estimate: FloatArray  # (d,), eq. 5
    ess_before_move: float  # after weighting
    ess: float  # after the pre-resampling move, before resampling
    spread: FloatArray  # (d,) weighted standard deviation of the particles
    resampled: bool
    moves_accepted: int
    moves_proposed: int


StepObserver = Callable[[int, FloatArray, FloatArray], None]  # (t, states, log_weights)


class ParticleFilter:
    """A particle set (states (N, d), log-weights (N,)) stepped over a model."""

    def __init__(
        self,
        model: StateSpaceModel,
        n_particles: int,
        rng: np.random.Generator,
        resampling: ResamplingRule | None = None,
        move: MoveStep | None = None,
    ) -> None:
        self.model = model
        self.n_particles = require_at_least(n_particles, 1, "n_particles")
        self.rng = rng
        self.resampling = resampling if resampling is not None else ResamplingRule()
        self.move = move
        self.states: FloatArray = model.sample_initial(n_particles, rng)
        self.log_weights: FloatArray = np.full(n_particles, -np.log(n_particles))

    def step(self, t: int, observation: FloatArray) -> StepRecord:
        """Propagate, weight, move and resample (``moves.move_and_resample``) for y_t."""
        model, rng = self.model, self.rng
        previous = self.states
        prior_log_weights = self.log_weights
        states = model.sample_transition(t, previous, rng)
        scores = prior_log_weights + model.log_likelihood(t, states, observation)
        ess_before_move = ess_of_weights(normalise(scores)[1])
        summary: dict[str, FloatArray] = {}

        def weight_at(candidates: FloatArray) -> FloatArray:
            # on the scale of ``scores``: a move compares a candidate with the current weight
            result: FloatArray = prior_log_weights + model.log_likelihood(
                t, candidates, observation
            )
            return result

        def redraw(slots: IndexArray, generator: np.random.Generator) -> FloatArray:
            return model.sample_transition(t, previous[slots], generator)

        def posterior_at(ancestors: IndexArray | None) -> MoveContext:
            parents = previous if ancestors is None else previous[ancestors]

            def log_target(candidates: FloatArray) -> FloatArray:
                result: FloatArray = model.log_likelihood(
                    t, candidates, observation
                ) + model.log_transition_density(t, parents, candidates)
                return result

            return MoveContext(log_target)

        def resample(weights: FloatArray, ess: float) -> IndexArray | None:
            if not self.resampling.should_resample(ess, self.n_particles):
                return None
            ancestors: IndexArray = self.resampling.resampler(weights, self.n_particles, rng)
            return ancestors

        def estimate(moved: FloatArray, weights: FloatArray) -> None:
            summary["estimate"] = mean = weights @ moved
            summary["spread"] = np.sqrt(weights @ (moved - mean) ** 2)

        scheduled = move_and_resample(
            self.move,
            states,
            scores,
            rng,
            weighted=lambda: MoveContext(weight_at, redraw),
            resample=resample,
            resampled=posterior_at,
            before_resampling=estimate,
        )
        self.states, self.log_weights = scheduled.states, scheduled.log_weights
        return StepRecord(
            t,
            summary["estimate"],
            ess_before_move,
            scheduled.ess,
            summary["spread"],
            scheduled.ancestors is not None,
            scheduled.accepted,
            scheduled.proposed,
        )


@dataclass(frozen=True)
class FilterRun:
    estimates: FloatArray  # (T, d)
    ess: FloatArray  # (T,)
    spread: FloatArray  # (T, d)
    resample_count: int
    acceptance: float  # fraction of proposed moves kept (nan without a move step)


def run_filter(
    particle_filter: ParticleFilter,
    observations: FloatArray,
    observer: StepObserver | None = None,
) -> FilterRun:
    """Step the filter over y_1..y_T (shape (T, k)); the observer sees each step's particles."""
    records = []
    for t, observation in enumerate(observations, start=1):
        records.append(particle_filter.step(t, observation))
        if observer is not None:
            observer(t, particle_filter.states, particle_filter.log_weights)
    proposed = sum(r.moves_proposed for r in records)
    accepted = sum(r.moves_accepted for r in records)
    return FilterRun(
        estimates=np.stack([r.estimate for r in records]),
        ess=np.array([r.ess for r in records]),
        spread=np.stack([r.spread for r in records]),
        resample_count=sum(r.resampled for r in records),
        acceptance=accepted / proposed if proposed else float("nan"),
    )
