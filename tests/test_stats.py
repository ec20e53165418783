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


def test_mcnemar_matches_scipy_binomtest():
    rng = np.random.default_rng(5)
    first = rng.random(80) < 0.7
    second = rng.random(80) < 0.5
    result = stats.mcnemar_exact(first, second)
    b, c = int(np.sum(first & ~second)), int(np.sum(~first & second))
    assert (result.b, result.c, result.n) == (b, c, 80)
    reference = scipy_stats.binomtest(min(b, c), b + c, 0.5).pvalue
    assert result.p == pytest.approx(reference)
    assert result.difference == pytest.approx(first.mean() - second.mean())
    assert result.odds_ratio == pytest.approx(b / c)
    for b, c in [(3, 3), (2, 5), (7, 1), (0, 1), (12, 30)]:
        pairs_first = np.array([True] * b + [False] * c + [True] * 4)
        pairs_second = np.array([False] * b + [True] * c + [True] * 4)
        p = stats.mcnemar_exact(pairs_first, pairs_second).p
        assert p == pytest.approx(scipy_stats.binomtest(min(b, c), b + c, 0.5).pvalue)


def test_mcnemar_hand_built_cases():
    concordant = stats.mcnemar_exact([True, False, True], [True, False, True])
    assert (concordant.b, concordant.c, concordant.p) == (0, 0, 1.0)
    assert concordant.difference == 0.0 and np.isnan(concordant.odds_ratio)
    one_way = stats.mcnemar_exact([True] * 10 + [False] * 5, [False] * 10 + [False] * 5)
    assert (one_way.b, one_way.c, one_way.n) == (10, 0, 15)
    assert one_way.p == pytest.approx(2 * 0.5**10)
    assert one_way.difference == pytest.approx(10 / 15) and one_way.odds_ratio == np.inf
    reverse = stats.mcnemar_exact([False] * 10, [True] * 10)
    assert (reverse.b, reverse.c, reverse.difference, reverse.odds_ratio) == (0, 10, -1.0, 0.0)


def test_mcnemar_drops_nan_pairs_and_reports_empty():
    result = stats.mcnemar_exact([1.0, np.nan, 0.0, 1.0], [0.0, 1.0, np.nan, 1.0])
    assert (result.b, result.c, result.n) == (1, 0, 2)
    assert result.p == 1.0 and result.reason == ""
    empty = stats.mcnemar_exact([np.nan], [1.0])
    assert empty.n == 0 and np.isnan(empty.p) and np.isnan(empty.difference)
    assert "no pair" in empty.reason
    with pytest.raises(ValueError):
        stats.mcnemar_exact([True, False], [True])


def test_distribution_test_matches_scipy_ks_and_drops_nan():
    rng = np.random.default_rng(6)
    first, second = rng.normal(0.0, size=50), rng.normal(0.8, size=40)
    result = stats.distribution_test(np.append(first, np.nan), np.append(second, [np.nan] * 3))
    reference = scipy_stats.ks_2samp(first, second)
    assert (result.statistic, result.p) == pytest.approx((reference.statistic, reference.pvalue))
    assert (result.n_first, result.n_second, result.reason) == (50, 40, "")
    # Disjoint samples: D = 1.
    assert stats.distribution_test([1.0, 2.0, 3.0], [5.0, 6.0]).statistic == 1.0
    tiny = stats.distribution_test([1.0], [2.0])
    assert tiny.statistic == 1.0 and tiny.p == 1.0
    empty = stats.distribution_test([np.nan, np.nan], [1.0, 2.0])
    assert np.isnan(empty.statistic) and np.isnan(empty.p) and empty.n_first == 0
    assert empty.reason


def test_quantiles_and_fraction_below():
    values = np.array([4.0, np.nan, 0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(stats.quantiles(values, (0.0, 0.25, 0.5, 1.0)), [0, 1, 2, 4])
    np.testing.assert_allclose(
        stats.quantiles(values), np.quantile([0, 1, 2, 3, 4], [0.05, 0.25, 0.5, 0.75, 0.95])
    )
    assert np.isnan(stats.quantiles([np.nan], (0.5, 0.9))).all()
    assert stats.fraction_below(values, 2.0) == pytest.approx(2 / 5)  # strict: 2.0 not below
    assert np.isnan(stats.fraction_below([np.nan], 1.0))
