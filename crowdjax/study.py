"""The simulated study (``crowdjax run``): every predictor on the same trials of every
condition, one batched call per predictor (:func:`crowdjax.evaluate.evaluate`), then tables
(:mod:`crowdjax.tables`, :mod:`crowdjax.stats`) and the files of :mod:`crowdjax.report`.

Host side. Predictors run one after another (never switched inside ``vmap``); every predictor
sees the same trial keys, so the comparison is paired. What a sweep (:mod:`crowdjax.sweep`) and
the dial (:mod:`crowdjax.dial`) share with a study: a prepared request
(:func:`crowdjax.request.prepare`), batched calls with kept chunks (:func:`evaluate_settings`)
and their plan (:func:`arms`, :func:`announce`), and a results folder that appears complete or
not at all (:func:`crowdjax.io.results_folder`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from crowdjax import tables
from crowdjax.evaluate import chunk_size, condition_ids, evaluate, stack_weights
from crowdjax.io import ChunkFolder, check_output_folder, results_folder
from crowdjax.predict import Predictor
from crowdjax.profiles import describe
from crowdjax.report import StudyResults, StudySetup, weights_label, write_study
from crowdjax.request import (
    Batch,
    Request,
    build_predictor,
    chosen_weights,
    load_weights_file,
    prepare,
)
from crowdjax.show import scene_figure, trial_data
from crowdjax.trajectories import write_trajectories


def evaluate_settings(
    batch: Batch,
    name: str,
    predictor: Predictor,
    params,
    settings: list,
    seed: int,
    label: str | None = None,
) -> dict:
    """Predictor ``name``'s trials for every weight setting of ``settings`` as host arrays,
    axes ``(C, W, B)``, reporting ``batch.progress(label or name, done, total)``.

    S-GAN conditions with their own checkpoint (``batch.checkpoints``, leave-one-out replays)
    run in a call of their own with that checkpoint's parameters (the same compiled program
    for models of one shape); the results come back in ``batch.conditions``' order."""
    parts = {}
    for checkpoint, conditions in _condition_groups(batch, predictor).items():
        group_predictor, group_params = predictor, params
        if checkpoint is not None:
            group_predictor = build_predictor(name, batch.profile, checkpoint)
            group_params = batch.params(group_predictor, seed, checkpoint)
        group_label = _group_label(label or name, checkpoint)
        group = dataclasses.replace(batch, conditions=tuple(conditions))
        host = _evaluate_group(
            group, name, group_predictor, group_params, settings, seed, group_label
        )
        for index, condition in enumerate(conditions):
            parts[condition] = {key: value[index : index + 1] for key, value in host.items()}
    keys = parts[batch.conditions[0]]
    return {key: np.concatenate([parts[c][key] for c in batch.conditions]) for key in keys}


def _condition_groups(batch: Batch, predictor: Predictor) -> dict[str | None, list[str]]:
    """``batch.conditions`` grouped by the S-GAN checkpoint ``predictor`` runs them with
    (None: its own), one batched call each."""
    groups: dict[str | None, list[str]] = {}
    for condition in batch.conditions:
        groups.setdefault(batch.checkpoint_for(predictor, condition), []).append(condition)
    return groups


def _group_label(label: str, checkpoint: str | None) -> str:
    return label if checkpoint is None else f"{label} ({Path(checkpoint).name})"


class Arm(NamedTuple):
    """One batched call of a request, as its progress reports it."""

    label: str
    trials: int  # closed-loop trials: trials x conditions x weight settings
    cost: str  # what its rate depends on besides the machine (crowdjax.rates)
    devices: int  # the devices its first chunks run on (fewer than all for fewer chunks)


