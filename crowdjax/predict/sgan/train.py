"""Training Social GAN on one leave-one-out split of ETH/UCY (flax-examples shape).

``train_and_evaluate(config, workdir)`` trains, validates (joint best-of-20 ADE/FDE on the val
split), keeps the generator with the best validation ADE and resumes from ``workdir``'s last
training state. The loop follows the original: batches of ``batch_size`` windows (padded to
power-of-two agent buckets, shuffled within and across buckets each epoch), each batch used for
one discriminator step or one generator step, ``d_steps`` then ``g_steps``; an *iteration* is one
such cycle. Randomness: the epoch order comes from ``(seed, epoch)``, the step keys from
``fold_in(key(seed), batch number)``, the validation keys from the seed alone, so a run is
deterministic on one device.

Nothing is lost and no better model is replaced:

- the training state (G and D params, optimiser states, batch counter, loss sums of the log row
  in progress, the best generator and its score) is one file, written atomically every
  ``save_every_minutes`` (at most 1), at every new best model, at the end, and on SIGINT/SIGTERM
  (the current step finishes first; a second signal stops at once, every write being atomic);
- rerunning the same command resumes from it: the same batches and keys follow, validation
  keeps its schedule (every ``eval_every`` iterations or once per epoch, and at the end; a stop
  adds none), so a run interrupted any number of times ends with the same generator and state,
  bit for bit, as one uninterrupted run;
- the best score comes back with the state, and a model already in ``workdir`` with a better
  validation score than the state's (one written without a state) is kept as the best; a model
  file older than the state (a kill between the two writes) is rewritten from the state;
- one training at a time per ``workdir`` (a lock that dies with its process).

Run: ``crowdjax train --scene eth --data DIR --out checkpoints/sgan_eth``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization

from crowdjax.data import SCENES, bucketed_batches, load_split, resolve_data_dir, split_files
from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan.losses import (
    discriminator_loss,
    displacement_errors,
    generator_adversarial_loss,
    variety_loss,
)
from crowdjax.predict.sgan.model import (
    Generator,
    SGANConfig,
    discriminate,
    init_discriminator,
    init_generator,
    relative,
    sample_displacements,
    sample_noise,
)

LOG_FILE = "log.jsonl"
LOCK_FILE = ".train.lock"
CURVES_FILE = "curves.png"
STATE_FORMAT = "crowdjax-sgan-train/2"  # train_state.msgpack holds state, best model and meta
# Fields that may change between the runs of one training (they steer a run, not the result).
RUN_ONLY_FIELDS = ("max_minutes", "stop_after_batches", "save_every_minutes", "data_dir")


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (defaults: the released S-GAN small model's)."""

    scene: str = "eth"
    data_dir: str | None = None
    model: SGANConfig = field(default_factory=SGANConfig)
    batch_size: int = 64  # windows per batch
    best_k: int = 20  # samples in the variety loss
    g_learning_rate: float = 1e-4
    d_learning_rate: float = 1e-3
    g_clip_norm: float = 2.0  # 0: no clipping
    d_clip_norm: float = 0.0
    l2_weight: float = 1.0
    d_steps: int = 1
    g_steps: int = 1
    num_epochs: int = 200
    seed: int = 0
    eval_every: int = 0  # iterations between validations; 0: once per epoch
    num_eval_samples: int = 20
    max_minutes: float | None = None  # wall-clock budget of this run
    stop_after_batches: int | None = None  # stop this run there (tests of resume)
    save_every_minutes: float = 1.0  # at most 1: an interruption never loses more
    min_bucket: int = 4  # smallest padded agent count
    log_every: int = 10  # iterations between loss log rows
    max_train_windows: int | None = None  # smoke runs
    max_val_windows: int | None = None

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)
        values["model"] = self.model.to_dict()
        return values

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        values = dict(values)
        values["model"] = SGANConfig.from_dict(values.get("model", {}))
        return cls(**values)


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.number) and not isinstance(value, bool)


def _integer(low: int, high: float = math.inf):
    return lambda v: _is_int(v) and low <= v <= high, f"an integer in {low}..{high}"


def _finite(low: float, inclusive: bool):
    def ok(v):
        return _is_number(v) and math.isfinite(v) and (v >= low if inclusive else v > low)

    return ok, f"a finite number {'>=' if inclusive else '>'} {low:g}"


