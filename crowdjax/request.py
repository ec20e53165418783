"""What a command asks (:class:`Request`) and what its batched calls share (:func:`prepare`).

Host side. ``crowdjax run``, ``sweep``, ``dial``, ``show`` and ``offline`` each are one function
of a :class:`Request` (:func:`crowdjax.study.run_study`, :func:`crowdjax.sweep.run_sweep`,
:func:`crowdjax.dial.run_dial`, :func:`crowdjax.show.show_trial`,
:func:`crowdjax.offline.run_offline`), plus only what is their own (a grid, dial levels, a trial
index). :func:`prepare` checks the whole request and builds, before any trial runs, what its
batched calls share (:class:`Batch`):

* the predictors, each configured as the profile wires it; ``sgan-*`` with the request's
  checkpoint, else the profile's (:func:`profile_checkpoint`: ours, or the authors' file for
  ``released``);
* a scene file's episodes (:mod:`crowdjax.episodes`) in place of the conditions and trials: its
  episodes, ``repeats`` trials each, as one condition named after the file;
* the replay conditions' data: ``replay-<scene>`` replays windows of ``scene``'s test
  recordings (:mod:`crowdjax.data.replay`: windows, slots, crop, route centre and flow) with the
  robot crossing where people walk (:func:`crowdjax.sim.scenarios.replay`). :func:`load_replay`
  reads the tables of the requested scenes, with frames covering the trial's time limit, pads
  them to one number of slots and returns :class:`ReplayData` (device arrays);
  :func:`replay_trial_config` widens a trial's world to the table (``max_humans`` = the slots,
  every condition of the batch padded to it, masked; the frame grid, 0.4 s = ``replay_stride``
  control steps; the recorded past, ``past_frames``). The people are non-reactive: they walk
  as recorded whatever the robot does;
* which S-GAN checkpoint a replayed scene is fair for (:func:`leave_one_out`): the model trained
  without that scene (``checkpoints/sgan_<scene>``, the leave-one-out splits of
  :mod:`crowdjax.data.eth_ucy`);
* the ``sgan-crowd`` condition's crowd model (:func:`crowd_setup`), which rides on the same
  widening of the world (a past of ``PAST_FRAMES`` frames,
  :func:`crowdjax.sim.scenarios.model_crowd`);
* the report's notes on all of these.

Weights: the profile's committed setting per predictor, replaced by a weights file's
(:func:`load_weights_file`, what ``crowdjax sweep`` writes), replaced by the request's
``weights_override`` (:func:`chosen_weights`).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.config import StudyParams, WorldConfig
from crowdjax.data import replay as tables
from crowdjax.data.eth_ucy import FRAME_SECONDS
from crowdjax.episodes import Episodes, read_episodes, scene_condition
from crowdjax.evaluate import condition_ids
from crowdjax.io import chunks_folder
from crowdjax.predict import Predictor, get_predictor, load_params
from crowdjax.profiles import Profile, get_profile, released_checkpoint
from crowdjax.profiles import compact as describe_config
from crowdjax.report import weights_label
from crowdjax.rollout import TrialConfig
from crowdjax.sim.scenarios import REPLAY_SCENES, SIMULATED, ReplayData, get_condition, is_replay
from crowdjax.trajectories import TrajectoryFolder

DEFAULT_PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")


@dataclasses.dataclass(frozen=True)
class Request:
    """What a command asks, whichever command it is (each reads the fields it needs).

    ``profile`` is a :class:`Profile` (a name is looked up); ``conditions`` and ``predictors``
    are tuples of names; ``weights_override`` is ``((predictor, weights), ...)`` (a mapping is
    turned into one)."""

    out: Path | None = None  # the results folder (``show``: the animation file); None: no files
    profile: Profile | str = "crowdjax"
    conditions: tuple[str, ...] = SIMULATED
    predictors: tuple[str, ...] = DEFAULT_PREDICTORS
    num_trials: int = 100  # per condition (and weight setting)
    seed: int = 0
    checkpoint: str | None = None  # one S-GAN checkpoint for every condition (default: profile's)
    smoke: bool = False  # the profile's short CI-sized trials
    data_dir: str | None = None  # the ETH/UCY root of the replay conditions (and ``offline``)
    scenes: str | Path | None = None  # a scene file: its episodes instead of conditions, trials
    repeats: int = 1  # trials per episode of ``scenes``
    weights_override: Any = ()  # ((predictor, weights), ...): replaces the file's and profile's
    weights_file: Path | None = None  # weights per predictor (a sweep's chosen_weights.json)
    baseline: str | None = None  # the predictor a study's report compares the others with
    save_trajectories: bool = False  # a study also writes trajectories.npz
    overwrite: bool = False  # replace the results already in ``out``
    # (label, done, total) trials; its ``plan(arms)``, where it has one, is told every arm
    progress: Callable[[str, int, int], None] | None = None
    memory_budget_bytes: int = 2 * 2**30
    chunk_trials: int = 512  # trials per chunk, the unit of work of one device

    def __post_init__(self):
        if isinstance(self.profile, str):
            object.__setattr__(self, "profile", get_profile(self.profile))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        object.__setattr__(self, "predictors", tuple(self.predictors))
        override = self.weights_override or ()
        if isinstance(override, Mapping):
            override = tuple(override.items())
        object.__setattr__(self, "weights_override", tuple(override))
        if self.out is not None:
            object.__setattr__(self, "out", Path(self.out))

    def replace(self, **changes) -> Request:
        return dataclasses.replace(self, **changes)


# --- predictors and checkpoints -----------------------------------------------------------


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


def needs_checkpoint(name: str, profile: Profile) -> bool:
    """Predictor ``name``, as ``profile`` wires it, loads its weights from a checkpoint."""
    return get_predictor(name, **dict(profile.wiring(name).options)).needs_checkpoint


def build_predictor(name: str, profile: Profile, checkpoint: str | None) -> Predictor:
    """A predictor by name, configured as ``profile`` wires it; one that loads a checkpoint
    (``needs_checkpoint``) is built for the model of :func:`profile_checkpoint`'s (its
    parameters: :func:`predictor_params`)."""
    options = dict(profile.wiring(name).options)
    if needs_checkpoint(name, profile):
        options["checkpoint"] = profile_checkpoint(profile, checkpoint)
    return get_predictor(name, **options)


def predictor_params(predictor: Predictor, profile: Profile, checkpoint: str | None, seed: int):
    """The parameters of a predictor built by :func:`build_predictor` with the same
    ``profile`` and ``checkpoint``: the checkpoint's weights where it loads one, else
    ``init(key(seed))`` (:func:`crowdjax.predict.base.load_params`)."""
    source = profile_checkpoint(profile, checkpoint) if predictor.needs_checkpoint else None
    return load_params(predictor, source, jax.random.key(seed))


def leave_one_out(condition: str, default_checkpoint: str) -> str | None:
    """The checkpoint fair for ``condition``: for ``replay-<scene>``, ``sgan_<scene>`` beside
    the default checkpoint (trained without that scene); None for the other conditions (they
    use the default)."""
    if not is_replay(condition):
        return None
    scene = condition.removeprefix("replay-")
    path = Path(default_checkpoint).parent / f"sgan_{scene}"
    if not path.is_dir():
        raise FileNotFoundError(
            f"{condition}: its leave-one-out S-GAN model sgan_{scene} is not in "
            f"{Path(default_checkpoint).parent} (a clone's checkpoints/ has all five); pass "
            "--checkpoint DIR to use one model for every condition"
        )
    return str(path)


def leave_one_out_checkpoints(
    profile: Profile, conditions: Sequence[str], predictors: Sequence[str], checkpoint
) -> tuple[tuple[str, str], ...]:
    """``(condition, checkpoint)`` for the replayed scenes whose fair S-GAN model is not the
    study's default: none when a checkpoint is given, the profile uses the authors' model, or
    no S-GAN runs."""
    if checkpoint is not None or profile.checkpoint == "released":
        return ()
    if not any(needs_checkpoint(name, profile) for name in predictors):
        return ()
    default = profile_checkpoint(profile, None)
    pairs = [(c, leave_one_out(c, default)) for c in conditions if is_replay(c)]
    return tuple((c, path) for c, path in pairs if Path(path).resolve() != Path(default).resolve())


# --- weights ------------------------------------------------------------------------------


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
    return {name: _file_weights(path, profile, name, values) for name, values in chosen.items()}


def _file_weights(path: Path, profile: Profile, name: str, values):
    """Predictor ``name``'s entry ``values`` of weights file ``path`` as a weights pytree."""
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
    return base.replace(**numbers)


