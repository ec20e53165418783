"""Tables: the only place device arrays become pandas frames (one ``jax.device_get`` each)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from crowdjax.stats import mean_confidence_interval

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
    """Per future step: mean over trajectories of the min-over-samples error, with its CI."""
    rows = []
    for result in results:
        steps = np.asarray(jax.device_get(result.errors.steps_min))  # (n, T)
        mean, low, high = mean_confidence_interval(steps, confidence, axis=0)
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


# --- the closed-loop study -------------------------------------------------------------------------

TRIAL_COLUMNS = [
    "success",
    "collision",
    "timeout",
    "safety",
    "time_to_goal",
    "path_length",
    "mean_speed",
    "mean_acceleration",
    "mean_jerk",
    "ade",
    "fde",
    "ade_mean",
    "fde_mean",
    "ego_ade",
    "ego_fde",
    "finite",
]
NAVIGATION_METRICS = ["safety", "time_to_goal", "path_length", "mean_speed", "mean_jerk"]
PREDICTION_METRICS = ["ade", "fde", "ade_mean", "fde_mean", "ego_ade", "ego_fde"]


def study_host_arrays(metrics) -> dict:
    """The one ``device_get`` of a study's :class:`~crowdjax.metrics.TrialMetrics`."""
    return {name: np.asarray(value) for name, value in jax.device_get(metrics)._asdict().items()}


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
        frame[column] = host[column].ravel()
    return frame


def online_multistep_frame(
    host: dict, predictor: str, conditions: Sequence[str], confidence: float = 0.95
) -> pd.DataFrame:
    """Per condition and future step: mean over trials of the trial's mean min-over-samples
    error at that step (trials without that step excluded), with a t-interval."""
    rows = []
    per_trial = host["steps_min"] / np.where(host["steps_count"] > 0, host["steps_count"], np.nan)
    for c, condition in enumerate(conditions):
        values = per_trial[c].reshape(-1, per_trial.shape[-1])
        for step in range(values.shape[1]):
            column = values[:, step]
            column = column[np.isfinite(column)]
            if column.size == 0:
                continue
            mean, low, high = mean_confidence_interval(column, confidence)
            rows.append(
                dict(
                    condition=condition,
                    predictor=predictor,
                    step=step + 1,
                    mean=mean,
                    low=low,
                    high=high,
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
    over successful trials only; every other metric over all trials.
    """
    from crowdjax.stats import bootstrap_confidence_interval

    rows = []
    keys = ["condition", "predictor", "weights"]
    for group, frame in trials.groupby(keys, sort=False):
        row = dict(zip(keys, group), n_trials=len(frame))
        for flag in ("success", "collision", "timeout"):
            row[f"{flag}_rate"] = frame[flag].mean()
        for metric in NAVIGATION_METRICS + PREDICTION_METRICS:
            mean, low, high = bootstrap_confidence_interval(frame[metric].to_numpy(), seed=seed)
            row[metric], row[f"{metric}_low"], row[f"{metric}_high"] = mean, low, high
        rows.append(row)
    return pd.DataFrame(rows)


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else np.nan


def pairwise_tests_frame(
    trials: pd.DataFrame, metrics: Sequence[str], time_limit: float
) -> pd.DataFrame:
    """Pairwise predictor tests per condition and metric, Holm-corrected over the file.

    Mann-Whitney U (unpaired, the paper's test) and Wilcoxon signed-rank (paired by trial).
    Failed trials: ``time_to_goal`` of a trial that did not reach its goal enters as the time
    limit (the worst value; a right-censored time that rank tests order correctly); Safety and
    every other metric enter for every trial, successful or not; NaN values (e.g. an FDE with no
    full-horizon prediction) drop the trial (the pair for Wilcoxon).
    """
    from crowdjax import stats

    rows = []
    for condition, frame in trials.groupby("condition", sort=False):
        names = list(dict.fromkeys(frame["predictor"]))
        for metric in metrics:
            values = {}
            for name in names:
                column = frame[frame.predictor == name].sort_values("trial")[metric]
                column = column.to_numpy(float)
                if metric == "time_to_goal":
                    column = np.where(np.isfinite(column), column, time_limit)
                values[name] = column
            for i, first in enumerate(names):
                for second in names[i + 1 :]:
                    u, p_u, r_u = stats.mann_whitney(values[first], values[second])
                    w, p_w, r_w = stats.wilcoxon_paired(values[first], values[second])
                    rows.append(
                        dict(
                            condition=condition,
                            metric=metric,
                            first=first,
                            second=second,
                            mean_first=_finite_mean(values[first]),
                            mean_second=_finite_mean(values[second]),
                            mannwhitney_u=u,
                            mannwhitney_p=p_u,
                            rank_biserial=r_u,
                            wilcoxon_w=w,
                            wilcoxon_p=p_w,
                            paired_rank_biserial=r_w,
                        )
                    )
    columns = [
        "condition",
        "metric",
        "first",
        "second",
        "mean_first",
        "mean_second",
        "mannwhitney_u",
        "mannwhitney_p",
        "rank_biserial",
        "wilcoxon_w",
        "wilcoxon_p",
        "paired_rank_biserial",
    ]
    table = pd.DataFrame(rows, columns=columns)
    table["mannwhitney_p_holm"] = stats.holm(table["mannwhitney_p"])
    table["wilcoxon_p_holm"] = stats.holm(table["wilcoxon_p"])
    return table


def correlation_frame(trials: pd.DataFrame) -> pd.DataFrame:
    """Spearman correlation of per-trial ADE with Safety and with Time to goal (H3), per
    condition and predictor and pooled over predictors (``all``); time over successes only."""
    from crowdjax import stats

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
    """``mean [low, high]`` strings of a summary column."""
    return [
        f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
        for m, lo, hi in zip(summary[metric], summary[f"{metric}_low"], summary[f"{metric}_high"])
    ]


def prediction_table(summary: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table I: online ADE/FDE per condition x predictor (95 % bootstrap CI)."""
    return pd.DataFrame(
        {
            "condition": summary["condition"],
            "predictor": summary["predictor"],
            "ADE min (m)": interval_cells(summary, "ade"),
            "FDE min (m)": interval_cells(summary, "fde"),
            "ADE mean (m)": interval_cells(summary, "ade_mean"),
            "FDE mean (m)": interval_cells(summary, "fde_mean"),
            "ego ADE (m)": interval_cells(summary, "ego_ade"),
        }
    )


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
    contact = float(sim_params.robot_radius) + float(sim_params.orca.radius)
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
                "human_radius": float(sim_params.orca.radius),
            }
        )
    return rows
