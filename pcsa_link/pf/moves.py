"""Move steps applied to a weighted particle set after importance sampling.

Three operators share one interface, ``move(states, log_weights, context, rng) -> MoveResult``:

* ``PCSAMove``: the plant-cell-swarm step of the paper (§3–4, eq. 9–14), a greedy optimiser
  that pulls particles toward the best one. **It does not preserve the distribution the
  particles represent**: a moved particle keeps the weight evaluated at its new position
  (w_{t-1}·p(y|x*)) with no correction for the prior or the proposal, so the weighted set is no
  longer a proper importance sample of the posterior. We implement it as described and measure
  it; we do not claim it is a valid Monte Carlo method.
* ``GFAMove``: the gravitation-field step (GF-PF, Liu, Li & Jing 2019, after Zheng et al.'s
  Gravitation Field Algorithm, 2010): attraction toward the "central dust" (best particle) and
  a repulsion that keeps particles apart. Same caveat as PCSA.
* ``MetropolisMove``: the principled control, Gilks & Berzuini's resample-move. Random-walk
  Metropolis–Hastings on the current state of each particle, targeting
  p(y_t | x_t)·p(x_t | x_{t-1}) given that particle's own past. The kernel leaves the posterior
  invariant, so the weights stay valid and no bias is introduced.

Our reading of the paper, every interpretation stated (see also docs/algorithms.md):
1. Light intensity P_i is the particle's *normalised* weight; X_sun is the particle of highest
   weight, recomputed at every iteration.
2. L_i = ‖X_i − X_sun‖ in the state's own units (eq. 9); no rescaling of dimensions.
3. Auxin Q_i = 1 + L_i / (1 + P_i) (eq. 10).
4. Growth (eq. 14, the paper's choice): V_i = (a/b)·Q_i·L_i toward X_sun. ``growth="piecewise"``
   uses all of eq. 11: V_i = (a/b)·Q_i·L_i for Q_i ≤ α, ((−a·Q_i + 2·a·α)/c)·L_i for
   α < Q_i ≤ γ (negative: the cell moves away), and the cell dies for Q_i > γ. The paper
   requires V_i < L_i "by a, b, c large enough"; we enforce |V_i| ≤ ``max_step_fraction``·L_i.
5. The move is kept only if the (unnormalised) weight at X_i* is higher (eq. 12–13, "otherwise
   the growth is considered invalid").
6. A dead cell (Q_i > γ; never with the default γ = ∞) is re-drawn from the proposal and kept
   whatever its weight, as eq. 11 case 3 and the text after eq. 13 say; ``dead_cell="keep"``
   leaves it where it is instead.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pcsa_link.pf.weights import (
    ess_of,
    normalise,
    normalised_weights,
    weighted_mean,
)
from pcsa_link.validation import parse_enum, require_at_least, require_in_range, require_positive

__all__ = [
    "EuclideanSpace",
    "GFAMove",
    "MetropolisMove",
    "MoveContext",
    "MoveResult",
    "MoveStage",
    "MoveStep",
    "PCSAMove",
    "Scheduled",
    "StateSpace",
    "move_and_resample",
]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


class StateSpace(Protocol):
    """Vector arithmetic on states: SLAM poses wrap their heading, the 1-D model does not."""

    def difference(self, target: FloatArray, states: FloatArray) -> FloatArray:
        """target − states, broadcast over rows: (d,) and (N, d) → (N, d)."""
        ...

    def retract(self, states: FloatArray, steps: FloatArray) -> FloatArray:
        """states + steps, (N, d) and (N, d) → (N, d)."""
        ...


class EuclideanSpace:
    def difference(self, target: FloatArray, states: FloatArray) -> FloatArray:
        result: FloatArray = target - states
        return result

    def retract(self, states: FloatArray, steps: FloatArray) -> FloatArray:
        result: FloatArray = states + steps
        return result


EUCLIDEAN = EuclideanSpace()


@dataclass(frozen=True)
class MoveContext:
    """What a move step may ask of the filter.

    ``log_target(states)`` scores candidate states slot by slot (shape (N, d) → (N,)): for the
    PCSA and GFA steps the unnormalised log-weight a particle would have there
    (log w_{t-1,i} + log p(y_t | x)); for the Metropolis step the log-density of its own target
    (log p(y_t | x) + log p(x | x_{t-1,i})). ``redraw(slots, rng)`` draws fresh states from the
    proposal for the given slots (shape (k,) → (k, d); for R particle sets, the tuple of row
    and slot indices). Every move also takes R particle sets at once: states (R, N, d),
    log-weights (R, N), its counts then (R,).
    """

    log_target: Callable[[FloatArray], FloatArray]
    redraw: Callable[[Any, np.random.Generator], FloatArray] | None = None
    space: StateSpace = EUCLIDEAN


@dataclass(frozen=True)
class MoveResult:
    states: FloatArray
    log_weights: FloatArray
    accepted: Any  # moves kept, summed over iterations (per particle set: (R,) for R sets)
    proposed: Any  # moves tried, summed over iterations
    redrawn: int  # dead cells re-drawn from the proposal


class MoveStage(enum.StrEnum):
    BEFORE_RESAMPLING = "before-resampling"  # acts on the weighted set (PCSA, GFA)
    AFTER_RESAMPLING = "after-resampling"  # acts after resampling (resample-move)


class MoveStep(Protocol):
    @property
    def stage(self) -> MoveStage: ...

    @property
    def name(self) -> str: ...

    def __call__(
        self,
        states: FloatArray,
        log_weights: FloatArray,
        context: MoveContext,
        rng: np.random.Generator,
    ) -> MoveResult: ...


class GrowthLaw(enum.StrEnum):
    PROMOTING = "promoting"  # eq. 14: V = (a/b)·Q·L for every cell (the paper's choice)
    PIECEWISE = "piecewise"  # eq. 11: promoting, inhibiting, dying


class DeadCell(enum.StrEnum):
    REDRAW = "redraw"  # re-draw from the proposal (eq. 11 case 3)
    KEEP = "keep"  # stay where it is, no growth


@dataclass(frozen=True)
class PCSAMove:
    """The plant-cell-swarm step (§3–4). Parameters as in the paper: 8 iterations, a/b = 0.002."""

    iterations: int = 8
    growth_rate: float = 0.002  # a/b
    inhibition_rate: float = 0.002  # a/c, used only by the piecewise law
    alpha: float = math.inf  # promoting/inhibiting boundary of eq. 11
    gamma: float = math.inf  # auxin above which a cell dies
    growth: GrowthLaw = GrowthLaw.PROMOTING
    dead_cell: DeadCell = DeadCell.REDRAW
    max_step_fraction: float = 0.99  # |V_i| ≤ this · L_i

    def __post_init__(self) -> None:
        require_at_least(self.iterations, 1, "iterations")
        require_positive(self.growth_rate, "growth_rate (a/b)")
        require_positive(self.inhibition_rate, "inhibition_rate (a/c)")
        if not self.alpha > 1.0:  # Q ≥ 1 always, so α ≤ 1 would leave no promoting branch
            raise ValueError(f"alpha must be > 1 (auxin Q is at least 1), got {self.alpha}")
        if not self.gamma >= self.alpha:
            raise ValueError(f"gamma must be ≥ alpha ({self.alpha}), got {self.gamma}")
        require_in_range(self.max_step_fraction, 0.0, 1.0, "max_step_fraction", low_open=True)
        object.__setattr__(self, "growth", parse_enum(GrowthLaw, self.growth, "growth"))
        object.__setattr__(self, "dead_cell", parse_enum(DeadCell, self.dead_cell, "dead_cell"))

    @property
    def stage(self) -> MoveStage:
        return MoveStage.BEFORE_RESAMPLING

    @property
    def name(self) -> str:
        return "pcsa"

    def growth_speed(self, auxin: FloatArray, distance: FloatArray) -> FloatArray:
        """V_i of eq. 14 or eq. 11 (signed: negative moves away), before the step cap."""
        promoting = self.growth_rate * auxin * distance
        if self.growth is GrowthLaw.PROMOTING:
            return promoting
        inhibiting = self.inhibition_rate * (2.0 * self.alpha - auxin) * distance
        speed: FloatArray = np.where(auxin <= self.alpha, promoting, inhibiting)
        return np.where(auxin > self.gamma, 0.0, speed)

    def __call__(
        self,
        states: FloatArray,
        log_weights: FloatArray,
        context: MoveContext,
        rng: np.random.Generator,
    ) -> MoveResult:
        accepted = proposed = redrawn = 0
        can_die = math.isfinite(self.gamma)
        for _ in range(self.iterations):
            _, light = normalise(log_weights)  # P_i
            sun = _take(states, light.argmax(axis=-1))  # X_sun, (..., 1, d)
            toward_sun = context.space.difference(sun, states)  # (..., N, d)
            distance = np.sqrt((toward_sun * toward_sun).sum(axis=-1))  # L_i, eq. 9
            auxin = 1.0 + distance / (1.0 + light)  # Q_i, eq. 10
            cap = self.max_step_fraction * distance
            speed = np.maximum(np.minimum(self.growth_speed(auxin, distance), cap), -cap)
            dead = auxin > self.gamma if can_die else np.zeros(distance.shape, dtype=bool)
            growing = (distance > 0.0) & (speed != 0.0) & ~dead
            # V_i along the unit vector toward X_sun (eq. 12); zero where the cell does not grow
            factor = np.divide(speed, distance, out=np.zeros_like(speed), where=growing)
            candidates = context.space.retract(states, factor[..., None] * toward_sun)
            candidate_log_weights = context.log_target(candidates)  # eq. 13
            improved = growing & (candidate_log_weights > log_weights)
            states = np.where(improved[..., None], candidates, states)
            log_weights = np.where(improved, candidate_log_weights, log_weights)
            accepted += improved.sum(axis=-1)
            proposed += growing.sum(axis=-1)

            if can_die and self.dead_cell is DeadCell.REDRAW and context.redraw is not None:
                slots = np.nonzero(dead)  # one index array per axis of the particle sets
                if slots[0].size:
                    states = states.copy()
                    log_weights = log_weights.copy()
                    chosen = slots[0] if dead.ndim == 1 else slots
                    states[slots] = context.redraw(chosen, rng)
                    log_weights[slots] = context.log_target(states)[slots]
                    redrawn += int(slots[0].size)
        return MoveResult(states, log_weights, accepted, proposed, redrawn)


@dataclass(frozen=True)
class GFAMove:
    """Gravitation-field step (GF-PF), our reading of Liu, Li & Jing 2019 and Zheng et al. 2010.

    Each iteration: the highest-weight particle is the central dust X_c. Every other particle
    is attracted toward it by a random fraction of the gap, ``attraction``·u·(X_c − X_i), and
    repelled from its nearest neighbour X_j by ``repulsion``·u'·(X_i − X_j) (u, u' ~ U(0, 1)), so
    the swarm contracts without collapsing onto one point. The nearest-neighbour search is
    O(N²), which is what makes GF-PF costlier than PCSA-PF. As in the PCSA step, a move is kept
    only when it raises the particle's weight (``greedy=True``); with ``greedy=False`` every
    move is kept and re-weighted. Zheng's dust "absorption" (deleting dust that reaches the
    centre) has no counterpart in a fixed-size particle set and is left out.
    """

    iterations: int = 3
    attraction: float = 0.5
    repulsion: float = 0.1
    greedy: bool = True

    def __post_init__(self) -> None:
        require_at_least(self.iterations, 1, "iterations")
        require_in_range(self.attraction, 0.0, 1.0, "attraction", low_open=True)
        require_in_range(self.repulsion, 0.0, 1.0, "repulsion")

    @property
    def stage(self) -> MoveStage:
        return MoveStage.BEFORE_RESAMPLING

    @property
    def name(self) -> str:
        return "gfa"

    def __call__(
        self,
        states: FloatArray,
        log_weights: FloatArray,
        context: MoveContext,
        rng: np.random.Generator,
    ) -> MoveResult:
        states = states.copy()
        log_weights = log_weights.copy()
        lead, n = states.shape[:-2], states.shape[-2]
        accepted = proposed = 0
        for _ in range(self.iterations):
            centre = np.argmax(log_weights, axis=-1)  # (...)
            toward_centre = context.space.difference(_take(states, centre), states)
            nearest = _nearest_neighbours(states, context.space)  # (..., N)
            neighbours = np.take_along_axis(states, nearest[..., None], axis=-2)
            away_from_nearest = -context.space.difference(neighbours, states)
            u_attract = rng.random((*lead, n, 1))
            u_repel = rng.random((*lead, n, 1))
            steps = (
                self.attraction * u_attract * toward_centre
                + self.repulsion * u_repel * away_from_nearest
            )
            np.put_along_axis(steps, np.asarray(centre)[..., None, None], 0.0, axis=-2)
            candidates = context.space.retract(states, steps)
            candidate_log_weights = context.log_target(candidates)
            moving = np.ones((*lead, n), dtype=bool)
            np.put_along_axis(moving, np.asarray(centre)[..., None], False, axis=-1)
            keep = moving & (candidate_log_weights > log_weights) if self.greedy else moving
            states[keep] = candidates[keep]
            log_weights[keep] = candidate_log_weights[keep]
            accepted += keep.sum(axis=-1)
            proposed += n - 1
        return MoveResult(states, log_weights, accepted, proposed, 0)


def _nearest_neighbours(states: FloatArray, space: StateSpace) -> IndexArray:
    """Each particle's nearest other particle, (..., N). Scalar Euclidean states are sorted
    (O(N log N): neighbours are adjacent); any other state space compares all pairs (O(N²))."""
    n = states.shape[-2]
    if n == 1:
        return np.zeros(states.shape[:-1], dtype=np.intp)
    if states.shape[-1] == 1 and isinstance(space, EuclideanSpace):
        x = states[..., 0]
        order = np.argsort(x, axis=-1, kind="stable")
        ordered = np.take_along_axis(x, order, axis=-1)
        step = np.diff(ordered, axis=-1)  # gaps between sorted neighbours
        inf = np.full((*x.shape[:-1], 1), np.inf)
        left, right = np.concatenate([inf, step], -1), np.concatenate([step, inf], -1)
        position = np.arange(n) + np.where(left <= right, -1, 1)
        nearest = np.empty_like(order)
        np.put_along_axis(nearest, order, np.take_along_axis(order, position, axis=-1), axis=-1)
        return nearest
    pairwise = space.difference(states[..., None, :, :], states[..., :, None, :])  # x_j − x_i
    gaps = (pairwise * pairwise).sum(axis=-1)  # squared: the same nearest neighbour
    rows = np.arange(n)
    gaps[..., rows, rows] = np.inf
    found: IndexArray = np.argmin(gaps, axis=-1)
    return found


def _take(states: FloatArray, index: Any) -> FloatArray:
    """states[..., index, :] for one index per particle set, shape (..., 1, d)."""
    taken: FloatArray = np.take_along_axis(states, np.asarray(index)[..., None, None], axis=-2)
    return taken


@dataclass(frozen=True)
class MetropolisMove:
    """Resample-move control: ``steps`` random-walk Metropolis–Hastings moves per particle.

    The proposal is x' = x + ``scale``·σ̂·ε, ε ~ N(0, I), with σ̂ the per-dimension standard
    deviation of the current cloud (floored at ``min_scale``). Symmetric proposal, so the
    acceptance ratio is π(x')/π(x) of the slot's own target; weights are unchanged because the
    kernel leaves the target invariant.
    """

    steps: int = 2
    scale: float = 0.5
    min_scale: float = 1e-6

    def __post_init__(self) -> None:
        require_at_least(self.steps, 1, "steps")
        require_positive(self.scale, "scale")
        require_positive(self.min_scale, "min_scale")

    @property
    def stage(self) -> MoveStage:
        return MoveStage.AFTER_RESAMPLING

    @property
    def name(self) -> str:
        return "resample-move"

    def __call__(
        self,
        states: FloatArray,
        log_weights: FloatArray,
        context: MoveContext,
        rng: np.random.Generator,
    ) -> MoveResult:
        states = states.copy()
        weights = normalised_weights(log_weights)
        mean = weighted_mean(weights, states)
        spread = np.sqrt(weighted_mean(weights, (states - mean[..., None, :]) ** 2))
        step_sd = self.scale * np.maximum(spread, self.min_scale)[..., None, :]
        current = context.log_target(states)
        accepted = 0
        for _ in range(self.steps):
            candidates = context.space.retract(states, step_sd * rng.standard_normal(states.shape))
            candidate = context.log_target(candidates)
            accept = np.log(rng.random(log_weights.shape)) < candidate - current
            states[accept] = candidates[accept]
            current[accept] = candidate[accept]
            accepted += accept.sum(axis=-1)
        n = states.shape[-2]
        return MoveResult(states, log_weights.copy(), accepted, self.steps * n, 0)


@dataclass(frozen=True)
class Scheduled:
    """What ``move_and_resample`` did to a weighted particle set (or to R of them)."""

    states: FloatArray
    log_weights: FloatArray  # normalised (uniform where resampled)
    weights: FloatArray  # normalised, after any move and before resampling
    ess: Any  # of ``weights``: a float, or (R,)
    ancestors: IndexArray | None  # None: not resampled
    resampled: Any  # bool, or (R,) which sets were resampled
    accepted: Any
    proposed: Any


Resample = Callable[[FloatArray, Any], "IndexArray | tuple[IndexArray, NDArray[np.bool_]] | None"]


def move_and_resample(
    move: MoveStep | None,
    states: FloatArray,
    scores: FloatArray,
    rng: np.random.Generator,
    weighted: Callable[[], MoveContext],
    resample: Resample,
    resampled: Callable[[IndexArray | None], MoveContext],
    before_resampling: Callable[[FloatArray, FloatArray], None] | None = None,
) -> Scheduled:
    """The order every filter here follows, once per observation: a move step of the
    ``BEFORE_RESAMPLING`` stage (PCSA, GFA) acts on the weighted set, its targets on the scale
    of ``scores`` (the particles' unnormalised log-weights); the weights are normalised;
    ``before_resampling(states, weights)`` sees the set as it is then; ``resample(weights,
    ess)`` decides and returns the ancestors (reordering the caller's other per-particle
    arrays), or for R sets (states (R, N, d)) the ancestors (R, N) and which rows it
    resampled; a move of the ``AFTER_RESAMPLING`` stage (resample-move) then acts on the
    resampled set with the context ``resampled(ancestors)`` gives."""
    accepted: Any = 0
    proposed: Any = 0
    stage = None if move is None else move.stage
    if move is not None and stage is MoveStage.BEFORE_RESAMPLING:
        result = move(states, scores, weighted(), rng)
        states, scores = result.states, result.log_weights
        accepted, proposed = result.accepted, result.proposed
    log_weights, weights = normalise(scores)
    ess: Any = ess_of(weights)
    if before_resampling is not None:
        before_resampling(states, weights)
    chosen = resample(weights, ess)
    ancestors = None if chosen is None else chosen[0] if isinstance(chosen, tuple) else chosen
    rows: Any = chosen is not None
    if chosen is not None and ancestors is not None:
        n = states.shape[-2]
        if isinstance(chosen, tuple):  # R sets: only the rows resampled start uniform
            rows = chosen[1]
            states = np.take_along_axis(states, ancestors[..., None], axis=-2)
            log_weights = np.where(rows[:, None], -math.log(n), log_weights)
        else:
            states, log_weights = states[ancestors], np.full(n, -math.log(n))
    if move is not None and stage is MoveStage.AFTER_RESAMPLING:
        result = move(states, log_weights, resampled(ancestors), rng)
        states, accepted, proposed = result.states, result.accepted, result.proposed
    return Scheduled(states, log_weights, weights, ess, ancestors, rows, accepted, proposed)
