"""The batch: trials x conditions x MPC weight settings in one jitted call per predictor.

``evaluate`` builds, for one predictor, ``f(params, trial_indices (B,), conditions (C,),
weights (W,), ...) -> TrialMetrics`` with axes ``(C, W, B)``, jitted once: condition after
condition, its ``W · B`` trials run in lockstep as one batch
(:func:`crowdjax.rollout.run_trials`). Trial ``b`` uses ``key_b = fold_in(key(seed), b)``,
split into a scene key and a predictor key, the same for every predictor, condition and weight
setting, so every comparison is paired on the same scenes and the same predictor noise. Trials run in chunks of a fixed size (the last one padded), sized so
that one chunk's intermediate arrays stay under ``memory_budget_bytes``.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from crowdjax.config import MpcWeights, StudyParams
from crowdjax.metrics import TrialMetrics, social_metrics, trajectory, trial_metrics
from crowdjax.predict import Predictor
from crowdjax.predict.host import host_errors
from crowdjax.rollout import TrialConfig, run_trial, run_trials
from crowdjax.sim.scenarios import (
    REPLAY_SCENES,
    condition_names,
    get_condition,
    is_replay,
    make_scene,
)
from crowdjax.sim.world import humans_without_robot


def scene_and_key(
    key: jax.Array,
    condition: jax.Array,
    study: StudyParams,
    config: TrialConfig,
    trial: jax.Array | int = 0,
):
    """Trial key -> (scene, predictor key): the key splits into a scene key and a predictor key
    (``trial``: the trial's index, which picks a scene file's episode)."""
    scene_key, predictor_key = jax.random.split(key)
    scene = make_scene(scene_key, condition, study.scenario, config.world, trial)
    return scene, predictor_key


def _metrics(record, scene, study: StudyParams, config: TrialConfig, alone) -> TrialMetrics:
    """The trial's :class:`TrialMetrics`, its social ones against ``alone`` (the scene's
    :func:`humans_without_robot`)."""
    metrics = trial_metrics(
        record,
        scene,
        study.sim.robot_radius,
        study.sim.human_radius,
        config.world.dt,
        config.history_stride,
        config.mpc_horizon,
        config.score_window,
        config.history_length,
    )
    social = social_metrics(
        record,
        scene,
        study.sim.robot_radius,
        study.sim.human_radius,
        config.world.dt,
        metrics.path_length,
        alone,
    )
    kept = trajectory(record, scene) if config.keep_trajectories else None
    return metrics._replace(trajectory=kept, **social)


def trial_record(
    predictor: Predictor,
    config: TrialConfig,
    params: Any,
    key: jax.Array,
    condition: jax.Array,
    weights: MpcWeights,
    study: StudyParams,
    trial: jax.Array | int = 0,
):
    """The scene and the closed-loop record of the trial with key ``key`` (run alone;
    ``trial``: its index, which picks a scene file's episode)."""
    scene, predictor_key = scene_and_key(key, condition, study, config, trial)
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


def _batch(predictor: Predictor, config: TrialConfig) -> Callable:
    """Jitted ``f(params, key, trial_indices (B,), conditions (C,), weights (W,), study)``
    returning :class:`TrialMetrics` with axes ``(C, W, B)``; ``key = jax.random.key(seed)``.
    The seed, the predictor's parameters (a checkpoint) and the weights are arguments: one
    compilation per predictor and trial shape serves every seed, checkpoint and weight grid.
    The conditions run one after another (a ``lax.map``), the ``W · B`` trials of each in
    lockstep (:func:`run_trials`) until its own longest trial ends: a condition of short trials
    does not wait for one of long trials (one loop, compiled once, serves them all). Where
    ``predictor.per_setting_params``, ``params`` has a ``(W,)`` axis aligned with ``weights``
    (setting ``w`` runs with ``params[w]``: a sweep of the predictor's parameters)."""

    def batch(params, key, trial_indices, conditions, weights, study):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(trial_indices)
        setup = functools.partial(scene_and_key, study=study, config=config)
        shape = (jax.tree.leaves(weights)[0].shape[0], len(trial_indices))

        def flat(x, axis):  # (B, ...) or (W, ...) -> (W · B, ...)
            x = jnp.expand_dims(x, axis)
            return jnp.broadcast_to(x, shape + x.shape[2:]).reshape((-1, *x.shape[2:]))

        lane_weights = jax.tree.map(lambda w: flat(w, 1), weights)
        lane_params = params
        if predictor.per_setting_params:  # (W, ...) like the weights
            lane_params = jax.tree.map(lambda p: flat(p, 1), params)

        def one_condition(condition):  # its W · B trials in lockstep, until they all end
            scenes, predictor_keys = jax.vmap(
                lambda k, c, t: setup(k, c, trial=t), in_axes=(0, None, 0)
            )(keys, condition, trial_indices)
            scenes = jax.tree.map(lambda x: flat(x, 0), scenes)
            records = run_trials(
                flat(predictor_keys, 0),
                scenes,
                study.sim,
                lane_weights,
                study.cost,
                lane_params,
                predictor=predictor,
                config=config,
            )
            with jax.named_scope("robot_free"):  # each scene once, as long as the longest trial
                alone = humans_without_robot(
                    jax.tree.map(lambda x: x.reshape(shape + x.shape[1:])[0], scenes),
                    study.sim,
                    config.world,
                    records.control.world.active.sum(axis=1).max(),
                )
                alone = jax.tree.map(lambda x: flat(x, 0), alone)
            with jax.named_scope("metrics"):
                metrics = jax.vmap(lambda r, s, a: _metrics(r, s, study, config, a))(
                    records, scenes, alone
                )
            return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), metrics)

        with jax.named_scope(f"evaluate_{predictor.name}"):
            return jax.lax.map(one_condition, conditions)

    return batch


