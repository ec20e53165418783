"""Training Social GAN on one leave-one-out split of ETH/UCY (flax-examples shape).

``train_and_evaluate(config, workdir)`` trains, validates (joint best-of-20 ADE/FDE on the val
split), keeps the generator with the best validation ADE and resumes from ``workdir``'s last
training state. The loop follows the original: batches of ``batch_size`` windows (padded to
power-of-two agent buckets, shuffled within and across buckets each epoch), each batch used for
one discriminator step or one generator step, ``d_steps`` then ``g_steps``; an *iteration* is one
such cycle. Randomness: the epoch order comes from ``(seed, epoch)``, the step keys from
``fold_in(key(seed), batch number)``, so a run is deterministic on one device and a resumed run
continues exactly where the killed one left off.

Run: ``crowdjax train --scene eth --data DIR --out checkpoints/sgan_eth``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax

from crowdjax.data import bucketed_batches, load_split, resolve_data_dir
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
RUN_ONLY_FIELDS = ("max_minutes", "stop_after_batches")  # may change between resumed runs
CURVES_FILE = "curves.png"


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
    save_every_minutes: float = 2.0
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


def init_state(key: jax.Array, config: TrainConfig) -> TrainState:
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


def make_steps(config: TrainConfig):
    """Jitted ``d_step``, ``g_step`` ``(state, key, positions, valid) -> (state, metrics)`` and
    ``evaluate_batch(generator, key, positions, valid) -> error sums``; built once per config
    (fields that only steer a run do not count)."""
    return _make_steps(
        dataclasses.replace(config, max_minutes=None, stop_after_batches=None, data_dir=None)
    )


@functools.lru_cache(maxsize=8)
def _make_steps(config: TrainConfig):
    model = config.model
    g_opt, d_opt = optimizers(config)
    discriminate_batch = jax.vmap(
        lambda p, x, d, v: discriminate(p, model, x, d, v), in_axes=(None, 0, 0, 0)
    )

    def d_loss_fn(d_params, g_params, key, positions, valid):
        noise_key, label_key = jax.random.split(key)
        observed, observed_disp, _ = split_window(model, positions)
        predicted = batch_samples(g_params, noise_key, model, observed, observed_disp, valid, 1)
        fake = fake_trajectory(observed, observed_disp, jax.lax.stop_gradient(predicted[:, 0]))
        real_logits = discriminate_batch(d_params, positions, jax.vmap(relative)(positions), valid)
        fake_logits = discriminate_batch(d_params, *fake, valid)
        target = jax.random.uniform(label_key, (), minval=0.7, maxval=1.2)
        return discriminator_loss(real_logits, fake_logits, valid, target)

    def g_loss_fn(g_params, d_params, key, positions, valid):
        """Variety loss + adversarial loss. The min over ``best_k`` samples only passes
        gradient to the best sample, so all ``best_k`` decoders run forward without gradient,
        and the best sample (and the last, for the adversarial term, as in the original) is
        decoded again with gradient from the same noise: the same loss and gradient as
        differentiating through all samples, at about a third of the cost."""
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
        squared = jnp.sum((candidates - future_disp[:, None]) ** 2, axis=(2, 4))  # (B, K, N)
        best = jnp.argmin(jnp.sum(squared * valid[:, None], axis=-1), axis=1)  # (B,)
        chosen = jnp.stack(
            [jnp.take_along_axis(noise, best[:, None, None, None], 1)[:, 0], noise[:, -1]], axis=1
        )  # (B, 2, N, noise)
        predicted = batch_decode(
            g_params, context, model, chosen, observed, observed_disp, valid
        )  # (B, 2, P, N, 2)
        l2 = variety_loss(predicted[:, :1], future_disp, valid)
        fake_logits = discriminate_batch(
            d_params, *fake_trajectory(observed, observed_disp, predicted[:, -1]), valid
        )
        target = jax.random.uniform(label_key, (), minval=0.7, maxval=1.2)
        adversarial = generator_adversarial_loss(fake_logits, valid, target)
        return adversarial + config.l2_weight * l2, (adversarial, l2)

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

    @jax.jit
    def evaluate_batch(g_params, key, positions, valid):
        observed, observed_disp, _ = split_window(model, positions)
        predicted = batch_samples(
            g_params, key, model, observed, observed_disp, valid, config.num_eval_samples
        )
        futures = observed[:, None, -1:] + jnp.cumsum(predicted, axis=2)
        return displacement_errors(futures, positions[:, model.obs_len :], valid)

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


def train_and_evaluate(
    config: TrainConfig, workdir: str | os.PathLike, progress: bool = True
) -> dict:
    """Train (or resume) S-GAN for ``config.scene``; checkpoints and logs go to ``workdir``.

    Returns the provenance of the best model so far (iterations, validation metrics, ...).
    """
    started = time.monotonic()
    workdir = Path(workdir)
    data_dir = resolve_data_dir(config.data_dir)
    train = load_split(data_dir, config.scene, "train").windows[: config.max_train_windows]
    val = load_split(data_dir, config.scene, "val").windows[: config.max_val_windows]
    val_batches = list(bucketed_batches(val, config.batch_size, None, config.min_bucket))
    batches_per_epoch = len(epoch_batches(train, config, 0))
    cycle = config.d_steps + config.g_steps
    total_batches = config.num_epochs * batches_per_epoch
    d_step, g_step, evaluate_batch = make_steps(config)
    base_key = jax.random.PRNGKey(config.seed)
    val_key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 2**31 - 1)

    state = init_state(jax.random.fold_in(base_key, 2**31 - 2), config)
    meta = {"batches": 0, "best_val_ade": math.inf, "wall_minutes": 0.0, "runs": 0}
    resumed = ckpt.load_train_state(workdir, state)
    if resumed is not None:
        state, meta = resumed
        if meta.get("train_config", config.to_dict()) != config.to_dict():
            changed = sorted(
                k
                for k, v in config.to_dict().items()
                if meta["train_config"].get(k) != v and k not in RUN_ONLY_FIELDS
            )
            if changed:
                raise ckpt.CheckpointError(
                    f"{workdir}: the saved training state used a different config "
                    f"(fields {changed}); use another --out or the same options"
                )
    batches_done = int(meta["batches"])
    records = _read_log(workdir, batches_done)
    wall_before = float(meta.get("wall_minutes", 0.0))
    runs = int(meta.get("runs", 0)) + 1
    best = {"val_ade": float(meta["best_val_ade"])}
    best_provenance = meta.get("best_provenance")

    def provenance(metrics):
        return {
            "scene": config.scene,
            "data_dir": str(data_dir),
            "train_windows": len(train),
            "val_windows": len(val),
            "iterations": batches_done // cycle,
            "batches": batches_done,
            "epochs": batches_done / batches_per_epoch,
            "validation": metrics,
            "commit": ckpt.git_commit(),
            "train_config": config.to_dict(),
            "wall_minutes": wall_before + (time.monotonic() - started) / 60,
            "versions": {
                "jax": jax.__version__,
                "flax": flax.__version__,
                "optax": optax.__version__,
            },
        }

    def save_state():
        nonlocal meta
        meta = {
            "batches": batches_done,
            "best_val_ade": best["val_ade"],
            "best_provenance": best_provenance,
            "train_config": config.to_dict(),
            "wall_minutes": wall_before + (time.monotonic() - started) / 60,
            "runs": runs,
        }
        ckpt.save_train_state(workdir, state, meta)
        _write_log(workdir, records)

    def run_validation():
        nonlocal best_provenance
        metrics = validate(evaluate_batch, state.generator, val_batches, val_key)
        row = {
            "kind": "val",
            "batches": batches_done,
            "iteration": batches_done // cycle,
            "epoch": batches_done / batches_per_epoch,
            **metrics,
            "minutes": wall_before + (time.monotonic() - started) / 60,
        }
        records.append(row)
        if metrics["val_ade"] < best["val_ade"]:
            best["val_ade"] = metrics["val_ade"]
            best_provenance = provenance(metrics)
            ckpt.save_model(workdir, config.model, state.generator, best_provenance)
        return metrics

    eval_every_batches = (config.eval_every * cycle) if config.eval_every else batches_per_epoch
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=total_batches // cycle,
            initial=batches_done // cycle,
            desc=f"sgan {config.scene}",
            mininterval=5.0,
            dynamic_ncols=True,
        )
    last_save = time.monotonic()
    losses: dict[str, float] = {}
    pending: dict[str, list] = {}
    val_metrics = {}
    out_of_time = False
    epoch, batches = -1, []
    while batches_done < total_batches:
        if config.max_minutes is not None and time.monotonic() - started > 60 * config.max_minutes:
            out_of_time = True
            break
        if config.stop_after_batches is not None and batches_done >= config.stop_after_batches:
            break
        if batches_done // batches_per_epoch != epoch:
            epoch = batches_done // batches_per_epoch
            batches = epoch_batches(train, config, epoch)
        batch = batches[batches_done % batches_per_epoch]
        key = jax.random.fold_in(base_key, batches_done)
        step = d_step if batches_done % cycle < config.d_steps else g_step
        state, metrics = step(state, key, batch.positions, batch.valid)
        for name, value in metrics.items():
            pending.setdefault(name, []).append(value)
        batches_done += 1
        if batches_done % cycle == 0:
            iteration = batches_done // cycle
            if iteration % config.log_every == 0:
                losses = {k: float(np.mean([float(x) for x in v])) for k, v in pending.items()}
                pending = {}
                records.append(
                    {
                        "kind": "train",
                        "batches": batches_done,
                        "iteration": iteration,
                        "epoch": batches_done / batches_per_epoch,
                        **losses,
                    }
                )
            if bar is not None:
                bar.update(1)
                bar.set_postfix(
                    {
                        **{k: f"{v:.3f}" for k, v in losses.items()},
                        **{
                            k: f"{v:.3f}"
                            for k, v in val_metrics.items()
                            if k in ("val_ade", "val_fde")
                        },
                    },
                    refresh=False,
                )
        if batches_done % eval_every_batches == 0 or batches_done == total_batches:
            val_metrics = run_validation()
        if time.monotonic() - last_save > 60 * config.save_every_minutes:
            save_state()
            last_save = time.monotonic()
    if not any(r["kind"] == "val" and r["batches"] == batches_done for r in records):
        run_validation()
    save_state()
    if bar is not None:
        bar.close()
    status = "out of time" if out_of_time else "finished"
    result = dict(best_provenance or {})
    result["status"] = status
    result["batches_done"] = batches_done
    result["total_batches"] = total_batches
    return result


def parse_train_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``train`` options to ``parser``."""
    defaults = TrainConfig()
    parser.add_argument(
        "--scene", required=True, choices=("eth", "hotel", "univ", "zara1", "zara2")
    )
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument("--out", required=True, help="checkpoint directory (resumed if present)")
    parser.add_argument("--epochs", type=int, default=defaults.num_epochs)
    parser.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget of this run; resume later with the same command",
    )
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--best-k", type=int, default=defaults.best_k)
    parser.add_argument("--g-lr", type=float, default=defaults.g_learning_rate)
    parser.add_argument("--d-lr", type=float, default=defaults.d_learning_rate)
    parser.add_argument(
        "--eval-every",
        type=int,
        default=defaults.eval_every,
        help="iterations between validations (0: once per epoch)",
    )
    parser.add_argument("--discriminator", default="local", choices=("local", "global"))
    parser.add_argument("--noise-mix", default="global", choices=("global", "agent"))
    parser.add_argument("--noise-type", default="gaussian", choices=("gaussian", "uniform"))
    parser.add_argument("--pool-every-step", action="store_true")
    parser.add_argument(
        "--logit-relu",
        action="store_true",
        help="reproduce the original ReLU after the discriminator logit",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny run for CI")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def config_from_args(args) -> TrainConfig:
    model = SGANConfig(
        discriminator_type=args.discriminator,
        noise_mix=args.noise_mix,
        noise_type=args.noise_type,
        pool_every_step=args.pool_every_step,
        logit_relu=args.logit_relu,
    )
    config = TrainConfig(
        scene=args.scene,
        data_dir=args.data,
        model=model,
        batch_size=args.batch_size,
        best_k=args.best_k,
        g_learning_rate=args.g_lr,
        d_learning_rate=args.d_lr,
        num_epochs=args.epochs,
        seed=args.seed,
        eval_every=args.eval_every,
        max_minutes=args.max_minutes,
    )
    if args.smoke:
        config = dataclasses.replace(
            config, num_epochs=1, batch_size=8, best_k=2, max_train_windows=32, max_val_windows=16
        )
    return config


def configure_jax() -> None:
    """Persistent compilation cache so resumed runs skip recompiling each bucket."""
    cache = os.environ.get("CROWDJAX_JAX_CACHE", os.path.expanduser("~/.cache/crowdjax/jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def read_log(path) -> list[dict]:
    """The rows of a run's ``log.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def summary(result: dict) -> dict:
    """The fields of ``train_and_evaluate``'s result that the command prints."""
    keys = (
        "status",
        "iterations",
        "epochs",
        "validation",
        "wall_minutes",
        "batches_done",
        "total_batches",
    )
    return {key: result.get(key) for key in keys}
