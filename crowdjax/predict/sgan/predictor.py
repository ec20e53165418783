"""``sgan-1`` and ``sgan-20``: the S-GAN generator behind the Predictor interface.

History convention. The generator was trained on ``obs_len = 8`` displacements whose first entry
is zero (Social-GAN: ``Δx[0] = 0``, ``Δx[t] = x[t] - x[t-1]``).

* ``valid (N,)``: every history step of a valid agent is observed, and the history has
  ``obs_len`` or ``obs_len + 1`` positions (any other length is an error at trace time).

  - ``obs_len`` positions (8) are used exactly that way: zero first displacement.
  - ``obs_len + 1`` positions (9, what the simulator feeds) give ``obs_len`` true displacements
    ``x[t] - x[t-1]``, t = 1..8, used as they are (the first one is real instead of zero); the
    last position ``x[8]`` is the end of observation for pooling and for the predicted future.

* ``valid (T, N)`` bool, ``1 <= T <= obs_len + 1``: a per-step observation mask, for a history
  that grows (agents enter late, the scene has just begun). Each agent's observed steps are the
  contiguous run ending at the last step (see :func:`~crowdjax.predict.sgan.model.observed_suffix`;
  ``valid[-1] = False``: the agent is absent). The encoder skips an agent's unobserved leading
  steps (its LSTM state stays at the initial zeros) and the first observed step gets a zero
  displacement, so an agent observed for its last ``L <= obs_len`` steps gets the futures of the
  model run on those ``L`` positions alone; with ``T = obs_len + 1`` the encoder runs over steps
  ``1..T-1`` as above, so a fully observed agent gets 8 true displacements, exactly as with
  ``valid (N,)``. Pooling uses the agents present at the last step.

``pred_len`` (default: the model's own) may be any positive number of steps: the decoder just runs
that many (the authors run their 8-step model for 4 steps in the closed loop). ``noise``:
``"random"`` draws ``num_samples`` noise vectors from the model's distribution (one key split per
sample); ``"ones"`` uses the all-ones vector, the released S-GAN-1's "mode" (every sample equal).

Encoder and pooling run once per call; only the decoder is vmapped over the noise vectors, so the
predictor stays cheap inside ``jit``/``vmap``/``lax.scan``. Padded agents (``valid = False``) are
excluded from pooling and never change real agents' futures; their own futures are meaningless.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp

from crowdjax.predict.base import Predictor, register
from crowdjax.predict.sgan.checkpoint import Checkpoint, load_checkpoint
from crowdjax.predict.sgan.model import (
    SGANConfig,
    futures_from_displacements,
    init_generator,
    masked_relative,
    observed_suffix,
    sample_noise,
    with_pred_len,
)

NOISE_MODES = ("random", "ones")
FIRST_STEPS = ("zero", "skip", "origin")  # a growing history's first position (history_inputs)


def history_inputs(
    config: SGANConfig, history: jax.Array, valid: jax.Array, first_step: str = "zero"
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Encoder inputs of a history (see the module doc): displacements ``(T', N, 2)``, the
    encoder's step mask ``(T', N)``, ``T' = min(T, obs_len)``, and the agents present at the
    last step ``(N,)``.

    ``first_step``: an agent's first observed position enters the encoder as a zero
    displacement (``"zero"``, Social-GAN's ``obs_rel[0] = 0``) or not at all (``"skip"``: only
    true displacements); ``"origin"`` is ``"skip"`` except for an agent observed at a single
    position, whose one displacement is that position itself (a zero position in front of
    it), as the authors' closed loop feeds a growing history (Pred2Nav's CrowdNav_DSRNN branch
    ``2d_env``, ``vecMPC/predictors/sgan.py``, ``create_input``: true displacements of the
    positions every 0.4 s ending now, and one zero position padded in front while a single
    position has been observed). The three differ only for agents observed for fewer than
    ``obs_len + 1`` positions."""
    steps = history.shape[0]
    if jnp.ndim(valid) == 1:
        if steps not in (config.obs_len, config.obs_len + 1):
            raise ValueError(
                f"S-GAN needs a history of {config.obs_len} or {config.obs_len + 1} positions, "
                f"got {steps}"
            )
    elif jnp.shape(valid) != history.shape[:2]:
        raise ValueError(
            f"valid must be (N,) or (T, N) = {history.shape[:2]}, got shape {jnp.shape(valid)}"
        )
    elif not 1 <= steps <= config.obs_len + 1:
        raise ValueError(
            f"S-GAN with a per-step mask needs 1 to {config.obs_len + 1} positions, got {steps}"
        )
    mask = observed_suffix(valid, steps)
    present = mask[-1]
    displacements = masked_relative(history, mask)
    if first_step in ("skip", "origin"):
        true = mask & jnp.concatenate([jnp.zeros_like(mask[:1]), mask[:-1]], axis=0)
        if first_step == "origin":
            single = present & (jnp.sum(mask, axis=0) == 1)  # (N,) seen now only
            last = jnp.where(single[:, None], history[-1], displacements[-1])
            displacements = displacements.at[-1].set(last)
            true = true.at[-1].set(true[-1] | single)
        mask = true
    if steps == config.obs_len + 1:
        displacements, mask = displacements[1:], mask[1:]
    return displacements, mask, present


