"""2-D helpers shared by every module.

Notation: positions and velocities are ``(..., 2)`` arrays in metres and metres per second.
Nothing here imports the rest of crowdjax.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def safe_norm(vector: jax.Array, axis: int = -1, eps: float = 1e-12) -> jax.Array:
    """Euclidean norm whose gradient is finite at zero. ``(..., 2) -> (...)``."""
    squared = jnp.sum(vector * vector, axis=axis)
    safe = jnp.where(squared > eps, squared, 1.0)
    return jnp.where(squared > eps, jnp.sqrt(safe), 0.0)


def pairwise_displacements(positions: jax.Array) -> jax.Array:
    """``d[i, j] = positions[j] - positions[i]``. ``(N, 2) -> (N, N, 2)``."""
    return positions[None, :, :] - positions[:, None, :]


def pairwise_distances(positions: jax.Array) -> jax.Array:
    """Distances between all pairs. ``(N, 2) -> (N, N)`` metres."""
    return safe_norm(pairwise_displacements(positions))


def pair_mask(valid: jax.Array) -> jax.Array:
    """``mask[i, j]`` is true when both agents are valid and ``i != j``. ``(N,) -> (N, N)``."""
    n = valid.shape[0]
    return valid[:, None] & valid[None, :] & ~jnp.eye(n, dtype=bool)


def masked_mean(values: jax.Array, mask: jax.Array, axis=None) -> jax.Array:
    """Mean of ``values`` where ``mask``; 0 where nothing is selected."""
    mask = jnp.broadcast_to(mask, values.shape)
    total = jnp.sum(jnp.where(mask, values, 0.0), axis=axis)
    count = jnp.sum(mask, axis=axis)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), 0.0)


def masked_min(values: jax.Array, mask: jax.Array, axis=None, empty: float = jnp.inf) -> jax.Array:
    """Minimum of ``values`` where ``mask``; ``empty`` where nothing is selected."""
    mask = jnp.broadcast_to(mask, values.shape)
    return jnp.min(jnp.where(mask, values, empty), axis=axis)


def masked_max(values: jax.Array, mask: jax.Array, axis=None, empty: float = -jnp.inf) -> jax.Array:
    """Maximum of ``values`` where ``mask``; ``empty`` where nothing is selected."""
    mask = jnp.broadcast_to(mask, values.shape)
    return jnp.max(jnp.where(mask, values, empty), axis=axis)


def rotate(vector: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotate ``(..., 2)`` vectors counter-clockwise by ``angle (...)`` radians (broadcast
    against ``vector[..., 0]``)."""
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    x, y = vector[..., 0], vector[..., 1]
    return jnp.stack([cos * x - sin * y, sin * x + cos * y], axis=-1)