def make_device_batch(predictor: Predictor, config: TrialConfig, devices: tuple) -> Callable:
    """:func:`_device_batch`, cached by the predictor (static structure and pure functions,
    hashable: every checkpoint of a shape is one key, its weights are ``params``)."""
    return _device_batch(predictor, config, devices)


@functools.lru_cache(maxsize=32)
def _device_batch(predictor: Predictor, config: TrialConfig, devices: tuple) -> Callable:
    """The batch of ``len(devices)`` chunks at once, chunk ``d`` on device ``d``: ``f(params,
    key, trial_indices (D, B), conditions, weights, study)`` -> axes ``(D, C, W, B)``.

    A ``shard_map`` over a mesh of the devices: every device runs the one-chunk program on its
    own chunk, the same program whatever the number of devices, so a chunk's results do not
    depend on how many devices share the work. Under ``jax.distributed`` the mesh spans every
    process's devices."""
    batch = _batch(predictor, config)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("chunks",))
    chunks, everywhere = jax.sharding.PartitionSpec("chunks"), jax.sharding.PartitionSpec()

    def on_device(params, key, trial_indices, conditions, weights, study):
        result = batch(params, key, trial_indices[0], conditions, weights, study)
        return jax.tree.map(lambda x: x[None], result)

    mapped = jax.shard_map(
        on_device,
        mesh=mesh,
        in_specs=(everywhere, everywhere, chunks, everywhere, everywhere, everywhere),
        out_specs=chunks,
        check_vma=False,  # the loops' carries start unsharded; nothing is communicated
    )
    return jax.jit(mapped)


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


