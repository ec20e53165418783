"""The simulated study (``crowdjax run``) and the MPC weight sweep (``crowdjax sweep``).

Host-side orchestration on top of :mod:`crowdjax.evaluate`: one batched call per predictor,
then tables (:mod:`crowdjax.tables`), statistics (:mod:`crowdjax.stats`), figures
(:mod:`crowdjax.plots`) and a report. Predictors are run one after another (never switched
inside ``vmap``); every predictor sees the same trial keys, so the comparison is paired.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.config import MpcWeights
from crowdjax.evaluate import (
    StudyParams,
    condition_ids,
    evaluate,
    stack_weights,
    trial_key,
    trial_record,
)
from crowdjax.mpc import candidate_rollouts
from crowdjax.predict import Predictor, get_predictor
from crowdjax.rollout import TrialConfig
from crowdjax.sim.scenarios import CONDITIONS
from crowdjax.sim.world import WorldConfig

WEIGHTS_FILE = Path(__file__).with_name("weights.json")
DEFAULT_PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")
WEIGHT_FIELDS = ("goal", "danger", "personal_space", "consistency")


def default_checkpoint() -> str:
    """The committed ETH model (as in the paper): ``checkpoints/sgan_eth`` under the working
    directory, else next to the installed package (an editable install from a clone)."""
    for root in (Path.cwd(), Path(__file__).resolve().parents[1]):
        if (root / "checkpoints" / "sgan_eth").is_dir():
            return str(root / "checkpoints" / "sgan_eth")
    return "checkpoints/sgan_eth"


def build_predictor(name: str, checkpoint: str | None) -> Predictor:
    """A predictor by name; ``sgan-*`` loads ``checkpoint`` (a checkpoint directory; default
    :func:`default_checkpoint`)."""
    if name.startswith("sgan"):
        checkpoint = checkpoint or default_checkpoint()
        if not Path(checkpoint).is_dir():
            raise FileNotFoundError(
                f"S-GAN checkpoint not found: {checkpoint} (pass --checkpoint DIR)"
            )
        return get_predictor(name, checkpoint=checkpoint)
    return get_predictor(name)


def prepare(
    predictors: Sequence[str], conditions: Sequence[str], num_trials: int, checkpoint: str | None
) -> list[tuple[str, Predictor]]:
    """Check the whole request and build every predictor before any trial runs, so that a bad
    name, a missing checkpoint or an empty batch fails at once, not after hours of work."""
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    if not predictors:
        raise ValueError("no predictor given")
    condition_ids(conditions)
    return [(name, build_predictor(name, checkpoint)) for name in predictors]


def load_chosen_weights(path: Path = WEIGHTS_FILE) -> dict[str, MpcWeights]:
    """The weight setting chosen per predictor by the committed sweep (``weights.json``)."""
    if not Path(path).exists():
        return {}
    chosen = json.loads(Path(path).read_text())["chosen"]
    return {name: MpcWeights(**values) for name, values in chosen.items()}


def weights_label(weights: MpcWeights) -> str:
    return " ".join(f"{field[0]}={float(getattr(weights, field)):g}" for field in WEIGHT_FIELDS)


def trial_config(smoke: bool, timeout_seconds: float | None = None) -> TrialConfig:
    """The paper profile; ``smoke`` shortens trials to 8.8 s (just enough to reach the goal)
    for CI-sized runs."""
    seconds = 8.8 if smoke else (timeout_seconds or 30.0)
    return TrialConfig(world=WorldConfig(num_steps=round(seconds / 0.1 / 4) * 4))


def _snapshot(
    predictor: Predictor,
    params,
    config: TrialConfig,
    study: StudyParams,
    weights: MpcWeights,
    seed: int,
    condition: str,
    tick: int,
) -> dict:
    """The state of trial 0 of ``condition`` at prediction tick ``tick`` (for Fig. 6)."""
    scene, record = jax.jit(trial_record, static_argnums=(0, 1))(
        predictor,
        config,
        params,
        trial_key(seed, 0),
        jnp.asarray(CONDITIONS.index(condition)),
        weights,
        study,
    )
    record, scene = jax.device_get((record, scene))
    tick = min(tick, config.num_ticks - 1)
    first = max(0, tick - config.history_length + 1)
    history = record.ticks.positions[first : tick + 1]
    history = np.concatenate(
        [np.repeat(history[:1], config.history_length - len(history), 0), history]
    )
    step = tick * config.steps_per_prediction
    robot = history[-1, 0]
    rollouts = np.asarray(candidate_rollouts(robot, scene.robot_goal, config.mpc).rollouts)
    return dict(
        history=history,
        samples=record.ticks.samples[tick],
        rollouts=rollouts,
        choice=int(record.control.choice[step]),
        valid=np.concatenate([[True], scene.human_valid]),
        time=step * config.world.dt,
    )


def _evaluate_with_progress(
    name: str,
    predictor: Predictor,
    params,
    num_trials: int,
    conditions: Sequence[str],
    weights: MpcWeights,
    config: TrialConfig,
    seed: int,
    progress: Callable[[str, int, int], None] | None,
) -> dict:
    """One predictor's batched trials as host arrays, reporting ``progress(name, done, total)``."""
    done = [0]

    def on_chunk(count):
        done[0] += count
        if progress is not None:
            progress(name, done[0], num_trials)

    on_chunk(0)
    metrics = evaluate(
        predictor,
        params,
        num_trials,
        conditions,
        weights,
        config,
        StudyParams(),
        seed,
        progress=on_chunk,
    )
    return tables.study_host_arrays(metrics)


