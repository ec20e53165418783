"""The files of a study (``crowdjax run``): the tables as CSV, Markdown and LaTeX, the figures,
and ``report.md``, which puts them together with the answers: every predictor against a
baseline predictor (``cv`` unless another is asked for), in plain sentences that name their
test, effect size and Holm-corrected p-value, the Safety/Time Pareto front, and a reading of
the paper's hypotheses H1-H3 drawn from the numbers alone (no judgement beyond the tests)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.profiles import PROFILES, Profile, differences, get_profile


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
    # every predictor against the baseline (tables.baseline_comparisons_frame); None: computed
    # by write_study from ``trials`` and ``StudySetup.baseline``
    comparisons: pd.DataFrame | None = None


class StudySetup(NamedTuple):
    """How a study was run: the report's introduction."""

    profile: Profile
    weights: dict  # predictor -> the weights pytree it ran with
    num_trials: int  # per condition and predictor
    seed: int
    timeout: float  # s, the trials' time limit
    sources: dict  # predictor -> where its weights came from (a file, --weights, the profile)
    notes: tuple[str, ...] = ()  # what the reader must know of the conditions (replay, models)
    baseline: str = "cv"  # the predictor every other one is compared with


def write_study(out: Path, results: StudyResults, setup: StudySetup) -> str:
    """Every file of a study into ``out``; returns the report's text."""
    out = Path(out)
    if results.comparisons is None:
        comparisons = tables.baseline_comparisons_frame(
            results.trials, setup.baseline, seed=setup.seed
        )
        results = results._replace(comparisons=comparisons)
    pareto = tables.pareto_frame(results.summary)
    for name in ("trials", "summary", "tests", "correlations", "comparisons"):
        getattr(results, name).to_csv(out / f"{name}.csv", index=False)
    pareto.to_csv(out / "pareto.csv", index=False)
    results.multistep.to_csv(out / "online_multistep.csv", index=False)
    prediction_md = tables.to_markdown(tables.prediction_table(results.summary))
    navigation_md = tables.to_markdown(tables.navigation_table(results.summary))
    social_md = tables.to_markdown(tables.social_table(results.summary))
    (out / "table_prediction.md").write_text(
        "# Online prediction error (Table I)\n\n" + prediction_md
    )
    (out / "table_navigation.md").write_text("# Navigation\n\n" + navigation_md)
    (out / "table_social.md").write_text("# Social navigation\n\n" + social_md)
    (out / "tables.tex").write_text(tables.latex_tables(results.summary))
    plots.online_multistep(results.multistep, out / "online_multistep.png")
    plots.safety_vs_time(results.trials, out / "safety_vs_time.png", setup.timeout)
    plots.navigation_distributions(results.trials, out / "distributions.png")
    plots.outcome_rates(tables.rates_frame(results.trials), out / "outcome_rates.png")
    plots.error_vs_distance(results.distance, out / "error_vs_distance.png")
    plots.error_vs_navigation(results.trials, out / "error_vs_navigation.png")
    plots.scene_snapshot(results.snapshots, out / "scene_snapshot.png")
    text = report_text(results, setup, prediction_md, navigation_md, social_md, pareto)
    (out / "report.md").write_text(text)
    return text


