"""State-space models: a model only declares its distributions, any filter steps it.

In the spirit of ``particles.StateSpaceModel`` (PX0, PX, PY): a model can draw the initial
state, draw the transition, score an observation, draw an observation (to simulate data) and,
for samplers that need it (resample-move), evaluate the transition density. All methods take
and return arrays over particles: states are (N, d), log-densities (N,).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pcsa_link.validation import parse_enum, require_at_least, require_positive

__all__ = [
    "GrowthForm",
    "GrowthModel",
    "LinearGaussianModel",
    "StateSpaceModel",
    "kalman_filter",
    "simulate",
]

FloatArray = NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)


class StateSpaceModel(Protocol):
    """What a filter needs of a model. States (N, d), or (R, N, d) for R particle sets
    filtering R observation sequences at once (observations then (R, k)); ``t`` counts steps
    from 1. ``sample_initial(n, rng, runs)`` gives (n, d), or (runs, n, d)."""

    @property
    def state_dim(self) -> int: ...

    def sample_initial(
        self, n: int, rng: np.random.Generator, runs: int | None = None
    ) -> FloatArray: ...

    def sample_transition(
        self, t: int, previous: FloatArray, rng: np.random.Generator
    ) -> FloatArray: ...

    def log_transition_density(
        self, t: int, previous: FloatArray, states: FloatArray
    ) -> FloatArray: ...

    def log_likelihood(self, t: int, states: FloatArray, observation: FloatArray) -> FloatArray: ...

    def sample_observation(
        self, t: int, state: FloatArray, rng: np.random.Generator
    ) -> FloatArray: ...


def simulate(
    model: StateSpaceModel, steps: int, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """A true trajectory x_0..x_T, shape (T+1, d), and observations y_1..y_T, shape (T, k)."""
    require_at_least(steps, 1, "steps")
    states = [model.sample_initial(1, rng)]
    observations = []
    for t in range(1, steps + 1):
        states.append(model.sample_transition(t, states[-1], rng))
        observations.append(model.sample_observation(t, states[-1][0], rng))
    return np.concatenate(states), np.stack(observations)


def _gaussian_log_density_1d(residual: FloatArray, variance: float) -> FloatArray:
    result: FloatArray = -0.5 * (_LOG_2PI + math.log(variance) + residual * residual / variance)
    return result


class GrowthForm(enum.StrEnum):
    """Which univariate growth model (REFERENCE.md, §5.1 of the paper)."""

    STANDARD = "standard"  # Gordon et al. 1993: 25·x/(1+x²) + 8·cos(1.2·t)
    PAPER_AS_PRINTED = "paper-as-printed"  # eq. 15: 2.5·x/(1+x²) + 8·cos(1.2·x(t-1))


@dataclass(frozen=True)
class GrowthModel:
    """The univariate non-stationary growth model (Kitagawa 1996; Arulampalam et al. 2002).

    x_t = 0.5·x + 25·x/(1+x²) + 8·cos(1.2·t) + v,  v ~ N(0, process_variance)
    z_t = x_t²/20 + n,                              n ~ N(0, observation_variance)
    x_0 ~ N(initial_mean, initial_variance). ``form="paper-as-printed"`` uses eq. 15 as the
    paper typesets it (2.5·x and cos(1.2·x(t-1))), which we read as typesetting errors.
    """

    form: GrowthForm = GrowthForm.STANDARD
    process_variance: float = 10.0
    observation_variance: float = 1.0
    initial_mean: float = 0.0
    initial_variance: float = 5.0
    state_dim: int = field(default=1, init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "form", parse_enum(GrowthForm, self.form, "form"))
        require_positive(self.process_variance, "process_variance")
        require_positive(self.observation_variance, "observation_variance")
        require_positive(self.initial_variance, "initial_variance")

    def transition_mean(self, t: int, previous: FloatArray) -> FloatArray:
        x = previous
        if self.form is GrowthForm.STANDARD:
            mean: FloatArray = 0.5 * x + 25.0 * x / (1.0 + x * x) + 8.0 * math.cos(1.2 * t)
        else:
            mean = 0.5 * x + 2.5 * x / (1.0 + x * x) + 8.0 * np.cos(1.2 * x)
        return mean

    def sample_initial(
        self, n: int, rng: np.random.Generator, runs: int | None = None
    ) -> FloatArray:
        sd = math.sqrt(self.initial_variance)
        shape = (n, 1) if runs is None else (runs, n, 1)
        return self.initial_mean + sd * rng.standard_normal(shape)

    def sample_transition(
        self, t: int, previous: FloatArray, rng: np.random.Generator
    ) -> FloatArray:
        noise = math.sqrt(self.process_variance) * rng.standard_normal(previous.shape)
        return self.transition_mean(t, previous) + noise

    def log_transition_density(
        self, t: int, previous: FloatArray, states: FloatArray
    ) -> FloatArray:
        residual = (states - self.transition_mean(t, previous))[..., 0]
        return _gaussian_log_density_1d(residual, self.process_variance)

    def log_likelihood(self, t: int, states: FloatArray, observation: FloatArray) -> FloatArray:
        residual = observation[..., None, 0] - states[..., 0] ** 2 / 20.0
        return _gaussian_log_density_1d(residual, self.observation_variance)

    def sample_observation(self, t: int, state: FloatArray, rng: np.random.Generator) -> FloatArray:
        noise = math.sqrt(self.observation_variance) * rng.standard_normal()
        return np.array([state[0] ** 2 / 20.0 + noise])


@dataclass(frozen=True)
class LinearGaussianModel:
    """x_t = A·x + v, v ~ N(0, Q); y_t = C·x + n, n ~ N(0, R); x_0 ~ N(m0, P0).

    Its exact posterior is the Kalman filter's (``kalman_filter``): the reference against which
    the particle filters are checked.
    """

    transition: FloatArray  # A, (d, d)
    process_covariance: FloatArray  # Q, (d, d)
    observation: FloatArray  # C, (k, d)
    observation_covariance: FloatArray  # R, (k, k)
    initial_mean: FloatArray  # m0, (d,)
    initial_covariance: FloatArray  # P0, (d, d)

    def __post_init__(self) -> None:
        d = self.transition.shape[0]
        for name in ("process_covariance", "observation_covariance", "initial_covariance"):
            matrix = getattr(self, name)
            if not np.allclose(matrix, matrix.T) or np.any(np.linalg.eigvalsh(matrix) <= 0):
                raise ValueError(f"{name} must be symmetric positive definite")
        if self.transition.shape != (d, d) or self.observation.shape[1] != d:
            raise ValueError("transition must be (d, d) and observation (k, d)")

    @classmethod
    def scalar(
        cls, a: float = 0.9, q: float = 1.0, c: float = 1.0, r: float = 1.0, p0: float = 1.0
    ) -> LinearGaussianModel:
        require_positive(q, "q")
        require_positive(r, "r")
        require_positive(p0, "p0")
        return cls(
            np.array([[a]]),
            np.array([[q]]),
            np.array([[c]]),
            np.array([[r]]),
            np.zeros(1),
            np.array([[p0]]),
        )

    @property
    def state_dim(self) -> int:
        return int(self.transition.shape[0])

    def sample_initial(
        self, n: int, rng: np.random.Generator, runs: int | None = None
    ) -> FloatArray:
        size = n if runs is None else (runs, n)
        return rng.multivariate_normal(self.initial_mean, self.initial_covariance, size=size)

    def sample_transition(
        self, t: int, previous: FloatArray, rng: np.random.Generator
    ) -> FloatArray:
        noise = rng.multivariate_normal(
            np.zeros(self.state_dim), self.process_covariance, size=previous.shape[:-1]
        )
        return previous @ self.transition.T + noise

    def log_transition_density(
        self, t: int, previous: FloatArray, states: FloatArray
    ) -> FloatArray:
        return _gaussian_log_density(states - previous @ self.transition.T, self.process_covariance)

    def log_likelihood(self, t: int, states: FloatArray, observation: FloatArray) -> FloatArray:
        residual = observation[..., None, :] - states @ self.observation.T
        return _gaussian_log_density(residual, self.observation_covariance)

    def sample_observation(self, t: int, state: FloatArray, rng: np.random.Generator) -> FloatArray:
        noise = rng.multivariate_normal(
            np.zeros(self.observation.shape[0]), self.observation_covariance
        )
        return self.observation @ state + noise


def _gaussian_log_density(residuals: FloatArray, covariance: FloatArray) -> FloatArray:
    """log N(r; 0, Σ) for each row of residuals (..., N, k)."""
    chol = np.linalg.cholesky(covariance)
    solved = np.linalg.solve(chol, np.moveaxis(residuals, -1, 0).reshape(chol.shape[0], -1))
    log_det = 2.0 * float(np.sum(np.log(np.diag(chol))))
    k = covariance.shape[0]
    mahalanobis = np.sum(solved * solved, axis=0).reshape(residuals.shape[:-1])
    result: FloatArray = -0.5 * (k * _LOG_2PI + log_det + mahalanobis)
    return result


def kalman_filter(
    model: LinearGaussianModel, observations: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Filtered means (T, d) and covariances (T, d, d) of p(x_t | y_1..y_t), t = 1..T."""
    mean, cov = model.initial_mean.copy(), model.initial_covariance.copy()
    a, c = model.transition, model.observation
    means, covs = [], []
    for y in observations:
        mean = a @ mean
        cov = a @ cov @ a.T + model.process_covariance
        innovation_cov = c @ cov @ c.T + model.observation_covariance
        gain = np.linalg.solve(innovation_cov, c @ cov).T
        mean = mean + gain @ (y - c @ mean)
        cov = cov - gain @ innovation_cov @ gain.T
        cov = 0.5 * (cov + cov.T)
        means.append(mean)
        covs.append(cov)
    return np.array(means), np.array(covs)
