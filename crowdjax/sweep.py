"""The MPC weight sweep (``crowdjax sweep``): every setting of a weight grid for every predictor
and condition, one batched call per predictor (:mod:`crowdjax.study`), and the balanced choice
among the settings (:func:`rank_settings`)."""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
import pandas as pd

from crowdjax import plots, tables
from crowdjax.predict import Predictor
from crowdjax.predict.sgan.checkpoint import atomic_write
from crowdjax.profiles import Profile, get_profile
from crowdjax.report import weight_fields, weights_label
from crowdjax.sim.scenarios import SIMULATED
from crowdjax.study import (
    DEFAULT_PREDICTORS,
    Batch,
    announce,
    arms,
    check_output_folder,
    chunks_folder,
    evaluate_settings,
    prepare,
    request_batch,
    results_folder,
    scene_file,
)

DEFAULT_GRID = dict(
    goal=(1.0,),
    danger=(4.0, 16.0, 64.0),
    personal_space=(0.0, 0.1, 0.4),
    consistency=(0.0, 1.0, 4.0, 16.0),
)
RELEASED_GRID = dict(
    q_goal=(1.0, 5.0, 25.0),
    q_obs=(0.2, 1.0, 5.0),
    q_wind=(0.0, 5.0, 25.0),
)


def weight_grid(grid: dict, base) -> list:
    """Every combination of the values in ``grid`` (field -> values); the fields ``grid`` does
    not name keep ``base``'s value (a weights pytree of the profile's controller)."""
    unknown = [field for field in grid if field not in weight_fields(base)]
    if unknown:
        raise ValueError(
            f"unknown weight {unknown[0]!r} for {type(base).__name__}; expected some of "
            f"{', '.join(weight_fields(base))}"
        )
    repeated = [field for field, values in grid.items() if len(set(values)) != len(values)]
    if repeated:
        raise ValueError(f"grid values of {repeated[0]!r} repeat: {grid[repeated[0]]}")
    fields = list(grid)
    return [
        base.replace(**dict(zip(fields, map(float, combination))))
        for combination in itertools.product(*(grid[field] for field in fields))
    ]


def grid_edges(grid: dict, chosen) -> list[str]:
    """The swept fields (two or more values) whose chosen value is the grid's smallest or
    largest: where the grid should be extended."""
    edges = []
    for field, values in grid.items():
        value = float(getattr(chosen, field))
        if len(values) > 1 and value in (min(values), max(values)):
            # 0 is the edge of what a weight can be (the term off), not of the grid.
            edges.append(
                f"{field}={value:g}" + (" (term off: weights are >= 0)" if value == 0 else "")
            )
    return edges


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


def rank_settings(frame: pd.DataFrame, num_trials: int) -> pd.DataFrame:
    """The eligible settings, best first: the balanced choice over conditions.

    Pooled over conditions, a setting is eligible when its success rate is within one point of
    the best and its collision rate within two standard errors of the lowest among those
    (``2 sqrt(p (1 - p) / n)``, ``n`` the pooled trials; at least one point), so a rate
    difference the trials cannot resolve does not decide, and a setting that never reaches the
    goal cannot set the collision bar (one that stands still never collides): at least one
    setting is always eligible. Eligible settings are ordered by the rank of Safety (high) plus
    the rank of Time to goal (low)."""
    pooled = frame.groupby("weights", sort=False).agg(
        safety=("safety", "mean"),
        time_to_goal=("time_to_goal", "mean"),
        collision_rate=("collision_rate", "mean"),
        success_rate=("success_rate", "mean"),
    )
    trials = num_trials * frame.condition.nunique()
    pooled = pooled[pooled.success_rate >= pooled.success_rate.max() - 0.01]
    lowest = pooled.collision_rate.min()
    tolerance = max(0.01, 2 * np.sqrt(max(lowest * (1 - lowest), 1 / trials) / trials))
    pooled = pooled[pooled.collision_rate <= lowest + tolerance]
    score = pooled.safety.rank(ascending=False) + pooled.time_to_goal.rank(ascending=True)
    return pooled.assign(score=score).sort_values("score", kind="stable")


