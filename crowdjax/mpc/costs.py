"""MPC cost terms, one pure function each, for one candidate rollout and one prediction sample.

Notation: ``s[h]`` the candidate's robot positions, ``h = 1..H`` (``(H, 2)`` metres);
``ŝ_i[h]`` one predicted sample of human ``i`` at the same times (``(H, N, 2)`` metres, ``valid
(N,)``); ``ê[h]`` the predictor's ego-prediction of the robot (``(H, 2)`` metres); ``g`` the goal;
``d_ih = ||s[h] - ŝ_i[h]||``. The MPC cost (the paper's Eq. 3) is

    J = a_g J_g(s) + mean_m [ a_d J_d + a_p J_p + a_c J_c ]

with the mean over the predictor's samples ``m`` (:func:`crowdjax.mpc.plan.expected_costs`).
Terms follow the paper and Mavrogiannis et al. (2021, topology-informed navigation); the exact
forms, which the paper leaves open, are:

* progress ``J_g = ||s[H] - g|| / L``, ``L = speed · H · dt`` the rollout length
  (dimensionless; it differs between candidates by at most 2).
* danger ``J_d = max_{h, i} exp(-(d_ih - r) / σ_d)``, ``r = 0.6`` m the robot + human radius sum,
  ``σ_d = 0.1`` m: 1 at contact, ``e`` per 10 cm closer, ~0 a metre away (dimensionless).
* personal space ``J_p = Σ_h Σ_i exp(-(x² / 2σ_x² + y² / 2σ_y²))``, ``(x, y)`` the robot's
  position in human ``i``'s predicted frame (x along its predicted heading), ``σ_x = 1.0`` m in
  front, ``0.33`` m behind, ``σ_y = 0.66`` m to the side (released values); counted in steps.
* consistency ``J_c = (mean_h ||s[h] - ê[h]||)²`` (m²; the released code's squared mean).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crowdjax.config import CostParams
from crowdjax.geometry import safe_norm


def goal_cost(rollout: jax.Array, goal: jax.Array, rollout_length: float) -> jax.Array:
    """``J_g``: remaining distance to ``goal`` after the rollout over its length (no unit)."""
    return safe_norm(rollout[-1] - goal) / rollout_length


def danger_cost(rollout, humans, valid, params: CostParams) -> jax.Array:
    """``J_d = max_{h,i} exp(-(d_ih - r) / σ_d)`` over valid humans (0 with no human).

    Computed as ``exp(-(min_{h,i} d_ih - r) / σ_d)`` (the exponential is monotone): one square
    root and one exponential per candidate and sample.
    """
    offset = rollout[:, None, :] - humans  # (H, N, 2)
    squared = jnp.sum(offset * offset, axis=-1)
    nearest_squared = jnp.min(jnp.where(valid[None, :], squared, jnp.inf))
    nearest = jnp.sqrt(jnp.minimum(nearest_squared, 1e12))
    return jnp.where(
        jnp.isfinite(nearest_squared),
        jnp.exp(-(nearest - params.radius_sum) / params.danger_scale),
        0.0,
    )


def personal_space_cost(rollout, humans, human_headings, valid, params: CostParams) -> jax.Array:
    """``J_p``: asymmetric Gaussians around each predicted human, summed over steps and humans.

    ``human_headings (H, N, 2)``: unit vectors of each human's predicted heading at each step
    (:func:`predicted_headings`).
    """
    offset = rollout[:, None, :] - humans  # (H, N, 2)
    cos, sin = human_headings[..., 0], human_headings[..., 1]
    along = cos * offset[..., 0] + sin * offset[..., 1]
    across = -sin * offset[..., 0] + cos * offset[..., 1]
    inverse_front = 0.5 / jnp.square(params.sigma_front)
    inverse_rear = 0.5 / jnp.square(params.sigma_rear)
    inverse_along = jnp.where(along >= 0, inverse_front, inverse_rear)
    exponent = along * along * inverse_along + across * across * (0.5 / params.sigma_side**2)
    exponent = jnp.where(valid[None, :], exponent, jnp.inf)
    return jnp.sum(jnp.exp(-exponent))


def consistency_cost(rollout: jax.Array, ego_prediction: jax.Array) -> jax.Array:
    """``J_c = (mean_h ||s[h] - ê[h]||)²`` in m²."""
    return jnp.mean(safe_norm(rollout - ego_prediction)) ** 2


def predicted_headings(start: jax.Array, path: jax.Array) -> jax.Array:
    """Unit heading of each step of ``path (H, N, 2)`` that starts from ``start (N, 2)``:
    ``(H, N, 2)``; a human predicted to stand still faces +x (as ``atan2(0, 0) = 0``)."""
    previous = jnp.concatenate([start[None], path[:-1]], axis=0)
    step = path - previous
    length = safe_norm(step)[..., None]
    return jnp.where(length > 1e-9, step / jnp.maximum(length, 1e-9), jnp.array([1.0, 0.0]))
