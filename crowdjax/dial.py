"""The error dial (``crowdjax dial``): how good must prediction be for the robot to navigate well?

Where the humans do not react to the robot (``aggressive``, ``distracted``, ``replay-<scene>``)
their future is known (:func:`crowdjax.sim.future.known_future`), and ``oracle-blend``
(:mod:`crowdjax.predict.oracle`) predicts ``a x + (1 - a) c``: the truth ``x`` blended with the
constant-velocity future ``c``, from CV (``a = 0``) to a perfect oracle (``a = 1``). Every level
of the dial runs in ONE batched call per set of conditions: the levels are the predictor's
parameters on the weight-setting axis (``Predictor.per_setting_params``), each with the MPC
weights and controller of the profile's ``cv`` wiring. The named predictors (default CV, CVN,
S-GAN-20, each with its own committed weights and controller) run on the same trials (the same
seed: paired). The outputs put Safety, success and Time to goal against the online prediction
error (ADE at the MPC's horizon): the dial as a curve, the predictors as points on it or off it.

Host side, one function of a :class:`~crowdjax.request.Request` (:func:`run_dial`): its
prepared batch and replay data (:func:`crowdjax.request.prepare`), the batched calls with
resumable chunks of :mod:`crowdjax.study`, a results folder that appears complete or not at all.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np
import pandas as pd

from crowdjax import plots, stats, tables
from crowdjax.io import check_output_folder, results_folder
from crowdjax.predict import get_predictor
from crowdjax.profiles import Profile
from crowdjax.report import weights_label
from crowdjax.request import Batch, Request, prepare, scene_file
from crowdjax.sim.scenarios import is_replay
from crowdjax.study import announce, arms, evaluate_settings

DIAL = "oracle-blend"
DEFAULT_PREDICTORS = ("cv", "cvn", "sgan-20")
NON_REACTIVE = ("aggressive", "distracted")  # simulated conditions whose humans ignore the robot
DIAL_METRICS = ("ade_mpc", "ade", "safety", "success", "time_to_goal")
DIAL_COLUMNS = [
    "condition",
    "predictor",
    "level",
    "weights",
    "n_trials",
    *[f"{m}{s}" for m in DIAL_METRICS for s in ("", "_low", "_high")],
]


def check_conditions(conditions: Sequence[str]) -> None:
    """Refuse conditions whose humans react to the robot: their future is not known."""
    if not conditions:
        raise ValueError("no condition given")
    reactive = [c for c in conditions if c not in NON_REACTIVE and not is_replay(c)]
    if reactive:
        raise ValueError(
            f"the dial needs humans whose future does not depend on the robot; the humans of "
            f"{', '.join(reactive)} react to it (ORCA, or a crowd model that sees the robot); "
            f"use {', '.join(NON_REACTIVE)} or replay-<scene>"
        )


def check_levels(levels: Sequence[float]) -> tuple[float, ...]:
    if not levels:
        raise ValueError("no dial level given")
    bad = [v for v in levels if not (math.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        raise ValueError(f"dial levels are blends a in [0, 1] (1: the oracle), got {bad[0]!r}")
    if len(set(map(float, levels))) != len(levels):
        raise ValueError(f"a dial level is given twice: {', '.join(map(str, levels))}")
    return tuple(float(v) for v in levels)


def dial_profile(profile: Profile) -> Profile:
    """``profile`` with ``oracle-blend`` wired as its ``cv`` (options, controller, weights)."""
    cv = profile.wiring("cv")
    return dataclasses.replace(profile, predictors=(*profile.predictors, (DIAL, cv)))


def level_label(level: float) -> str:
    return f"a={level:g}"


def check_episodes(episodes) -> None:
    """The dial's scene file: people whose future is known without the robot."""
    if episodes.reactive:
        raise ValueError(
            f"{episodes.source}: the dial needs people whose future is known without the "
            "robot: give every human the behaviour 'straight' (ORCA humans react)"
        )


def run_dial(request: Request, levels: Sequence[float]) -> pd.DataFrame:
    """Run the dial (every level in one batched call) and ``request.predictors`` on the same
    ``num_trials`` trials of every condition; write ``request.out``; return the dial frame.

    Files in ``out`` (appearing together when the run ends, :func:`crowdjax.io.results_folder`):
    ``dial.csv`` (:func:`dial_frame`), ``dial.md`` (the same, readable, with the run's setup),
    ``trials.csv`` (one row per trial, as ``crowdjax run``'s) and ``dial.png``
    (:func:`crowdjax.plots.dial_curves`). Replay conditions read ETH/UCY windows from
    ``data_dir`` (:mod:`crowdjax.request`); S-GAN runs them with its leave-one-out models unless
    ``checkpoint`` names one."""
    levels = check_levels(levels)
    request = request.replace(profile=dial_profile(request.profile))
    check_request(request)
    check_output_folder(request.out, request.overwrite)
    batch = prepare(request)
    planned = arms(batch, DIAL, _dial_predictor(batch), len(levels), label="dial")
    announce(batch, planned + [arm for n, p in batch.predictors for arm in arms(batch, n, p, 1)])
    hosts, labels = _dial_hosts(batch, levels, request.seed)
    trials = pd.concat(
        [tables.trials_frame(h, n, batch.conditions, labels[n]) for n, h in hosts.items()],
        ignore_index=True,
    )
    trials.insert(3, "level", trials.weights.map(dict(zip(labels[DIAL], levels))))
    trials.loc[trials.predictor != DIAL, "level"] = np.nan
    frame = dial_frame(trials, request.seed)
    with results_folder(request.out, request.overwrite) as partial:
        frame.to_csv(partial / "dial.csv", index=False)
        trials.to_csv(partial / "trials.csv", index=False)
        markdown = _markdown(frame, batch, levels, request.seed)
        (partial / "dial.md").write_text(markdown)
        plots.dial_curves(frame, partial / "dial.png")
    shutil.rmtree(batch.chunks, ignore_errors=True)
    return frame