def run_study(
    out: Path,
    conditions: Sequence[str] = CONDITIONS,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 100,
    seed: int = 0,
    checkpoint: str | None = None,
    smoke: bool = False,
    weights_override: dict[str, MpcWeights] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, pd.DataFrame]:
    """Run every predictor on ``num_trials`` trials of every condition; write the outputs.

    Files in ``out``: ``trials.csv``, ``summary.csv``, ``tests.csv``, ``correlations.csv``,
    ``table_prediction.md``, ``table_navigation.md``, ``online_multistep.csv`` and the figures
    ``online_multistep.png``, ``safety_vs_time.png``, ``error_vs_distance.png``,
    ``error_vs_navigation.png``, ``scene_snapshot.png``, and ``report.md``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = trial_config(smoke)
    study = StudyParams()
    chosen = {**load_chosen_weights(), **(weights_override or {})}
    trial_frames, multistep_frames, distance_frames, snapshots, used = [], [], [], {}, {}
    for name, predictor in prepare(predictors, conditions, num_trials, checkpoint):
        params = predictor.init(jax.random.key(seed))
        weights = chosen.get(name, MpcWeights())
        used[name] = weights
        host = _evaluate_with_progress(
            name,
            predictor,
            params,
            num_trials,
            conditions,
            stack_weights([weights]),
            config,
            seed,
            progress,
        )
        trial_frames.append(tables.trials_frame(host, name, conditions, [weights_label(weights)]))
        multistep_frames.append(tables.online_multistep_frame(host, name, conditions))
        distance_frames.append(tables.distance_error_frame(host, name, conditions))
        snapshots[name] = _snapshot(
            predictor,
            params,
            config,
            study,
            weights,
            seed,
            conditions[0],
            tick=6 if not smoke else 4,
        )
        if not host["finite"].all():
            raise FloatingPointError(
                f"{name}: non-finite state in {int((~host['finite']).sum())} trials"
            )
    trials = pd.concat(trial_frames, ignore_index=True)
    summary = tables.summary_frame(trials, seed=seed)
    test_metrics = ["safety", "time_to_goal", "path_length", "ade", "fde"]
    tests = tables.pairwise_tests_frame(trials, test_metrics, config.world.timeout)
    correlations = tables.correlation_frame(trials)
    multistep = pd.concat(multistep_frames, ignore_index=True)
    distance = pd.concat(distance_frames, ignore_index=True)

    trials.to_csv(out / "trials.csv", index=False)
    summary.to_csv(out / "summary.csv", index=False)
    tests.to_csv(out / "tests.csv", index=False)
    correlations.to_csv(out / "correlations.csv", index=False)
    multistep.to_csv(out / "online_multistep.csv", index=False)
    prediction_md = tables.to_markdown(tables.prediction_table(summary))
    navigation_md = tables.to_markdown(tables.navigation_table(summary))
    (out / "table_prediction.md").write_text(
        "# Online prediction error (Table I)\n\n" + prediction_md
    )
    (out / "table_navigation.md").write_text("# Navigation\n\n" + navigation_md)
    plots.online_multistep(multistep, out / "online_multistep.png")
    plots.safety_vs_time(trials, out / "safety_vs_time.png", config.world.timeout)
    plots.error_vs_distance(distance, out / "error_vs_distance.png")
    plots.error_vs_navigation(trials, out / "error_vs_navigation.png")
    plots.scene_snapshot(snapshots, out / "scene_snapshot.png")
    report = write_report(
        out,
        summary,
        tests,
        correlations,
        used,
        num_trials,
        seed,
        config,
        prediction_md,
        navigation_md,
    )
    return dict(
        trials=trials, summary=summary, tests=tests, correlations=correlations, report=report
    )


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
    """A short reading of H1-H3 from the numbers (no judgement beyond the tests)."""
    lines = []

    def significant(frame):
        return frame[frame["mannwhitney_p_holm"] < alpha]

    if {"cv", "sgan-20"} <= set(summary.predictor):
        for condition, part in summary.groupby("condition", sort=False):
            ade = part.set_index("predictor")["ade"]
            row = tests[
                (tests.condition == condition)
                & (tests.metric == "ade")
                & (tests["first"].isin(["cv", "sgan-20"]))
                & (tests["second"].isin(["cv", "sgan-20"]))
            ]
            p = float(row["mannwhitney_p_holm"].iloc[0]) if len(row) else np.nan
            better = "lower" if ade["sgan-20"] < ade["cv"] else "higher"
            lines.append(
                f"- H1, {condition}: S-GAN-20's online ADE ({ade['sgan-20']:.3f} m) is "
                f"{better} than CV's ({ade['cv']:.3f} m); Holm-corrected U-test "
                f"p = {p:.3g}."
            )
    else:
        lines.append("- H1: needs both `cv` and `sgan-20`.")
    navigation = tests[tests.metric.isin(["safety", "time_to_goal"])]
    hits = significant(navigation)
    lines.append(
        f"- H2: {len(hits)} of {len(navigation)} pairwise Safety / Time-to-goal comparisons are "
        f"significant after Holm correction (alpha {alpha}). Best mean per condition: "
        + "; ".join(_best_per_condition(summary))
        + "."
    )
    pooled = correlations[correlations.predictor == "all"]
    lines.append(
        "- H3 (Spearman, per-trial ADE vs navigation, pooled over predictors): "
        + "; ".join(
            f"{r.condition} {r.target} rho = {r.spearman_rho:.2f} (p = {r.p:.2g}, n = {r.n})"
            for _, r in pooled.iterrows()
        )
        + "."
    )
    return lines


def write_report(
    out: Path,
    summary,
    tests,
    correlations,
    weights: dict,
    num_trials: int,
    seed: int,
    config: TrialConfig,
    prediction_md: str,
    navigation_md: str,
) -> str:
    """``report.md``: tables, figures and the reading of H1-H3."""
    weight_lines = "\n".join(f"- `{name}`: {weights_label(w)}" for name, w in weights.items())
    significant = tests[tests["mannwhitney_p_holm"] < 0.05]
    shown = significant[
        [
            "condition",
            "metric",
            "first",
            "second",
            "mean_first",
            "mean_second",
            "mannwhitney_p_holm",
            "wilcoxon_p_holm",
            "rank_biserial",
        ]
    ]
    text = f"""# crowdjax study report