def choose_setting(frame: pd.DataFrame, num_trials: int = 1) -> pd.Series:
    """The first of :func:`rank_settings`."""
    return rank_settings(frame, num_trials).iloc[0]


class Choice(NamedTuple):
    """One predictor's sweep and its choice."""

    summary: pd.DataFrame  # per condition and setting of the grid, on the sweep's seed
    confirm: pd.DataFrame | None  # the finalists rerun on the confirmation seed, if any
    weights: Any  # the chosen setting (a weights pytree of the profile's controller)
    first: str  # the label of the best setting on the sweep's seed
    edges: list[str]  # :func:`grid_edges` of the choice


def run_sweep(
    out: Path,
    conditions: Sequence[str] = SIMULATED,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 20,
    grid: dict | None = None,
    seed: int = 1,
    checkpoint: str | None = None,
    smoke: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    profile: Profile | str = "crowdjax",
    confirm_seed: int | None = None,
    finalists_count: int = 3,
    overwrite: bool = False,
    chunk_trials: int = 512,
    data_dir: str | None = None,
    scenes: str | Path | None = None,
    repeats: int = 1,
) -> pd.DataFrame:
    """Every weight setting of ``grid`` for every predictor and condition, one batched call per
    predictor. With ``confirm_seed``, the ``finalists_count`` best settings of ``seed`` run again
    on fresh trials (``confirm_seed``) and the choice is made there (both reported). Writes
    ``sweep.csv``, ``sweep.md``, ``pareto.png`` and ``chosen_weights.json`` (``crowdjax run
    --weights-file`` reads it). The default grid is :data:`DEFAULT_GRID` for the ``crowdjax``
    profile and :data:`RELEASED_GRID` for ``released``."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    grid = grid or (DEFAULT_GRID if profile.name == "crowdjax" else RELEASED_GRID)
    final = Path(out)
    check_output_folder(final, overwrite)
    episodes = None
    if scenes is not None:  # given episodes (a scene file) instead of conditions
        episodes, conditions, num_trials = scene_file(scenes, repeats, profile)
    prepared = prepare(profile, predictors, conditions, num_trials, checkpoint)
    batch, _ = request_batch(
        profile,
        conditions,
        predictors,
        num_trials,
        checkpoint,
        smoke,
        seed,
        data_dir,
        chunks_folder(final),
        progress,
        chunk_trials=chunk_trials,
        episodes=episodes,
        repeats=repeats,
    )
    announce(batch, _sweep_arms(batch, prepared, grid, confirm_seed, finalists_count))
    choices = {
        name: _sweep_predictor(batch, name, predictor, grid, seed, confirm_seed, finalists_count)
        for name, predictor in prepared
    }
    confirms = [choice.confirm for choice in choices.values() if choice.confirm is not None]
    frames = [choice.summary for choice in choices.values()] + confirms
    sweep = pd.concat(frames, ignore_index=True)
    with results_folder(final, overwrite) as partial:
        sweep.to_csv(partial / "sweep.csv", index=False)
        markdown = _sweep_markdown(sweep, choices, profile, seed, confirm_seed, finalists_count)
        (partial / "sweep.md").write_text(markdown)
        plots.pareto_front(sweep, partial / "pareto.png")
        document = _chosen_document(choices, batch, seed, confirm_seed)
        atomic_write(
            partial / "chosen_weights.json", (json.dumps(document, indent=2) + "\n").encode()
        )
    shutil.rmtree(chunks_folder(final), ignore_errors=True)
    return sweep


def _sweep_arms(batch: Batch, prepared, grid: dict, confirm_seed, finalists_count: int):
    """The arms of :func:`run_sweep`: each predictor's grid, then its finalists' confirmation."""
    planned = []
    for name, predictor in prepared:
        settings = len(weight_grid(grid, batch.profile.wiring(name).weights))
        planned += arms(batch, name, predictor, settings)
        if confirm_seed is not None:
            finalists = min(finalists_count, settings)
            planned += arms(batch, name, predictor, finalists, f"{name} (confirm)")
    return planned


def _sweep_predictor(
    batch: Batch,
    name: str,
    predictor: Predictor,
    grid: dict,
    seed: int,
    confirm_seed: int | None,
    finalists_count: int,
) -> Choice:
    """The grid on ``seed``, ranked; with ``confirm_seed``, the finalists again and the choice
    among them; the Pareto settings marked per condition."""
    settings = weight_grid(grid, batch.profile.wiring(name).weights)
    labels = [weights_label(w) for w in settings]
    params = predictor.init(jax.random.key(seed))
    host = evaluate_settings(batch, name, predictor, params, settings, seed)
    summary = _sweep_summary(batch, name, settings, seed, host)
    ranking = rank_settings(summary, batch.num_trials)
    best, confirm = ranking.iloc[0], None
    if confirm_seed is not None:
        finalists = [settings[labels.index(text)] for text in ranking.index[:finalists_count]]
        label = f"{name} (confirm)"
        host = evaluate_settings(batch, name, predictor, params, finalists, confirm_seed, label)
        confirm = _sweep_summary(batch, name, finalists, confirm_seed, host)
        best = choose_setting(confirm, batch.num_trials)
        confirm["chosen"] = confirm["weights"] == best.name
        confirm["pareto"] = False
    chosen = settings[labels.index(best.name)]
    summary["chosen"] = summary["weights"] == best.name
    summary["pareto"] = False
    for condition in batch.conditions:
        rows = summary.condition == condition
        summary.loc[rows, "pareto"] = pareto_mask(
            summary.loc[rows, "safety"].to_numpy(), summary.loc[rows, "time_to_goal"].to_numpy()
        )
    return Choice(summary, confirm, chosen, ranking.index[0], grid_edges(grid, chosen))


def _sweep_summary(batch: Batch, name: str, settings: list, seed: int, host: dict) -> pd.DataFrame:
    """Per condition and setting of one batched call over ``settings`` on ``seed`` (its host
    arrays): mean Safety, Time to goal (failures at the time limit), success and collision
    rates, ADE, and the seed."""
    labels = [weights_label(w) for w in settings]
    trials = tables.trials_frame(host, name, batch.conditions, labels)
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
    timeout = batch.profile.trial_config(name, batch.smoke).world.timeout
    summary["time_to_goal"] = summary["time_to_goal"].fillna(timeout)
    summary["seed"] = seed
    return summary


def _sweep_markdown(
    sweep: pd.DataFrame,
    choices: dict[str, Choice],
    profile: Profile,
    seed: int,
    confirm_seed: int | None,
    finalists_count: int,
) -> str:
    """``sweep.md``: the choices on a grid edge, the confirmations, every row."""
    edge_lines = "\n".join(
        f"- `{name}`: chosen value on the grid's edge for {', '.join(choice.edges)}"
        for name, choice in choices.items()
        if choice.edges
    )
    confirm_lines = "\n".join(
        f"- `{name}`: best on seed {seed} `{choice.first}`; chosen on seed {confirm_seed} among "
        f"the {finalists_count} best: `{weights_label(choice.weights)}`"
        + (" (the same)" if choice.first == weights_label(choice.weights) else "")
        for name, choice in choices.items()
        if choice.confirm is not None
    )
    return (
        f"# MPC weight sweep (profile `{profile.name}`)\n\n"
        + (edge_lines + "\n\n" if edge_lines else "Every chosen value lies inside its grid.\n\n")
        + (confirm_lines + "\n\n" if confirm_lines else "")
        + tables.to_markdown(sweep)
    )


def _chosen_document(
    choices: dict[str, Choice], batch: Batch, seed: int, confirm_seed: int | None
) -> dict:
    """``chosen_weights.json`` (what ``crowdjax run --weights-file`` reads)."""
    note = (
        f"chosen by `crowdjax sweep --profile {batch.profile.name}` ({batch.num_trials} trials "
        f"per condition and setting, seed {seed}, conditions {', '.join(batch.conditions)}, "
        f"predictors {', '.join(choices)})"
    )
    return dict(
        note=note,
        profile=batch.profile.name,
        confirm_seed=confirm_seed,
        edges={name: choice.edges for name, choice in choices.items()},
        chosen={
            name: {
                field: float(getattr(choice.weights, field))
                for field in weight_fields(choice.weights)
            }
            for name, choice in choices.items()
        },
    )