REPORT = """# crowdjax study report

Profile `{profile.name}`: {profile.summary}. {num_trials} trials per condition and
predictor, seed {seed}, time limit {timeout:.0f} s, the same trial keys (scenes and noise) for
every predictor. Baseline: `{baseline}`. Weights per predictor:

{weight_lines}
{notes}
## Answers: every predictor against `{baseline}`

Each predictor against the baseline on the same trials (paired by trial: the same scenes and
noise). A difference is the predictor's value minus the baseline's, the mean over the paired
trials with its 95 % bootstrap interval; the metrics take the Wilcoxon signed-rank test (effect
size: the matched-pairs rank-biserial r, positive when the predictor's values tend to be
larger), the rates the exact McNemar test (effect size: the rate difference); p_Holm is
Holm-corrected within each metric over its conditions and predictors; significant means
p_Holm < 0.05. Time to goal is compared over the trials both reached the goal in. Every
comparison: `comparisons.csv`; the metrics: README, "Metrics".

{answers}

### Safety / Time to goal Pareto front

Mean Safety (higher is better) against mean Time to goal over successful trials (lower is
better): a predictor is on the front when no other one is at least as good on both and better
on one (`pareto.csv`).

{pareto}

## Reading of the hypotheses

{hypotheses}

## Navigation

Safety = min robot-human distance minus both radii, every trial; Time to goal over successful
trials; 95 % bootstrap intervals.

{navigation_md}
![safety vs time](safety_vs_time.png)
![distributions](distributions.png)
![outcome rates](outcome_rates.png)

## Social navigation

SPL, path irregularity, the fractions of the trial with a person in the robot's intimate
(0.45 m) and personal (1.2 m) space, the minimum time to collision, the fraction of time
frozen, the rate of collisions the robot moved into, and the people's delay and detour against
the same scene without the robot (README, "Metrics"); 95 % bootstrap intervals.

{social_md}
## Online prediction error (Table I)

Min over samples ("min") and mean over samples ("mean"), 95 % bootstrap intervals.

{prediction_md}
![online multistep error](online_multistep.png)

## Significant pairwise differences (Holm-corrected Mann-Whitney p < 0.05)

Every pair of predictors (unpaired, the paper's test).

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

## Appendix: the profile's settings

How the profiles differ (generated from the profile definitions, `crowdjax.profiles`), for the
predictors of this run; LaTeX tables: `tables.tex`.

{differences}"""
PAIR = ["condition", "metric", "first", "second"]
MEANS = [*PAIR, "mean_first", "mean_second"]
RANK_COLUMNS = [*MEANS, "mannwhitney_p_holm", "wilcoxon_p_holm", "rank_biserial"]
RATE_COLUMNS = [*MEANS, "mcnemar_b", "mcnemar_c", "rate_difference", "p_holm"]
KS_COLUMNS = [*PAIR, "ks_statistic", "p_holm"]
ALPHA = 0.05


def report_text(
    results: StudyResults,
    setup: StudySetup,
    prediction_md: str,
    navigation_md: str,
    social_md: str = "",
    pareto: pd.DataFrame | None = None,
) -> str:
    """``report.md``: the answers, the tables, the figures and the reading of H1-H3."""
    tests, rank = results.tests, results.tests[results.tests.test == "rank"]
    significant = rank[rank["mannwhitney_p_holm"] < ALPHA]
    comparisons = results.comparisons
    if comparisons is None:
        comparisons = tables.baseline_comparisons_frame(
            results.trials, setup.baseline, seed=setup.seed
        )
    pareto = tables.pareto_frame(results.summary) if pareto is None else pareto
    weights = setup.weights.items()
    return REPORT.format(
        profile=setup.profile,
        num_trials=setup.num_trials,
        seed=setup.seed,
        timeout=setup.timeout,
        baseline=setup.baseline,
        weight_lines="\n".join(
            f"- `{name}`: {weights_label(w)} ({setup.sources[name]})" for name, w in weights
        ),
        notes="".join(f"\n{note}\n" for note in (*setup.profile.notes, *setup.notes)),
        answers=answers_markdown(comparisons, setup.baseline, list(setup.weights)),
        pareto=_pareto_lines(pareto),
        hypotheses="\n".join(
            _hypotheses(results.summary, comparisons, results.correlations, setup.baseline, pareto)
        ),
        prediction_md=prediction_md,
        navigation_md=navigation_md,
        social_md=social_md,
        significant=_table(significant[RANK_COLUMNS]),
        rates=_table(tests[tests.test == "mcnemar"][RATE_COLUMNS]),
        distributions=_table(tests[tests.test == "ks"][KS_COLUMNS]),
        correlations=tables.to_markdown(results.correlations),
        differences=differences_of_run(setup.profile, list(setup.weights)),
    )