{num_trials} trials per condition and predictor, seed {seed}, time limit
{config.world.timeout:.0f} s, the same trial keys (scenes and noise) for every predictor.
MPC weights (a_g, a_d, a_p, a_c) per predictor:

{weight_lines}

## Reading of the hypotheses

{chr(10).join(_hypotheses(summary, tests, correlations))}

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

{tables.to_markdown(shown) if len(shown) else "None."}

All tests: `tests.csv`. A trial that did not reach the goal enters the Time-to-goal tests with
the time limit (the worst value); Safety enters for every trial.

## Prediction error and navigation (H3)

![error vs navigation](error_vs_navigation.png)
![error vs distance](error_vs_distance.png)

{tables.to_markdown(correlations)}

## One scene, every predictor

![scene snapshot](scene_snapshot.png)
"""
    (Path(out) / "report.md").write_text(text)
    return text


# --- the weight sweep ----------------------------------------------------------------------------

DEFAULT_GRID = dict(
    goal=(1.0,),
    danger=(4.0, 16.0, 64.0),
    personal_space=(0.0, 0.1, 0.4),
    consistency=(0.0, 1.0, 4.0, 16.0),
)


def weight_grid(grid: dict) -> list[MpcWeights]:
    """Every combination of the values in ``grid`` (field -> values)."""
    values = [grid[field] for field in WEIGHT_FIELDS]
    return [MpcWeights(*combination) for combination in itertools.product(*values)]


def pareto_mask(safety: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Settings not dominated by another (higher-or-equal Safety and lower-or-equal time, one
    strictly)."""
    mask = np.ones(len(safety), bool)
    for i in range(len(safety)):
        dominated = (
            (safety >= safety[i]) & (time <= time[i]) & ((safety > safety[i]) | (time < time[i]))
        )
        mask[i] = not dominated.any()
    return mask


