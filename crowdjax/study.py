"""The simulated study (``crowdjax run``): every predictor on the same trials of every
condition, one batched call per predictor (:func:`crowdjax.evaluate.evaluate`), then tables
(:mod:`crowdjax.tables`, :mod:`crowdjax.stats`) and the files of :mod:`crowdjax.report`.

Host side. Predictors run one after another (never switched inside ``vmap``); every predictor
sees the same trial keys, so the comparison is paired. The pieces a weight sweep shares
(:mod:`crowdjax.sweep`): checking the request and building its predictors (:func:`prepare`), a
batched call with kept chunks (:class:`Batch`, :func:`evaluate_settings`), and a results folder
that appears complete or not at all (:func:`results_folder`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import json
import math
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
import pandas as pd

from crowdjax import replay, tables
from crowdjax.data.replay import describe as tables_describe
from crowdjax.episodes import Episodes, read_episodes, scene_condition
from crowdjax.evaluate import StudyParams, chunk_size, condition_ids, evaluate, stack_weights
from crowdjax.io import ChunkFolder, check_output_folder, chunks_folder, results_folder
from crowdjax.predict import Predictor, get_predictor
from crowdjax.profiles import Profile, describe, get_profile, released_checkpoint
from crowdjax.profiles import compact as describe_config
from crowdjax.report import StudyResults, StudySetup, weights_label, write_study
from crowdjax.sim.scenarios import SIMULATED, ReplayData, get_condition, is_replay
from crowdjax.trajectories import TrajectoryFolder, write_trajectories

DEFAULT_PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")


def default_checkpoint() -> str:
    """The committed ETH model (as in the paper), wherever crowdjax is installed: the package's
    ``models/sgan_eth`` in a wheel (pyproject maps ``checkpoints/sgan_eth`` there), else the
    clone's ``checkpoints/sgan_eth`` beside the package (an editable install)."""
    package = Path(str(importlib.resources.files("crowdjax")))
    places = (package / "models" / "sgan_eth", package.parent / "checkpoints" / "sgan_eth")
    for place in places:
        if place.is_dir():
            return str(place)
    raise FileNotFoundError(
        f"the default S-GAN model sgan_eth (config.json, generator.msgpack, provenance.json) "
        f"is in neither {places[0]} (an installed wheel) nor {places[1]} (a clone); reinstall "
        "crowdjax from its repository (python -m pip install .) or pass --checkpoint DIR, e.g. "
        "a clone's checkpoints/sgan_eth"
    )


def profile_checkpoint(profile: Profile, checkpoint: str | None) -> str:
    """The S-GAN checkpoint of a study: ``checkpoint`` if given, else the profile's default
    (ours, or the authors' file for ``released``)."""
    if checkpoint is not None:
        found = checkpoint
    elif profile.checkpoint == "released":
        found = released_checkpoint()
    else:
        found = default_checkpoint()
    if not Path(found).exists():
        raise FileNotFoundError(f"S-GAN checkpoint not found: {found} (pass --checkpoint PATH)")
    return found


def build_predictor(name: str, profile: Profile, checkpoint: str | None) -> Predictor:
    """A predictor by name, configured as ``profile`` wires it; ``sgan-*`` loads a checkpoint
    (:func:`profile_checkpoint`)."""
    options = dict(profile.wiring(name).options)
    if name.startswith("sgan"):
        options["checkpoint"] = profile_checkpoint(profile, checkpoint)
    return get_predictor(name, **options)


def prepare(
    profile: Profile,
    predictors: Sequence[str],
    conditions: Sequence[str],
    num_trials: int,
    checkpoint: str | None,
) -> list[tuple[str, Predictor]]:
    """Check the whole request and build every predictor before any trial runs, so that a bad
    name, a missing checkpoint or an empty batch fails at once, not after hours of work."""
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    if not predictors:
        raise ValueError("no predictor given")
    condition_ids(conditions)
    return [(name, build_predictor(name, profile, checkpoint)) for name in predictors]


