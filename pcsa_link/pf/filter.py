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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pcsa_link.pf.models import StateSpaceModel
from pcsa_link.pf.moves import MoveContext, MoveStep, move_and_resample
from pcsa_link.pf.resampling import ResamplingRule
from pcsa_link.pf.weights import ess_of, normalise, weighted_mean
from pcsa_link.validation import require_at_least

__all__ = ["FilterRun", "ParticleFilter", "StepObserver", "StepRecord", "run_filter"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


@dataclass(frozen=True)
class StepRecord:
    """One step; with R particle sets every field has a leading (R,) axis."""

    t: int
    estimate: FloatArray  # (d,), eq. 5
    ess_before_move: Any  # after weighting
    ess: Any  # after the pre-resampling move, before resampling
    spread: FloatArray  # (d,) weighted standard deviation of the particles
    resampled: Any
    moves_accepted: Any
    moves_proposed: Any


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
        runs: int | None = None,
    ) -> None:
        self.model = model
        self.n_particles = require_at_least(n_particles, 1, "n_particles")
        self.runs = None if runs is None else require_at_least(runs, 1, "runs")
        self.rng = rng
        self.resampling = resampling if resampling is not None else ResamplingRule()
        self.move = move
        self.states: FloatArray = model.sample_initial(n_particles, rng, runs)
        shape = (n_particles,) if runs is None else (runs, n_particles)
        self.log_weights: FloatArray = np.full(shape, -np.log(n_particles))

    def step(self, t: int, observation: FloatArray) -> StepRecord:
        """Propagate, weight, move and resample (``moves.move_and_resample``) for y_t."""
        model, rng = self.model, self.rng
        previous = self.states
        prior_log_weights = self.log_weights
        states = model.sample_transition(t, previous, rng)
        scores = prior_log_weights + model.log_likelihood(t, states, observation)
        ess_before_move = ess_of(normalise(scores)[1])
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
            parents = previous
            if ancestors is not None:
                parents = (
                    np.take_along_axis(previous, ancestors[..., None], axis=-2)
                    if previous.ndim > 2
                    else previous[ancestors]
                )

            def log_target(candidates: FloatArray) -> FloatArray:
                result: FloatArray = model.log_likelihood(
                    t, candidates, observation
                ) + model.log_transition_density(t, parents, candidates)
                return result

            return MoveContext(log_target)

        def resample(
            weights: FloatArray, ess: Any
        ) -> IndexArray | tuple[IndexArray, NDArray[np.bool_]] | None:
            n, rule = self.n_particles, self.resampling
            if self.runs is None:
                if not rule.should_resample(ess, n):
                    return None
                ancestors: IndexArray = rule.resampler(weights, n, rng)
                return ancestors
            rows = rule.rows_to_resample(ess, n)
            if not rows.any():
                return None
            every = np.broadcast_to(np.arange(n), weights.shape).copy()
            every[rows] = rule.resampler(weights[rows], n, rng)
            return every, rows

        def estimate(moved: FloatArray, weights: FloatArray) -> None:
            summary["estimate"] = mean = weighted_mean(weights, moved)
            summary["spread"] = np.sqrt(weighted_mean(weights, (moved - mean[..., None, :]) ** 2))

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
            scheduled.resampled,
            scheduled.accepted,
            scheduled.proposed,
        )


@dataclass(frozen=True)
class FilterRun:
    """A run's records; with R particle sets every field has a leading (R,) axis."""

    estimates: FloatArray  # (T, d)
    ess: FloatArray  # (T,)
    spread: FloatArray  # (T, d)
    resample_count: Any  # int
    acceptance: Any  # float: fraction of proposed moves kept (nan without a move step)


def run_filter(
    particle_filter: ParticleFilter,
    observations: FloatArray,
    observer: StepObserver | None = None,
) -> FilterRun:
    """Step the filter over y_1..y_T (shape (T, k); (R, T, k) for a filter of R particle
    sets); the observer sees each step's particles."""
    batched = particle_filter.runs is not None
    sequence = np.swapaxes(observations, 0, 1) if batched else observations
    records = []
    for t, observation in enumerate(sequence, start=1):
        records.append(particle_filter.step(t, observation))
        if observer is not None:
            observer(t, particle_filter.states, particle_filter.log_weights)
    axis = 1 if batched else 0
    lead = (particle_filter.runs,) if particle_filter.runs is not None else ()

    def total(values: list[Any]) -> Any:
        return np.sum([np.broadcast_to(v, lead) for v in values], axis=0)

    proposed = total([r.moves_proposed for r in records])
    accepted = total([r.moves_accepted for r in records])
    with np.errstate(divide="ignore", invalid="ignore"):
        acceptance = np.where(proposed > 0, accepted / np.maximum(proposed, 1), np.nan)
    return FilterRun(
        estimates=np.stack([r.estimate for r in records], axis=axis),
        ess=np.stack([np.asarray(r.ess, dtype=float) for r in records], axis=axis),
        spread=np.stack([r.spread for r in records], axis=axis),
        resample_count=total([r.resampled for r in records])
        if batched
        else int(sum(bool(r.resampled) for r in records)),
        acceptance=acceptance if batched else float(acceptance),
    )
