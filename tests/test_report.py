"""The report that answers: comparisons with a baseline predictor, their sentences, the Pareto
front, the LaTeX tables, the interval helpers and the figures (hand-built frames)."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from crowdjax import plots, report, stats, tables

COUNT = 20


def _trials(columns_by_predictor: dict, conditions=("open",)) -> pd.DataFrame:
    """A trials frame of hand-set per-trial values ``{predictor: {column: (B,)}}`` via
    :func:`crowdjax.tables.trials_frame` (one weight setting); unset columns are zeros."""
    frames = []
    for name, columns in columns_by_predictor.items():
        host = {column: np.zeros((len(conditions), 1, COUNT)) for column in tables.TRIAL_COLUMNS}
        for column, value in columns.items():
            value = np.asarray(value, dtype=np.float64)
            host[column] = np.broadcast_to(value, (len(conditions), 1, COUNT)).copy()
        frames.append(tables.trials_frame(host, name, list(conditions), ["w"]))
    return pd.concat(frames, ignore_index=True)


SAFETY = np.linspace(0.1, 0.8, COUNT)
HAND = {
    "cv": dict(
        safety=SAFETY,
        collision=[1.0] * 10 + [0.0] * 10,
        success=[1.0] * COUNT,
        time_to_goal=[8.0] * COUNT,
    ),
    # 0.2 m more distance on average (0.1905 to 0.2095, all distinct: Wilcoxon's exact p),
    # never collides, 0.5 s slower
    "kind": dict(
        safety=SAFETY + 0.2 + (np.arange(COUNT) - 9.5) * 1e-3,
        collision=[0.0] * COUNT,
        success=[1.0] * COUNT,
        time_to_goal=[8.5] * COUNT,
    ),
    "same": dict(  # the baseline's values: nothing differs
        safety=SAFETY,
        collision=[1.0] * 10 + [0.0] * 10,
        success=[1.0] * COUNT,
        time_to_goal=[8.0] * COUNT,
    ),
}


def test_paired_difference_keeps_pairs_and_drops_nan():
    first = np.array([1.0, 2.0, np.nan, 4.0])
    second = np.array([0.5, 1.0, 3.0, np.nan])
    result = stats.paired_difference(first, second)
    assert result.n == 2
    np.testing.assert_allclose(result.difference, 0.75)
    assert 0.5 <= result.low <= result.difference <= result.high <= 1.0
    assert np.isnan(stats.paired_difference([np.nan], [1.0]).difference)


def test_wilson_interval_by_hand_and_inside_zero_one():
    z = 1.959963984540054
    low, high = stats.wilson_interval(0, 10)
    assert float(low) == 0.0
    np.testing.assert_allclose(high, z * z / (10 + z * z), rtol=1e-9)  # k = 0: z²/(n + z²)
    low, high = stats.wilson_interval(10, 10)
    np.testing.assert_allclose(low, 10 / (10 + z * z), rtol=1e-9)
    assert float(high) == 1.0  # never below the proportion (rounding)
    low, high = stats.wilson_interval(np.array([3, 50]), np.array([10, 100]))
    np.testing.assert_allclose(low, [0.10779, 0.40383], atol=1e-4)  # published Wilson values
    np.testing.assert_allclose(high, [0.60322, 0.59617], atol=1e-4)
    assert np.isnan(stats.wilson_interval(0, 0)[0])


def test_bootstrap_bands_stay_inside_the_values_range():
    rng = np.random.default_rng(0)
    errors = np.abs(rng.normal(0.0, 0.05, size=(6, 3)))  # small, skewed, close to 0
    errors[:, 2] = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    mean, low, high = stats.bootstrap_mean_bands(errors)
    last = errors[:, 2]
    t_low = last.mean() - scipy_stats.t.ppf(0.975, len(last) - 1) * scipy_stats.sem(last)
    assert t_low < 0  # the t-interval of the last column leaves the range
    assert (low >= errors.min(axis=0)).all() and (high <= errors.max(axis=0)).all()
    assert (low <= mean).all() and (mean <= high).all()


def test_comparisons_with_the_baseline_by_hand():
    frame = tables.baseline_comparisons_frame(_trials(HAND), "cv")
    assert set(frame.predictor) == {"kind", "same"}  # never the baseline against itself
    rows = frame.set_index(["predictor", "metric"])
    safety = rows.loc[("kind", "safety")]
    np.testing.assert_allclose(safety.difference, 0.2, rtol=1e-6)
    assert 0.1905 < safety.difference_low < 0.2 < safety.difference_high < 0.2095
    assert safety.test == "Wilcoxon signed-rank" and safety.effect_size == pytest.approx(1.0)
    # every difference positive: W- = 0; scipy's exact two-sided p for n = 20
    assert safety.p == pytest.approx(2 / 2**20)
    assert safety.better == "kind"
    time = rows.loc[("kind", "time_to_goal")]
    assert time.difference == pytest.approx(0.5) and time.better == "cv"  # slower: worse
    collision = rows.loc[("kind", "collision")]
    assert collision.test == "McNemar exact"
    assert collision.effect_size == pytest.approx(-0.5)  # 10 of 20 fewer collisions
    assert collision.p == pytest.approx(2 * 0.5**10)
    assert collision.better == "kind"
    same = rows.loc["same"]
    assert (same.better == "").all()
    assert (same.loc[["safety", "collision"], "p"] == 1.0).all()
    # Holm within a metric: two predictors, one condition -> at most 2 x the raw p
    assert safety.p_holm == pytest.approx(min(1.0, 2 * safety.p))


def test_no_rows_without_the_baseline_and_time_compared_over_joint_successes():
    assert tables.baseline_comparisons_frame(_trials(HAND), "sgan-20").empty
    late = dict(HAND["kind"], time_to_goal=[np.nan] * 5 + [9.0] * 15)
    frame = tables.baseline_comparisons_frame(_trials({"cv": HAND["cv"], "late": late}), "cv")
    time = frame.set_index("metric").loc["time_to_goal"]
    assert time.n == 15 and time.difference == pytest.approx(1.0)


def test_sentences_name_direction_test_effect_and_p():
    frame = tables.baseline_comparisons_frame(_trials(HAND), "cv")
    rows = frame.set_index(["predictor", "metric"])
    safety = report.comparison_sentence(
        next(rows.loc[[("kind", "safety")]].reset_index().itertuples())
    )
    assert safety.startswith("`kind` kept 0.2 m more distance than `cv` (95 % CI [+0.19")
    assert "Wilcoxon signed-rank, r = 1.00, p_Holm = 3.8e-06, n = 20" in safety
    assert safety.endswith(": better.")
    time = report.comparison_sentence(
        next(rows.loc[[("kind", "time_to_goal")]].reset_index().itertuples())
    )
    assert time.startswith("`kind` took 0.5 s longer than `cv` to arrive") and "worse" in time
    answers = report.answers_markdown(frame, "cv", ["cv", "kind", "same"])
    assert "### `kind` against `cv`" in answers and "### `same` against `cv`" in answers
    assert "**open**: no significant difference." in answers  # `same`
    assert "collision rate was 50 percentage points lower" in answers
    assert report.answers_markdown(frame, "oracle", ["cv"]).startswith("The baseline `oracle`")


def test_pareto_front_by_hand():
    summary = pd.DataFrame(
        {
            "condition": ["c"] * 4,
            "predictor": ["safe", "fast", "dominated", "never"],
            "safety": [0.5, 0.2, 0.2, 0.9],
            "time_to_goal": [9.0, 7.0, 8.0, np.nan],
        }
    )
    front = tables.pareto_frame(summary).set_index("predictor").pareto
    # "never" is safest but never arrived: dominated by none on Safety, so on the front
    assert front.to_dict() == {"safe": True, "fast": True, "dominated": False, "never": True}


def test_latex_table_is_booktabs_and_escaped():
    frame = pd.DataFrame(
        {"condition": ["a_b", "c", "a_b"], "value": [1.0, 3.0, np.nan], "rate": ["5%", "x", "–"]}
    )
    text = tables.to_latex(frame, "Caption 95 % & more", "tab:x")
    lines = text.splitlines()
    assert lines[0] == r"\begin{table}[t]" and lines[-1] == r"\end{table}"
    assert r"\begin{tabular}{lrl}" in text
    assert text.count(r"\toprule") == 1 and text.count(r"\bottomrule") == 1
    assert text.count(r"\midrule") == 2  # under the header, between the conditions
    rows = [line for line in lines if line.endswith(r" \\")][1:]
    assert rows == [r"a\_b & 1.000 & 5\% \\", r"a\_b & -- & -- \\", r"c & 3.000 & x \\"]
    assert r"\caption{Caption 95 \% \& more}" in text


def test_rates_and_figures(tmp_path):
    trials = _trials(HAND, conditions=("open", "crowd"))
    rates = tables.rates_frame(trials)
    outcomes = set(rates.outcome)
    assert {"success", "collision", "timeout"} <= outcomes
    assert len(rates) == 2 * 3 * len(outcomes)  # conditions x predictors x outcomes
    indexed = rates.set_index(["condition", "predictor", "outcome"])
    row = indexed.loc[("open", "cv", "collision")]
    assert row.rate == 0.5 and row.low < 0.5 < row.high and row.n_trials == COUNT
    every = indexed.loc[("open", "cv", "success")]  # 20 of 20: the bar's error is not negative
    assert every.rate == 1.0 and every.high == 1.0 and every.low < 1.0
    plots.outcome_rates(rates, tmp_path / "rates.png")
    trials["spl"] = trials["success"] * 0.9
    plots.navigation_distributions(trials, tmp_path / "distributions.png")
    for name in ("rates.png", "distributions.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_appendix_lists_only_the_predictors_that_ran():
    from crowdjax.profiles import get_profile

    text = report.differences_of_run(get_profile("crowdjax"), ["cv"])
    assert "| `world.num_steps` | 300 | 490 |" in text
    assert "`predictors.cv.weights`" in text
    assert "sgan-20" not in text and "cvn" not in text


def test_any_predictor_that_ran_can_be_the_baseline():
    frame = tables.baseline_comparisons_frame(_trials(HAND), "kind")
    assert set(frame.predictor) == {"cv", "same"} and set(frame.baseline) == {"kind"}
    safety = frame.set_index(["predictor", "metric"]).loc[("cv", "safety")]
    assert safety.difference == pytest.approx(-0.2) and safety.better == "kind"
    answers = report.answers_markdown(frame, "kind", ["cv", "kind", "same"])
    assert "### `cv` against `kind`" in answers
    assert "`cv` kept 0.2 m less distance than `kind`" in answers and ": worse." in answers
    lines = report._h1_lines(frame, "kind")  # no online ADE in these trials: one line per pair
    assert len(lines) == 2 and all("`kind`" in line for line in lines)