def differences_of_run(profile: Profile, predictors: list[str]) -> str:
    """The profiles' differences (:func:`crowdjax.profiles.differences`) as a Markdown table,
    the run's profile first, without the rows of predictors that did not run."""
    profiles = [profile] + [get_profile(n) for n in PROFILES if n != profile.name]
    rows = [
        row
        for row in differences(profiles)
        if not row["setting"].startswith("predictors.")
        or row["setting"].split(".")[1] in predictors
    ]
    if not rows:
        return "The profiles do not differ.\n"
    lines = ["| setting | " + " | ".join(p.name for p in profiles) + " |"]
    lines.append("|---" * (len(profiles) + 1) + "|")
    for row in rows:
        cells = [row[p.name].replace("|", "/") for p in profiles]
        lines.append(f"| `{row['setting']}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _table(frame: pd.DataFrame) -> str:
    return tables.to_markdown(frame) if len(frame) else "None."


# --- the answers ----------------------------------------------------------------------------------


def _number(value: float, unit: str) -> str:
    """``0.23 m``, ``4.1 percentage points`` (a rate or a fraction: unit ""), 3 significant
    digits."""
    if not unit:
        return f"{100 * value:.3g} percentage points"
    return f"{value:.3g} {unit}"


def _interval(row, unit: str) -> str:
    if not unit:
        return f"[{100 * row.difference_low:+.3g}, {100 * row.difference_high:+.3g}] points"
    return f"[{row.difference_low:+.3g}, {row.difference_high:+.3g}] {unit}"


def statistics_clause(row) -> str:
    """``95 % CI [...], Wilcoxon signed-rank r = 0.41, p_Holm = 0.002, n = 100``: what a
    claim rests on."""
    spec = tables.METRIC_SPECS[row.metric]
    effect = "r" if row.test.startswith("Wilcoxon") else "rate difference"
    return (
        f"95 % CI {_interval(row, spec.unit)}; {row.test}, {effect} = {row.effect_size:.2f}, "
        f"p_Holm = {row.p_holm:.2g}, n = {row.n}"
    )


def comparison_sentence(row) -> str:
    """One plain sentence of a row of :func:`crowdjax.tables.baseline_comparisons_frame`:
    ``sgan-20 kept 0.23 m more distance than cv (95 % CI ...; Wilcoxon signed-rank, r = ...,
    p_Holm = ...)``."""
    spec = tables.METRIC_SPECS[row.metric]
    more = row.difference > 0
    amount = _number(abs(row.difference), spec.unit)
    name, baseline = f"`{row.predictor}`", f"`{row.baseline}`"
    if row.metric == "safety":
        text = f"{name} kept {amount} {'more' if more else 'less'} distance than {baseline}"
    elif row.metric == "time_to_goal":
        text = f"{name} took {amount} {'longer' if more else 'less'} than {baseline} to arrive"
    else:
        higher = "higher" if more else "lower"
        text = f"{name}'s {spec.label} was {amount} {higher} than {baseline}'s"
    verdict = "better" if row.better == row.predictor else "worse"
    return f"{text} ({statistics_clause(row)}): {verdict}."


def answers_markdown(comparisons: pd.DataFrame, baseline: str, predictors: list[str]) -> str:
    """Per predictor and condition: a sentence for each significant difference from the
    baseline, then the metrics without one."""
    if baseline not in predictors:
        return f"The baseline `{baseline}` did not run: nothing to compare with."
    if len(predictors) < 2:
        return f"Only `{baseline}` ran: nothing to compare with."
    parts = []
    for name in [n for n in predictors if n != baseline]:
        parts.append(f"### `{name}` against `{baseline}`\n")
        for condition, rows in comparisons[comparisons.predictor == name].groupby(
            "condition", sort=False
        ):
            hits = rows[rows.better != ""]
            others = rows[(rows.better == "") & np.isfinite(rows.p_holm)]
            untested = rows[~np.isfinite(rows.p_holm)]
            line = f"- **{condition}**: "
            line += " ".join(comparison_sentence(r) for r in hits.itertuples()) or (
                "no significant difference."
            )
            if len(hits) and len(others):
                labels = ", ".join(tables.METRIC_SPECS[m].label for m in others.metric)
                line += f" No significant difference (p_Holm >= {ALPHA}) in {labels}."
            if len(untested):
                labels = ", ".join(tables.METRIC_SPECS[m].label for m in untested.metric)
                line += f" Not testable (no paired values, or no discordant pair): {labels}."
            parts.append(line)
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def _pareto_lines(pareto: pd.DataFrame) -> str:
    lines = []
    for condition, part in pareto.groupby("condition", sort=False):
        front = part[part.pareto]
        names = ", ".join(
            f"`{r.predictor}` ({r.safety:.2f} m, "
            + (f"{r.time_to_goal:.2f} s)" if np.isfinite(r.time_to_goal) else "never arrived)")
            for r in front.itertuples()
        )
        lines.append(f"- {condition}: {names}")
    return "\n".join(lines) if lines else "None."


# --- the hypotheses -------------------------------------------------------------------------------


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
    summary: pd.DataFrame,
    comparisons: pd.DataFrame,
    correlations: pd.DataFrame,
    baseline: str,
    pareto: pd.DataFrame,
) -> list[str]:
    """A short reading of H1-H3 from the numbers (no judgement beyond the tests), every
    predictor against ``baseline`` (rows of :func:`crowdjax.tables.baseline_comparisons_frame`)."""
    return [
        *_h1_lines(comparisons, baseline),
        _h2_line(summary, comparisons, baseline, pareto),
        _people_line(comparisons, baseline),
        _h3_line(correlations),
    ]


