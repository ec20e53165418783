"""Statistics: confidence intervals, pairwise tests, corrections, effect sizes (NumPy + SciPy).

Every function takes plain NumPy arrays (host side).
"""

from __future__ import annotations

import numpy as np
from scipy import stats as scipy_stats


def mean_confidence_interval(values, confidence: float = 0.95, axis: int = 0):
    """Mean and t-based ``confidence`` interval of the mean along ``axis``.

    ``mean ± t_{(1+c)/2, n-1} · s / sqrt(n)`` with ``s`` the sample standard deviation
    (``ddof=1``). Returns ``(mean, low, high)``; the interval is NaN-free only for ``n >= 2``.
    """
    values = np.asarray(values, dtype=np.float64)
    count = values.shape[axis]
    mean = values.mean(axis=axis)
    if count < 2:
        nan = np.full_like(mean, np.nan)
        return mean, nan, nan
    half = scipy_stats.t.ppf((1 + confidence) / 2, count - 1) * scipy_stats.sem(values, axis=axis)
    return mean, mean - half, mean + half


def bootstrap_confidence_interval(
    values, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
):
    """Percentile bootstrap interval of the mean of ``values`` (NaNs dropped), seeded.

    Returns ``(mean, low, high)``; ``low = high = mean`` for a single value, NaN for none.
    """
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return np.nan, np.nan, np.nan
    if values.size == 1 or np.all(values == values[0]):
        return values.mean(), values.mean(), values.mean()
    result = scipy_stats.bootstrap(
        (values,),
        np.mean,
        confidence_level=confidence,
        n_resamples=resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return values.mean(), result.confidence_interval.low, result.confidence_interval.high


def holm(p_values) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values (step-down; monotone; capped at 1). NaNs stay NaN."""
    p_values = np.asarray(p_values, dtype=np.float64)
    adjusted = np.full_like(p_values, np.nan)
    finite = np.flatnonzero(np.isfinite(p_values))
    order = finite[np.argsort(p_values[finite], kind="stable")]
    count = len(order)
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, (count - rank) * p_values[index])
        adjusted[index] = min(1.0, running)
    return adjusted


def mann_whitney(first, second):
    """Two-sided Mann–Whitney U test and the rank-biserial effect size.

    Returns ``(U, p, r)`` with ``U`` the statistic of ``first`` and ``r = 2U / (n1 n2) - 1`` in
    ``[-1, 1]`` (positive when ``first`` tends to be larger). NaNs are dropped first.
    """
    first = np.asarray(first, float)
    second = np.asarray(second, float)
    first, second = first[np.isfinite(first)], second[np.isfinite(second)]
    if len(first) == 0 or len(second) == 0:
        return np.nan, np.nan, np.nan
    result = scipy_stats.mannwhitneyu(first, second, alternative="two-sided")
    effect = 2 * result.statistic / (len(first) * len(second)) - 1
    return float(result.statistic), float(result.pvalue), float(effect)


def wilcoxon_paired(first, second):
    """Two-sided Wilcoxon signed-rank test on paired values and the matched-pairs rank-biserial
    correlation ``r = (W+ - W-) / (W+ + W-)`` (positive when ``first`` tends to be larger).

    Pairs with a NaN are dropped; zero differences are dropped (Wilcoxon's method). Returns
    ``(W, p, r)``; ``p = 1, r = 0`` when every difference is zero.
    """
    first = np.asarray(first, float)
    second = np.asarray(second, float)
    keep = np.isfinite(first) & np.isfinite(second)
    difference = first[keep] - second[keep]
    difference = difference[difference != 0]
    if difference.size == 0:
        return 0.0, 1.0, 0.0
    result = scipy_stats.wilcoxon(difference, zero_method="wilcox", alternative="two-sided")
    ranks = scipy_stats.rankdata(np.abs(difference))
    positive, negative = ranks[difference > 0].sum(), ranks[difference < 0].sum()
    return float(result.statistic), float(result.pvalue), float((positive - negative) / ranks.sum())


def spearman(first, second):
    """Spearman rank correlation ``(rho, p)`` over the pairs where both are finite."""
    first = np.asarray(first, float)
    second = np.asarray(second, float)
    keep = np.isfinite(first) & np.isfinite(second)
    if keep.sum() < 3 or np.ptp(first[keep]) == 0 or np.ptp(second[keep]) == 0:
        return np.nan, np.nan
    result = scipy_stats.spearmanr(first[keep], second[keep])
    return float(result.statistic), float(result.pvalue)
