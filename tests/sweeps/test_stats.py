"""The sweep's statistics against independent computations (normal theory, coverage, the delta method)."""

import math

import numpy as np
import pytest

from snake_hil.sweeps.stats import bootstrap_ci, describe, ratio_ci, ratio_of_means

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_bootstrap_ci_matches_the_normal_approximation_on_a_large_sample() -> None:
    x = np.random.default_rng(11).normal(3.0, 2.0, 4000)
    ci = bootstrap_ci(x, seed=1)
    assert ci is not None
    half = Z95 * x.std(ddof=1) / math.sqrt(len(x))  # the CLT interval of the mean
    assert ci[0] == pytest.approx(x.mean() - half, abs=0.06 * half)
    assert ci[1] == pytest.approx(x.mean() + half, abs=0.06 * half)


def test_bootstrap_ci_covers_the_true_mean_about_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(5)
    trials, covered = 300, 0
    for trial in range(trials):
        sample = rng.normal(1.0, 0.5, 40)
        ci = bootstrap_ci(sample, seed=trial, resamples=2000)
        assert ci is not None
        covered += ci[0] <= 1.0 <= ci[1]
    # the percentile bootstrap slightly under-covers at n = 40 (~93-94 %); 300 trials: +-1.3 % s.e.
    assert 0.89 <= covered / trials <= 0.985


def test_ratio_ci_matches_the_delta_method_on_large_samples() -> None:
    rng = np.random.default_rng(7)
    x, y = rng.normal(2.0, 0.4, 3000), rng.normal(4.0, 0.6, 2000)
    ci = ratio_ci(x, y, seed=3)
    assert ci is not None
    r = x.mean() / y.mean()
    # var(mean x / mean y) ~ r^2 (var x / (n_x mean x^2) + var y / (n_y mean y^2)) for independent groups
    se = r * math.sqrt(x.var(ddof=1) / (len(x) * x.mean() ** 2) + y.var(ddof=1) / (len(y) * y.mean() ** 2))
    assert ci[0] == pytest.approx(r - Z95 * se, abs=0.08 * Z95 * se)
    assert ci[1] == pytest.approx(r + Z95 * se, abs=0.08 * Z95 * se)
    result = ratio_of_means(x, y)
    assert result.value == pytest.approx(r)
    assert result.ci is not None
    assert result.ci[0] < r < result.ci[1]


def test_seeded_and_defined_for_small_groups() -> None:
    x = [0.010, 0.012, 0.011, 0.015]
    assert bootstrap_ci(x, seed=4) == bootstrap_ci(x, seed=4)
    twenty = np.random.default_rng(0).normal(0.01, 0.002, 20)
    assert bootstrap_ci(twenty, seed=4) != bootstrap_ci(twenty, seed=5)  # the seed picks the resamples
    assert bootstrap_ci([0.01]) is None
    assert bootstrap_ci([0.02, 0.02]) == pytest.approx((0.02, 0.02))
    one = describe([0.01])
    assert (one.count, one.mean, one.std, one.ci) == (1, 0.01, None, None)
    four = describe(x)
    assert four.mean == pytest.approx(np.mean(x))
    assert four.std == pytest.approx(np.std(x, ddof=1))
    assert four.ci is not None
    assert four.ci[0] <= four.mean <= four.ci[1]
    assert describe([]).count == 0
    assert ratio_ci([1.0], [1.0, 2.0]) is None
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci([1.0, float("nan")])
