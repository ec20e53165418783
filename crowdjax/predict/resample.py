"""Resampling predictions from the predictor's 0.4 s grid onto the controller's 0.1 s grid."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def resample_future(
    origin: jax.Array, future: jax.Array, grid_seconds: float, query_seconds: jax.Array
) -> jax.Array:
    """Linear interpolation of a predicted path at arbitrary times.

    Args:
      origin: ``(..., 2)`` position at prediction time 0 (the last observation).
      future: ``(T, ..., 2)`` predicted positions at ``grid_seconds · (1..T)``.
      grid_seconds: the predictor's step (0.4 s).
      query_seconds: ``(Q,)`` times after the prediction time, in ``[0, T · grid_seconds]``
        (later times are clamped to the last predicted position).

    Returns ``(Q, ..., 2)``.
    """
    path = jnp.concatenate([origin[None], future], axis=0)  # (T + 1, ..., 2)
    position = jnp.clip(query_seconds / grid_seconds, 0.0, future.shape[0])
    lower = jnp.minimum(jnp.floor(position).astype(jnp.int32), future.shape[0] - 1)
    fraction = (position - lower).reshape((-1,) + (1,) * (path.ndim - 1))
    return (1 - fraction) * path[lower] + fraction * path[lower + 1]


resample_samples = jax.vmap(resample_future, in_axes=(None, 0, None, None))
"""``resample_future`` over a leading sample axis of ``future`` ``(K, T, ..., 2)``."""