def _optional(rule):
    ok, text = rule
    return lambda v: v is None or ok(v), f"None or {text}"


_CONFIG_RULES = {
    "seed": _integer(0, 2**32 - 1),
    "batch_size": _integer(1),
    "best_k": _integer(1),
    "num_epochs": _integer(1),
    "num_eval_samples": _integer(1),
    "min_bucket": _integer(1),
    "log_every": _integer(1),
    "d_steps": _integer(0),
    "g_steps": _integer(0),
    "eval_every": _integer(0),
    "g_learning_rate": _finite(0, inclusive=False),
    "d_learning_rate": _finite(0, inclusive=False),
    "g_clip_norm": _finite(0, inclusive=True),
    "d_clip_norm": _finite(0, inclusive=True),
    "l2_weight": _finite(0, inclusive=True),
    "save_every_minutes": (lambda v: _is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
    "max_minutes": _optional(_finite(0, inclusive=False)),
    "stop_after_batches": _optional(_integer(0)),
    "max_train_windows": _optional(_integer(1)),
    "max_val_windows": _optional(_integer(1)),
}


def check_train_config(config: TrainConfig) -> None:
    """Raise ``ValueError`` naming the first field out of range (before any data is read)."""
    if config.scene not in SCENES:
        raise ValueError(
            f"TrainConfig.scene must be one of {', '.join(SCENES)}, got {config.scene!r}"
        )
    for name, (ok, expected) in _CONFIG_RULES.items():
        value = getattr(config, name)
        if not ok(value):
            raise ValueError(f"TrainConfig.{name} must be {expected}, got {value!r}")
    if config.d_steps + config.g_steps < 1:
        raise ValueError("TrainConfig.d_steps + g_steps must be >= 1")


@flax.struct.dataclass
class TrainState:
    generator: Any  # generator params
    discriminator: Any  # discriminator params
    generator_opt: Any  # optax state
    discriminator_opt: Any


def optimizers(config: TrainConfig):
    def adam(rate, clip):
        parts = [optax.clip_by_global_norm(clip)] if clip > 0 else []
        return optax.chain(*parts, optax.adam(rate))

    return adam(config.g_learning_rate, config.g_clip_norm), adam(
        config.d_learning_rate, config.d_clip_norm
    )


@functools.partial(jax.jit, static_argnums=1)
def init_state(key: jax.Array, config: TrainConfig) -> TrainState:
    """Random networks and fresh optimiser states, as one compiled program."""
    g_key, d_key = jax.random.split(key)
    generator = init_generator(g_key, config.model)
    discriminator = init_discriminator(d_key, config.model)
    g_opt, d_opt = optimizers(config)
    return TrainState(generator, discriminator, g_opt.init(generator), d_opt.init(discriminator))


def split_window(config: SGANConfig, positions: jax.Array):
    """``(B, T+P, N, 2)`` -> observed positions, observed and future displacements."""
    displacements = jax.vmap(relative)(positions)
    obs = config.obs_len
    return positions[:, :obs], displacements[:, :obs], displacements[:, obs:]


def batch_samples(params, key, config: SGANConfig, observed, observed_disp, valid, k: int):
    """``k`` predicted displacements per window ``(B, k, P, N, 2)``; context once per window."""
    keys = jax.random.split(key, observed.shape[0])
    return jax.vmap(lambda kk, d, last, v: sample_displacements(params, kk, config, d, last, v, k))(
        keys, observed_disp, observed[:, -1], valid
    )


def batch_context(params, config: SGANConfig, observed, observed_disp, valid):
    """Encoder + pooling per window: ``(B, N, C)``."""
    model = Generator(config)
    return jax.vmap(
        lambda d, last, v: model.apply({"params": params}, d, last, v, method=Generator.context)
    )(observed_disp, observed[:, -1], valid)


def batch_decode(params, context, config: SGANConfig, noise, observed, observed_disp, valid):
    """Decoder per window and noise sample: ``noise (B, K, N, z) -> (B, K, P, N, 2)``."""
    model = Generator(config)

    def one(c, z, d, last, v):
        return model.apply({"params": params}, c, z, d[-1], last, v, method=Generator.decode)

    over_samples = jax.vmap(one, in_axes=(None, 0, None, None, None))
    return jax.vmap(over_samples)(context, noise, observed_disp, observed[:, -1], valid)


def fake_trajectory(observed, observed_disp, predicted_disp):
    """Full fake trajectories (positions, displacements) ``(B, T+P, N, 2)`` each."""
    future = observed[:, -1:] + jnp.cumsum(predicted_disp, axis=1)
    return (
        jnp.concatenate([observed, future], axis=1),
        jnp.concatenate([observed_disp, predicted_disp], axis=1),
    )


def batch_discriminate(params, config: SGANConfig, positions, displacements, valid):
    """Discriminator logits of a batch of trajectories ``(B, T+P, N, 2)`` (positions and
    displacements, metres) with ``valid (B, N)``: ``(B, N)``."""
    one = jax.vmap(lambda p, x, d, v: discriminate(p, config, x, d, v), in_axes=(None, 0, 0, 0))
    return one(params, positions, displacements, valid)


def discriminator_step_loss(d_params, g_params, key, positions, valid, config: SGANConfig):
    """The discriminator's loss on a batch: real windows ``positions (B, T+P, N, 2)`` against
    one generated future each (no gradient to the generator), with a smoothed real label drawn
    from ``U(0.7, 1.2)`` (as in the original)."""
    noise_key, label_key = jax.random.split(key)
    observed, observed_disp, _ = split_window(config, positions)
    predicted = batch_samples(g_params, noise_key, config, observed, observed_disp, valid, 1)
    fake = fake_trajectory(observed, observed_disp, jax.lax.stop_gradient(predicted[:, 0]))
    real_logits = batch_discriminate(
        d_params, config, positions, jax.vmap(relative)(positions), valid
    )
    fake_logits = batch_discriminate(d_params, config, *fake, valid)
    target = jax.random.uniform(label_key, (), minval=0.7, maxval=1.2)
    return discriminator_loss(real_logits, fake_logits, valid, target)


def _best_and_last_noise(candidates, noise, future_disp, valid):
    """Of ``noise (B, K, N, z)``, the draw whose decoded ``candidates (B, K, P, N, 2)`` come
    closest to ``future_disp (B, P, N, 2)`` (summed squared displacement error over the valid
    agents) and the last draw: ``(B, 2, N, z)``."""
    squared = jnp.sum((candidates - future_disp[:, None]) ** 2, axis=(2, 4))  # (B, K, N)
    best = jnp.argmin(jnp.sum(squared * valid[:, None], axis=-1), axis=1)  # (B,)
    return jnp.stack(
        [jnp.take_along_axis(noise, best[:, None, None, None], 1)[:, 0], noise[:, -1]], axis=1
    )


def generator_step_loss(g_params, d_params, key, positions, valid, config: TrainConfig):
    """Variety loss + adversarial loss, and ``(adversarial, l2)``. The min over ``best_k``
    samples only passes gradient to the best sample, so all ``best_k`` decoders run forward
    without gradient, and the best sample (and the last, for the adversarial term, as in the
    original) is decoded again with gradient from the same noise: the same loss and gradient as
    differentiating through all samples, at about a third of the cost."""
    model = config.model
    noise_key, label_key = jax.random.split(key)
    observed, observed_disp, future_disp = split_window(model, positions)
    batch, num_agents = valid.shape
    noise = jax.vmap(
        lambda k: jax.vmap(lambda kk: sample_noise(kk, model, num_agents))(
            jax.random.split(k, config.best_k)
        )
    )(jax.random.split(noise_key, batch))
    context = batch_context(g_params, model, observed, observed_disp, valid)
    frozen = jax.lax.stop_gradient((g_params, context))
    candidates = batch_decode(*frozen, model, noise, observed, observed_disp, valid)
    chosen = _best_and_last_noise(candidates, noise, future_disp, valid)  # (B, 2, N, noise)
    predicted = batch_decode(
        g_params, context, model, chosen, observed, observed_disp, valid
    )  # (B, 2, P, N, 2)
    l2 = variety_loss(predicted[:, :1], future_disp, valid)
    fake_logits = batch_discriminate(
        d_params, model, *fake_trajectory(observed, observed_disp, predicted[:, -1]), valid
    )
    target = jax.random.uniform(label_key, (), minval=0.7, maxval=1.2)
    adversarial = generator_adversarial_loss(fake_logits, valid, target)
    return adversarial + config.l2_weight * l2, (adversarial, l2)


def evaluation_errors(g_params, key, positions, valid, config: TrainConfig):
    """Error sums (:func:`displacement_errors`) of ``config.num_eval_samples`` predicted futures
    per window of ``positions (B, T+P, N, 2)`` metres."""
    model = config.model
    observed, observed_disp, _ = split_window(model, positions)
    predicted = batch_samples(
        g_params, key, model, observed, observed_disp, valid, config.num_eval_samples
    )
    futures = observed[:, None, -1:] + jnp.cumsum(predicted, axis=2)
    return displacement_errors(futures, positions[:, model.obs_len :], valid)


def make_steps(config: TrainConfig):
    """Jitted ``d_step``, ``g_step`` ``(state, key, positions, valid) -> (state, metrics)`` and
    ``evaluate_batch(generator, key, positions, valid) -> error sums``; built once per config
    (fields that only steer a run do not count)."""
    return _make_steps(dataclasses.replace(config, **{name: None for name in RUN_ONLY_FIELDS}))


@functools.lru_cache(maxsize=8)
def _make_steps(config: TrainConfig):
    g_opt, d_opt = optimizers(config)
    d_loss_fn = functools.partial(discriminator_step_loss, config=config.model)
    g_loss_fn = functools.partial(generator_step_loss, config=config)

    @jax.jit
    def d_step(state: TrainState, key, positions, valid):
        with jax.named_scope("sgan_d_step"):
            loss, grads = jax.value_and_grad(d_loss_fn)(
                state.discriminator, state.generator, key, positions, valid
            )
            updates, opt_state = d_opt.update(grads, state.discriminator_opt, state.discriminator)
            params = optax.apply_updates(state.discriminator, updates)
        return state.replace(discriminator=params, discriminator_opt=opt_state), {"d_loss": loss}

    @jax.jit
    def g_step(state: TrainState, key, positions, valid):
        with jax.named_scope("sgan_g_step"):
            (_, (adversarial, l2)), grads = jax.value_and_grad(g_loss_fn, has_aux=True)(
                state.generator, state.discriminator, key, positions, valid
            )
            updates, opt_state = g_opt.update(grads, state.generator_opt, state.generator)
            params = optax.apply_updates(state.generator, updates)
        return state.replace(generator=params, generator_opt=opt_state), {
            "g_adv": adversarial,
            "g_l2": l2,
        }

    evaluate_batch = jax.jit(functools.partial(evaluation_errors, config=config))
    return d_step, g_step, evaluate_batch


def epoch_batches(windows, config: TrainConfig, epoch: int) -> list:
    """The epoch's batches: windows shuffled, bucketed, then the batches shuffled."""
    rng = np.random.default_rng([config.seed, epoch])
    order = rng.permutation(len(windows))
    batches = list(bucketed_batches(windows, config.batch_size, order, config.min_bucket))
    return [batches[i] for i in rng.permutation(len(batches))]


def validate(evaluate_batch, g_params, batches, key) -> dict[str, float]:
    """Joint and per-agent best-of-k ADE/FDE (metres) over the validation batches."""
    totals = np.zeros(5)
    for number, batch in enumerate(batches):
        sums = evaluate_batch(
            g_params, jax.random.fold_in(key, number), batch.positions, batch.valid
        )
        totals += np.array([float(s) for s in sums])
    count = max(totals[4], 1.0)
    return {
        "val_ade": totals[0] / count,
        "val_fde": totals[1] / count,
        "val_ade_agent": totals[2] / count,
        "val_fde_agent": totals[3] / count,
    }


def _write_log(workdir: Path, records: list[dict]) -> None:
    ckpt.atomic_write(
        workdir / LOG_FILE, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records).encode()
    )


