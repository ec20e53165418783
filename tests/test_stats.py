import numpy as np
import pytest
from scipy import stats as scipy_stats

from crowdjax import stats


def test_mean_confidence_interval_matches_scipy_t():
    values = np.random.default_rng(0).normal(size=50)
    mean, low, high = stats.mean_confidence_interval(values)
    expected = scipy_stats.t.interval(0.95, 49, loc=values.mean(), scale=scipy_stats.sem(values))
    np.testing.assert_allclose([low, high], expected)
    assert mean == pytest.approx(values.mean())


def test_bootstrap_interval_is_seeded_and_covers_the_mean():
    values = np.random.default_rng(1).exponential(size=200)
    first = stats.bootstrap_confidence_interval(values, seed=3)
    second = stats.bootstrap_confidence_interval(values, seed=3)
    assert first == second
    mean, low, high = first
    assert low < mean < high
    _, t_low, t_high = stats.mean_confidence_interval(values)
    assert abs(low - t_low) < 0.05 and abs(high - t_high) < 0.05
    assert stats.bootstrap_confidence_interval([np.nan, 2.0]) == (2.0, 2.0, 2.0)


def test_holm_by_hand():
    adjusted = stats.holm([0.01, 0.04, 0.03, np.nan])
    # Sorted 0.01, 0.03, 0.04 -> 3 * 0.01, max(0.03, 2 * 0.03), max(0.06, 1 * 0.04).
    np.testing.assert_allclose(adjusted[:3], [0.03, 0.06, 0.06])
    assert np.isnan(adjusted[3])


def test_mann_whitney_matches_scipy_and_effect_sign():
    rng = np.random.default_rng(2)
    first, second = rng.normal(1.0, size=40), rng.normal(0.0, size=30)
    u, p, effect = stats.mann_whitney(first, second)
    reference = scipy_stats.mannwhitneyu(first, second, alternative="two-sided")
    assert (u, p) == pytest.approx((reference.statistic, reference.pvalue))
    assert effect > 0.3
    # Complete separation gives r = 1.
    assert stats.mann_whitney([5, 6, 7], [1, 2])[2] == pytest.approx(1.0)


def test_wilcoxon_matches_scipy_and_handles_ties():
    rng = np.random.default_rng(3)
    first = rng.normal(size=60)
    second = first - 0.3 + 0.2 * rng.normal(size=60)
    w, p, effect = stats.wilcoxon_paired(first, second)
    reference = scipy_stats.wilcoxon(first, second)
    assert (w, p) == pytest.approx((reference.statistic, reference.pvalue))
    assert effect > 0.5
    assert stats.wilcoxon_paired([1.0, 2.0], [1.0, 2.0]) == (0.0, 1.0, 0.0)


def test_spearman_matches_scipy():
    rng = np.random.default_rng(4)
    x = rng.normal(size=100)
    y = x**3 + rng.normal(size=100)
    rho, p = stats.spearman(np.append(x, np.nan), np.append(y, 1.0))
    reference = scipy_stats.spearmanr(x, y)
    assert (rho, p) == pytest.approx((reference.statistic, reference.pvalue))
    assert np.isnan(stats.spearman([1, 1, 1, 1], [1, 2, 3, 4])[0])
