"""Tables: the only place device arrays become pandas frames (one ``jax.device_get`` each)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from crowdjax import stats

OFFLINE_COLUMNS = ["scene", "predictor", "protocol", "ade", "fde", "n_trajectories"]


def offline_table(results: Sequence) -> pd.DataFrame:
    """ADE/FDE per scene, predictor and protocol, plus ``scene=avg`` rows (mean of scenes).

    Single-sample predictors get one ``deterministic`` row; sampling predictors get ``joint``
    and ``per-agent`` rows (see :mod:`crowdjax.metrics`).
    """
    rows = []
    for result in results:
        errors = jax.device_get(result.errors)
        protocols = (
            [("deterministic", "joint")]
            if result.num_samples == 1
            else [("joint", "joint"), ("per-agent", "per_agent")]
        )
        for label, field in protocols:
            rows.append(
                dict(
                    scene=result.scene,
                    predictor=result.predictor,
                    protocol=label,
                    ade=float(np.mean(getattr(errors, f"ade_{field}"))),
                    fde=float(np.mean(getattr(errors, f"fde_{field}"))),
                    n_trajectories=int(errors.valid.shape[0]),
                )
            )
    table = pd.DataFrame(rows, columns=OFFLINE_COLUMNS)
    averages = (
        table.groupby(["predictor", "protocol"], sort=False)
        .agg(ade=("ade", "mean"), fde=("fde", "mean"), n_trajectories=("n_trajectories", "sum"))
        .reset_index()
    )
    averages.insert(0, "scene", "avg")
    return pd.concat([table, averages[OFFLINE_COLUMNS]], ignore_index=True)


def offline_multistep_table(results: Sequence, confidence: float = 0.95) -> pd.DataFrame:
    """Per future step: mean over trajectories of the min-over-samples error, with its
    percentile-bootstrap interval (inside the errors' range, never below 0:
    :func:`crowdjax.stats.bootstrap_mean_bands`)."""
    rows = []
    for result in results:
        steps = np.asarray(jax.device_get(result.errors.steps_min))  # (n, T)
        mean, low, high = stats.bootstrap_mean_bands(steps, confidence)
        for step in range(steps.shape[1]):
            rows.append(
                dict(
                    scene=result.scene,
                    predictor=result.predictor,
                    step=step + 1,
                    mean=mean[step],
                    low=low[step],
                    high=high[step],
                )
            )
    return pd.DataFrame(rows)


def to_markdown(frame: pd.DataFrame, float_format: str = "{:.3f}") -> str:
    """A GitHub Markdown table (no extra dependency)."""

    def cell(value):
        if isinstance(value, (float, np.floating)):
            return float_format.format(value)
        return str(value)

    header = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *body]) + "\n"


def offline_wide(table: pd.DataFrame) -> pd.DataFrame:
    """The offline table as scene rows x (predictor, protocol) columns of ``ADE/FDE``."""
    table = table.assign(
        value=[f"{a:.2f}/{f:.2f}" for a, f in zip(table["ade"], table["fde"])],
        column=[f"{p} ({q})" for p, q in zip(table["predictor"], table["protocol"])],
    )
    wide = table.pivot(index="scene", columns="column", values="value")
    wide = wide.reindex(
        index=list(dict.fromkeys(table["scene"])), columns=list(dict.fromkeys(table["column"]))
    )
    return wide.reset_index()


def write_csv_and_markdown(
    frame: pd.DataFrame,
    path_without_suffix: Path,
    title: str,
    markdown_frame: pd.DataFrame | None = None,
) -> None:
    """``path.csv`` (full precision) and ``path.md`` (readable)."""
    path_without_suffix = Path(path_without_suffix)
    frame.to_csv(path_without_suffix.with_suffix(".csv"), index=False)
    shown = frame if markdown_frame is None else markdown_frame
    path_without_suffix.with_suffix(".md").write_text(f"# {title}\n\n{to_markdown(shown)}")


# --- the closed-loop study ------------------------------------------------------------------------

FLAGS = ["success", "collision", "timeout"]
NAVIGATION_METRICS = ["safety", "time_to_goal", "path_length", "mean_speed", "mean_jerk"]
PREDICTION_METRICS = [
    "ade",
    "fde",
    "ade_mean",
    "fde_mean",
    "ade_mpc",
    "fde_mpc",
    "ade_full",
    "fde_full",
    "ego_ade",
    "ego_fde",
]
# The social-navigation metrics (crowdjax.metrics, its last section; README "Metrics")
SOCIAL_METRICS = [
    "spl",
    "path_irregularity",
    "intimate_space_fraction",
    "personal_space_fraction",
    "min_ttc",
    "freeze_fraction",
    "human_delay",
    "human_detour",
]
SOCIAL_FLAGS = ["robot_at_fault"]
# The robot against the static map (crowdjax.metrics.TrialMetrics; only where scenes have one)
WALL_FLAGS = ["wall_collision"]
WALL_METRICS = ["wall_clearance"]
TRIAL_COLUMNS = [
    *FLAGS,
    "safety",
    "time_to_goal",
    "path_length",
    "mean_speed",
    "mean_acceleration",
    "mean_jerk",
    *PREDICTION_METRICS,
    "finite",
    *SOCIAL_METRICS,
    *SOCIAL_FLAGS,
    *WALL_FLAGS,
    *WALL_METRICS,
]


def study_host_arrays(metrics) -> dict:
    """A study's :class:`~crowdjax.metrics.TrialMetrics` (host arrays:
    :func:`crowdjax.evaluate.evaluate`) as one array per field."""
    return {name: np.asarray(v) for name, v in metrics._asdict().items() if v is not None}


def trials_frame(
    host: dict,
    predictor: str,
    conditions: Sequence[str],
    weight_labels: Sequence[str] | None = None,
) -> pd.DataFrame:
    """One row per (condition, weight setting, trial) of one predictor's arrays ``(C, W, B)``."""
    num_conditions, num_weights, num_trials = host["safety"].shape
    weight_labels = weight_labels or [str(w) for w in range(num_weights)]
    grid = np.meshgrid(
        np.arange(num_conditions), np.arange(num_weights), np.arange(num_trials), indexing="ij"
    )
    frame = pd.DataFrame(
        {
            "condition": np.asarray(conditions)[grid[0].ravel()],
            "predictor": predictor,
            "weights": np.asarray(weight_labels)[grid[1].ravel()],
            "trial": grid[2].ravel(),
        }
    )
    for column in TRIAL_COLUMNS:
        if column in host:  # the social metrics are the batch's (None from trial_metrics alone)
            frame[column] = host[column].ravel()
    return frame