def load_weights_file(path: Path, profile: Profile) -> dict:
    """Weight settings per predictor from a JSON file ``{"chosen": {name: {field: value}}}``
    (what ``crowdjax sweep`` writes), as the profile's weight pytrees: the fields a predictor's
    entry names replace those of its wiring's weights, the others stay the wiring's. Every
    value must be a finite number >= 0, every name a predictor and field of the profile: else
    one line naming the file, the predictor and the field."""
    try:
        document = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"cannot read weights file {path}: {error}") from None
    chosen = document.get("chosen") if isinstance(document, dict) else None
    if not isinstance(chosen, dict):
        raise ValueError(
            f'weights file {path}: expected {{"chosen": {{PREDICTOR: {{FIELD: VALUE}}}}}} (what '
            "crowdjax sweep writes in chosen_weights.json)"
        )
    chosen_for = document.get("profile", profile.name)
    if chosen_for != profile.name:
        raise ValueError(
            f"weights file {path} holds weights of profile {chosen_for!r}, not {profile.name!r}: "
            f"run with --profile {chosen_for}"
        )
    settings = {}
    for name, values in chosen.items():
        where = f"weights file {path}, predictor {name}"
        try:
            base = profile.wiring(name).weights
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
        if not isinstance(values, dict):
            raise ValueError(f"{where}: expected {{FIELD: VALUE}}, got {values!r}")
        fields = [f.name for f in dataclasses.fields(base)]
        numbers = {}
        for field, value in values.items():
            if field not in fields:
                raise ValueError(
                    f"{where}: unknown weight {field!r} of {type(base).__name__}; expected some "
                    f"of {', '.join(fields)}"
                )
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where}, {field}: {value!r} is not a number")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{where}, {field}: {value!r} must be a finite number >= 0")
            numbers[field] = float(value)
        settings[name] = base.replace(**numbers)
    return settings


def study_params(profile: Profile, replay_data: ReplayData | None = None) -> StudyParams:
    scenario = profile.scenario.replace(replay=replay_data)
    return StudyParams(scenario=scenario, sim=profile.sim, cost=profile.cost)


