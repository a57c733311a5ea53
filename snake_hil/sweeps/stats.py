"""The statistics of a sweep (pure): mean, standard deviation and bootstrap confidence intervals.

The confidence interval of a mean is scipy's bootstrap (:func:`scipy.stats.bootstrap`) with the
bias-corrected and accelerated (BCa) interval, which keeps its coverage better than the plain
percentile interval on the small groups a sweep has (tens of seeds): ``resamples`` samples of the
same size drawn with replacement, each one's mean, the interval at ``level``. The ratio of two
groups' means resamples each group independently (they are different runs). Every bootstrap is
seeded, so a sweep's table is reproducible.

A group needs at least two values for an interval; with fewer the interval is ``None``. A group
whose values are all equal has the interval (mean, mean): no resample can differ.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from snake_hil.model.geometry import FloatArray

#: resamples of every bootstrap, its confidence level, and the seed a sweep uses
RESAMPLES = 10_000
LEVEL = 0.95
SEED = 0
#: a group's values: a sequence or a 1-D array of finite floats
Values = Sequence[float] | FloatArray


def _values(values: Values, what: str = "values") -> FloatArray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite numbers")
    return array


def _check(resamples: int, level: float) -> None:
    if resamples < 1:
        raise ValueError("resamples must be >= 1")
    if not 0 < level < 1:
        raise ValueError("level must be in (0, 1)")


def _interval(samples: tuple[FloatArray, ...], statistic: Callable[..., FloatArray], seed: int, resamples: int,
              level: float) -> tuple[float, float] | None:
    """scipy's BCa bootstrap interval of ``statistic`` over independent ``samples``; None if it is
    not finite (a resampled denominator of 0)."""
    from scipy.stats import bootstrap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a resampled denominator of 0: the interval is None
        result = bootstrap(samples, statistic, n_resamples=resamples, confidence_level=level, method="BCa",
                           vectorized=True, paired=False, rng=np.random.default_rng(seed))
    low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
    return (low, high) if math.isfinite(low) and math.isfinite(high) else None


def _mean(x: FloatArray, axis: int = -1) -> FloatArray:
    out: FloatArray = np.mean(x, axis=axis)
    return out


def bootstrap_ci(values: Values, seed: int = SEED, resamples: int = RESAMPLES,
                 level: float = LEVEL) -> tuple[float, float] | None:
    """BCa bootstrap confidence interval of the mean of ``values`` (None for fewer than 2)."""
    _check(resamples, level)
    x = _values(values)
    if len(x) < 2:
        return None
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    return _interval((x,), _mean, seed, resamples, level)


def ratio_ci(numerator: Values, denominator: Values, seed: int = SEED,
             resamples: int = RESAMPLES, level: float = LEVEL) -> tuple[float, float] | None:
    """BCa bootstrap confidence interval of mean(numerator) / mean(denominator), each group resampled
    independently (None when either group has fewer than 2 values, or when the denominator's mean
    can be resampled to 0 or below)."""
    _check(resamples, level)
    x, y = _values(numerator, "numerator"), _values(denominator, "denominator")
    if len(x) < 2 or len(y) < 2:
        return None
    if y.min() <= 0:  # some resample's mean of y is then <= 0 (all of the smallest value)
        return None
    if np.ptp(x) == 0 and np.ptp(y) == 0:
        return float(x[0] / y[0]), float(x[0] / y[0])

    def ratio(a: FloatArray, b: FloatArray, axis: int = -1) -> FloatArray:
        out: FloatArray = np.mean(a, axis=axis) / np.mean(b, axis=axis)
        return out

    return _interval((x, y), ratio, seed, resamples, level)


@dataclass(frozen=True)
class Described:
    """count, mean, sample standard deviation and bootstrap CI of the mean of a group's values."""

    count: int
    mean: float | None
    std: float | None
    ci: tuple[float, float] | None

    def as_dict(self) -> dict[str, object]:
        return {"count": self.count, "mean": self.mean, "std": self.std,
                "ci95": list(self.ci) if self.ci is not None else None}


def describe(values: Values, seed: int = SEED, resamples: int = RESAMPLES, level: float = LEVEL) -> Described:
    """The statistics of one group (mean and std None when empty; std and CI need 2 values)."""
    x = _values(values)
    if len(x) == 0:
        return Described(0, None, None, None)
    std = float(np.std(x, ddof=1)) if len(x) > 1 else None
    return Described(len(x), float(np.mean(x)), std, bootstrap_ci(x, seed, resamples, level))


@dataclass(frozen=True)
class Ratio:
    """mean(numerator) / mean(denominator) and its bootstrap CI."""

    value: float | None
    ci: tuple[float, float] | None


def ratio_of_means(numerator: Values, denominator: Values, seed: int = SEED,
                   resamples: int = RESAMPLES, level: float = LEVEL) -> Ratio:
    x, y = _values(numerator, "numerator"), _values(denominator, "denominator")
    if len(x) == 0 or len(y) == 0 or not float(np.mean(y)) > 0:
        return Ratio(None, None)
    value = float(np.mean(x)) / float(np.mean(y))
    return Ratio(value if math.isfinite(value) else None, ratio_ci(x, y, seed, resamples, level))


__all__ = ["LEVEL", "RESAMPLES", "SEED", "Described", "Ratio", "bootstrap_ci", "describe", "ratio_ci",
           "ratio_of_means"]
