"""Oracle predictors and an error dial: how good must prediction be?

Where the humans do not react to the robot (replayed people, scripted walkers) their future is
known (:func:`crowdjax.sim.future.known_future`); these predictors are given it
(``Predictor.needs_future``: ``predict(params, key, history, valid, future, known)``, with
``future (J, N, 2)`` the truth and ``known (J, N)`` where it is known). Notation: ``x[t]`` the
truth at grid step ``t = 1..J``, ``c[t] = x_obs[-1] + t v`` the constant-velocity future
(:mod:`crowdjax.predict.constant_velocity`), ``a`` and ``σ`` the dial levels.

* ``oracle``: ``x[t]`` where known, else ``c[t]`` (the robot, humans that react, and anyone
  not known fall back to constant velocity). Its online error is exactly 0 on known humans.
* ``oracle-blend``: ``a x[t] + (1 - a) c[t]`` where known, else ``c[t]``; ``a = 1`` is the
  oracle, ``a = 0`` is CV exactly (the same decisions and metrics).
* ``oracle-noise``: ``x[t] + ε[k, t]`` where known, ``ε ~ N(0, σ² I)`` metres, independent per
  sample ``k``, step and agent (``num_samples`` samples, default 20), else ``c[t]`` (no noise).

The dial level (``a`` or ``σ``) is the predictor's ``params`` ``{"level": ()}``, not part of
the program: a new level never recompiles, and with ``per_setting_params`` (a ``(W,)`` axis of
levels, :mod:`crowdjax.predict.base`) every level of a dial runs in one batched call.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from crowdjax.predict.base import Predictor, register
from crowdjax.predict.constant_velocity import extrapolate, last_velocity


def _no_params(key: jax.Array):
    del key
    return {}


@functools.lru_cache(maxsize=None)
def _level_params(level: float):
    """``init(key)`` of a dial level (one function per level: predictors stay equal keys)."""

    def init(key: jax.Array):
        del key
        return {"level": jnp.asarray(level, jnp.float32)}

    return init


def _constant_velocity(history: jax.Array, valid: jax.Array, pred_len: int) -> jax.Array:
    """``c[t]``, ``(pred_len, N, 2)``."""
    return extrapolate(history, last_velocity(history, valid), pred_len)


@register("oracle")
def oracle(pred_len: int = 12, num_samples: int = 1) -> Predictor:
    """The known future where known, constant velocity elsewhere (module docstring)."""

    def predict(params, key, history, valid, future, known):
        del params, key
        guess = _constant_velocity(history, valid, pred_len)
        sample = jnp.where(known[..., None], future, guess)
        return jnp.broadcast_to(sample, (num_samples, *sample.shape))

    return Predictor("oracle", num_samples, pred_len, _no_params, predict, needs_future=True)


@register("oracle-blend")
def oracle_blend(pred_len: int = 12, num_samples: int = 1, level: float = 1.0) -> Predictor:
    """``a`` truth ``+ (1 - a)`` constant velocity where known (``params["level"] = a``)."""

    def predict(params, key, history, valid, future, known):
        del key
        blend = params["level"]
        guess = _constant_velocity(history, valid, pred_len)
        mixed = blend * future + (1.0 - blend) * guess
        sample = jnp.where(known[..., None], mixed, guess)
        return jnp.broadcast_to(sample, (num_samples, *sample.shape))

    return Predictor(
        "oracle-blend", num_samples, pred_len, _level_params(level), predict, needs_future=True
    )


@register("oracle-noise")
def oracle_noise(pred_len: int = 12, num_samples: int = 20, level: float = 0.1) -> Predictor:
    """Truth plus Gaussian noise of std ``params["level"] = σ`` metres where known."""

    def predict(params, key, history, valid, future, known):
        noise = params["level"] * jax.random.normal(key, (num_samples, *future.shape))
        guess = _constant_velocity(history, valid, pred_len)
        return jnp.where(known[None, ..., None], future[None] + noise, guess[None])

    return Predictor(
        "oracle-noise", num_samples, pred_len, _level_params(level), predict, needs_future=True
    )