def _read_log(workdir: Path, batches_done: int) -> list[dict]:
    path = workdir / LOG_FILE
    if not path.exists():
        return []
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in records if r.get("batches", 0) <= batches_done]


def read_log(path) -> list[dict]:
    """The rows of a run's ``log.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


# --- the data of a run ------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainData:
    directory: Path
    train: list  # windows
    val: list
    val_batches: list
    batches_per_epoch: int
    sha256: str  # of the train and val files: a resumed run must see the same data


def load_data(config: TrainConfig) -> TrainData:
    directory = resolve_data_dir(config.data_dir)
    train = load_split(directory, config.scene, "train").windows[: config.max_train_windows]
    val = load_split(directory, config.scene, "val").windows[: config.max_val_windows]
    digest = hashlib.sha256()
    for split in ("train", "val"):
        for path in split_files(directory, config.scene, split):
            digest.update(f"{split}/{path.name}\n".encode())
            digest.update(path.read_bytes())
    return TrainData(
        directory,
        train,
        val,
        list(bucketed_batches(val, config.batch_size, None, config.min_bucket)),
        len(epoch_batches(train, config, 0)),
        digest.hexdigest(),
    )


# --- what a resumed run needs: saved as one file ----------------------------------------------


@dataclass
class Progress:
    """The training so far; :func:`save_progress` writes it, :func:`load_progress` reads it."""

    state: TrainState
    batches: int = 0
    best_val_ade: float = math.inf
    best_generator: Any = None  # params of the best model so far
    best_provenance: dict | None = None
    pending: dict[str, list[float]] = field(default_factory=dict)  # losses of the next log row
    records: list[dict] = field(default_factory=list)  # rows of log.jsonl
    wall_minutes: float = 0.0  # of the earlier runs
    runs: int = 0  # earlier runs


def _saved_config(config: TrainConfig) -> dict:
    """The config as recorded: without the fields that only steer one run."""
    return {k: v for k, v in config.to_dict().items() if k not in RUN_ONLY_FIELDS}


def _counters(progress: Progress) -> dict:
    """What a resume needs besides the arrays; a function of the training alone (no clock), so
    an interrupted training's state file equals an uninterrupted one's."""
    best = progress.best_val_ade
    return {
        "batches": progress.batches,
        "best_val_ade": best if math.isfinite(best) else None,
        "best_provenance": progress.best_provenance,
        "pending": {k: [float(x) for x in v] for k, v in progress.pending.items()},
    }


def save_progress(workdir: Path, progress: Progress, run_meta: dict) -> None:
    """The log, then one atomic file with the state, the best generator and the counters, then
    ``train_state.json`` (the counters and ``run_meta``: config, data digest, runs, wall time).
    A kill between the writes leaves log rows beyond the state (dropped on resume) or a json
    one save behind: never a state that does not match its counters."""
    _write_log(workdir, progress.records)
    counters = _counters(progress)
    tree = {
        "state": serialization.to_state_dict(progress.state),
        "counters": np.frombuffer(json.dumps(counters, sort_keys=True).encode(), np.uint8),
    }
    if progress.best_generator is not None:
        tree["best_generator"] = serialization.to_state_dict(progress.best_generator)
    ckpt.atomic_write(workdir / ckpt.TRAIN_STATE_FILE, ckpt.to_bytes(tree))
    ckpt.write_json(
        workdir / ckpt.TRAIN_META_FILE, {"format": STATE_FORMAT, **counters, **run_meta}
    )


def _read_state_file(workdir: Path, template: TrainState):
    """``(state, best generator or None, counters, run meta)``; also reads the first format
    (the state alone, everything else in ``train_state.json``)."""
    path, meta_path = workdir / ckpt.TRAIN_STATE_FILE, workdir / ckpt.TRAIN_META_FILE
    content = ckpt.read_msgpack(path)
    if not (isinstance(content, dict) and set(content) >= {"state", "counters"}):
        meta = ckpt.read_json(meta_path)
        return ckpt.restore_like(template, content, path), None, meta, meta
    try:
        counters = json.loads(bytes(np.asarray(content["counters"], np.uint8)).decode())
    except (TypeError, ValueError) as error:
        raise ckpt.CheckpointError(f"{path}: corrupt training counters ({error})") from None
    state = ckpt.restore_like(template, content["state"], path)
    best = content.get("best_generator")
    if best is not None:
        best = ckpt.restore_like(template.generator, best, path)
    meta = ckpt.read_json(meta_path) if meta_path.exists() else {}
    return state, best, counters, meta


def _check_same_training(workdir: Path, meta: dict, config: TrainConfig, data: TrainData):
    saved = meta.get("train_config", config.to_dict())
    changed = sorted(
        k for k, v in config.to_dict().items() if saved.get(k) != v and k not in RUN_ONLY_FIELDS
    )
    if changed:
        raise ckpt.CheckpointError(
            f"{workdir}: the saved training state used a different config "
            f"(fields {changed}); use another --out or the same options"
        )
    if meta.get("data_sha256", data.sha256) != data.sha256:
        raise ckpt.CheckpointError(
            f"{workdir}: the saved training state used other data (the {config.scene} train/val "
            f"files in {data.directory} differ); use another --out or the same data"
        )


def load_progress(workdir: Path, config: TrainConfig, data: TrainData, template: TrainState):
    """The saved :class:`Progress` of ``workdir``, or ``None`` if it holds no training state."""
    if not any((workdir / name).exists() for name in (ckpt.TRAIN_STATE_FILE, ckpt.TRAIN_META_FILE)):
        return None
    state, best_generator, counters, meta = _read_state_file(workdir, template)
    _check_same_training(workdir, meta, config, data)
    batches = int(counters["batches"])
    best = counters.get("best_val_ade")
    return Progress(
        state=state,
        batches=batches,
        best_val_ade=math.inf if best is None else float(best),
        best_generator=best_generator,
        best_provenance=counters.get("best_provenance"),
        pending={k: list(v) for k, v in counters.get("pending", {}).items()},
        records=_read_log(workdir, batches),
        wall_minutes=float(meta.get("wall_minutes", 0.0)),
        runs=int(meta.get("runs", 0)),
    )


def _model_in(workdir: Path, config: TrainConfig):
    """``(val_ade, checkpoint)`` of the model saved in ``workdir``, ``None`` if none."""
    if not (workdir / ckpt.GENERATOR_FILE).exists():
        return None
    model = ckpt.load_checkpoint(workdir)
    if model.config != config.model:
        raise ckpt.CheckpointError(
            f"{workdir}: holds a model of another configuration; use another --out"
        )
    score = (model.provenance.get("validation") or {}).get("val_ade")
    if not (_is_number(score) and math.isfinite(score)):
        raise ckpt.CheckpointError(
            f"{workdir / ckpt.PROVENANCE_FILE}: the model there has no validation score, so "
            "training could replace a better model; use another --out"
        )
    return float(score), model


def reconcile_best(workdir: Path, config: TrainConfig, progress: Progress) -> None:
    """Make the saved model and the state's best agree, never losing the better one."""
    try:
        found = _model_in(workdir, config)
    except ckpt.CheckpointError:
        if progress.best_generator is None:
            raise
        found = None  # unreadable, but the state holds the best model: rewritten below
    if found is not None and (progress.best_generator is None or found[0] < progress.best_val_ade):
        progress.best_val_ade, model = found
        progress.best_generator, progress.best_provenance = model.params, model.provenance
        return
    if progress.best_generator is None:
        return
    path = workdir / ckpt.GENERATOR_FILE
    same = found is not None and path.read_bytes() == ckpt.to_bytes(progress.best_generator)
    if not (same and found[1].provenance == progress.best_provenance):
        ckpt.save_model(workdir, config.model, progress.best_generator, progress.best_provenance)