def chosen_weights(request: Request, from_file: dict) -> tuple[dict, dict]:
    """Every predictor's weights and where they came from (for the report): the request's
    ``weights_override``, else ``from_file`` (:func:`load_weights_file` of its
    ``weights_file``), else the profile's wiring."""
    profile, override = request.profile, dict(request.weights_override)
    weights, sources = {}, {}
    for name in request.predictors:
        weights[name] = {**from_file, **override}.get(name, profile.wiring(name).weights)
        if name in override:
            sources[name] = "--weights"
        elif name in from_file:
            sources[name] = f"from `{Path(request.weights_file).name}`"
        elif profile.listed(name):
            sources[name] = "the profile's committed setting"
        else:
            sources[name] = "the profile's default wiring"
    return weights, sources


# --- replay conditions --------------------------------------------------------------------


def replay_scenes(conditions: Sequence[str]) -> list[str]:
    """The replayed scenes of ``conditions``, in order."""
    return [condition.removeprefix("replay-") for condition in conditions if is_replay(condition)]


def frame_stride(world: WorldConfig) -> int:
    """Control steps per recorded frame (0.4 s); the control step must divide it."""
    stride = round(FRAME_SECONDS / world.dt)
    if not math.isclose(stride * world.dt, FRAME_SECONDS, rel_tol=1e-9):
        raise ValueError(
            f"replay conditions need a control step dividing {FRAME_SECONDS} s, got dt={world.dt}"
        )
    return stride


