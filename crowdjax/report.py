"""The files of a study (``crowdjax run``): the tables as CSV and Markdown, the figures, and
``report.md``, which puts them together with a reading of the paper's hypotheses H1-H3 drawn
from the numbers alone (no judgement beyond the tests)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.profiles import Profile, differences_markdown


def weight_fields(weights) -> tuple[str, ...]:
    return tuple(field.name for field in dataclasses.fields(weights))


def weights_label(weights) -> str:
    """``field=value ...``: a weight setting's name in the tables and the report."""
    return " ".join(
        f"{field}={float(getattr(weights, field)):g}" for field in weight_fields(weights)
    )


class StudyResults(NamedTuple):
    """What a study computed (frames of :mod:`crowdjax.tables`)."""

    trials: pd.DataFrame  # one row per condition, predictor and trial
    summary: pd.DataFrame  # means with bootstrap intervals
    tests: pd.DataFrame  # pairwise tests (rank, mcnemar and ks rows)
    correlations: pd.DataFrame  # Spearman, per-trial ADE against navigation
    multistep: pd.DataFrame  # online error per future step
    distance: pd.DataFrame  # online error against robot-human distance
    snapshots: dict  # predictor -> the scene figure's state


class StudySetup(NamedTuple):
    """How a study was run: the report's introduction."""

    profile: Profile
    weights: dict  # predictor -> the weights pytree it ran with
    num_trials: int  # per condition and predictor
    seed: int
    timeout: float  # s, the trials' time limit
    sources: dict  # predictor -> where its weights came from (a file, --weights, the profile)
    notes: tuple[str, ...] = ()  # what the reader must know of the conditions (replay, models)


def write_study(out: Path, results: StudyResults, setup: StudySetup) -> str:
    """Every file of a study into ``out``; returns the report's text."""
    for name in ("trials", "summary", "tests", "correlations"):
        getattr(results, name).to_csv(out / f"{name}.csv", index=False)
    results.multistep.to_csv(out / "online_multistep.csv", index=False)
    prediction_md = tables.to_markdown(tables.prediction_table(results.summary))
    navigation_md = tables.to_markdown(tables.navigation_table(results.summary))
    (out / "table_prediction.md").write_text(
        "# Online prediction error (Table I)\n\n" + prediction_md
    )
    (out / "table_navigation.md").write_text("# Navigation\n\n" + navigation_md)
    plots.online_multistep(results.multistep, out / "online_multistep.png")
    plots.safety_vs_time(results.trials, out / "safety_vs_time.png", setup.timeout)
    plots.error_vs_distance(results.distance, out / "error_vs_distance.png")
    plots.error_vs_navigation(results.trials, out / "error_vs_navigation.png")
    plots.scene_snapshot(results.snapshots, out / "scene_snapshot.png")
    text = report_text(results, setup, prediction_md, navigation_md)
    (out / "report.md").write_text(text)
    return text


REPORT = """# crowdjax study report

Profile `{profile.name}`: {profile.summary}. {num_trials} trials per condition and
predictor, seed {seed}, time limit {timeout:.0f} s, the same trial keys (scenes and noise) for
every predictor. Weights per predictor:

{weight_lines}

How this profile differs from the others (generated from the profile definitions,
`crowdjax.profiles`):

{differences}
{notes}
## Reading of the hypotheses

{hypotheses}

## Online prediction error (Table I)

Min over samples ("min") and mean over samples ("mean"), 95 % bootstrap intervals.

{prediction_md}
![online multistep error](online_multistep.png)

## Navigation

Safety = min robot-human distance minus both radii, every trial; Time to goal over successful
trials; 95 % bootstrap intervals.

{navigation_md}
![safety vs time](safety_vs_time.png)

## Significant pairwise differences (Holm-corrected Mann-Whitney p < 0.05)

{significant}

All tests: `tests.csv`. A trial that did not reach the goal enters the Time-to-goal tests with
the time limit (the worst value); Safety enters for every trial.

## Success and collision rates (exact McNemar on the paired trials)

`mcnemar_b`: trials where only `first` had the event; `mcnemar_c`: only `second`; Holm over
this family.

{rates}

## Distributions (two-sample Kolmogorov-Smirnov; Holm over this family)

Means can tie where distributions do not: the Safety quantiles and the fraction of trials
closer than 0.2 m are in `summary.csv` (`safety_q05`, `safety_q50`, `safety_q95`,
`safety_below`).

{distributions}

## Prediction error and navigation (H3)

![error vs navigation](error_vs_navigation.png)
![error vs distance](error_vs_distance.png)

{correlations}

## One scene, every predictor

![scene snapshot](scene_snapshot.png)
"""
PAIR = ["condition", "metric", "first", "second"]
MEANS = [*PAIR, "mean_first", "mean_second"]
RANK_COLUMNS = [*MEANS, "mannwhitney_p_holm", "wilcoxon_p_holm", "rank_biserial"]
RATE_COLUMNS = [*MEANS, "mcnemar_b", "mcnemar_c", "rate_difference", "p_holm"]
KS_COLUMNS = [*PAIR, "ks_statistic", "p_holm"]