def arms(
    batch: Batch, name: str, predictor: Predictor, settings: int, label: str | None = None
) -> list[Arm]:
    """The arms of :func:`evaluate_settings` of predictor ``name`` with ``settings`` weight
    settings (one per group of conditions)."""
    config = batch.trial_config(name)
    chunk = chunk_size(
        predictor, config, batch.num_trials, settings, batch.memory_budget_bytes, batch.chunk_trials
    )
    devices = jax.device_count()  # several processes run every device (crowdjax.evaluate)
    devices = devices if jax.process_count() > 1 else min(-(-batch.num_trials // chunk), devices)
    found = []
    for checkpoint, conditions in _condition_groups(batch, predictor).items():
        length = config.world.num_steps
        cost = repr((batch.profile.name, name, conditions, length, chunk, devices, settings))
        trials = batch.num_trials * len(conditions) * settings
        found.append(Arm(_group_label(label or name, checkpoint), trials, cost, devices))
    return found


def announce(batch: Batch, planned: list[Arm]) -> None:
    """Hand a request's arms to ``batch.progress.plan`` before any work, where it has one (the
    command line's progress: the time estimate, :mod:`crowdjax.rates`)."""
    plan = getattr(batch.progress, "plan", None)
    if plan is not None:
        plan(planned)


def _evaluate_group(
    batch: Batch, name: str, predictor: Predictor, params, settings: list, seed: int, label: str
) -> dict:
    """:func:`evaluate_settings` of one set of parameters.

    Finished chunks are kept in ``batch.chunks`` under a digest of everything the result
    depends on (profile, predictor, settings, sizes, seed, the predictor's parameters and the
    replayed windows; :class:`ChunkFolder`): a rerun of the same request after an interruption
    reuses them."""
    request = repr((describe(batch.profile), name, batch.smoke, list(map(weights_label, settings))))
    arrays = jax.tree.leaves(params) + jax.tree.leaves(batch.study_params())
    digest = hashlib.sha256(
        repr(
            (
                request,
                batch.num_trials,
                batch.conditions,
                seed,
                batch.memory_budget_bytes,
                batch.chunk_trials,
            )
        ).encode()
        + b"".join(np.asarray(x).tobytes() for x in arrays)
    ).hexdigest()[:16]
    metrics = evaluate(
        predictor,
        params,
        batch.num_trials,
        batch.conditions,
        stack_weights(settings),
        batch.trial_config(name),
        batch.study_params(),
        seed,
        memory_budget_bytes=batch.memory_budget_bytes,
        chunk_trials=batch.chunk_trials,
        progress=_chunk_progress(
            batch.progress, label, batch.num_trials, len(batch.conditions) * len(settings)
        ),
        store=None if batch.chunks is None else ChunkFolder(batch.chunks / digest),
        trajectories=(
            batch.trajectory_folder().sink(name, batch.conditions)
            if batch.save_trajectories
            else None
        ),
    )
    return tables.study_host_arrays(metrics)


def _chunk_progress(
    progress, label: str, num_trials: int, settings: int
) -> Callable[[int], None] | None:
    """:func:`evaluate`'s per-chunk callback (the chunk's trials of each of ``settings``
    conditions and weight settings) as ``progress(label, done, total)`` closed-loop trials
    (``total = num_trials · settings``), which reports ``done = 0`` at once; evaluate's
    ``progress(0)`` (its first chunk to compute starts, the program compiled) repeats the
    count."""
    if progress is None:
        return None
    done, total = [0], num_trials * settings
    progress(label, 0, total)

    def on_chunk(count: int) -> None:
        done[0] += count * settings
        progress(label, done[0], total)

    return on_chunk


def _scene_figure(batch: Batch, name: str, predictor: Predictor, weights, seed: int) -> dict:
    """The scene figure's state of predictor ``name``: trial 0 of the first condition (key
    ``fold_in(key(seed), 0)``, as in the batch) run alone in one jitted call
    (:func:`crowdjax.show.trial_data`; the batch records no figure)."""
    condition = batch.conditions[0]
    model, params = batch.condition_model(name, predictor, condition, seed)
    config = batch.trial_config(name)
    key = jax.random.fold_in(jax.random.key(seed), 0)
    ids = condition_ids([condition])
    data = trial_data(model, config, params, key, ids[0], weights, batch.study_params())
    return scene_figure(jax.device_get(data), config)


def run_study(request: Request) -> dict[str, pd.DataFrame]:
    """Run every predictor of ``request`` on its ``num_trials`` trials of every condition;
    write the outputs into ``request.out``.

    ``request.scenes``: a scene file (:mod:`crowdjax.episodes`) instead of ``conditions`` and
    ``num_trials``: its episodes, ``repeats`` trials each, as one condition named after the
    file. ``save_trajectories``: also write ``trajectories.npz`` (:mod:`crowdjax.trajectories`).
    ``baseline``: the predictor the report compares every other with (one of ``predictors``;
    default ``cv`` where it runs, else the first predictor).

    ``replay-<scene>`` conditions replay ETH/UCY test windows from ``data_dir``
    (:mod:`crowdjax.request`); S-GAN runs each of them with the model trained without that
    scene (``sgan_<scene>`` beside the default checkpoint) unless ``checkpoint`` names one
    model for every condition.

    Weights: the profile's committed setting per predictor, replaced by ``weights_file``'s,
    replaced by ``weights_override``'s (:func:`crowdjax.request.chosen_weights`). Files in
    ``out``: those of :func:`crowdjax.report.write_study` (``trials.csv``, ``summary.csv``,
    ``tests.csv``, ``correlations.csv``, ``online_multistep.csv``, ``table_prediction.md``,
    ``table_navigation.md``, the figures and ``report.md``); they appear together when the run
    ends (:func:`results_folder`). Finished chunks are kept beside ``out``
    (:func:`crowdjax.io.chunks_folder`) until then, so an interrupted run, rerun with the same
    request, resumes where it stopped with the same tables.
    """
    check_output_folder(request.out, request.overwrite)
    weights_file = request.weights_file
    from_file = load_weights_file(weights_file, request.profile) if weights_file else {}
    baseline = study_baseline(request)
    batch = prepare(request)
    announce(batch, [arm for name, p in batch.predictors for arm in arms(batch, name, p, 1)])
    weights, sources = chosen_weights(request, from_file)
    hosts = {
        name: _run_predictor(batch, name, predictor, weights[name], request.seed)
        for name, predictor in batch.predictors
    }
    last = request.predictors[-1]  # the time limit of the last predictor's trials
    timeout = request.profile.trial_config(last, request.smoke).world.timeout
    results = _study_results(batch, hosts, weights, request.seed, timeout, baseline)
    if batch.episodes is not None:  # the scene file's episode of every trial
        where = results.trials.columns.get_loc("trial") + 1
        results.trials.insert(where, "episode", batch.episode_ids(results.trials.trial))
    setup = StudySetup(
        request.profile,
        weights,
        batch.num_trials,
        request.seed,
        timeout,
        sources,
        batch.notes,
        baseline,
    )
    report = _write_results(request, batch, results, setup)
    return dict(
        trials=results.trials,
        summary=results.summary,
        tests=results.tests,
        correlations=results.correlations,
        report=report,
    )


def study_baseline(request: Request) -> str:
    """The predictor a study's report compares every other with: ``request.baseline``, one of
    its predictors; default ``cv`` where it runs, else the first predictor."""
    predictors, baseline = request.predictors, request.baseline
    if baseline is None:
        baseline = "cv" if "cv" in predictors or not predictors else predictors[0]
    if predictors and baseline not in predictors:
        raise ValueError(f"baseline {baseline!r} is not one of the predictors {list(predictors)}")
    return baseline


def _write_results(request: Request, batch: Batch, results: StudyResults, setup: StudySetup):
    """The study's files in ``request.out``, all at once (:func:`results_folder`); the kept
    chunks are removed then. Returns the report's text."""
    with results_folder(request.out, request.overwrite) as partial:
        report = write_study(partial, results, setup)
        if request.save_trajectories:
            _write_trajectories(partial / "trajectories.npz", batch, request.predictors)
    shutil.rmtree(batch.chunks, ignore_errors=True)
    return report


def _write_trajectories(path: Path, batch: Batch, predictors) -> None:
    """``trajectories.npz`` of a run (:mod:`crowdjax.trajectories`) from its kept chunks."""
    trials = np.arange(batch.num_trials)
    episodes = None if batch.episodes is None else batch.episode_ids(trials)
    write_trajectories(
        path,
        batch.trajectory_folder(),
        predictors,
        batch.conditions,
        trials,
        batch.profile.world.dt,
        episodes,
    )


def _run_predictor(batch: Batch, name: str, predictor: Predictor, weights, seed: int) -> dict:
    """One predictor's trials with one weight setting as host arrays; a non-finite state in
    any trial is an error."""
    params = batch.params(predictor, seed)
    host = evaluate_settings(batch, name, predictor, params, [weights], seed)
    if not host["finite"].all():
        raise FloatingPointError(
            f"{name}: non-finite state in {int((~host['finite']).sum())} trials"
        )
    return host


def _study_results(
    batch: Batch, hosts: dict, weights: dict, seed: int, timeout: float, baseline: str = "cv"
) -> StudyResults:
    """The study's tables from every predictor's host arrays (``hosts``, in run order);
    ``timeout`` (s) is the time a failed trial enters the Time-to-goal tests with; each
    predictor is compared with ``baseline`` (:func:`tables.baseline_comparisons_frame`)."""
    conditions = batch.conditions
    trials = pd.concat(
        [
            tables.trials_frame(host, name, conditions, [weights_label(weights[name])])
            for name, host in hosts.items()
        ],
        ignore_index=True,
    )
    test_metrics = ["safety", "time_to_goal", "path_length", "ade", "fde", "ade_mpc", "ade_full"]
    return StudyResults(
        trials=trials,
        summary=tables.summary_frame(trials, seed=seed),
        tests=tables.pairwise_tests_frame(
            trials,
            test_metrics,
            timeout,
            tables.BINARY_TEST_METRICS,
            tables.DISTRIBUTION_TEST_METRICS,
        ),
        correlations=tables.correlation_frame(trials),
        multistep=pd.concat(
            [tables.online_multistep_frame(h, n, conditions) for n, h in hosts.items()],
            ignore_index=True,
        ),
        distance=pd.concat(
            [tables.distance_error_frame(h, n, conditions) for n, h in hosts.items()],
            ignore_index=True,
        ),
        snapshots={
            name: _scene_figure(batch, name, predictor, weights[name], seed)
            for name, predictor in batch.predictors
        },
        comparisons=tables.baseline_comparisons_frame(trials, baseline, seed=seed),
    )
