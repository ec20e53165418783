import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from crowdjax import stats


def test_bootstrap_interval_is_seeded_and_covers_the_mean():
    values = np.random.default_rng(1).exponential(size=200)
    first = stats.bootstrap_confidence_interval(values, seed=3)
    second = stats.bootstrap_confidence_interval(values, seed=3)
    assert first == second
    mean, low, high = first
    assert low < mean < high
    t_low, t_high = scipy_stats.t.interval(
        0.95, len(values) - 1, loc=values.mean(), scale=scipy_stats.sem(values)
    )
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


def _trials(flags: dict, conditions=("open",)) -> pd.DataFrame:
    """A trials frame of hand-set per-trial values ``{predictor: {column: (B,)}}`` via
    :func:`crowdjax.tables.trials_frame` (one condition, one weight setting)."""
    from crowdjax import tables

    frames = []
    for name, columns in flags.items():
        count = len(next(iter(columns.values())))
        host = {column: np.zeros((1, 1, count)) for column in tables.TRIAL_COLUMNS}
        for column, value in columns.items():
            host[column] = np.asarray(value, dtype=np.float64).reshape(1, 1, count)
        frames.append(tables.trials_frame(host, name, list(conditions), ["w"]))
    return pd.concat(frames, ignore_index=True)


TRUE, FALSE = [1.0], [0.0]
HAND_TRIALS = {
    # trials 0-2: only x succeeds; 3-7: both; 8-9: only y; 10-11: neither -> b = 3, c = 2.
    "x": dict(
        success=TRUE * 8 + FALSE * 4,
        collision=FALSE * 12,
        safety=np.linspace(0.0, 1.1, 12),
        time_to_goal=[5.0] * 8 + [np.nan] * 4,
    ),
    "y": dict(
        success=FALSE * 3 + TRUE * 7 + FALSE * 2,
        collision=TRUE * 10 + FALSE * 2,  # x vs y: b = 0, c = 10
        safety=np.linspace(0.5, 1.6, 12),
        time_to_goal=[np.nan] * 3 + [7.0] * 7 + [np.nan] * 2,
    ),
    "z": dict(  # the same flags as x: no discordant pair
        success=TRUE * 8 + FALSE * 4,
        collision=FALSE * 12,
        safety=np.linspace(0.0, 1.1, 12)[::-1],
        time_to_goal=[5.0] * 8 + [np.nan] * 4,
    ),
}


def test_pairwise_tests_frame_mcnemar_and_ks_rows():
    from crowdjax import tables

    # Trials shuffled within each predictor: pairing is by the trial index, not the row order.
    trials = _trials(HAND_TRIALS).sample(frac=1.0, random_state=0)
    trials = trials.sort_values("predictor", kind="stable")
    metrics = ["safety", "time_to_goal"]
    rank_only = tables.pairwise_tests_frame(trials, metrics, time_limit=20.0)
    table = tables.pairwise_tests_frame(
        trials,
        metrics,
        time_limit=20.0,
        binary_metrics=tables.BINARY_TEST_METRICS,
        distribution_metrics=tables.DISTRIBUTION_TEST_METRICS,
    )
    assert (rank_only.test == "rank").all() and len(rank_only) == 2 * 3
    assert table.test.value_counts().to_dict() == {"rank": 6, "mcnemar": 6, "ks": 6}
    # The rank rows and their Holm family are unchanged by the extra rows.
    rank = table[table.test == "rank"].reset_index(drop=True)
    pd.testing.assert_frame_equal(rank, rank_only, check_dtype=False)
    np.testing.assert_allclose(rank.p_holm, rank.mannwhitney_p_holm)

    mcnemar = table[table.test == "mcnemar"].set_index(["metric", "first", "second"])
    expected = {
        ("success", "x", "y"): (3, 2, scipy_stats.binomtest(2, 5, 0.5).pvalue),
        ("collision", "x", "y"): (0, 10, 2 * 0.5**10),
        ("success", "x", "z"): (0, 0, 1.0),
        ("collision", "y", "z"): (10, 0, 2 * 0.5**10),
    }
    for key, (b, c, p) in expected.items():
        row = mcnemar.loc[key]
        assert (row.mcnemar_b, row.mcnemar_c, row.n_first) == (b, c, 12), key
        assert row.p == pytest.approx(p), key
        assert row.rate_difference == pytest.approx((b - c) / 12)
        assert row.mean_first - row.mean_second == pytest.approx(row.rate_difference)
    assert mcnemar.loc[("success", "x", "y")].mean_first == pytest.approx(8 / 12)
    assert np.isnan(mcnemar.mannwhitney_p).all() and np.isnan(mcnemar.mannwhitney_p_holm).all()
    np.testing.assert_allclose(mcnemar.p_holm, stats.holm(mcnemar.p))

    ks = table[table.test == "ks"].set_index(["metric", "first", "second"])
    x, y = HAND_TRIALS["x"], HAND_TRIALS["y"]
    reference = scipy_stats.ks_2samp(x["safety"], y["safety"])
    row = ks.loc[("safety", "x", "y")]
    assert (row.ks_statistic, row.p) == pytest.approx((reference.statistic, reference.pvalue))
    # Failed trials enter time_to_goal at the time limit, as in the rank rows.
    censored = [np.nan_to_num(np.asarray(v["time_to_goal"]), nan=20.0) for v in (x, y)]
    reference = scipy_stats.ks_2samp(*censored)
    row = ks.loc[("time_to_goal", "x", "y")]
    assert (row.ks_statistic, row.p) == pytest.approx((reference.statistic, reference.pvalue))
    assert ks.loc[("safety", "x", "z")].ks_statistic == 0.0  # same values, other order
    np.testing.assert_allclose(ks.p_holm, stats.holm(ks.p))