def choose_setting(frame: pd.DataFrame) -> pd.Series:
    """The balanced choice over conditions: the setting with the lowest collision rate (ties
    within 1 point), then the best mean rank of Safety (high) plus Time to goal (low)."""
    pooled = frame.groupby("weights", sort=False).agg(
        safety=("safety", "mean"),
        time_to_goal=("time_to_goal", "mean"),
        collision_rate=("collision_rate", "mean"),
        success_rate=("success_rate", "mean"),
    )
    pooled = pooled[pooled.success_rate >= pooled.success_rate.max() - 0.01]
    pooled = pooled[pooled.collision_rate <= pooled.collision_rate.min() + 0.01]
    score = pooled.safety.rank(ascending=False) + pooled.time_to_goal.rank(ascending=True)
    return pooled.loc[score.idxmin()]


def run_sweep(
    out: Path,
    conditions: Sequence[str] = CONDITIONS,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 20,
    grid: dict = DEFAULT_GRID,
    seed: int = 1,
    checkpoint: str | None = None,
    smoke: bool = False,
    save_weights: Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> pd.DataFrame:
    """Every weight setting of ``grid`` for every predictor and condition, one batched call per
    predictor; writes ``sweep.csv``, ``sweep.md``, ``pareto.png`` and ``chosen_weights.json``
    (and ``save_weights`` if given, the file ``run`` reads its defaults from)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = trial_config(smoke)
    settings = weight_grid(grid)
    labels = [weights_label(w) for w in settings]
    frames, chosen = [], {}
    for name, predictor in prepare(predictors, conditions, num_trials, checkpoint):
        params = predictor.init(jax.random.key(seed))
        host = _evaluate_with_progress(
            name,
            predictor,
            params,
            num_trials,
            conditions,
            stack_weights(settings),
            config,
            seed,
            progress,
        )
        trials = tables.trials_frame(host, name, conditions, labels)
        summary = (
            trials.groupby(["condition", "predictor", "weights"], sort=False)
            .agg(
                safety=("safety", "mean"),
                time_to_goal=("time_to_goal", "mean"),
                success_rate=("success", "mean"),
                collision_rate=("collision", "mean"),
                ade=("ade", "mean"),
            )
            .reset_index()
        )
        summary["time_to_goal"] = summary["time_to_goal"].fillna(config.world.timeout)
        best = choose_setting(summary)
        chosen[name] = settings[labels.index(best.name)]
        summary["chosen"] = summary["weights"] == best.name
        summary["pareto"] = False
        for condition in conditions:
            rows = summary.condition == condition
            summary.loc[rows, "pareto"] = pareto_mask(
                summary.loc[rows, "safety"].to_numpy(), summary.loc[rows, "time_to_goal"].to_numpy()
            )
        frames.append(summary)
    sweep = pd.concat(frames, ignore_index=True)
    sweep.to_csv(out / "sweep.csv", index=False)
    (out / "sweep.md").write_text("# MPC weight sweep\n\n" + tables.to_markdown(sweep))
    plots.pareto_front(sweep, out / "pareto.png")
    document = dict(
        note=(
            f"chosen by `crowdjax sweep` ({num_trials} trials per condition and setting, "
            f"seed {seed}, conditions {', '.join(conditions)})"
        ),
        chosen={
            name: {field: float(getattr(w, field)) for field in WEIGHT_FIELDS}
            for name, w in chosen.items()
        },
    )
    for path in [out / "chosen_weights.json"] + ([Path(save_weights)] if save_weights else []):
        merged = document
        if path != out / "chosen_weights.json" and Path(path).exists():
            previous = json.loads(Path(path).read_text())
            merged = dict(
                note=document["note"], chosen={**previous.get("chosen", {}), **document["chosen"]}
            )
        temporary = Path(path).with_suffix(".tmp")
        temporary.write_text(json.dumps(merged, indent=2) + "\n")
        temporary.replace(path)
    return sweep
