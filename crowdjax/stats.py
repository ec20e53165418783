"""Statistics: confidence intervals, pairwise tests (rank, McNemar, Kolmogorov-Smirnov),
corrections, effect sizes, quantiles (NumPy + SciPy).

Every function takes plain NumPy arrays (host side).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from scipy import stats as scipy_stats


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


class McNemarResult(NamedTuple):
    """Exact McNemar test of paired binary outcomes (see :func:`mcnemar_exact`)."""

    b: int  # pairs with ``first`` true and ``second`` false
    c: int  # pairs with ``first`` false and ``second`` true
    n: int  # pairs compared (both outcomes finite)
    p: float  # two-sided exact p-value; NaN when ``n == 0``
    rate_first: float  # proportion of ``first`` true over the ``n`` pairs
    rate_second: float  # proportion of ``second`` true over the ``n`` pairs
    difference: float  # rate_first - rate_second = (b - c) / n
    odds_ratio: float  # b / c (inf when c = 0 < b; NaN when b = c = 0)
    reason: str  # why ``p`` is NaN, "" otherwise


def mcnemar_exact(first, second) -> McNemarResult:
    """Two-sided exact McNemar test of paired binary outcomes (the same trials, two predictors).

    Of the ``n`` pairs, ``b`` have ``first`` true and ``second`` false and ``c`` the reverse
    (the discordant pairs; concordant pairs carry no information on the difference). Under
    H0 (equal marginal rates) ``b ~ Binomial(b + c, 1/2)``, so

        p = min(1, 2 · P[X <= min(b, c)]),  X ~ Binomial(b + c, 1/2),

    the two-sided binomial test (``scipy.stats.binomtest(min(b, c), b + c, 0.5)``), and
    ``p = 1`` when ``b + c = 0``. Effect sizes: the difference of proportions
    ``(b - c) / n = rate_first - rate_second`` and the conditional odds ratio ``b / c``.

    ``first`` and ``second`` are same-length arrays over the same trials (bool, or numbers with
    nonzero meaning true); a pair where either value is NaN is dropped. With no pair left,
    ``p`` and the effects are NaN and ``reason`` says so (no exception).
    """
    first = np.asarray(first, dtype=np.float64)
    second = np.asarray(second, dtype=np.float64)
    if first.shape != second.shape:
        raise ValueError(f"paired outcomes need equal shapes, got {first.shape} and {second.shape}")
    keep = np.isfinite(first) & np.isfinite(second)
    first, second = first[keep] != 0, second[keep] != 0
    n = int(first.size)
    b = int(np.sum(first & ~second))
    c = int(np.sum(~first & second))
    if n == 0:
        nan = float("nan")
        return McNemarResult(b, c, n, nan, nan, nan, nan, nan, "no pair with both outcomes")
    discordant = b + c
    if discordant == 0:
        p = 1.0
    else:
        p = min(1.0, 2.0 * float(scipy_stats.binom.cdf(min(b, c), discordant, 0.5)))
    odds_ratio = float("nan") if discordant == 0 else (float("inf") if c == 0 else b / c)
    return McNemarResult(
        b=b,
        c=c,
        n=n,
        p=p,
        rate_first=float(first.mean()),
        rate_second=float(second.mean()),
        difference=(b - c) / n,
        odds_ratio=odds_ratio,
        reason="",
    )


class DistributionTestResult(NamedTuple):
    """Two-sample Kolmogorov-Smirnov test (see :func:`distribution_test`)."""

    statistic: float  # D = sup_x |F_first(x) - F_second(x)| in [0, 1]; NaN when untestable
    p: float  # two-sided p-value; NaN when untestable
    n_first: int  # finite values of ``first`` used
    n_second: int  # finite values of ``second`` used
    reason: str  # why ``p`` is NaN, "" otherwise


def distribution_test(first, second) -> DistributionTestResult:
    """Two-sided two-sample Kolmogorov-Smirnov test (``scipy.stats.ks_2samp``, method auto).

    ``D = sup_x |F_1(x) - F_2(x)|`` with ``F_i`` the empirical distribution functions; ``D`` is
    also the effect size (0: identical samples, 1: disjoint). The test is unpaired: NaNs are
    dropped from each sample separately. An empty sample gives NaN ``D`` and ``p`` with a
    ``reason`` (no exception); one value per sample is allowed (``p = 1``).
    """
    first = np.asarray(first, dtype=np.float64).ravel()
    second = np.asarray(second, dtype=np.float64).ravel()
    first, second = first[np.isfinite(first)], second[np.isfinite(second)]
    if first.size == 0 or second.size == 0:
        return DistributionTestResult(
            np.nan, np.nan, int(first.size), int(second.size), "a sample has no finite value"
        )
    with warnings.catch_warnings():  # large samples: scipy says it falls back to asymptotic
        warnings.filterwarnings("ignore", "ks_2samp: Exact calculation unsuccessful")
        result = scipy_stats.ks_2samp(first, second, alternative="two-sided")
    return DistributionTestResult(
        float(result.statistic), float(result.pvalue), int(first.size), int(second.size), ""
    )


def quantiles(values, qs=(0.05, 0.25, 0.5, 0.75, 0.95)) -> np.ndarray:
    """Sample quantiles of the finite ``values`` (NaNs dropped), one per ``qs`` entry.

    Linear interpolation between order statistics (``numpy.quantile``'s default, Hyndman-Fan
    type 7): ``Q(q) = x_(k) + (h - k)(x_(k+1) - x_(k))`` with ``h = (n - 1) q`` and
    ``k = floor(h)`` (0-based). All NaN when no value is finite.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    values = values[np.isfinite(values)]
    qs = np.asarray(qs, dtype=np.float64)
    if values.size == 0:
        return np.full(qs.shape, np.nan)
    return np.quantile(values, qs)