def test_pairwise_mcnemar_drops_unpaired_trials_and_reports_empty():
    from crowdjax import tables

    trials = _trials({"x": dict(success=[1.0, 1.0, 0.0]), "y": dict(success=[0.0, 1.0, 0.0])})
    trials = trials[~((trials.predictor == "y") & (trials.trial == 0))]  # y lacks trial 0
    table = tables.pairwise_tests_frame(trials, [], 20.0, binary_metrics=["success"])
    row = table.iloc[0]
    assert (row.mcnemar_b, row.mcnemar_c, row.n_first, row.p) == (0, 0, 2, 1.0)
    empty = _trials({"x": dict(success=[np.nan]), "y": dict(success=[1.0])})
    row = tables.pairwise_tests_frame(empty, [], 20.0, binary_metrics=["success"]).iloc[0]
    assert np.isnan(row.p) and np.isnan(row.p_holm) and "no pair" in row.note


def test_safety_quantiles_in_summary():
    from crowdjax import tables

    trials = _trials(HAND_TRIALS)
    quantiles = tables.safety_quantiles_frame(trials)
    assert list(quantiles.columns) == [
        "condition",
        "predictor",
        "weights",
        "n_trials",
        "safety_q05",
        "safety_q50",
        "safety_q95",
        "safety_below",
        "safety_threshold",
    ]
    row = quantiles.set_index("predictor").loc["x"]
    safety = HAND_TRIALS["x"]["safety"]  # 0.0, 0.1, ..., 1.1
    np.testing.assert_allclose(
        [row.safety_q05, row.safety_q50, row.safety_q95], np.quantile(safety, [0.05, 0.5, 0.95])
    )
    assert row.safety_below == pytest.approx(2 / 12)  # 0.0 and 0.1 (0.2 is not below)
    assert quantiles.set_index("predictor").loc["y"].safety_below == 0.0
    summary = tables.summary_frame(trials)
    assert len(summary) == 3 and summary.success_rate.iloc[0] == pytest.approx(8 / 12)
    pd.testing.assert_frame_equal(
        summary[quantiles.columns[4:]], quantiles[quantiles.columns[4:]], check_dtype=False
    )


def test_tables_show_a_dash_for_an_undefined_mean_and_drop_an_empty_column():
    """A predictor with no success has no Time to goal ("–", not "nan [nan, nan]"); the
    full-histories column of Table I appears only when some row has full histories."""
    from crowdjax import tables

    nan = dict(ade_full=[np.nan] * 3, fde_full=[np.nan] * 3)
    never = dict(success=FALSE * 3, time_to_goal=[np.nan] * 3, **nan)
    always = dict(success=TRUE * 3, time_to_goal=[5.0, 6.0, 7.0], **nan)
    summary = tables.summary_frame(_trials({"never": never, "always": always}))
    navigation = tables.navigation_table(summary).set_index("predictor")
    assert navigation.loc["never", "Time to goal (s)"] == "–"
    assert navigation.loc["always", "Time to goal (s)"].startswith("6.00 [")
    assert "ADE/FDE min, full histories (m)" not in tables.prediction_table(summary).columns
    always.update(ade_full=[0.5] * 3, fde_full=[0.75] * 3)
    summary = tables.summary_frame(_trials({"never": never, "always": always}))
    column = tables.prediction_table(summary).set_index("predictor")[
        "ADE/FDE min, full histories (m)"
    ]
    assert column["always"] == "0.50 [0.50, 0.50] / 0.75 [0.75, 0.75]"
    assert column["never"] == "– / –"