# --- one run ----------------------------------------------------------------------------------


@dataclass
class Run:
    """One run of a training: its config, data, compiled steps, progress and clocks."""

    config: TrainConfig
    workdir: Path
    data: TrainData
    steps: tuple  # d_step, g_step, evaluate_batch
    progress: Progress
    started: float = field(default_factory=time.monotonic)
    last_save: float = field(default_factory=time.monotonic)
    epoch: int = -1
    epoch_order: list = field(default_factory=list)  # this epoch's batches
    losses: dict = field(default_factory=dict)  # last logged (for the progress bar)
    val_metrics: dict = field(default_factory=dict)

    @property
    def cycle(self) -> int:
        return self.config.d_steps + self.config.g_steps

    @property
    def total_batches(self) -> int:
        return self.config.num_epochs * self.data.batches_per_epoch

    @property
    def eval_every_batches(self) -> int:
        if self.config.eval_every:
            return self.config.eval_every * self.cycle
        return self.data.batches_per_epoch

    def minutes(self) -> float:
        """Wall minutes of the whole training so far (all runs)."""
        return self.progress.wall_minutes + (time.monotonic() - self.started) / 60


def _remove_torn_writes(workdir: Path) -> None:
    """Temporary files of writes a kill interrupted (under the lock, no writer is left)."""
    names = (LOG_FILE, ckpt.TRAIN_STATE_FILE, ckpt.TRAIN_META_FILE, ckpt.GENERATOR_FILE)
    for name in (*names, ckpt.CONFIG_FILE, ckpt.PROVENANCE_FILE):
        for path in workdir.glob(f".{name}.*"):
            path.unlink(missing_ok=True)