def check_request(request: Request) -> None:
    """The dial's conditions, or its scene file's people, have a future known without the
    robot (:func:`check_conditions`, :func:`check_episodes`)."""
    if request.scenes is not None:  # given episodes: their people must ignore the robot
        check_episodes(scene_file(request.scenes, request.repeats, request.profile)[0])
    else:
        check_conditions(request.conditions)


def _dial_hosts(batch: Batch, levels: tuple[float, ...], seed: int) -> tuple[dict, dict]:
    """Host arrays of the dial's levels and of every predictor (its committed weights), and
    the setting labels of each; a non-finite state in any trial is an error."""
    hosts = {DIAL: _run_dial(batch, levels, seed)}
    labels = {DIAL: [level_label(level) for level in levels]}
    for name, predictor in batch.predictors:
        weights = batch.profile.wiring(name).weights
        params = batch.params(predictor, seed)
        hosts[name] = evaluate_settings(batch, name, predictor, params, [weights], seed)
        labels[name] = [weights_label(weights)]
    for name, host in hosts.items():
        if not host["finite"].all():
            raise FloatingPointError(
                f"{name}: non-finite state in {int((~host['finite']).sum())} trials"
            )
    return hosts, labels


def _dial_predictor(batch: Batch):
    """``oracle-blend`` with the profile's options, its level a per-setting parameter."""
    options = dict(batch.profile.wiring(DIAL).options)
    return get_predictor(DIAL, **options)._replace(per_setting_params=True)


def _run_dial(batch: Batch, levels: tuple[float, ...], seed: int) -> dict:
    """``oracle-blend`` at every level in one batched call: levels on the weight axis, each
    with the ``cv`` wiring's weights. Host arrays ``(C, L, B)``."""
    wiring = batch.profile.wiring(DIAL)
    predictor = _dial_predictor(batch)
    params = {"level": jnp.asarray(levels, jnp.float32)}
    settings = [wiring.weights] * len(levels)
    return evaluate_settings(batch, DIAL, predictor, params, settings, seed, label="dial")


def dial_frame(trials: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per condition, predictor and level: means with bootstrap 95 % intervals
    (:func:`crowdjax.stats.bootstrap_confidence_interval`, seeded) of the online ADE at the
    MPC's horizon (``ade_mpc``) and at the full horizon (``ade``, min over samples), Safety,
    the success rate and the Time to goal (successful trials only). Columns
    :data:`DIAL_COLUMNS`."""
    rows = []
    keys = ["condition", "predictor", "weights"]
    for group, frame in trials.groupby(keys, sort=False):
        row = dict(zip(keys, group), level=frame["level"].iloc[0], n_trials=len(frame))
        for metric in DIAL_METRICS:
            values = frame[metric].to_numpy(float)
            mean, low, high = stats.bootstrap_confidence_interval(values, seed=seed)
            row[metric], row[f"{metric}_low"], row[f"{metric}_high"] = mean, low, high
        rows.append(row)
    return pd.DataFrame(rows, columns=DIAL_COLUMNS)


def _markdown(frame, batch: Batch, levels, seed: int) -> str:
    profile, num_trials, notes = batch.profile, batch.num_trials, batch.notes
    shown = frame.drop(columns="weights").copy()
    for metric in DIAL_METRICS:
        shown[metric] = tables.interval_cells(frame, metric, 3 if "ade" in metric else 2)
        shown = shown.drop(columns=[f"{metric}_low", f"{metric}_high"])
    shown["level"] = shown["level"].map(lambda v: "" if np.isnan(v) else f"{v:g}")
    lines = [
        "# The error dial: navigation against online prediction error",
        "",
        f"Profile `{profile.name}`, {num_trials} trials per condition and setting, seed {seed}; "
        f"`{DIAL}` at a = {', '.join(f'{v:g}' for v in levels)} (a x + (1 - a) CV where the "
        "future is known; 1: the oracle) in one batched call with the MPC weights and "
        f"controller of the profile's `cv` ({weights_label(profile.wiring('cv').weights)}); "
        "the other predictors with their own committed weights, on the same trials. Means "
        "with bootstrap 95 % intervals; `success` is the success rate, `time_to_goal` over "
        "successful trials, `ade_mpc` the online ADE at the MPC's horizon (m).",
        *[f"\n{note}" for note in notes],
        "",
        tables.to_markdown(shown),
    ]
    return "\n".join(lines)