def _h1_lines(comparisons: pd.DataFrame, baseline: str) -> list[str]:
    """H1, per predictor and condition: its online ADE against the baseline's."""
    rows = comparisons[comparisons.metric == "ade"]
    if not len(rows):
        return [f"- H1: needs `{baseline}` and another predictor."]
    lines = []
    for row in rows.itertuples():
        if not np.isfinite(row.difference):
            lines.append(
                f"- H1, {row.condition}: `{row.predictor}` and `{row.baseline}` have no paired "
                "online ADE (no trial lasted the scoring window)."
            )
            continue
        lower = "lower" if row.difference < 0 else "higher"
        verdict = "significant" if row.better else "not significant"
        lines.append(
            f"- H1, {row.condition}: `{row.predictor}`'s online ADE over its full horizon "
            f"({row.mean_predictor:.3f} m) is {lower} than `{row.baseline}`'s "
            f"({row.mean_baseline:.3f} m) by {abs(row.difference):.3f} m "
            f"({statistics_clause(row)}; {verdict})."
        )
    return lines


def _verdicts(rows: pd.DataFrame) -> str:
    return "; ".join(
        f"{r.condition} {tables.METRIC_SPECS[r.metric].label}: `{r.better}` "
        f"({r.difference:+.3g} {tables.METRIC_SPECS[r.metric].unit or 'rate'}, "
        f"p_Holm = {r.p_holm:.2g})"
        for r in rows.itertuples()
    )


def _h2_line(
    summary: pd.DataFrame, comparisons: pd.DataFrame, baseline: str, pareto: pd.DataFrame
) -> str:
    """H2: the significant Safety / Time-to-goal differences from the baseline; the best mean
    and the Pareto front per condition."""
    navigation = comparisons[comparisons.metric.isin(["safety", "time_to_goal"])]
    hits = navigation[navigation.better != ""]
    front = "; ".join(
        f"{c}: " + ", ".join(f"`{n}`" for n in part[part.pareto].predictor)
        for c, part in pareto.groupby("condition", sort=False)
    )
    return (
        f"- H2 (against `{baseline}`, Holm within each metric, alpha {ALPHA}): {len(hits)} of "
        f"{len(navigation)} Safety / Time-to-goal comparisons are significant"
        + (f" ({_verdicts(hits)})" if len(hits) else "")
        + ". Best mean per condition: "
        + "; ".join(_best_per_condition(summary))
        + f". Safety/Time Pareto front: {front or 'none'}."
    )


PEOPLE_METRICS = ("human_delay", "human_detour", "personal_space_fraction", "robot_at_fault")


def _people_line(comparisons: pd.DataFrame, baseline: str) -> str:
    """Whether any predictor is kinder to people than the baseline: the people's delay and
    detour, personal-space intrusion and at-fault collisions."""
    rows = comparisons[comparisons.metric.isin(PEOPLE_METRICS)]
    hits = rows[rows.better != ""]
    return (
        f"- The people (against `{baseline}`: delay, detour, personal space, at-fault "
        f"collisions): {len(hits)} of {len(rows)} comparisons are significant"
        + (f" ({_verdicts(hits)})" if len(hits) else "")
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