def start_run(config: TrainConfig, workdir: Path, data: TrainData) -> Run:
    """Resume ``workdir``'s training (or start one) and build the steps."""
    _remove_torn_writes(workdir)
    fresh = init_state(jax.random.fold_in(jax.random.PRNGKey(config.seed), 2**31 - 2), config)
    progress = load_progress(workdir, config, data, fresh) or Progress(fresh)
    reconcile_best(workdir, config, progress)
    progress.runs += 1
    return Run(config, workdir, data, make_steps(config), progress)


def _provenance(run: Run, metrics: dict) -> dict:
    batches = run.progress.batches
    return {
        "scene": run.config.scene,
        "data": run.data.directory.name,  # the folder's name; its content is the digest
        "data_sha256": run.data.sha256,
        "train_windows": len(run.data.train),
        "val_windows": len(run.data.val),
        "iterations": batches // run.cycle,
        "batches": batches,
        "epochs": batches / run.data.batches_per_epoch,
        "validation": metrics,
        "commit": ckpt.git_commit(),
        "train_config": _saved_config(run.config),
        "versions": {"jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__},
    }


def save(run: Run) -> None:
    run_meta = {
        "train_config": _saved_config(run.config),
        "data_sha256": run.data.sha256,
        "wall_minutes": run.minutes(),
        "runs": run.progress.runs,
    }
    save_progress(run.workdir, run.progress, run_meta)
    run.last_save = time.monotonic()


def _validation_key(config: TrainConfig) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(config.seed), 2**31 - 1)