def sgan_predictor(
    name: str,
    num_samples: int,
    checkpoint: str | Checkpoint | None = None,
    pred_len: int | None = None,
    noise: str = "random",
    first_step: str = "zero",
) -> Predictor:
    """An S-GAN predictor.

    ``checkpoint``: a checkpoint directory, a Social-GAN PyTorch file (``.pt``), a loaded
    :class:`Checkpoint`, or None (the default config): only its model config is read, the
    structure; its weights are the predictor's ``load(checkpoint)``
    (:func:`crowdjax.predict.base.load_params`), ``init(key)`` gives random ones. ``pred_len``: decoder
    steps (None: the model's own). ``noise``: ``"random"`` or ``"ones"`` (see module doc).
    ``first_step``: ``"zero"``, ``"skip"`` or ``"origin"`` (:func:`history_inputs`).
    """
    if noise not in NOISE_MODES:
        raise ValueError(f"{name}: noise={noise!r}; expected one of {NOISE_MODES}")
    if first_step not in FIRST_STEPS:
        raise ValueError(f"{name}: first_step={first_step!r}; expected one of {FIRST_STEPS}")
    config = SGANConfig() if checkpoint is None else model_config(checkpoint)
    try:
        horizon = with_pred_len(config, pred_len).pred_len
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
    predict = _predict_function(config, num_samples, horizon, noise, first_step)
    return Predictor(
        name, num_samples, horizon, _init_function(config), predict, load=_load_function(config)
    )


def model_config(checkpoint: str | Path | Checkpoint) -> SGANConfig:
    """The model config (the structure) of a checkpoint: a folder, a ``.pt`` file or a loaded
    :class:`Checkpoint` (read whole, so that a broken checkpoint fails when the predictor is
    built, before any trial)."""
    if isinstance(checkpoint, Checkpoint):
        return checkpoint.config
    return load_model(checkpoint).config


@functools.lru_cache(maxsize=None)
def _init_function(config: SGANConfig):
    """``init(key)``: random generator weights of ``config`` (one function per config)."""

    def init(key: jax.Array):
        return init_generator(key, config)

    return init


@functools.lru_cache(maxsize=None)
def _load_function(config: SGANConfig):
    """``load(checkpoint)``: the generator weights of a checkpoint of model ``config`` (a
    folder, a ``.pt`` file or a loaded :class:`Checkpoint`; another model's is an error)."""

    def load(checkpoint):
        loaded = checkpoint if isinstance(checkpoint, Checkpoint) else load_model(checkpoint)
        if loaded.config != config:
            source = "a loaded checkpoint" if loaded is checkpoint else f"checkpoint {checkpoint}"
            raise ValueError(
                f"S-GAN: {source} holds another model ({loaded.config}) than the predictor "
                f"was built for ({config})"
            )
        return loaded.params

    return load


@functools.lru_cache(maxsize=None)
def _predict_function(config: SGANConfig, num_samples: int, horizon: int, noise: str, first_step):
    """``predict(params, key, history, valid)``, one function per model shape and options (not
    per checkpoint: the weights are its argument), so that every checkpoint of a shape shares
    one compiled study (:func:`crowdjax.evaluate.make_device_batch`)."""

    def draw_noise(key, num_agents):
        if noise == "ones":
            return jnp.ones((num_samples, num_agents, config.noise_dim))
        keys = jax.random.split(key, num_samples)
        return jax.vmap(lambda k: sample_noise(k, config, num_agents))(keys)

    def predict(params, key, history, valid):
        displacements, mask, present = history_inputs(config, history, valid, first_step)
        z = draw_noise(key, history.shape[1])
        return futures_from_displacements(
            params, config, displacements, history[-1], present, z, mask, horizon
        )

    return predict


def load_model(path) -> Checkpoint:
    """A crowdjax checkpoint folder (:func:`~crowdjax.predict.sgan.checkpoint.load_checkpoint`)
    or a Social-GAN PyTorch file (``.pt``, converted in memory; needs PyTorch:
    :mod:`crowdjax.predict.sgan.torch_import`)."""
    if Path(path).is_file():
        from crowdjax.predict.sgan.torch_import import convert_checkpoint

        return convert_checkpoint(Path(path))
    return load_checkpoint(path)


@register("sgan-1")
def sgan_1(
    checkpoint: str | Checkpoint | None = None,
    pred_len: int | None = None,
    noise: str = "random",
    first_step: str = "zero",
) -> Predictor:
    """S-GAN with one sample (``noise="ones"``: the released S-GAN-1, the mode)."""
    return sgan_predictor("sgan-1", 1, checkpoint, pred_len, noise, first_step)


@register("sgan-20")
def sgan_20(
    checkpoint: str | Checkpoint | None = None,
    pred_len: int | None = None,
    noise: str = "random",
    first_step: str = "zero",
) -> Predictor:
    """S-GAN with 20 samples of the same model."""
    return sgan_predictor("sgan-20", 20, checkpoint, pred_len, noise, first_step)
