"""The batch: trials x conditions x MPC weight settings in one jitted call per predictor.

``evaluate`` builds, for one predictor, ``f(params, trial_indices (B,), conditions (C,),
weights (W,), ...) -> TrialMetrics`` with axes ``(C, W, B)``: the ``C · W · B`` trials run in
lockstep as one batch (:func:`crowdjax.rollout.run_trials`), jitted once. Trial ``b`` uses
``key_b = fold_in(key(seed), b)``, split into a scene key and a predictor key, the same for every
predictor, condition and weight setting, so every comparison is paired on the same scenes and
the same predictor noise. Trials run in chunks of a fixed size (the last one padded), sized so
that one chunk's intermediate arrays stay under ``memory_budget_bytes``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.config import CostParams, MpcWeights
from crowdjax.metrics import TrialMetrics, snapshot, trial_metrics
from crowdjax.mpc.controller import ControllerInput
from crowdjax.predict import Predictor
from crowdjax.rollout import TrialConfig, run_trial, run_trials
from crowdjax.sim.scenarios import CONDITIONS, ScenarioParams, make_scene
from crowdjax.sim.world import SimParams


@struct.dataclass
class StudyParams:
    """Everything of a study that is not a shape (a pytree, passed as an argument)."""

    scenario: ScenarioParams = struct.field(default_factory=ScenarioParams)
    sim: SimParams = struct.field(default_factory=SimParams)
    cost: CostParams = struct.field(default_factory=CostParams)


def _scene_and_key(key: jax.Array, condition: jax.Array, study: StudyParams, config: TrialConfig):
    """Trial key -> (scene, predictor key): the key splits into a scene key and a predictor key."""
    scene_key, predictor_key = jax.random.split(key)
    return make_scene(scene_key, condition, study.scenario, config.world), predictor_key


def _metrics(record, scene, study: StudyParams, config: TrialConfig) -> TrialMetrics:
    metrics = trial_metrics(
        record,
        scene,
        study.sim.robot_radius,
        study.sim.human_radius,
        config.world.dt,
        config.history_stride,
        config.mpc_horizon,
        config.score_window,
    )
    return metrics._replace(snapshot=_snapshot(record, scene, study, config))


def trial_record(
    predictor: Predictor,
    config: TrialConfig,
    params: Any,
    key: jax.Array,
    condition: jax.Array,
    weights: MpcWeights,
    study: StudyParams,
):
    """The scene and the closed-loop record of the trial with key ``key`` (run alone)."""
    scene, predictor_key = _scene_and_key(key, condition, study, config)
    record = run_trial(
        predictor_key,
        scene,
        study.sim,
        weights,
        study.cost,
        params,
        predictor=predictor,
        config=config,
    )
    return scene, record


def one_trial(
    predictor: Predictor,
    config: TrialConfig,
    params: Any,
    key: jax.Array,
    condition: jax.Array,
    weights: MpcWeights,
    study: StudyParams,
) -> TrialMetrics:
    """Scene, closed loop and metrics of one trial run alone."""
    scene, record = trial_record(predictor, config, params, key, condition, weights, study)
    return _metrics(record, scene, study, config)


def _snapshot(record, scene, study: StudyParams, config: TrialConfig):
    """The recorded prediction ``config.snapshot_record`` and the candidates planned then."""
    index = min(config.snapshot_record, config.num_records - 1)
    step = record.ticks.step[index]
    previous = record.control.velocity[jnp.maximum(step - 1, 0)]
    positions = record.ticks.positions[index]
    inputs = ControllerInput(
        robot_position=positions[0],
        robot_velocity=jnp.where(step > 0, previous, 0.0),
        goal=scene.robot_goal,
        human_position=positions[1:],
        human_velocity=jnp.zeros_like(positions[1:]),
        human_valid=scene.human_valid,
        human_samples=jnp.zeros((1, 1, *positions[1:].shape)),
        ego_samples=jnp.zeros((1, 1, 2)),
        robot_radius=jnp.asarray(study.sim.robot_radius, jnp.float32),
        human_radius=jnp.asarray(study.sim.human_radius, jnp.float32),
    )
    rollouts = config.controller.rollouts(inputs)
    return snapshot(record, scene, rollouts, index, config.history_length)


@functools.lru_cache(maxsize=32)
def make_batch(predictor: Predictor, config: TrialConfig) -> Callable:
    """Jitted ``f(params, key, trial_indices (B,), conditions (C,), weights (W,), study)``
    returning :class:`TrialMetrics` with axes ``(C, W, B)``; ``key = jax.random.key(seed)``.
    Cached, and the seed, the predictor's parameters (a checkpoint) and the weights are
    arguments: one compilation per predictor and trial shape serves every seed, checkpoint
    and weight grid. The ``C · W · B`` trials run in lockstep (:func:`run_trials`)."""

    def batch(params, key, trial_indices, conditions, weights, study):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(trial_indices)
        setup = functools.partial(_scene_and_key, study=study, config=config)
        scenes, predictor_keys = jax.vmap(jax.vmap(setup, in_axes=(0, None)), in_axes=(None, 0))(
            keys, conditions
        )  # (C, B)
        shape = (len(conditions), jax.tree.leaves(weights)[0].shape[0], len(trial_indices))

        def flat(x, axis):  # (C, B, ...) or (W, ...) -> (C · W · B, ...)
            x = jnp.expand_dims(x, axis)
            return jnp.broadcast_to(x, shape + x.shape[3:]).reshape((-1, *x.shape[3:]))

        scenes = jax.tree.map(lambda x: flat(x, 1), scenes)
        weights = jax.tree.map(lambda w: flat(w[None, :], 2), weights)
        with jax.named_scope(f"evaluate_{predictor.name}"):
            records = run_trials(
                flat(predictor_keys, 1),
                scenes,
                study.sim,
                weights,
                study.cost,
                params,
                predictor=predictor,
                config=config,
            )
            metrics = jax.vmap(lambda r, s: _metrics(r, s, study, config))(records, scenes)
        return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), metrics)

    return jax.jit(batch)


class ChunkStore(Protocol):
    """Where :func:`evaluate` keeps finished chunks (host side; see ``crowdjax.study``)."""

    def load(self, begin: int, like: Any) -> Any | None: ...

    def save(self, begin: int, result: Any) -> None: ...


def bytes_per_trial(predictor: Predictor, config: TrialConfig) -> int:
    """A generous estimate of one trial's live arrays: the stored samples of every tick
    (float32 ``(records, K, J, 1 + N, 2)``), their errors and the temporaries of the metrics."""
    agents = config.world.max_humans + 1
    samples = config.num_records * predictor.num_samples * predictor.pred_len * agents * 2
    return 4 * 4 * samples


def condition_ids(names: Sequence[str]) -> jnp.ndarray:
    unknown = [n for n in names if n not in CONDITIONS]
    if unknown:
        raise ValueError(
            f"unknown condition {unknown[0]!r}; expected some of {', '.join(CONDITIONS)}"
        )
    return jnp.asarray([CONDITIONS.index(n) for n in names], jnp.int32)


def stack_weights(settings: Sequence[MpcWeights]) -> MpcWeights:
    """A list of weight settings as one ``MpcWeights`` with a leading ``(W,)`` axis."""
    return jax.tree.map(lambda *v: jnp.asarray(v, jnp.float32), *settings)


def evaluate(
    predictor: Predictor,
    params: Any,
    num_trials: int,
    conditions: Sequence[str],
    weights: MpcWeights,
    config: TrialConfig | None = None,
    study: StudyParams | None = None,
    seed: int = 0,
    memory_budget_bytes: int = 2 * 2**30,
    progress: Callable[[int], None] | None = None,
    store: ChunkStore | None = None,
) -> TrialMetrics:
    """Run ``num_trials`` trials of every condition and weight setting; axes ``(C, W, trials)``.

    ``weights`` has a leading ``(W,)`` axis (:func:`stack_weights`). ``progress(done_trials)``
    is called after every chunk. With a ``store``, every finished chunk is handed to
    ``store.save(begin, result)`` and a chunk the store already holds (``store.load(begin,
    like)``, from an interrupted earlier run of the same request) is not recomputed: the chunk
    size is a function of the request alone, so the result is the same either way.
    """
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    study = StudyParams() if study is None else study
    config = TrialConfig() if config is None else config
    condition_array = condition_ids(conditions)
    settings = len(condition_array) * jax.tree.leaves(weights)[0].shape[0]
    per_chunk = max(1, memory_budget_bytes // (bytes_per_trial(predictor, config) * settings))
    chunk = min(num_trials, per_chunk)
    batch = make_batch(predictor, config)
    key = jax.random.key(seed)
    parts = []
    for begin in range(0, num_trials, chunk):
        indices = jnp.arange(begin, begin + chunk)  # the last chunk overruns, then is cut
        arguments = (params, key, indices, condition_array, weights, study)
        result = None if store is None else store.load(begin, jax.eval_shape(batch, *arguments))
        if result is None:
            result = jax.block_until_ready(batch(*arguments))
            if store is not None:
                store.save(begin, result)
        keep = min(chunk, num_trials - begin)
        parts.append(jax.tree.map(lambda x, keep=keep: x[:, :, :keep], result))
        if progress is not None:
            progress(keep)
    return jax.tree.map(lambda *x: jnp.concatenate(x, axis=2), *parts)