def fraction_below(values, threshold: float) -> float:
    """``#{x < threshold} / #{x finite}`` over the finite ``values`` (NaNs dropped from both);
    NaN when no value is finite."""
    values = np.asarray(values, dtype=np.float64).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        return np.nan
    return float(np.mean(values < threshold))


class PairedDifference(NamedTuple):
    """Mean paired difference with its bootstrap interval (see :func:`paired_difference`)."""

    difference: float  # mean of first - second over the pairs
    low: float
    high: float
    n: int  # pairs with both values finite


def paired_difference(
    first, second, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> PairedDifference:
    """Mean of the paired differences ``d_j = first_j - second_j`` (pairs with a NaN dropped)
    and its percentile-bootstrap ``confidence`` interval (:func:`bootstrap_confidence_interval`,
    resampling pairs, so the pairing is kept). NaN with no pair."""
    first = np.asarray(first, dtype=np.float64)
    second = np.asarray(second, dtype=np.float64)
    keep = np.isfinite(first) & np.isfinite(second)
    difference = first[keep] - second[keep]
    mean, low, high = bootstrap_confidence_interval(difference, confidence, resamples, seed)
    return PairedDifference(float(mean), float(low), float(high), int(difference.size))


def wilson_interval(successes, trials, confidence: float = 0.95):
    """Wilson score interval of a binomial proportion ``k / n`` (Wilson 1927): with ``z`` the
    normal quantile of ``(1 + confidence) / 2``, ``(p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) /
    (1 + z²/n)``; always inside ``[0, 1]``. ``successes``, ``trials`` scalars or arrays.
    Returns ``(low, high)``; NaN where ``trials == 0``."""
    k = np.asarray(successes, dtype=np.float64)
    n = np.asarray(trials, dtype=np.float64)
    z = scipy_stats.norm.ppf((1 + confidence) / 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        # the proportion is inside in exact arithmetic; rounding must not put it outside
        low = np.where(n > 0, np.clip(np.minimum(centre - half, p), 0.0, 1.0), np.nan)
        high = np.where(n > 0, np.clip(np.maximum(centre + half, p), 0.0, 1.0), np.nan)
    return low, high


def bootstrap_mean_bands(values, confidence: float = 0.95, resamples: int = 1000, seed: int = 0):
    """Column means of ``values (n, S)`` (NaNs dropped per column) with percentile-bootstrap
    intervals: a resampled mean lies between the column's smallest and largest value, so each
    band stays inside the range the values can take (a displacement error's band never goes
    below zero, where a t-interval can). Returns ``(mean, low, high)``, each ``(S,)``."""
    values = np.asarray(values, dtype=np.float64)
    columns = [
        bootstrap_confidence_interval(values[:, s], confidence, resamples, seed)
        for s in range(values.shape[1])
    ]
    mean, low, high = (np.asarray(part, dtype=np.float64) for part in zip(*columns))
    return mean, low, high