def load_replay(
    conditions: Sequence[str], world: WorldConfig, data_dir: str | None = None
) -> tuple[ReplayData | None, list[tables.ReplayTable]]:
    """The replay data of ``conditions`` for trials of ``world`` (None if none replays), and the
    host tables (for their sizes and provenance)."""
    names = replay_scenes(conditions)
    if not names:
        return None, []
    future = math.ceil(world.num_steps / frame_stride(world)) + 1
    loaded = tables.pad_tables(
        [tables.replay_table(scene, data_dir, future_frames=future) for scene in names]
    )
    first = np.zeros(len(REPLAY_SCENES), np.int32)
    count, start = np.zeros_like(first), 0
    for table in loaded:
        index = REPLAY_SCENES.index(table.scene)
        first[index], count[index] = start, table.num_windows
        start += table.num_windows

    def joined(field):
        return jnp.asarray(np.concatenate([getattr(table, field) for table in loaded]))

    data = ReplayData(
        positions=joined("positions"),
        present=joined("present"),
        center=joined("center"),
        flow=joined("flow"),
        first=jnp.asarray(first),
        count=jnp.asarray(count),
    )
    return data, loaded


def replay_trial_config(
    config: TrialConfig, data: ReplayData | None, crowd: Predictor | None = None
) -> TrialConfig:
    """``config`` with its world widened to the replay ``data`` and the crowd model ``crowd``
    of the sgan-crowd condition (which needs a past of ``PAST_FRAMES``); unchanged if both are
    None."""
    if crowd is not None:
        config = dataclasses.replace(config, crowd=crowd)
    if data is None and crowd is None:
        return config
    stride = frame_stride(config.world)
    future = math.ceil(config.world.num_steps / stride) + 1
    slots, frames = 0, tables.PAST_FRAMES + 1
    if data is not None:
        _, slots, frames, _ = data.positions.shape
    world = dataclasses.replace(
        config.world,
        max_humans=max(config.world.max_humans, slots),
        replay_length=frames,
        replay_stride=stride,
        past_frames=frames - future if data is not None else tables.PAST_FRAMES,
    )
    return dataclasses.replace(config, world=world)