def run_validation(run: Run) -> None:
    """Validate; a new best is saved (state first, then the model files)."""
    progress = run.progress
    metrics = validate(
        run.steps[2], progress.state.generator, run.data.val_batches, _validation_key(run.config)
    )
    progress.records.append(
        {
            "kind": "val",
            "batches": progress.batches,
            "iteration": progress.batches // run.cycle,
            "epoch": progress.batches / run.data.batches_per_epoch,
            **metrics,
            "minutes": run.minutes(),
        }
    )
    run.val_metrics = metrics
    if metrics["val_ade"] < progress.best_val_ade:
        progress.best_val_ade = metrics["val_ade"]
        progress.best_generator = progress.state.generator
        progress.best_provenance = _provenance(run, metrics)
        save(run)
        ckpt.save_model(
            run.workdir, run.config.model, progress.best_generator, progress.best_provenance
        )


def train_batch(run: Run) -> None:
    """One discriminator or generator step on the next batch."""
    progress, config = run.progress, run.config
    epoch, position = divmod(progress.batches, run.data.batches_per_epoch)
    if epoch != run.epoch:
        run.epoch, run.epoch_order = epoch, epoch_batches(run.data.train, config, epoch)
    batch = run.epoch_order[position]
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), progress.batches)
    d_step, g_step, _ = run.steps
    step = d_step if progress.batches % run.cycle < config.d_steps else g_step
    progress.state, metrics = step(progress.state, key, batch.positions, batch.valid)
    for name, value in metrics.items():
        progress.pending.setdefault(name, []).append(value)
    progress.batches += 1