def chunk_size(
    predictor: Predictor,
    config: TrialConfig,
    num_trials: int,
    settings: int,
    memory_budget_bytes: int,
    chunk_trials: int,
) -> int:
    """Trials per chunk of a request of ``num_trials`` trials and ``settings`` weight settings:
    at most ``chunk_trials``, fewer where one condition's live arrays (``settings`` per trial:
    one condition's trials are alive at a time, :func:`_batch`) would pass
    ``memory_budget_bytes``."""
    per_chunk = max(1, memory_budget_bytes // (bytes_per_trial(predictor, config) * settings))
    return min(num_trials, per_chunk, chunk_trials)


def condition_ids(names: Sequence[str]) -> jnp.ndarray:
    """The ids of registered conditions (:func:`crowdjax.sim.scenarios.condition_names`)."""
    known = condition_names()
    if not names:
        raise ValueError(f"no condition given; expected some of {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown condition {unknown[0]!r}; expected some of {', '.join(known)}")
    return jnp.asarray([get_condition(n).id for n in names], jnp.int32)


def _check_replay(conditions: Sequence[str], data) -> None:
    """A replay condition needs its scene's recorded windows in the study's scenario."""
    for name in conditions:
        if not is_replay(name):
            continue
        index = REPLAY_SCENES.index(name.removeprefix("replay-"))
        if data is None or int(data.count[index]) == 0:
            raise ValueError(
                f"{name}: no recorded windows of its scene in the study (replay conditions need "
                "ETH/UCY data: crowdjax.request.load_replay, or --data DIR / $CROWDJAX_DATA)"
            )


def stack_weights(settings: Sequence[MpcWeights]) -> MpcWeights:
    """A list of weight settings as one ``MpcWeights`` with a leading ``(W,)`` axis."""
    return jax.tree.map(lambda *v: jnp.asarray(v, jnp.float32), *settings)


def as_settings(weights):
    """``weights`` with a leading ``(W,)`` axis: stacked settings as they are, one setting of
    scalars as ``W = 1``."""
    if all(jnp.ndim(x) == 0 for x in jax.tree.leaves(weights)):
        return stack_weights([weights])
    return weights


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
    chunk_trials: int = 512,
    trajectories: Callable[[int, Any], None] | None = None,
) -> TrialMetrics:
    """Run ``num_trials`` trials of every condition and weight setting; axes ``(C, W, trials)``,
    host (numpy) arrays: each chunk comes to the host once, when it is computed (one
    ``device_get``), and stays there (stored, cut, concatenated).

    ``weights`` has a leading ``(W,)`` axis (:func:`stack_weights`); one setting of scalars is
    taken as ``W = 1``. ``progress(done_trials)``
    is called after every chunk, and ``progress(0)`` once before, when the program of the first
    chunk to compute is compiled (or read from the compilation cache) and that chunk starts:
    what came before is compilation, what comes after runs trials. With a ``store``, every
    finished chunk is handed to ``store.save(begin, result)`` and a chunk the store already
    holds (``store.load(begin, like)``, from an interrupted earlier run of the same request) is
    not recomputed.

    Chunks hold at most ``chunk_trials`` trials (fewer where ``memory_budget_bytes`` demands)
    and run one per device (:func:`make_device_batch`); in one process, a last group of fewer
    chunks than devices runs on as many devices as it has chunks (no device computes trials
    that are cut). The chunk size is a function of the request alone, never of the devices:
    the same request gives byte-identical results on one device or many, resumed or not.

    Where ``config.keep_trajectories``, each chunk's :class:`~crowdjax.metrics.Trajectory`
    (axes ``(C, W, trials of the chunk, T, ...)``) is handed to ``trajectories(begin,
    trajectory)`` in trial order and left out of the result, so that the memory the
    trajectories need is one chunk's, whatever the number of trials.
    """
    if num_trials < 1:
        raise ValueError(f"num_trials must be at least 1, got {num_trials}")
    if jax.process_count() > 1:
        store = None  # processes must agree on what to compute: no resuming across hosts
    study = StudyParams() if study is None else study
    config = TrialConfig() if config is None else config
    condition_array = condition_ids(conditions)
    _check_replay(conditions, study.scenario.replay)
    weights = as_settings(weights)
    settings = jax.tree.leaves(weights)[0].shape[0]
    chunk = chunk_size(predictor, config, num_trials, settings, memory_budget_bytes, chunk_trials)
    devices = tuple(jax.devices())
    key = jax.random.key(seed)
    begins = list(range(0, num_trials, chunk))
    arguments = (params, key, condition_array, weights, study)

    # The fit is checked with the first group's program: traced once, not twice.
    first = _group_devices(devices, len(begins), 0)
    _check_results_fit(
        make_device_batch(predictor, config, first), len(first), chunk, num_trials, arguments
    )
    parts, started = [], []

    def start() -> None:  # a chunk to compute, its program ready: reported for the first one
        if not started:
            started.append(True)
            if progress is not None:
                progress(0)

    for group in range(0, len(begins), len(devices)):
        used = _group_devices(devices, len(begins), group)
        batch = make_device_batch(predictor, config, used)
        starts = [begins[group] + chunk * d for d in range(len(used))]
        results = _group(batch, store, starts, chunk, arguments, start)
        for begin, result in zip(starts, results):
            if begin < num_trials:
                keep = min(chunk, num_trials - begin)
                parts.append(_requested_part(result, begin, keep, trajectories))
                if progress is not None:
                    progress(keep)
    return jax.tree.map(lambda *x: np.concatenate(x, axis=2), *parts)


