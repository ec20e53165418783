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


def masked_mean(values: jax.Array, mask: jax.Array, axis=None) -> jax.Array:
    """Mean of ``values`` where ``mask``; 0 where nothing is selected."""
    mask = jnp.broadcast_to(mask, values.shape)
    total = jnp.sum(jnp.where(mask, values, 0.0), axis=axis)
    count = jnp.sum(mask, axis=axis)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), 0.0)


def rotate(vector: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotate ``(..., 2)`` vectors counter-clockwise by ``angle (...)`` radians (broadcast
    against ``vector[..., 0]``)."""
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    x, y = vector[..., 0], vector[..., 1]
    return jnp.stack([cos * x - sin * y, sin * x + cos * y], axis=-1)
