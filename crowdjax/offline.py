"""The offline prediction benchmark on ETH/UCY (the paper's Fig. 2 and the ADE/FDE table).

Each scene's test windows are padded into agent-count buckets; one jitted, window-vmapped call per
predictor and bucket predicts ``num_samples`` futures from the 8 observed positions and scores
them against the ``pred_len`` true ones (:func:`crowdjax.metrics.displacement_errors`). Windows are
Social-GAN's, ``8 + pred_len`` frames: 20 by default (12 predicted steps); with one S-GAN
checkpoint for every scene (``checkpoint=``, e.g. the paper authors' ``.pt``) the checkpoint's own
``pred_len`` (8 for the authors' model: 16-frame windows), unless ``pred_len`` is given. Every
predictor of a run predicts the same number of steps on the same windows. Window ``w`` of a
scene uses the key ``fold_in(fold_in(seed_key, scene_index), w)``, the same for every predictor.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.data import OBS_LEN, PRED_LEN, SCENES, WindowSet, bucketed_batches, load_split
from crowdjax.metrics import DisplacementErrors, displacement_errors
from crowdjax.predict import Predictor, get_predictor, load_params
from crowdjax.request import Request


class OfflineResult(NamedTuple):
    """Per pedestrian-trajectory errors of one predictor on one scene's test split.

    Fields of ``errors`` hold the real trajectories only: ``(n,)`` or ``(n, 12)`` (steps last).
    """

    scene: str
    predictor: str
    num_samples: int
    errors: DisplacementErrors


def _window_errors(predictor: Predictor, params, key, positions, valid):
    samples = predictor.predict(params, key, positions[:OBS_LEN], valid)
    return displacement_errors(samples, positions[OBS_LEN:], valid)


def make_batch_evaluator(predictor: Predictor) -> Callable:
    """``f(params, keys (B,), positions (B, 8 + P, N, 2), valid (B, N)) -> DisplacementErrors``."""
    return jax.jit(
        jax.vmap(lambda p, k, x, v: _window_errors(predictor, p, k, x, v), in_axes=(None, 0, 0, 0))
    )


def evaluate_windows(
    predictor: Predictor,
    params,
    windows: WindowSet,
    key: jax.Array,
    batch_size: int = 128,
    evaluator: Callable | None = None,
    on_batch: Callable[[int], None] | None = None,
) -> DisplacementErrors:
    """Errors of every real pedestrian-trajectory of ``windows``, in window order.

    Per-step fields come back as ``(n, T)``.
    """
    evaluator = evaluator or make_batch_evaluator(predictor)
    parts, order = [], []
    for batch in bucketed_batches(windows.windows, batch_size):
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.maximum(batch.index, 0))
        result = evaluator(params, keys, batch.positions, batch.valid)
        real = batch.valid & (batch.index[:, None] >= 0)
        parts.append(
            result._replace(
                steps_min=jnp.swapaxes(result.steps_min, 1, 2),
                steps_mean=jnp.swapaxes(result.steps_mean, 1, 2),
            )
        )
        order.append((batch.index, real))
        if on_batch is not None:
            on_batch(int((batch.index >= 0).sum()))
    # Gather the real trajectories, ordered by window index then pedestrian.
    rows = []
    for part, (_, real) in zip(parts, order):
        rows.append(jax.tree.map(lambda a, real=real: a[real], part))
    merged = jax.tree.map(lambda *a: jnp.concatenate(a), *rows)
    window_of_row = jnp.concatenate(
        [jnp.broadcast_to(jnp.asarray(index)[:, None], real.shape)[real] for index, real in order]
    )
    permutation = jnp.argsort(window_of_row, stable=True)
    return jax.tree.map(lambda a: a[permutation], merged)


def run_offline(
    request: Request,
    scenes: Iterable[str] = SCENES,
    checkpoint_root: str = "checkpoints",
    batch_size: int = 128,
    pred_len: int | None = None,
) -> list[OfflineResult]:
    """Evaluate every predictor of ``request`` on every scene's test split (ETH/UCY from
    ``request.data_dir``, keys from ``request.seed``).

    Predictors that load a checkpoint (S-GAN) load ``{checkpoint_root}/sgan_{scene}`` (the
    model that did not see the scene) or, if given, ``request.checkpoint`` (a checkpoint
    directory or a Social-GAN ``.pt``) for every scene. ``pred_len``: predicted steps (windows of ``8 + pred_len``
    frames); default the checkpoint's own pred_len if given, else 12.
    ``request.progress(label, done_windows, total_windows)`` is called after every batch.
    """
    data_dir, seed, checkpoint, progress = (
        request.data_dir,
        request.seed,
        request.checkpoint,
        request.progress,
    )
    predictors = request.predictors
    predictors, scenes = list(predictors), list(scenes)
    for scene in scenes:
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; expected some of {', '.join(SCENES)}")
    if checkpoint is not None:
        from crowdjax.predict.sgan.predictor import load_model

        checkpoint = load_model(checkpoint)
    if pred_len is None:
        pred_len = PRED_LEN if checkpoint is None else checkpoint.config.pred_len
    if isinstance(pred_len, bool) or not isinstance(pred_len, int) or pred_len < 1:
        raise ValueError(f"pred_len must be a positive integer, got {pred_len!r}")
    base_key = jax.random.key(seed)
    splits = {scene: load_split(data_dir, scene, "test", OBS_LEN, pred_len) for scene in scenes}
    results = []
    for name in predictors:
        loads = get_predictor(name, pred_len=pred_len).needs_checkpoint
        shared_predictor = None
        if not loads or checkpoint is not None:
            options = {"checkpoint": checkpoint} if loads else {}
            shared_predictor = get_predictor(name, pred_len=pred_len, **options)
            if shared_predictor.needs_future:
                raise ValueError(
                    f"{name} needs the true future (a closed-loop predictor): offline scores "
                    "predictions from histories alone"
                )
        evaluator = None if shared_predictor is None else make_batch_evaluator(shared_predictor)
        for scene in scenes:
            if shared_predictor is None:
                source = f"{checkpoint_root}/sgan_{scene}"
                predictor = get_predictor(name, checkpoint=source, pred_len=pred_len)
                scene_evaluator = make_batch_evaluator(predictor)
            else:
                source, predictor, scene_evaluator = checkpoint, shared_predictor, evaluator
            params = load_params(predictor, source, jax.random.key(seed))
            windows = splits[scene]
            scene_key = jax.random.fold_in(base_key, SCENES.index(scene))
            done, total = [0], len(windows)

            def on_batch(count, label=f"{name} {scene}", total=total, done=done):
                done[0] += count
                if progress is not None:
                    progress(label, done[0], total)

            errors = evaluate_windows(
                predictor, params, windows, scene_key, batch_size, scene_evaluator, on_batch
            )
            results.append(OfflineResult(scene, name, predictor.num_samples, errors))
    return results
