"""Summaries over Monte Carlo runs: means with confidence intervals and paired comparisons."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["MeanCI", "PairedComparison", "mean_ci", "paired_comparison"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MeanCI:
    """Sample mean with a Student-t confidence interval, ``n`` runs."""

    mean: float
    low: float
    high: float
    sd: float
    n: int
    level: float = 0.95

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2.0

    def __str__(self) -> str:
        return f"{self.mean:.3f} ± {self.half_width:.3f}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def mean_ci(samples: FloatArray, level: float = 0.95) -> MeanCI:
    """Mean and its ``level`` t-interval; a single sample gives an infinite interval."""
    values = np.asarray(samples, dtype=np.float64)
    n = int(values.size)
    if n == 0:
        raise ValueError("mean_ci needs at least one sample")
    mean = float(values.mean())
    if n == 1:
        return MeanCI(mean, -math.inf, math.inf, math.nan, 1, level)
    sd = float(values.std(ddof=1))
    from scipy import stats as scipy_stats  # imported where used: it is slow to import

    half = float(scipy_stats.t.ppf(0.5 + level / 2.0, n - 1)) * sd / math.sqrt(n)
    return MeanCI(mean, mean - half, mean + half, sd, n, level)


@dataclass(frozen=True)
class PairedComparison:
    """candidate − baseline on the same runs (common random numbers)."""

    difference: MeanCI  # mean of per-run differences, with its CI
    relative: float  # mean difference / baseline mean
    t_pvalue: float  # paired t-test, two-sided
    wilcoxon_pvalue: float  # Wilcoxon signed-rank, two-sided
    wins: int  # runs where candidate < baseline (lower is better)
    n: int

    def to_dict(self) -> dict[str, Any]:
        result = asdict(self)
        result["difference"] = self.difference.to_dict()
        return result


def paired_comparison(candidate: FloatArray, baseline: FloatArray) -> PairedComparison:
    """Paired t and Wilcoxon tests of candidate − baseline, run by run."""
    cand = np.asarray(candidate, dtype=np.float64)
    base = np.asarray(baseline, dtype=np.float64)
    if cand.shape != base.shape or cand.ndim != 1:
        raise ValueError("paired_comparison needs two 1-D arrays of the same length")
    diff = cand - base
    if cand.size < 2 or np.all(diff == 0.0):
        t_p = w_p = 1.0
    else:
        from scipy import stats as scipy_stats

        t_p = float(scipy_stats.ttest_rel(cand, base).pvalue)
        w_p = float(scipy_stats.wilcoxon(cand, base).pvalue)
    return PairedComparison(
        difference=mean_ci(diff),
        relative=float(diff.mean() / base.mean()) if base.mean() != 0 else math.nan,
        t_pvalue=t_p,
        wilcoxon_pvalue=w_p,
        wins=int(np.sum(diff < 0)),
        n=int(cand.size),
    )
