"""``sgan-1`` and ``sgan-20``: the S-GAN generator behind the Predictor interface.

History convention. The generator was trained on ``obs_len = 8`` displacements whose first entry
is zero (Social-GAN: ``Δx[0] = 0``, ``Δx[t] = x[t] - x[t-1]``).

* A history of ``obs_len`` positions (8) is used exactly that way: zero first displacement.
* A history of ``obs_len + 1`` positions (9, what the simulator feeds) gives ``obs_len`` true
  displacements ``x[t] - x[t-1]``, t = 1..8, which are used as they are (the first one is
  real instead of zero); the last position ``x[8]`` is the end of observation for pooling and for
  the predicted future.

Any other length is an error at trace time. Encoder and pooling run once per call; only the
decoder is vmapped over the ``num_samples`` noise draws, so the predictor stays cheap inside
``jit``/``vmap``/``lax.scan``. Padded agents (``valid = False``) are excluded from pooling and
never change real agents' futures; their own futures are meaningless.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crowdjax.predict.base import Predictor, register
from crowdjax.predict.sgan.checkpoint import load_checkpoint
from crowdjax.predict.sgan.model import (
    SGANConfig,
    generate_from_displacements,
    init_generator,
    relative,
)


def history_displacements(config: SGANConfig, history: jax.Array) -> jax.Array:
    """``(obs_len, N, 2)`` displacements from an 8- or 9-position history (see module doc)."""
    steps = history.shape[0]
    if steps == config.obs_len:
        return relative(history)
    if steps == config.obs_len + 1:
        return jnp.diff(history, axis=0)
    raise ValueError(
        f"S-GAN needs a history of {config.obs_len} or {config.obs_len + 1} positions, got {steps}"
    )


def sgan_predictor(
    name: str, num_samples: int, checkpoint: str | None = None, pred_len: int = 12
) -> Predictor:
    """An S-GAN predictor; ``checkpoint`` is a checkpoint directory (None: random weights)."""
    if checkpoint is not None:
        loaded = load_checkpoint(checkpoint)
        config, weights = loaded.config, loaded.params
    else:
        config, weights = SGANConfig(), None
    if pred_len != config.pred_len:
        raise ValueError(f"{name}: the model predicts {config.pred_len} steps, asked {pred_len}")

    def init(key: jax.Array):
        if weights is not None:
            return weights
        return init_generator(key, config)

    def predict(params, key, history, valid):
        displacements = history_displacements(config, history)
        displacements = jnp.where(valid[None, :, None], displacements, 0.0)
        return generate_from_displacements(
            params, key, config, displacements, history[-1], valid, num_samples
        )

    return Predictor(name, num_samples, pred_len, init, predict)


@register("sgan-1")
def sgan_1(checkpoint: str | None = None, pred_len: int = 12) -> Predictor:
    """S-GAN with one sample."""
    return sgan_predictor("sgan-1", 1, checkpoint, pred_len)


@register("sgan-20")
def sgan_20(checkpoint: str | None = None, pred_len: int = 12) -> Predictor:
    """S-GAN with 20 samples of the same model."""
    return sgan_predictor("sgan-20", 20, checkpoint, pred_len)
