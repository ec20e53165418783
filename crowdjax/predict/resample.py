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
    # Hat weights (1 - |position - j|)+ over the grid points j instead of a gather of the two
    # neighbours: the same interpolation, and XLA's CPU compiler miscomputed the gather fused
    # into the MPC costs in batched programs (jax 0.10.2; tests/test_rollout.py
    # test_lockstep_batch_runs_each_trial_as_if_alone).
    grid = jnp.arange(path.shape[0], dtype=position.dtype)
    weights = jnp.maximum(0.0, 1.0 - jnp.abs(position[:, None] - grid[None, :]))  # (Q, T + 1)
    return jnp.tensordot(weights, path, axes=(1, 0))


resample_samples = jax.vmap(resample_future, in_axes=(None, 0, None, None))
"""``resample_future`` over a leading sample axis of ``future`` ``(K, T, ..., 2)``."""
