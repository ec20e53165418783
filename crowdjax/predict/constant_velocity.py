"""Constant-velocity predictors (Schöller et al., "What the constant velocity model can teach us
about pedestrian motion prediction", RA-L 2020).

* ``cv``: v = x[-1] - x[-2] (the last observed displacement, metres per step);
  x̂[t] = x[-1] + t v for t = 1..pred_len. Deterministic: one sample.
* ``cvn``: the same, with each sample's velocity rotated by θ ~ N(0, σ²), σ = 25 degrees, drawn
  independently per sample and per agent (``angle_per="agent"``, the CVM paper's variant) or one
  angle per sample for every agent (``angle_per="sample"``, the authors' released CVN);
  ``num_samples`` samples (default 20).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from crowdjax.geometry import rotate
from crowdjax.predict.base import Predictor, register, step_mask


def _no_params(key: jax.Array):
    del key
    return {}


def extrapolate(history: jax.Array, velocity: jax.Array, pred_len: int) -> jax.Array:
    """``x[-1] + t v`` for ``t = 1..pred_len``. ``velocity (..., N, 2) -> (..., pred_len, N, 2)``."""
    steps = jnp.arange(1, pred_len + 1, dtype=history.dtype)[:, None, None]
    return history[-1] + steps * velocity[..., None, :, :]


def last_velocity(history: jax.Array, valid: jax.Array) -> jax.Array:
    """Last observed displacement per agent ``(T, N, 2) -> (N, 2)``; zero for padded agents and
    for agents observed only once (``valid`` ``(N,)`` or per step ``(T, N)``)."""
    mask = step_mask(valid, history.shape[0])
    return jnp.where((mask[-1] & mask[-2])[:, None], history[-1] - history[-2], 0.0)


@register("cv")
@functools.lru_cache(maxsize=None)  # one Predictor per options: its compiled programs are shared
def constant_velocity(pred_len: int = 12, num_samples: int = 1) -> Predictor:
    """The deterministic constant-velocity model (``num_samples`` copies of one future)."""

    def predict(params, key, history, valid):
        del params, key
        future = extrapolate(history, last_velocity(history, valid), pred_len)
        return jnp.broadcast_to(future, (num_samples, *future.shape))

    return Predictor("cv", num_samples, pred_len, _no_params, predict)


@register("cvn")
@functools.lru_cache(maxsize=None)
def constant_velocity_noisy(
    pred_len: int = 12,
    num_samples: int = 20,
    angle_std_degrees: float = 25.0,
    angle_per: str = "agent",
) -> Predictor:
    """Constant velocity with a Gaussian heading perturbation per sample (and per agent)."""
    if angle_per not in ("agent", "sample"):
        raise ValueError(f"cvn: angle_per must be 'agent' or 'sample', got {angle_per!r}")
    angle_std = math.radians(angle_std_degrees)

    def predict(params, key, history, valid):
        del params
        velocity = last_velocity(history, valid)
        agents = velocity.shape[0] if angle_per == "agent" else 1
        angles = angle_std * jax.random.normal(key, (num_samples, agents))
        angles = jnp.broadcast_to(angles, (num_samples, velocity.shape[0]))
        return extrapolate(history, rotate(velocity, angles), pred_len)

    return Predictor("cvn", num_samples, pred_len, _no_params, predict)
