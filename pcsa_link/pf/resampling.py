"""Resampling schemes and the policy that decides when to resample.

Each scheme is a pure function ``scheme(weights, m, rng) -> indices`` of normalised weights
(shape (N,), or (R, N) for R particle sets resampled row by row, indices (R, m)), the number of
draws ``m`` and a ``numpy.random.Generator``. Every scheme is
unbiased: the expected number of copies of particle i is m·w_i (Douc, Cappé & Moulines 2005,
"Comparison of resampling schemes for particle filtering").
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pcsa_link.validation import parse_enum, require_in_range

__all__ = [
    "RESAMPLING_SCHEMES",
    "ResamplingPolicy",
    "ResamplingRule",
    "ResamplingScheme",
    "get_resampler",
    "multinomial",
    "residual",
    "stratified",
    "systematic",
]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]
Resampler = Callable[[FloatArray, int, np.random.Generator], IndexArray]


def _inverse_cdf(weights: FloatArray, uniforms: FloatArray) -> IndexArray:
    """Indices i with CDF(i-1) ≤ u < CDF(i) for sorted uniforms in [0, 1)."""
    if weights.ndim > 1:
        return np.stack([_inverse_cdf(w, u) for w, u in zip(weights, uniforms, strict=True)])
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0  # guard against round-off leaving the last bin short
    indices: IndexArray = np.searchsorted(cdf, uniforms, side="right").astype(np.intp)
    clipped: IndexArray = np.minimum(indices, weights.shape[0] - 1)
    return clipped


def multinomial(weights: FloatArray, m: int, rng: np.random.Generator) -> IndexArray:
    """m independent draws from the categorical distribution of ``weights``."""
    uniforms = np.sort(rng.random((*weights.shape[:-1], m)), axis=-1)
    return _inverse_cdf(weights, uniforms)


def stratified(weights: FloatArray, m: int, rng: np.random.Generator) -> IndexArray:
    """One uniform in each stratum [k/m, (k+1)/m) (Kitagawa 1996)."""
    uniforms = (np.arange(m) + rng.random((*weights.shape[:-1], m))) / m
    return _inverse_cdf(weights, uniforms)


def systematic(weights: FloatArray, m: int, rng: np.random.Generator) -> IndexArray:
    """One uniform shifted across all strata (Carpenter, Clifford & Fearnhead 1999)."""
    shift = rng.random() if weights.ndim == 1 else rng.random((weights.shape[0], 1))
    uniforms = (np.arange(m) + shift) / m
    return _inverse_cdf(weights, uniforms)


def residual(weights: FloatArray, m: int, rng: np.random.Generator) -> IndexArray:
    """⌊m·w_i⌋ copies, the remainder multinomial on the residuals (Liu & Chen 1998)."""
    if weights.ndim > 1:
        return np.stack([residual(w, m, rng) for w in weights])
    scaled = m * weights
    copies = np.floor(scaled).astype(np.intp)
    deterministic = np.repeat(np.arange(weights.shape[0]), copies)
    remaining = m - int(copies.sum())
    if remaining == 0:
        return deterministic
    residuals = scaled - copies
    residuals = residuals / residuals.sum()
    return np.sort(np.concatenate([deterministic, multinomial(residuals, remaining, rng)]))


class ResamplingScheme(enum.StrEnum):
    MULTINOMIAL = "multinomial"
    STRATIFIED = "stratified"
    SYSTEMATIC = "systematic"
    RESIDUAL = "residual"


RESAMPLING_SCHEMES: dict[ResamplingScheme, Resampler] = {
    ResamplingScheme.MULTINOMIAL: multinomial,
    ResamplingScheme.STRATIFIED: stratified,
    ResamplingScheme.SYSTEMATIC: systematic,
    ResamplingScheme.RESIDUAL: residual,
}


def get_resampler(name: str | ResamplingScheme) -> Resampler:
    """The scheme called ``name``; ValueError naming the valid schemes otherwise."""
    return RESAMPLING_SCHEMES[parse_enum(ResamplingScheme, name, "resampling scheme")]


class ResamplingPolicy(enum.StrEnum):
    ALWAYS = "always"
    ESS = "ess"  # when N_eff < threshold·N
    NEVER = "never"


@dataclass(frozen=True)
class ResamplingRule:
    """When and how to resample: ``policy`` with ``threshold`` (a fraction of N) and ``scheme``."""

    policy: ResamplingPolicy = ResamplingPolicy.ESS
    threshold: float = 0.5
    scheme: ResamplingScheme = ResamplingScheme.SYSTEMATIC

    def __post_init__(self) -> None:
        object.__setattr__(self, "policy", parse_enum(ResamplingPolicy, self.policy, "policy"))
        object.__setattr__(self, "scheme", parse_enum(ResamplingScheme, self.scheme, "scheme"))
        require_in_range(
            self.threshold, 0.0, 1.0, "resampling threshold (fraction of N)", low_open=True
        )

    def should_resample(self, ess: float, n_particles: int) -> bool:
        if self.policy is ResamplingPolicy.ALWAYS:
            return True
        if self.policy is ResamplingPolicy.NEVER:
            return False
        return ess < self.threshold * n_particles

    def rows_to_resample(self, ess: FloatArray, n_particles: int) -> NDArray[np.bool_]:
        """``should_resample`` for each of R particle sets, given their N_eff (R,)."""
        if self.policy is ResamplingPolicy.ESS:
            return np.asarray(ess < self.threshold * n_particles)
        return np.full(ess.shape, self.policy is ResamplingPolicy.ALWAYS)

    @property
    def resampler(self) -> Resampler:
        return RESAMPLING_SCHEMES[self.scheme]
