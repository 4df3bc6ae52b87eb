"""Importance weights in the log domain.

Shapes: ``log_weights`` is ``(N,)``. Normalisation subtracts the log-sum-exp, so weights that
underflow in the linear domain (log-likelihoods of -1e4 are common in SLAM) stay usable.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "effective_sample_size",
    "ess_of",
    "ess_of_rows",
    "ess_of_weights",
    "log_sum_exp",
    "normalise",
    "normalised_weights",
]

FloatArray = NDArray[np.float64]


def log_sum_exp(log_weights: FloatArray) -> float:
    """log Σ exp(log_weights), stable; -inf when every weight is zero."""
    peak = float(log_weights.max())
    if not math.isfinite(peak):
        return peak
    return peak + math.log(float(np.exp(log_weights - peak).sum()))


def normalise(log_weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(normalised log-weights, linear weights summing to one) in one pass (eq. 3).

    If every weight is zero or NaN (an observation no particle explains) the result is uniform:
    the filter carries on with its prior rather than producing NaN. Log-weights (R, N) of R
    particle sets are normalised row by row.
    """
    if log_weights.ndim > 1:
        return _normalise_rows(log_weights)
    peak = float(log_weights.max())
    n = log_weights.shape[0]
    if not math.isfinite(peak):
        return np.full(n, -math.log(n)), np.full(n, 1.0 / n)
    shifted = np.exp(log_weights - peak)
    total = float(shifted.sum())
    return log_weights - (peak + math.log(total)), shifted / total


def _normalise_rows(log_weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    peak = log_weights.max(axis=-1, keepdims=True)
    dead = ~np.isfinite(peak)
    peak = np.where(dead, 0.0, peak)
    shifted = np.exp(log_weights - peak)
    total = shifted.sum(axis=-1, keepdims=True)
    n = log_weights.shape[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        log_w = np.where(dead, -math.log(n), log_weights - (peak + np.log(total)))
        w = np.where(dead, 1.0 / n, shifted / total)
    return log_w, w


def normalised_weights(log_weights: FloatArray) -> FloatArray:
    """Linear weights w_i ≥ 0 with Σ w_i = 1, shape (N,)."""
    return normalise(log_weights)[1]


def ess_of_weights(weights: FloatArray) -> float:
    """N_eff = 1 / Σ w_i² for weights that already sum to one (eq. 4)."""
    return 1.0 / float(weights @ weights)


def ess_of_rows(weights: FloatArray) -> FloatArray:
    """N_eff of each row of weights (R, N) that already sum to one: (R,)."""
    result: FloatArray = 1.0 / np.einsum("...n,...n->...", weights, weights)
    return result


def ess_of(weights: FloatArray) -> Any:
    """``ess_of_weights`` for one particle set (N,), ``ess_of_rows`` for R of them (R, N)."""
    return ess_of_weights(weights) if weights.ndim == 1 else ess_of_rows(weights)


def effective_sample_size(log_weights: FloatArray) -> float:
    """N_eff = 1 / Σ w_i² of the normalised weights (eq. 4); in [1, N]."""
    return ess_of_weights(normalised_weights(log_weights))


def weighted_mean(weights: FloatArray, values: FloatArray) -> FloatArray:
    """Σ_i w_i·x_i (eq. 5) per particle set: (N,), (N, d) → (d,); (R, N), (R, N, d) → (R, d)."""
    if weights.ndim == 1:
        mean: FloatArray = weights @ values
        return mean
    batched: FloatArray = np.einsum("...n,...nd->...d", weights, values)
    return batched