@dataclasses.dataclass(frozen=True)
class Batch:
    """What every batched call of one ``run`` or ``sweep`` shares."""

    profile: Profile
    conditions: tuple[str, ...]
    num_trials: int  # per condition and weight setting
    smoke: bool  # the profile's short CI-sized trials
    chunks: Path  # where finished chunks are kept (:func:`chunks_folder`)
    # (label, done, total) trials; a report that repeats ``done`` marks the end of compilation;
    # its ``plan(arms)``, where it has one, is told every arm before any work (:func:`announce`)
    progress: Callable[[str, int, int], None] | None = None
    memory_budget_bytes: int = 2 * 2**30
    chunk_trials: int = 512  # trials per chunk, the unit of work of one device
    replay: ReplayData | None = None  # the recorded windows of the replay conditions
    # S-GAN checkpoints other than the predictor's own, per condition (leave-one-out replays)
    checkpoints: tuple[tuple[str, str], ...] = ()
    crowd: Predictor | None = None  # the sgan-crowd condition's crowd model (no ``init``)
    crowd_params: Any = None  # its parameters
    episodes: Episodes | None = None  # a scene file's episodes (its condition is in conditions)
    repeats: int = 1  # trials per episode of the scene file
    save_trajectories: bool = False  # keep every trial's steps (:mod:`crowdjax.trajectories`)

    def trial_config(self, name: str):
        """Predictor ``name``'s trial shape, its world widened to the replay windows, the
        crowd model and the largest crowd of the conditions (registered ones, a scene file)."""
        config = replay.trial_config(
            self.profile.trial_config(name, self.smoke), self.replay, self.crowd
        )
        largest = max(get_condition(c).max_humans for c in self.conditions)
        generated = tuple(
            get_condition(c).id for c in self.conditions if get_condition(c).generator is not None
        )
        world = dataclasses.replace(
            config.world, max_humans=max(largest, config.world.max_humans), generated=generated
        )
        config = dataclasses.replace(config, world=world)
        if self.save_trajectories:
            config = dataclasses.replace(config, keep_trajectories=True)
        if any(get_condition(c).reactive for c in self.conditions):
            return config
        world = dataclasses.replace(config.world, reactive_humans=False)  # no ORCA to run
        return dataclasses.replace(config, world=world)

    def checkpoint_for(self, name: str, condition: str) -> str | None:
        """The S-GAN checkpoint predictor ``name`` runs ``condition`` with, where it is not the
        predictor's own (a leave-one-out replay); None otherwise."""
        return dict(self.checkpoints).get(condition) if name.startswith("sgan") else None

    def study_params(self) -> StudyParams:
        params = study_params(self.profile, self.replay)
        sim = params.sim.replace(crowd=self.crowd_params)
        scenario = params.scenario
        if self.episodes is not None:
            condition = get_condition(self.episodes.name).id
            scenario = scenario.replace(episodes=self.episodes.data(condition, self.repeats))
            if self.episodes.human_radius is not None:  # the file's people
                sim = sim.replace(human_radius=self.episodes.human_radius)
        return params.replace(sim=sim, scenario=scenario)

    def trajectory_folder(self) -> TrajectoryFolder:
        """Where the chunks' trajectories are kept until the run writes them."""
        return TrajectoryFolder(self.chunks / "trajectories")

    def episode_ids(self, trials: np.ndarray) -> list[str]:
        """The scene file's episode id of each trial index."""
        return [self.episodes.ids[int(t) // self.repeats] for t in trials]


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
    for checkpoint, conditions in _condition_groups(batch, name).items():
        group_predictor, group_params = predictor, params
        if checkpoint is not None:
            group_predictor = build_predictor(name, batch.profile, checkpoint)
            group_params = group_predictor.init(jax.random.key(seed))
        group_label = _group_label(label or name, checkpoint)
        group = dataclasses.replace(batch, conditions=tuple(conditions))
        host = _evaluate_group(
            group, name, group_predictor, group_params, settings, seed, group_label
        )
        for index, condition in enumerate(conditions):
            parts[condition] = {key: value[index : index + 1] for key, value in host.items()}
    keys = parts[batch.conditions[0]]
    return {key: np.concatenate([parts[c][key] for c in batch.conditions]) for key in keys}


def _condition_groups(batch: Batch, name: str) -> dict[str | None, list[str]]:
    """``batch.conditions`` grouped by the S-GAN checkpoint predictor ``name`` runs them with
    (None: its own), one batched call each."""
    groups: dict[str | None, list[str]] = {}
    for condition in batch.conditions:
        groups.setdefault(batch.checkpoint_for(name, condition), []).append(condition)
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
    for checkpoint, conditions in _condition_groups(batch, name).items():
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
        store=ChunkFolder(batch.chunks / digest),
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


def _snapshot(host: dict, dt: float) -> dict:
    """The scene figure's state of trial 0 of the first condition (from the batch's records);
    ``dt`` (s) is the control step."""
    first = {key: value[0, 0, 0] for key, value in host.items() if key.startswith("snapshot_")}
    return dict(
        history=first["snapshot_history"][first["snapshot_history_valid"]],
        samples=first["snapshot_samples"],
        rollouts=first["snapshot_rollouts"],
        choice=int(first["snapshot_choice"]),
        valid=first["snapshot_agent_valid"],
        time=int(first["snapshot_step"]) * dt,
    )


def run_study(
    out: Path,
    conditions: Sequence[str] = SIMULATED,
    predictors: Sequence[str] = DEFAULT_PREDICTORS,
    num_trials: int = 100,
    seed: int = 0,
    checkpoint: str | None = None,
    smoke: bool = False,
    weights_override: dict | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    profile: Profile | str = "crowdjax",
    weights_file: Path | None = None,
    overwrite: bool = False,
    memory_budget_bytes: int = 2 * 2**30,
    chunk_trials: int = 512,
    data_dir: str | None = None,
    scenes: str | Path | None = None,
    repeats: int = 1,
    save_trajectories: bool = False,
    baseline: str | None = None,
) -> dict[str, pd.DataFrame]:
    """Run every predictor on ``num_trials`` trials of every condition; write the outputs.

    ``scenes``: a scene file (:mod:`crowdjax.episodes`) instead of ``conditions`` and
    ``num_trials``: its episodes, ``repeats`` trials each, as one condition named after the
    file. ``save_trajectories``: also write ``trajectories.npz`` (:mod:`crowdjax.trajectories`).
    ``baseline``: the predictor the report compares every other with (one of ``predictors``;
    default ``cv`` where it runs, else the first predictor).

    ``replay-<scene>`` conditions replay ETH/UCY test windows from ``data_dir``
    (:mod:`crowdjax.replay`); S-GAN runs each of them with the model trained without that
    scene (``sgan_<scene>`` beside the default checkpoint) unless ``checkpoint`` names one
    model for every condition.

    Weights: the profile's committed setting per predictor, replaced by ``weights_file``'s,
    replaced by ``weights_override``'s. Files in ``out``: those of
    :func:`crowdjax.report.write_study` (``trials.csv``, ``summary.csv``, ``tests.csv``,
    ``correlations.csv``, ``online_multistep.csv``, ``table_prediction.md``,
    ``table_navigation.md``, the figures and ``report.md``); they appear together when the run
    ends (:func:`results_folder`). Finished chunks are kept beside ``out``
    (:func:`chunks_folder`) until then, so an interrupted run, rerun with the same arguments,
    resumes where it stopped with the same tables.
    """
    profile = get_profile(profile) if isinstance(profile, str) else profile
    final = Path(out)
    check_output_folder(final, overwrite)
    from_file = load_weights_file(weights_file, profile) if weights_file else {}
    chosen = {**from_file, **(weights_override or {})}
    chunks = chunks_folder(final)
    if baseline is None:
        baseline = "cv" if "cv" in predictors else predictors[0]
    if baseline not in predictors:
        raise ValueError(f"baseline {baseline!r} is not one of the predictors {list(predictors)}")
    episodes = None
    if scenes is not None:
        episodes, conditions, num_trials = scene_file(scenes, repeats, profile)
    prepared = prepare(profile, predictors, conditions, num_trials, checkpoint)
    batch, notes = request_batch(
        profile, conditions, predictors, num_trials, checkpoint, smoke, seed, data_dir, chunks,
        progress, memory_budget_bytes, chunk_trials, episodes, repeats,
    )  # fmt: skip
    batch = dataclasses.replace(batch, save_trajectories=save_trajectories)
    announce(batch, [arm for name, p in prepared for arm in arms(batch, name, p, 1)])
    hosts, weights, sources = {}, {}, {}
    for name, predictor in prepared:
        weights[name] = chosen.get(name, profile.wiring(name).weights)
        sources[name] = _weights_source(profile, name, weights_override, weights_file, from_file)
        hosts[name] = _run_predictor(batch, name, predictor, weights[name], seed)
    timeout = profile.trial_config(name, smoke).world.timeout  # the last predictor's
    results = _study_results(batch, hosts, weights, seed, timeout, baseline)
    if episodes is not None:  # the scene file's episode of every trial
        where = results.trials.columns.get_loc("trial") + 1
        results.trials.insert(where, "episode", batch.episode_ids(results.trials.trial))
    setup = StudySetup(profile, weights, num_trials, seed, timeout, sources, notes, baseline)
    with results_folder(final, overwrite) as partial:
        report = write_study(partial, results, setup)
        if save_trajectories:
            _write_trajectories(partial / "trajectories.npz", batch, predictors, num_trials)
    shutil.rmtree(chunks, ignore_errors=True)
    return dict(
        trials=results.trials,
        summary=results.summary,
        tests=results.tests,
        correlations=results.correlations,
        report=report,
    )


def _weights_source(profile, name, weights_override, weights_file, from_file) -> str:
    """Where predictor ``name``'s weights came from, for the report."""
    if name in (weights_override or {}):
        return "--weights"
    if name in from_file:
        return f"from `{Path(weights_file).name}`"
    if profile.listed(name):
        return "the profile's committed setting"
    return "the profile's default wiring"


def _write_trajectories(path: Path, batch: Batch, predictors, num_trials: int) -> None:
    """``trajectories.npz`` of a run (:mod:`crowdjax.trajectories`) from its kept chunks."""
    trials = np.arange(num_trials)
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


def request_batch(
    profile: Profile,
    conditions: Sequence[str],
    predictors: Sequence[str],
    num_trials: int,
    checkpoint: str | None,
    smoke: bool,
    seed: int,
    data_dir: str | None,
    chunks: Path,
    progress: Callable[[str, int, int], None] | None = None,
    memory_budget_bytes: int = 2 * 2**30,
    chunk_trials: int = 512,
    episodes: Episodes | None = None,
    repeats: int = 1,
) -> tuple[Batch, tuple[str, ...]]:
    """The :class:`Batch` of a request (``run``, ``sweep``, ``dial``, ``show``) and the
    report's notes on its conditions: the replay windows (:func:`replay_setup`), the
    leave-one-out S-GAN checkpoints (:func:`leave_one_out_checkpoints`) and the sgan-crowd crowd
    model (:func:`crowd_setup`)."""
    replay_data, notes = replay_setup(profile, conditions, predictors, checkpoint, smoke, data_dir)
    crowd, crowd_params, crowd_notes = crowd_setup(profile, conditions, checkpoint, seed)
    batch = Batch(
        profile,
        tuple(conditions),
        num_trials,
        smoke,
        chunks,
        progress,
        memory_budget_bytes,
        chunk_trials,
        replay_data,
        leave_one_out_checkpoints(profile, conditions, predictors, checkpoint),
        crowd,
        crowd_params,
        episodes,
        repeats,
    )
    notes = notes + crowd_notes + scene_file_notes(episodes, repeats)
    return batch, notes + wiring_notes(profile, predictors)


def wiring_notes(profile: Profile, predictors: Sequence[str]) -> tuple[str, ...]:
    """What the report says of each predictor the profile does not list: the default wiring
    it got (:attr:`crowdjax.profiles.Profile.default_wiring`)."""
    notes = []
    for name in predictors:
        if profile.listed(name):
            continue
        wiring = profile.wiring(name)
        options = " ".join(f"{k}={v}" for k, v in wiring.options) or "its defaults"
        notes.append(
            f"{name} is not listed by profile {profile.name!r}: it ran with the profile's "
            f"default wiring, controller {wiring.controller.name} "
            f"({describe_config(wiring.controller.config)}), weights "
            f"{weights_label(wiring.weights)}, factory options {options}."
        )
    return tuple(notes)


def scene_file(path: str | Path, repeats: int, profile: Profile) -> tuple[Episodes, tuple, int]:
    """A scene file's episodes (read and checked: :mod:`crowdjax.episodes`), its one condition
    and the number of trials (``repeats`` per episode)."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    episodes = read_episodes(path)
    episodes.check_overlaps(float(profile.sim.robot_radius), float(profile.sim.human_radius))
    scene_condition(episodes)
    return episodes, (episodes.name,), len(episodes.ids) * repeats


def scene_file_notes(episodes: Episodes | None, repeats: int) -> tuple[str, ...]:
    if episodes is None:
        return ()
    radius = (
        f"the file's human radius {episodes.human_radius:g} m"
        if episodes.human_radius is not None
        else "the profile's human radius"
    )
    return (
        f"Condition {episodes.name}: the {len(episodes.ids)} episodes of `{episodes.source}` "
        f"(up to {episodes.max_humans} humans), {repeats} trial(s) each, in file order "
        f"(`trials.csv` names each trial's episode), with {radius}.",
    )


def leave_one_out_checkpoints(
    profile: Profile, conditions: Sequence[str], predictors: Sequence[str], checkpoint
) -> tuple[tuple[str, str], ...]:
    """``(condition, checkpoint)`` for the replayed scenes whose fair S-GAN model is not the
    study's default: none when a checkpoint is given, the profile uses the authors' model, or
    no S-GAN runs."""
    if checkpoint is not None or profile.checkpoint == "released":
        return ()
    if not any(name.startswith("sgan") for name in predictors):
        return ()
    default = profile_checkpoint(profile, None)
    pairs = [(c, replay.leave_one_out(c, default)) for c in conditions if is_replay(c)]
    return tuple((c, path) for c, path in pairs if Path(path).resolve() != Path(default).resolve())


def crowd_setup(profile: Profile, conditions, checkpoint, seed: int):
    """The sgan-crowd condition's crowd model (S-GAN with one sample, the study's checkpoint),
    its parameters and the report's note; ``(None, None, ())`` without that condition."""
    if "sgan-crowd" not in conditions:
        return None, None, ()
    crowd = build_predictor("sgan-1", profile, checkpoint)
    params = crowd.init(jax.random.key(seed))
    note = (
        "sgan-crowd: the humans start at the cooperative corners with a straight 3.2 s past "
        f"and then walk one S-GAN sample (`{Path(profile_checkpoint(profile, checkpoint)).name}`) "
        "0.4 s ahead at every tick, conditioned on everyone's history, the robot's included: "
        "for sgan-20 (same checkpoint) the crowd is its own model. The crowd model runs for "
        "every trial of the run's batch."
    )
    return crowd._replace(init=None), params, (note,)


def replay_setup(profile, conditions, predictors, checkpoint, smoke, data_dir):
    """The replay data of the study's conditions (None if none replays) and the report's
    notes on them: the windows and padded crowd size per scene, the people's non-reaction,
    and which S-GAN model each replayed scene was fair for."""
    world = profile.trial_config(profile.predictors[0][0], smoke).world
    data, loaded = replay.load(conditions, world, data_dir)
    if data is None:
        return None, ()
    sizes = ", ".join(
        f"{t.scene} {t.num_windows} windows ({tables_describe(t)['slots']} slots)" for t in loaded
    )
    notes = [
        f"Replay conditions: recorded ETH/UCY test windows ({sizes}); every condition of this run "
        f"is padded to {data.positions.shape[1]} humans (masked). The people walk as recorded "
        "and do not react to the robot (`crowdjax.data.replay`, `crowdjax.sim.scenarios.replay`)."
    ]
    if any(name.startswith("sgan") for name in predictors):
        if checkpoint is not None:
            notes.append(
                f"S-GAN used one checkpoint (`{Path(checkpoint).name}`) for every condition: a "
                "replayed scene is a fair test only if that model never trained on it."
            )
        elif profile.checkpoint == "released":
            notes.append(
                "S-GAN is the authors' ETH model: of the replay conditions only replay-eth is a "
                "fair test (the other scenes were in its training data)."
            )
        else:
            default = Path(profile_checkpoint(profile, None))
            models = ", ".join(
                f"{c}: `{Path(replay.leave_one_out(c, str(default))).name}`"
                for c in conditions
                if is_replay(c)
            )
            notes.append(
                f"S-GAN on replay-<scene> used the leave-one-out model trained without that "
                f"scene ({models}, found beside the default `{default.name}`); the simulated "
                "conditions used the default model."
            )
    return data, tuple(notes)


def _run_predictor(batch: Batch, name: str, predictor: Predictor, weights, seed: int) -> dict:
    """One predictor's trials with one weight setting as host arrays; a non-finite state in
    any trial is an error."""
    params = predictor.init(jax.random.key(seed))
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
            name: _snapshot(host, batch.profile.trial_config(name, batch.smoke).world.dt)
            for name, host in hosts.items()
        },
        comparisons=tables.baseline_comparisons_frame(trials, baseline, seed=seed),
    )