def replay_setup(profile, conditions, predictors, checkpoint, smoke, data_dir):
    """The replay data of the study's conditions (None if none replays) and the report's
    notes on them: the windows and padded crowd size per scene, the people's non-reaction,
    and which S-GAN model each replayed scene was fair for."""
    world = profile.trial_config(profile.predictors[0][0], smoke).world
    data, loaded = load_replay(conditions, world, data_dir)
    if data is None:
        return None, ()
    sizes = ", ".join(
        f"{t.scene} {t.num_windows} windows ({tables.describe(t)['slots']} slots)" for t in loaded
    )
    notes = [
        f"Replay conditions: recorded ETH/UCY test windows ({sizes}); every condition of this run "
        f"is padded to {data.positions.shape[1]} humans (masked). The people walk as recorded "
        "and do not react to the robot (`crowdjax.data.replay`, `crowdjax.sim.scenarios.replay`)."
    ]
    if any(needs_checkpoint(name, profile) for name in predictors):
        notes.append(_replay_model_note(profile, conditions, checkpoint))
    return data, tuple(notes)


def _replay_model_note(profile: Profile, conditions, checkpoint) -> str:
    """The report's note on which S-GAN model each replayed scene was fair for."""
    if checkpoint is not None:
        return (
            f"S-GAN used one checkpoint (`{Path(checkpoint).name}`) for every condition: a "
            "replayed scene is a fair test only if that model never trained on it."
        )
    if profile.checkpoint == "released":
        return (
            "S-GAN is the authors' ETH model: of the replay conditions only replay-eth is a "
            "fair test (the other scenes were in its training data)."
        )
    default = Path(profile_checkpoint(profile, None))
    models = ", ".join(
        f"{c}: `{Path(leave_one_out(c, str(default))).name}`" for c in conditions if is_replay(c)
    )
    return (
        f"S-GAN on replay-<scene> used the leave-one-out model trained without that "
        f"scene ({models}, found beside the default `{default.name}`); the simulated "
        "conditions used the default model."
    )


# --- the sgan-crowd condition, scene files, default wirings -------------------------------


def crowd_setup(profile: Profile, conditions, checkpoint, seed: int):
    """The sgan-crowd condition's crowd model (S-GAN with one sample, the study's checkpoint),
    its parameters and the report's note; ``(None, None, ())`` without that condition."""
    if "sgan-crowd" not in conditions:
        return None, None, ()
    crowd = build_predictor("sgan-1", profile, checkpoint)
    params = predictor_params(crowd, profile, checkpoint, seed)
    note = (
        "sgan-crowd: the humans start at the cooperative corners with a straight 3.2 s past "
        f"and then walk one S-GAN sample (`{Path(profile_checkpoint(profile, checkpoint)).name}`) "
        "0.4 s ahead at every tick, conditioned on everyone's history, the robot's included: "
        "for sgan-20 (same checkpoint) the crowd is its own model. The crowd model runs for "
        "every trial of the run's batch."
    )
    return crowd, params, (note,)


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


# --- the prepared request -----------------------------------------------------------------


def study_params(profile: Profile, replay_data: ReplayData | None = None) -> StudyParams:
    scenario = profile.scenario.replace(replay=replay_data)
    return StudyParams(scenario=scenario, sim=profile.sim, cost=profile.cost)