def _log_losses(run: Run) -> None:
    progress = run.progress
    run.losses = {k: float(np.mean([float(x) for x in v])) for k, v in progress.pending.items()}
    progress.pending = {}
    progress.records.append(
        {
            "kind": "train",
            "batches": progress.batches,
            "iteration": progress.batches // run.cycle,
            "epoch": progress.batches / run.data.batches_per_epoch,
            **run.losses,
        }
    )


def _show(bar, run: Run) -> None:
    shown = {
        **run.losses,
        **{k: run.val_metrics[k] for k in ("val_ade", "val_fde") if k in run.val_metrics},
    }
    bar.update(1)
    bar.set_postfix({k: f"{v:.3f}" for k, v in shown.items()}, refresh=False)


def after_batch(run: Run, bar) -> None:
    """Log row, progress bar, validation and the periodic save, each on its schedule."""
    batches = run.progress.batches
    if batches % run.cycle == 0:
        if (batches // run.cycle) % run.config.log_every == 0:
            _log_losses(run)
        if bar is not None:
            _show(bar, run)
    if batches % run.eval_every_batches == 0 or batches == run.total_batches:
        run_validation(run)
    if time.monotonic() - run.last_save > 60 * run.config.save_every_minutes:
        save(run)


def stop_status(run: Run, interrupt: Interrupt) -> str | None:
    """Why the run stops before its next batch, or ``None``."""
    config, batches = run.config, run.progress.batches
    if interrupt.signal is not None:
        return "interrupted"
    if batches >= run.total_batches:
        return "finished"
    if config.stop_after_batches is not None and batches >= config.stop_after_batches:
        return "stopped"
    if config.max_minutes is not None and time.monotonic() - run.started > 60 * config.max_minutes:
        return "out of time"
    return None


def train_loop(run: Run, interrupt: Interrupt, bar=None) -> str:
    """Batches until done, out of time or interrupted; then the state is saved."""
    while (status := stop_status(run, interrupt)) is None:
        train_batch(run)
        after_batch(run, bar)
    save(run)
    return status


# --- signals, lock, progress bar --------------------------------------------------------------


@dataclass
class Interrupt:
    """Set by the first SIGINT/SIGTERM during training (its number)."""

    signal: int | None = None


@contextlib.contextmanager
def interrupt_requests(signals=(signal.SIGINT, signal.SIGTERM)):
    """Handle ``signals`` for the duration: the first asks the loop to save and stop after the
    current step, a second stops at once (``KeyboardInterrupt``). The previous handlers come
    back afterwards. Outside the main thread signals cannot be caught: nothing is installed."""
    request = Interrupt()

    def handler(number, frame):
        if request.signal is not None:
            raise KeyboardInterrupt
        request.signal = number
        print(
            f"{signal.Signals(number).name}: finishing the current step, then saving "
            "(again to stop at once)",
            file=sys.stderr,
            flush=True,
        )

    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    previous = {number: signal.getsignal(number) for number in signals}
    try:
        for number in signals:
            signal.signal(number, handler)
        yield request
    finally:
        for number, old in previous.items():
            signal.signal(number, old)


@contextlib.contextmanager
def workdir_lock(workdir: Path):
    """One training per ``workdir`` at a time: an ``flock`` on a lock file, which dies with its
    process however it ends; the file is removed on exit (the inode check makes that safe)."""
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / LOCK_FILE
    while True:
        handle = open(path, "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise ckpt.CheckpointError(
                f"{workdir}: another training is writing there; wait for it or use another --out"
            ) from None
        with contextlib.suppress(FileNotFoundError):
            if os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino:
                break  # locked the file that is still there (not one a finishing run removed)
        handle.close()
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        handle.close()


@contextlib.contextmanager
def _progress_bar(run: Run, enabled: bool):
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(
        total=run.total_batches // run.cycle,
        initial=run.progress.batches // run.cycle,
        desc=f"sgan {run.config.scene}",
        mininterval=5.0,
        dynamic_ncols=True,
    )
    try:
        yield bar
    finally:
        bar.close()


def train_and_evaluate(
    config: TrainConfig, workdir: str | os.PathLike, progress: bool = True
) -> dict:
    """Train (or resume) S-GAN for ``config.scene``; checkpoints and logs go to ``workdir``.

    Returns the provenance of the best model so far (iterations, validation metrics, ...) with
    ``status`` (finished, stopped, out of time, interrupted), ``batches_done``,
    ``total_batches`` and, if interrupted, ``signal`` (its name).
    """
    check_train_config(config)
    workdir = Path(workdir)
    data = load_data(config)
    with workdir_lock(workdir):
        run = start_run(config, workdir, data)
        with interrupt_requests() as interrupt, _progress_bar(run, progress) as bar:
            status = train_loop(run, interrupt, bar)
    result = dict(run.progress.best_provenance or {})
    result.update(
        status=status,
        batches_done=run.progress.batches,
        total_batches=run.total_batches,
        wall_minutes=run.minutes(),
    )
    if interrupt.signal is not None:
        result["signal"] = signal.Signals(interrupt.signal).name
    return result