def _group_devices(devices: tuple, num_chunks: int, group: int) -> tuple:
    """The devices of the group of chunks that begins with chunk ``group``, one chunk each. Past
    the last chunk, several processes must still run one program together (their overrunning
    chunks are cut); one process uses fewer devices."""
    if jax.process_count() > 1:
        return devices
    return devices[: min(len(devices), num_chunks - group)]


def _requested_part(result, begin: int, keep: int, trajectories) -> TrialMetrics:
    """The first ``keep`` trials of the chunk that begins at trial ``begin`` (those of the
    request: the padding of a last chunk cut), axes ``(C, W, keep)``; its trajectories, if kept,
    handed to ``trajectories(begin, trajectory)`` (where given) and left out."""
    result = jax.tree.map(lambda x: x[:, :, :keep], result)
    if result.trajectory is not None:
        if trajectories is not None:
            trajectories(begin, result.trajectory)
        result = result._replace(trajectory=None)
    return result


def _check_results_fit(batch, num_devices: int, chunk: int, num_trials: int, arguments) -> None:
    """Refuse, before any trial runs, a request whose per-trial results would not fit in half
    of this machine's memory (the chunks' working memory is bounded; their results are kept)."""
    params, key, conditions, weights, study = arguments
    indices = jax.ShapeDtypeStruct((num_devices, chunk), jnp.int32)
    shapes = jax.eval_shape(batch, params, key, indices, conditions, weights, study)
    per_trial = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))
    per_trial /= num_devices * chunk
    needed = per_trial * num_trials
    try:
        available = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2
    except (ValueError, OSError, AttributeError):
        return
    if needed > available:
        raise ValueError(
            f"{num_trials} trials would keep {needed / 2**30:.1f} GiB of results per predictor "
            f"({per_trial / 1024:.1f} KiB per trial for these settings); this machine has "
            f"{2 * available / 2**30:.0f} GiB: run fewer trials per call"
        )


def _group(batch, store, starts, chunk, arguments, start: Callable[[], None]):
    """The results of the chunks beginning at ``starts`` (one per device), from the store where
    it has them, else computed together (and saved); ``start()`` when they are computed, after
    their program is compiled (a no-op when it is already)."""
    params, key, conditions, weights, study = arguments
    indices = np.arange(chunk)[None, :] + np.asarray(starts)[:, None]
    arguments = (params, key, indices, conditions, weights, study)
    like = jax.eval_shape(batch, *arguments)
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), like)
    stored = [None if store is None else store.load(begin, like) for begin in starts]
    if any(result is None for result in stored):
        batch.lower(*arguments).compile()  # the call below reuses it: compiled once
        start()
        with host_errors():  # a host predictor's error as its one line, not JAX's report
            computed = batch(*arguments)
            if jax.process_count() > 1:  # every process gets every chunk (jax.distributed)
                computed = multihost_utils.process_allgather(computed, tiled=True)
            computed = jax.device_get(computed)
        for d, begin in enumerate(starts):
            if stored[d] is None:
                stored[d] = jax.tree.map(lambda x, d=d: x[d], computed)
                if store is not None:
                    store.save(begin, stored[d])
    return stored