@dataclasses.dataclass(frozen=True)
class Batch:
    """What every batched call of one request (``run``, ``sweep``, ``dial``, ``show``) shares."""

    profile: Profile
    conditions: tuple[str, ...]
    num_trials: int  # per condition and weight setting
    smoke: bool  # the profile's short CI-sized trials
    chunks: Path | None  # where finished chunks are kept (:func:`chunks_folder`); None: nowhere
    # (label, done, total) trials; a report that repeats ``done`` marks the end of compilation;
    # its ``plan(arms)``, where it has one, is told every arm before any work
    # (:func:`crowdjax.study.announce`)
    progress: Callable[[str, int, int], None] | None = None
    memory_budget_bytes: int = 2 * 2**30
    chunk_trials: int = 512  # trials per chunk, the unit of work of one device
    replay: ReplayData | None = None  # the recorded windows of the replay conditions
    # S-GAN checkpoints other than the predictor's own, per condition (leave-one-out replays)
    checkpoints: tuple[tuple[str, str], ...] = ()
    crowd: Predictor | None = None  # the sgan-crowd condition's crowd model
    crowd_params: Any = None  # its parameters
    episodes: Episodes | None = None  # a scene file's episodes (its condition is in conditions)
    repeats: int = 1  # trials per episode of the scene file
    save_trajectories: bool = False  # keep every trial's steps (:mod:`crowdjax.trajectories`)
    predictors: tuple[tuple[str, Predictor], ...] = ()  # the request's, built, in run order
    notes: tuple[str, ...] = ()  # the report's notes on the conditions and wirings
    checkpoint: str | None = None  # the request's S-GAN checkpoint (None: the profile's)

    def trial_config(self, name: str):
        """Predictor ``name``'s trial shape, its world widened to the replay windows, the
        crowd model and the largest crowd of the conditions (registered ones, a scene file)."""
        config = replay_trial_config(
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

    def checkpoint_for(self, predictor: Predictor, condition: str) -> str | None:
        """The S-GAN checkpoint ``predictor`` runs ``condition`` with, where it is not the
        predictor's own (a leave-one-out replay); None otherwise."""
        return dict(self.checkpoints).get(condition) if predictor.needs_checkpoint else None

    def condition_model(self, name: str, predictor: Predictor, condition: str, seed: int):
        """The predictor and parameters predictor ``name`` (``predictor``, as built for the
        request) runs ``condition`` with: its own, or a leave-one-out checkpoint's
        (:meth:`checkpoint_for`)."""
        own = self.checkpoint_for(predictor, condition)
        if own is not None:
            predictor = build_predictor(name, self.profile, own)
        return predictor, self.params(predictor, seed, own)

    def params(self, predictor: Predictor, seed: int, checkpoint: str | None = None):
        """``predictor``'s parameters (:func:`predictor_params`) with ``checkpoint`` (None: the
        request's)."""
        return predictor_params(predictor, self.profile, checkpoint or self.checkpoint, seed)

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


def prepare(request: Request) -> Batch:
    """Check the whole request and build what its batched calls share, before any trial runs,
    so that a bad name, a missing checkpoint or an empty batch fails at once, not after hours
    of work: a scene file's episodes (:func:`scene_file`), every predictor
    (:func:`build_predictor`), the replay windows (:func:`replay_setup`), the leave-one-out
    S-GAN checkpoints (:func:`leave_one_out_checkpoints`), the sgan-crowd crowd model
    (:func:`crowd_setup`) and the report's notes on them. Finished chunks are kept beside
    ``request.out`` (:func:`chunks_folder`; nowhere without one)."""
    profile, names, checkpoint = request.profile, request.predictors, request.checkpoint
    conditions, num_trials, episodes = request.conditions, request.num_trials, None
    if request.scenes is not None:
        episodes, conditions, num_trials = scene_file(request.scenes, request.repeats, profile)
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    if not names:
        raise ValueError("no predictor given")
    condition_ids(conditions)
    predictors = tuple((name, build_predictor(name, profile, checkpoint)) for name in names)
    replay_data, notes = replay_setup(
        profile, conditions, names, checkpoint, request.smoke, request.data_dir
    )
    crowd, crowd_params, crowd_notes = crowd_setup(profile, conditions, checkpoint, request.seed)
    notes += crowd_notes + scene_file_notes(episodes, request.repeats)
    return Batch(
        profile,
        tuple(conditions),
        num_trials,
        request.smoke,
        None if request.out is None else chunks_folder(request.out),
        request.progress,
        request.memory_budget_bytes,
        request.chunk_trials,
        replay_data,
        leave_one_out_checkpoints(profile, conditions, names, checkpoint),
        crowd,
        crowd_params,
        episodes,
        request.repeats,
        request.save_trajectories,
        predictors,
        notes + wiring_notes(profile, names),
        checkpoint,
    )