def report_text(
    results: StudyResults, setup: StudySetup, prediction_md: str, navigation_md: str
) -> str:
    """``report.md``: the tables, the figures and the reading of H1-H3."""
    tests, rank = results.tests, results.tests[results.tests.test == "rank"]
    significant = rank[rank["mannwhitney_p_holm"] < 0.05]
    weights = setup.weights.items()
    return REPORT.format(
        profile=setup.profile,
        num_trials=setup.num_trials,
        seed=setup.seed,
        timeout=setup.timeout,
        weight_lines="\n".join(
            f"- `{name}`: {weights_label(w)} ({setup.sources[name]})" for name, w in weights
        ),
        differences=differences_markdown(),
        notes="".join(f"\n{note}\n" for note in setup.notes),
        hypotheses="\n".join(_hypotheses(results.summary, rank, results.correlations)),
        prediction_md=prediction_md,
        navigation_md=navigation_md,
        significant=_table(significant[RANK_COLUMNS]),
        rates=_table(tests[tests.test == "mcnemar"][RATE_COLUMNS]),
        distributions=_table(tests[tests.test == "ks"][KS_COLUMNS]),
        correlations=tables.to_markdown(results.correlations),
    )


def _table(frame: pd.DataFrame) -> str:
    return tables.to_markdown(frame) if len(frame) else "None."


def _best_per_condition(summary: pd.DataFrame) -> list[str]:
    """``condition: Safety best X (m), Time best Y (s)`` for the H2 line."""
    parts = []
    for condition, part in summary.groupby("condition", sort=False):
        safest = part.loc[part.safety.idxmax()]
        text = f"{condition}: Safety {safest.predictor} ({safest.safety:.2f} m)"
        if part.time_to_goal.notna().any():
            fastest = part.loc[part.time_to_goal.idxmin()]
            text += f", Time {fastest.predictor} ({fastest.time_to_goal:.2f} s)"
        else:
            text += ", no trial reached the goal"
        parts.append(text)
    return parts


def _hypotheses(
    summary: pd.DataFrame, tests: pd.DataFrame, correlations: pd.DataFrame, alpha: float = 0.05
) -> list[str]:
    """A short reading of H1-H3 from the numbers (no judgement beyond the tests); ``tests``
    are the rank rows of :func:`crowdjax.tables.pairwise_tests_frame`."""
    return [
        *_h1_lines(summary, tests),
        _h2_line(summary, tests, alpha),
        _h3_line(correlations),
    ]


def _h1_lines(summary: pd.DataFrame, tests: pd.DataFrame) -> list[str]:
    """H1, per condition: S-GAN-20's online ADE against CV's and their U-test."""
    if not {"cv", "sgan-20"} <= set(summary.predictor):
        return ["- H1: needs both `cv` and `sgan-20`."]
    pair = tests["first"].isin(["cv", "sgan-20"]) & tests["second"].isin(["cv", "sgan-20"])
    lines = []
    for condition, part in summary.groupby("condition", sort=False):
        ade = part.set_index("predictor")["ade"]
        row = tests[(tests.condition == condition) & (tests.metric == "ade") & pair]
        p = float(row["mannwhitney_p_holm"].iloc[0]) if len(row) else np.nan
        better = "lower" if ade["sgan-20"] < ade["cv"] else "higher"
        lines.append(
            f"- H1, {condition}: S-GAN-20's online ADE over its full horizon "
            f"({ade['sgan-20']:.3f} m) is {better} than CV's ({ade['cv']:.3f} m); "
            f"Holm-corrected U-test p = {p:.3g}."
        )
    return lines


def _h2_line(summary: pd.DataFrame, tests: pd.DataFrame, alpha: float) -> str:
    """H2: how many Safety / Time-to-goal differences are significant; the best per condition."""
    navigation = tests[tests.metric.isin(["safety", "time_to_goal"])]
    hits = navigation[navigation["mannwhitney_p_holm"] < alpha]
    return (
        f"- H2: {len(hits)} of {len(navigation)} pairwise Safety / Time-to-goal comparisons are "
        f"significant after Holm correction (alpha {alpha}). Best mean per condition: "
        + "; ".join(_best_per_condition(summary))
        + "."
    )


def _h3_line(correlations: pd.DataFrame) -> str:
    """H3: Spearman correlations of per-trial ADE with navigation, pooled over predictors."""
    pooled = correlations[correlations.predictor == "all"]
    return (
        "- H3 (Spearman, per-trial ADE vs navigation, pooled over predictors): "
        + "; ".join(
            f"{r.condition} {r.target} rho = {r.spearman_rho:.2f} (p = {r.p:.2g}, n = {r.n})"
            if np.isfinite(r.spearman_rho)
            else f"{r.condition} {r.target} rho undefined (n = {r.n})"
            for _, r in pooled.iterrows()
        )
        + "."
    )