def online_multistep_frame(
    host: dict, predictor: str, conditions: Sequence[str], confidence: float = 0.95
) -> pd.DataFrame:
    """Per condition and future step: mean over trials of the trial's mean min-over-samples
    error at that step (trials without that step excluded), with a percentile-bootstrap
    interval (inside the errors' range, never below 0)."""
    rows = []
    per_trial = host["steps_min"] / np.where(host["steps_count"] > 0, host["steps_count"], np.nan)
    for c, condition in enumerate(conditions):
        values = per_trial[c].reshape(-1, per_trial.shape[-1])
        for step in range(values.shape[1]):
            column = values[:, step]
            column = column[np.isfinite(column)]
            if column.size == 0:
                continue
            mean, low, high = stats.bootstrap_confidence_interval(column, confidence, 1000)
            rows.append(
                dict(
                    condition=condition,
                    predictor=predictor,
                    step=step + 1,
                    mean=float(mean),
                    low=float(low),
                    high=float(high),
                    n_trials=column.size,
                )
            )
    return pd.DataFrame(rows)


def distance_error_frame(host: dict, predictor: str, conditions: Sequence[str]) -> pd.DataFrame:
    """Every scored prediction: robot-human distance at prediction time and its min-ADE."""
    frames = []
    for c, condition in enumerate(conditions):
        valid = host["prediction_valid"][c]
        frames.append(
            pd.DataFrame(
                {
                    "condition": condition,
                    "predictor": predictor,
                    "distance": host["distance"][c][valid],
                    "ade": host["prediction_ade"][c][valid],
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def summary_frame(trials: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Mean and bootstrap 95 % interval per condition x predictor (x weights) and metric.

    Rates (success, collision, timeout) are means of the flags; ``time_to_goal`` is averaged
    over successful trials only; every other metric over all trials. The last columns are
    :func:`safety_quantiles_frame`'s (5/50/95 % Safety quantiles and the fraction of trials with
    Safety below 0.2 m).
    """
    rows = []
    keys = ["condition", "predictor", "weights"]
    for group, frame in trials.groupby(keys, sort=False):
        row = dict(zip(keys, group), n_trials=len(frame))
        for flag in FLAGS + [f for f in SOCIAL_FLAGS + WALL_FLAGS if f in frame]:
            row[f"{flag}_rate"] = frame[flag].mean()
        social = [metric for metric in SOCIAL_METRICS if metric in frame]
        for metric in NAVIGATION_METRICS + PREDICTION_METRICS + social:
            values = frame[metric].to_numpy(float)
            mean, low, high = stats.bootstrap_confidence_interval(values, seed=seed)
            row[metric], row[f"{metric}_low"], row[f"{metric}_high"] = mean, low, high
        rows.append(row)
    summary = pd.DataFrame(rows)
    quantiles = safety_quantiles_frame(trials).drop(columns="n_trials")
    return summary.merge(quantiles, on=keys, how="left", sort=False)


SAFETY_QUANTILES = (0.05, 0.5, 0.95)
SAFETY_THRESHOLD = 0.2  # metres of clearance (Safety = distance minus both radii)


def safety_quantiles_frame(
    trials: pd.DataFrame,
    qs: Sequence[float] = SAFETY_QUANTILES,
    threshold: float = SAFETY_THRESHOLD,
) -> pd.DataFrame:
    """Safety's tail per condition x predictor (x weights, where the frame has them).

    Columns ``safety_q05``, ``safety_q50``, ``safety_q95`` (one ``safety_q{100 q}`` per ``qs``
    entry: linear-interpolation sample quantiles, :func:`crowdjax.stats.quantiles`) and
    ``safety_below = #{safety < threshold} / n`` over all trials, successful or not, with
    ``safety_threshold`` (m) beside it; NaN Safety values are dropped from both counts.
    """
    keys = [key for key in ("condition", "predictor", "weights") if key in trials.columns]
    rows = []
    for group, frame in trials.groupby(keys, sort=False):
        safety = frame["safety"].to_numpy(float)
        row = dict(zip(keys, group), n_trials=len(frame))
        for q, value in zip(qs, stats.quantiles(safety, qs)):
            row[f"safety_q{100 * q:02g}"] = value
        row["safety_below"] = stats.fraction_below(safety, threshold)
        row["safety_threshold"] = threshold
        rows.append(row)
    return pd.DataFrame(rows)


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else np.nan


BINARY_TEST_METRICS = ("success", "collision")
DISTRIBUTION_TEST_METRICS = ("safety", "time_to_goal")
PAIRWISE_COLUMNS = [
    "condition",
    "metric",
    "test",
    "first",
    "second",
    "n_first",
    "n_second",
    "mean_first",
    "mean_second",
    "mannwhitney_u",
    "mannwhitney_p",
    "rank_biserial",
    "wilcoxon_w",
    "wilcoxon_p",
    "paired_rank_biserial",
    "mcnemar_b",
    "mcnemar_c",
    "rate_difference",
    "odds_ratio",
    "ks_statistic",
    "p",
    "note",
]


def _metric_values(frame: pd.DataFrame, name: str, metric: str, time_limit: float) -> np.ndarray:
    """One predictor's ``metric`` in trial order; a failed trial's ``time_to_goal`` is the limit."""
    column = frame[frame.predictor == name].sort_values("trial")[metric].to_numpy(float)
    if metric == "time_to_goal":
        column = np.where(np.isfinite(column), column, time_limit)
    return column


def _paired_flags(frame: pd.DataFrame, first: str, second: str, metric: str):
    """Two predictors' flags aligned on the trial index (a trial only one has is NaN)."""
    series = []
    for name in (first, second):
        part = frame[frame.predictor == name]
        if part["trial"].duplicated().any():
            raise ValueError(
                f"{name}: repeated trial indices in one condition; McNemar pairs trials by index "
                "and needs one weight setting per predictor"
            )
        series.append(part.set_index("trial")[metric].astype(float))
    index = series[0].index.union(series[1].index)
    return tuple(s.reindex(index).to_numpy(float) for s in series)


def _rank_test(frame: pd.DataFrame, first: str, second: str, metric: str, time_limit: float):
    """Mann-Whitney U and Wilcoxon signed-rank columns of one pair (:func:`pairwise_tests_frame`)."""
    a, b = (_metric_values(frame, name, metric, time_limit) for name in (first, second))
    u, p_u, r_u = stats.mann_whitney(a, b)
    w, p_w, r_w = stats.wilcoxon_paired(a, b)
    return dict(
        n_first=int(np.isfinite(a).sum()),
        n_second=int(np.isfinite(b).sum()),
        mean_first=_finite_mean(a),
        mean_second=_finite_mean(b),
        mannwhitney_u=u,
        mannwhitney_p=p_u,
        rank_biserial=r_u,
        wilcoxon_w=w,
        wilcoxon_p=p_w,
        paired_rank_biserial=r_w,
        p=p_u,
        note="" if np.isfinite(p_u) else "a sample has no finite value",
    )


def _mcnemar_test(frame: pd.DataFrame, first: str, second: str, metric: str, time_limit: float):
    """Exact McNemar columns of one pair of flags (``time_limit`` unused)."""
    result = stats.mcnemar_exact(*_paired_flags(frame, first, second, metric))
    return dict(
        n_first=result.n,
        n_second=result.n,
        mean_first=result.rate_first,
        mean_second=result.rate_second,
        mcnemar_b=result.b,
        mcnemar_c=result.c,
        rate_difference=result.difference,
        odds_ratio=result.odds_ratio,
        p=result.p,
        note=result.reason,
    )


def _ks_test(frame: pd.DataFrame, first: str, second: str, metric: str, time_limit: float):
    """Two-sample Kolmogorov-Smirnov columns of one pair."""
    a, b = (_metric_values(frame, name, metric, time_limit) for name in (first, second))
    result = stats.distribution_test(a, b)
    return dict(
        n_first=result.n_first,
        n_second=result.n_second,
        mean_first=_finite_mean(a),
        mean_second=_finite_mean(b),
        ks_statistic=result.statistic,
        p=result.p,
        note=result.reason,
    )


PAIRWISE_TESTS = dict(rank=_rank_test, mcnemar=_mcnemar_test, ks=_ks_test)


def pairwise_tests_frame(
    trials: pd.DataFrame,
    metrics: Sequence[str],
    time_limit: float,
    binary_metrics: Sequence[str] = (),
    distribution_metrics: Sequence[str] = (),
) -> pd.DataFrame:
    """Pairwise predictor tests per condition and metric, Holm-corrected over the file.

    One row per condition x metric x predictor pair x test; the ``test`` column says which:

    - ``rank`` (every metric of ``metrics``): Mann-Whitney U (unpaired, the paper's test;
      ``mannwhitney_*``, ``rank_biserial``) and Wilcoxon signed-rank (paired by trial;
      ``wilcoxon_*``, ``paired_rank_biserial``); ``p`` repeats ``mannwhitney_p``.
    - ``mcnemar`` (every flag of ``binary_metrics``, e.g. :data:`BINARY_TEST_METRICS`): exact
      McNemar test on trials paired by the ``trial`` index (:func:`crowdjax.stats.mcnemar_exact`);
      ``mcnemar_b`` = trials where only ``first`` has the flag, ``mcnemar_c`` = only ``second``,
      ``rate_difference = (b - c) / n`` = ``mean_first - mean_second`` (the rates over the
      ``n_first = n_second = n`` pairs), ``odds_ratio = b / c``.
    - ``ks`` (every metric of ``distribution_metrics``, e.g. :data:`DISTRIBUTION_TEST_METRICS`):
      two-sample Kolmogorov-Smirnov (:func:`crowdjax.stats.distribution_test`, unpaired);
      ``ks_statistic`` = D, the largest gap between the two empirical CDFs.

    ``p`` is the row's test p-value and ``note`` says why it is NaN (empty otherwise); columns
    of other tests are NaN. Holm families: one per test, each over every row of that test in the
    file (all conditions, metrics and pairs): ``p_holm`` adjusts ``p`` within the row's
    ``test``; ``mannwhitney_p_holm`` and ``wilcoxon_p_holm`` are the rank rows' two families as
    before (NaN on McNemar and KS rows, which leave them unchanged). The families are separate
    because they answer separate questions (location, rate, whole distribution); a claim that
    pools them should Holm-correct the pooled ``p`` itself. With the default empty
    ``binary_metrics`` and ``distribution_metrics`` the rows are the rank rows only.

    Failed trials: ``time_to_goal`` of a trial that did not reach its goal enters as the time
    limit (the worst value; a right-censored time that rank tests order correctly; the KS rows
    use the same values, so their D includes the difference in success); Safety and every
    other metric enter for every trial, successful or not; NaN values (e.g. an FDE with no
    full-horizon prediction) drop the trial (the pair for Wilcoxon and McNemar).
    """
    tests = [(metric, "rank") for metric in metrics]
    tests += [(metric, "mcnemar") for metric in binary_metrics]
    tests += [(metric, "ks") for metric in distribution_metrics]
    rows = []
    for condition, frame in trials.groupby("condition", sort=False):
        names = list(dict.fromkeys(frame["predictor"]))
        pairs = [(first, second) for i, first in enumerate(names) for second in names[i + 1 :]]
        for (metric, test), (first, second) in itertools.product(tests, pairs):
            key = dict(condition=condition, metric=metric, test=test, first=first, second=second)
            values = PAIRWISE_TESTS[test](frame, first, second, metric, time_limit)
            rows.append({**key, **values})
    table = pd.DataFrame(rows, columns=PAIRWISE_COLUMNS)
    table["mannwhitney_p_holm"] = stats.holm(table["mannwhitney_p"])
    table["wilcoxon_p_holm"] = stats.holm(table["wilcoxon_p"])
    table["p_holm"] = np.nan
    for _, index in table.groupby("test", sort=False).groups.items():
        table.loc[index, "p_holm"] = stats.holm(table.loc[index, "p"])
    return table


def correlation_frame(trials: pd.DataFrame) -> pd.DataFrame:
    """Spearman correlation of per-trial ADE with Safety and with Time to goal (H3), per
    condition and predictor and pooled over predictors (``all``); time over successes only."""
    rows = []
    for condition, frame in trials.groupby("condition", sort=False):
        groups = [(name, part) for name, part in frame.groupby("predictor", sort=False)]
        for name, part in groups + [("all", frame)]:
            for target in ("safety", "time_to_goal"):
                rho, p = stats.spearman(part["ade"], part[target])
                rows.append(
                    dict(
                        condition=condition,
                        predictor=name,
                        error="ade",
                        target=target,
                        spearman_rho=rho,
                        p=p,
                        n=int((np.isfinite(part["ade"]) & np.isfinite(part[target])).sum()),
                    )
                )
    return pd.DataFrame(rows)


def interval_cells(summary: pd.DataFrame, metric: str, digits: int = 2) -> list[str]:
    """``mean [low, high]`` strings of a summary column; ``–`` where the mean is undefined (no
    trial has a value: a Time to goal with no success)."""
    return [
        f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]" if np.isfinite(m) else "–"
        for m, lo, hi in zip(summary[metric], summary[f"{metric}_low"], summary[f"{metric}_high"])
    ]


def prediction_table(summary: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table I: online ADE/FDE per condition x predictor (95 % bootstrap CI). The
    full-histories column only when some row has one (a replay condition's people: the
    simulated conditions have no history length, :class:`crowdjax.metrics.TrialMetrics`)."""
    table = pd.DataFrame(
        {
            "condition": summary["condition"],
            "predictor": summary["predictor"],
            "ADE min (m)": interval_cells(summary, "ade"),
            "FDE min (m)": interval_cells(summary, "fde"),
            "ADE mean (m)": interval_cells(summary, "ade_mean"),
            "FDE mean (m)": interval_cells(summary, "fde_mean"),
            "ADE min, MPC horizon (m)": interval_cells(summary, "ade_mpc"),
            "FDE min, MPC horizon (m)": interval_cells(summary, "fde_mpc"),
            "ADE/FDE min, full histories (m)": [
                f"{a} / {f}"
                for a, f in zip(
                    interval_cells(summary, "ade_full"), interval_cells(summary, "fde_full")
                )
            ],
            "ego ADE (m)": interval_cells(summary, "ego_ade"),
        }
    )
    if not np.isfinite(summary["ade_full"]).any():
        table = table.drop(columns="ADE/FDE min, full histories (m)")
    return table


def navigation_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Navigation summary per condition x predictor (95 % bootstrap CI)."""
    return pd.DataFrame(
        {
            "condition": summary["condition"],
            "predictor": summary["predictor"],
            "trials": summary["n_trials"],
            "success": [f"{v:.1%}" for v in summary["success_rate"]],
            "collision": [f"{v:.1%}" for v in summary["collision_rate"]],
            "Safety (m)": interval_cells(summary, "safety"),
            "Time to goal (s)": interval_cells(summary, "time_to_goal"),
            "path (m)": interval_cells(summary, "path_length"),
            "jerk (m/s³)": interval_cells(summary, "mean_jerk", 1),
        }
    )


def condition_trials(scenes, final, outputs, sim_params, conditions, trial: int = 0) -> list[dict]:
    """The rows of :func:`crowdjax.plots.simulated_conditions` from a ``scenarios.simulate``
    call (leading axes ``(C, K)``): trial ``trial`` of every condition, its trial ending at the
    first ``done`` step."""
    scenes, final, outputs = jax.device_get((scenes, final, outputs))
    contact = float(sim_params.robot_radius) + float(sim_params.human_radius)
    rows = []
    for c, name in enumerate(conditions):
        scene, last, out = jax.tree.map(
            lambda x, c=c: np.asarray(x)[c, trial], (scenes, final, outputs)
        )
        end = int(np.argmax(out.done)) + 1 if out.done.any() else len(out.done)
        rows.append(
            {
                "name": name,
                "robot_start": scene.robot_position,
                "robot_goal": scene.robot_goal,
                "robot_path": out.robot_position,
                "human_start": scene.human_position,
                "human_paths": out.human_positions,
                "human_valid": scene.human_valid,
                "human_kind": scene.behaviour.kind,
                "human_goal": scene.behaviour.goal,
                "turn_point": scene.behaviour.turn_point,
                "min_distance": out.min_distance,
                "end": end,
                "success": bool(last.success),
                "collided": bool(np.any(out.min_distance[:end] < contact)),
                "robot_radius": float(sim_params.robot_radius),
                "human_radius": float(sim_params.human_radius),
            }
        )
    return rows


def social_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Social navigation per condition x predictor (95 % bootstrap CI; README "Metrics")."""
    return pd.DataFrame(
        {
            "condition": summary["condition"],
            "predictor": summary["predictor"],
            "SPL": interval_cells(summary, "spl"),
            "irregularity (rad)": interval_cells(summary, "path_irregularity"),
            "intimate (frac.)": interval_cells(summary, "intimate_space_fraction"),
            "personal (frac.)": interval_cells(summary, "personal_space_fraction"),
            "min TTC (s)": interval_cells(summary, "min_ttc"),
            "frozen (frac.)": interval_cells(summary, "freeze_fraction"),
            "at fault": [f"{v:.1%}" for v in summary["robot_at_fault_rate"]],
            "human delay (s)": interval_cells(summary, "human_delay"),
            "human detour (m)": interval_cells(summary, "human_detour", 3),
        }
    )


# --- the comparisons with a baseline predictor ----------------------------------------------------


class MetricSpec(NamedTuple):
    """How a metric reads: its label, unit and which direction is better (+1 higher)."""

    label: str
    unit: str
    better: int
    flag: bool = False  # a per-trial flag: McNemar, its difference a rate


METRIC_SPECS = {
    "success": MetricSpec("success rate", "", +1, True),
    "collision": MetricSpec("collision rate", "", -1, True),
    "timeout": MetricSpec("timeout rate", "", -1, True),
    "robot_at_fault": MetricSpec("at-fault collision rate", "", -1, True),
    "safety": MetricSpec("Safety", "m", +1),
    "time_to_goal": MetricSpec("Time to goal", "s", -1),
    "spl": MetricSpec("SPL", "", +1),
    "path_length": MetricSpec("path length", "m", -1),
    "path_irregularity": MetricSpec("path irregularity", "rad", -1),
    "intimate_space_fraction": MetricSpec("time in intimate space", "", -1),
    "personal_space_fraction": MetricSpec("time in personal space", "", -1),
    "min_ttc": MetricSpec("minimum time to collision", "s", +1),
    "freeze_fraction": MetricSpec("time frozen", "", -1),
    "human_delay": MetricSpec("people's delay", "s", -1),
    "human_detour": MetricSpec("people's detour", "m", -1),
    "mean_jerk": MetricSpec("jerk", "m/s³", -1),
    "ade": MetricSpec("online ADE", "m", -1),
    "fde": MetricSpec("online FDE", "m", -1),
}
COMPARISON_COLUMNS = [
    "condition",
    "metric",
    "predictor",
    "baseline",
    "test",
    "n",
    "mean_predictor",
    "mean_baseline",
    "difference",
    "difference_low",
    "difference_high",
    "effect",
    "effect_size",
    "statistic",
    "p",
    "p_holm",
    "better",
]


def _paired_column(frame: pd.DataFrame, name: str, metric: str) -> pd.Series:
    part = frame[frame.predictor == name]
    if part["trial"].duplicated().any():
        raise ValueError(
            f"{name}: repeated trial indices in one condition; the comparison with the baseline "
            "pairs trials by index and needs one weight setting per predictor"
        )
    return part.set_index("trial")[metric].astype(float)


def _compare(frame: pd.DataFrame, name: str, baseline: str, metric: str, seed: int) -> dict:
    """One predictor against the baseline on one metric of one condition (paired by trial)."""
    first, second = (_paired_column(frame, n, metric) for n in (name, baseline))
    index = first.index.intersection(second.index)
    a, b = first.reindex(index).to_numpy(float), second.reindex(index).to_numpy(float)
    if metric == "time_to_goal":  # defined where both reached the goal: those pairs
        both = np.isfinite(a) & np.isfinite(b)
        a, b = a[both], b[both]
    difference = stats.paired_difference(a, b, seed=seed)
    row = dict(
        n=difference.n,
        mean_predictor=_finite_mean(a),
        mean_baseline=_finite_mean(b),
        difference=difference.difference,
        difference_low=difference.low,
        difference_high=difference.high,
    )
    if METRIC_SPECS[metric].flag:
        result = stats.mcnemar_exact(a, b)
        row.update(
            test="McNemar exact",
            effect="rate difference",
            effect_size=result.difference,
            statistic=float(result.b - result.c),
            p=result.p,
        )
    else:
        w, p, r = stats.wilcoxon_paired(a, b) if difference.n else (np.nan, np.nan, np.nan)
        row.update(
            test="Wilcoxon signed-rank",
            effect="matched-pairs rank-biserial r",
            effect_size=r,
            statistic=w,
            p=p,
        )
    return row


def baseline_comparisons_frame(
    trials: pd.DataFrame,
    baseline: str = "cv",
    metrics: Sequence[str] | None = None,
    alpha: float = 0.05,
    seed: int = 0,
) -> pd.DataFrame:
    """Every predictor against ``baseline`` per condition and metric, paired by trial (the same
    scenes and noise): one row per condition x metric x predictor.

    ``difference`` = mean over the pairs of predictor - baseline, with its 95 % percentile
    bootstrap interval (``difference_low``, ``difference_high``; pairs resampled); flags
    (success, collision, timeout, robot_at_fault) take the exact McNemar test and the rate
    difference as effect size, every other metric the Wilcoxon signed-rank test and the
    matched-pairs rank-biserial ``r`` (positive: the predictor's values tend to be larger).
    ``time_to_goal`` is compared over the pairs where both reached the goal. ``p_holm``:
    Holm-corrected within each metric (one family per metric, over its conditions and
    predictors). ``better``: the predictor or the baseline, whichever the metric's direction
    favours where ``p_holm < alpha``, else empty. Metrics a trial frame lacks are skipped;
    no rows when the baseline did not run."""
    metrics = [m for m in (metrics or METRIC_SPECS) if m in trials.columns]
    rows = []
    for condition, frame in trials.groupby("condition", sort=False):
        names = [n for n in dict.fromkeys(frame["predictor"]) if n != baseline]
        if baseline not in set(frame["predictor"]):
            continue
        for metric, name in itertools.product(metrics, names):
            key = dict(condition=condition, metric=metric, predictor=name, baseline=baseline)
            rows.append({**key, **_compare(frame, name, baseline, metric, seed)})
    table = pd.DataFrame(rows, columns=COMPARISON_COLUMNS[:-2])
    table["p_holm"] = np.nan
    for _, index in table.groupby("metric", sort=False).groups.items():
        table.loc[index, "p_holm"] = stats.holm(table.loc[index, "p"])
    direction = np.asarray([METRIC_SPECS[m].better for m in table["metric"]], float)
    signed = np.sign(table["difference"].to_numpy(float)) * direction
    significant = table["p_holm"].to_numpy(float) < alpha
    table["better"] = np.where(
        significant & (signed > 0),
        table["predictor"],
        np.where(significant & (signed < 0), table["baseline"], ""),
    )
    return table[COMPARISON_COLUMNS]


def pareto_frame(summary: pd.DataFrame) -> pd.DataFrame:
    """Per condition, whether each predictor's mean Safety / mean Time to goal is on the Pareto
    front (no other predictor with Safety at least as high and Time at least as low, one of them
    strictly); a predictor that never reached the goal is dominated by any that did. Columns
    ``condition, predictor, safety, time_to_goal, pareto``."""
    rows = []
    for condition, part in summary.groupby("condition", sort=False):
        safety = part["safety"].to_numpy(float)
        time = np.where(np.isfinite(part["time_to_goal"]), part["time_to_goal"], np.inf)
        for i, name in enumerate(part["predictor"]):
            dominated = (safety >= safety[i]) & (time <= time[i])
            dominated &= (safety > safety[i]) | (time < time[i])
            rows.append(
                dict(
                    condition=condition,
                    predictor=name,
                    safety=safety[i],
                    time_to_goal=part["time_to_goal"].iloc[i],
                    pareto=not dominated.any(),
                )
            )
    return pd.DataFrame(rows)


# --- LaTeX ----------------------------------------------------------------------------------------

_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "–": "--",
    "²": r"\textsuperscript{2}",
    "³": r"\textsuperscript{3}",
}


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (and ², ³, – spelled for LaTeX)."""
    return "".join(_LATEX_SPECIAL.get(character, character) for character in str(text))


def to_latex(frame: pd.DataFrame, caption: str, label: str, float_format: str = "{:.3f}") -> str:
    """A ``table`` with a booktabs ``tabular`` (``\\toprule``, ``\\midrule``, ``\\bottomrule``)
    of ``frame``: text columns left, the rest right; the rows grouped by condition (in order of
    appearance, a rule between groups)."""
    if "condition" in frame.columns:
        order = {name: i for i, name in enumerate(dict.fromkeys(frame["condition"]))}
        frame = frame.sort_values("condition", key=lambda c: c.map(order), kind="stable")

    def cell(value):
        if isinstance(value, (float, np.floating)):
            return float_format.format(value) if np.isfinite(value) else "--"
        return latex_escape(value)

    numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in frame.columns]
    spec = "".join("r" if n else "l" for n in numeric)
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\small",
        rf"\caption{{{latex_escape(caption)}}}",
        rf"\label{{{label}}}",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(latex_escape(c) for c in frame.columns) + r" \\",
        r"\midrule",
    ]
    previous = None
    for row in frame.itertuples(index=False):
        if "condition" in frame.columns and previous is not None:
            if row[frame.columns.get_loc("condition")] != previous:
                lines.append(r"\midrule")
        if "condition" in frame.columns:
            previous = row[frame.columns.get_loc("condition")]
        lines.append(" & ".join(cell(v) for v in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def latex_tables(summary: pd.DataFrame) -> str:
    """``tables.tex``: the navigation, social-navigation and online-prediction tables as
    booktabs tables (``\\usepackage{booktabs}``), ready to ``\\input`` into a paper."""
    parts = [
        "% crowdjax study tables; needs \\usepackage{booktabs}\n",
        to_latex(
            navigation_table(summary),
            "Navigation per condition and predictor: means with 95 % bootstrap intervals.",
            "tab:navigation",
        ),
        to_latex(
            social_table(summary),
            "Social navigation per condition and predictor: means with 95 % bootstrap intervals.",
            "tab:social",
        ),
        to_latex(
            prediction_table(summary),
            "Online prediction error per condition and predictor (m): means with 95 % bootstrap "
            "intervals.",
            "tab:prediction",
        ),
    ]
    return "\n".join(parts)


def rates_frame(trials: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """Success, collision and timeout rates (and wall collisions where the trials have a map)
    per condition x predictor with Wilson intervals
    (:func:`crowdjax.stats.wilson_interval`, inside ``[0, 1]``). Columns ``condition,
    predictor, outcome, rate, low, high, n_trials``."""
    rows = []
    for (condition, predictor), frame in trials.groupby(["condition", "predictor"], sort=False):
        for outcome in FLAGS + [f for f in WALL_FLAGS if f in frame]:
            flags = frame[outcome].to_numpy(float)
            flags = flags[np.isfinite(flags)]
            low, high = stats.wilson_interval(flags.sum(), flags.size, confidence)
            rows.append(
                dict(
                    condition=condition,
                    predictor=predictor,
                    outcome=outcome,
                    rate=float(flags.mean()) if flags.size else np.nan,
                    low=float(low),
                    high=float(high),
                    n_trials=int(flags.size),
                )
            )
    return pd.DataFrame(rows)
