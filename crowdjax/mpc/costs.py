"""MPC cost terms, one pure function each, over every candidate rollout and prediction sample.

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
* danger ``J_d = max_{h, i} exp(-(d_ih - r_i) / σ_d)``, ``r_i`` the robot's radius plus human
  ``i``'s (the radii the controller is handed, ``ControllerInput``: 0.3 + 0.3 m by default),
  ``σ_d = 0.1`` m: 1 at contact, ``e`` per 10 cm closer, ~0 a metre away (dimensionless).
* personal space ``J_p = Σ_h Σ_i exp(-(x² / 2σ_x² + y² / 2σ_y²))``, ``(x, y)`` the robot's
  position in human ``i``'s predicted frame (x along its predicted heading), ``σ_x = 1.0`` m in
  front, ``0.33`` m behind, ``σ_y = 0.66`` m to the side (released values); counted in steps.
* consistency ``J_c = (mean_h ||s[h] - ê[h]||)²`` (m²; the released code's squared mean).
* walls ``J_w = max_h exp(-(c(s[h]) - ρ) / σ_w)``, ``c`` the distance from a point to the
  nearest edge of the scene's static map (:func:`crowdjax.sim.obstacles.clearance`), ``ρ`` the
  robot's radius, ``σ_w = 0.05`` m: 1 at contact with a wall, as ``J_d`` is with a person, 0 on
  an empty map (dimensionless; one value per candidate, the map is known). Added as
  ``a_w J_w`` (``CostParams.wall``) only where the scene has a map, so the open-floor cost
  is the paper's.

Each term takes every candidate ``rollouts (K, H, 2)`` and every sample ``humans (M, H, N, 2)``
at once and returns ``(K, M)``. Inside, x and y are kept apart and laid out ``(H, N, K, M)``
(:func:`offsets`), so that the CPU vectorises over candidates and samples rather than over a
coordinate pair or three humans: about five times faster than a ``vmap`` of per-pair functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from crowdjax.config import CostParams
from crowdjax.geometry import safe_norm
from crowdjax.sim.obstacles import clearance


def offsets(rollouts: jax.Array, humans: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Robot-minus-human offsets ``(x, y)``, each ``(H, N, K, M)``, of ``rollouts (K, H, 2)``
    and ``humans (M, H, N, 2)``."""
    (rx, ry), (hx, hy) = _robot_steps_first(rollouts), _humans_steps_first(humans)
    return rx - hx, ry - hy


def _robot_steps_first(rollouts: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``rollouts (K, H, 2)`` as ``(x, y)``, each ``(H, 1, K, 1)``."""
    return tuple(rollouts[..., c].T[:, None, :, None] for c in (0, 1))


def _humans_steps_first(humans: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``humans (M, H, N, 2)`` as ``(x, y)``, each ``(H, N, 1, M)``: the sample axis last."""
    return tuple(jnp.moveaxis(humans[..., c], 0, -1)[:, :, None, :] for c in (0, 1))


def _per_human(values: jax.Array) -> jax.Array:
    """``(N,)`` values of each human as ``(1, N, 1, 1)``, to broadcast over the layout."""
    return values[None, :, None, None]


def goal_cost(rollouts: jax.Array, goal: jax.Array, rollout_length: float) -> jax.Array:
    """``J_g (K,)``: remaining distance to ``goal`` after each rollout over its length."""
    return safe_norm(rollouts[:, -1] - goal) / rollout_length


def wall_cost(rollouts: jax.Array, obstacles, robot_radius, scale) -> jax.Array:
    """``J_w (K,) = max_h exp(-(c(s[h]) - ρ) / σ_w)`` of ``rollouts (K, H, 2)`` against the
    map ``obstacles`` (:class:`crowdjax.sim.obstacles.Obstacles`), ``robot_radius ρ`` and
    ``scale σ_w`` in metres; 0 for an empty map (every clearance ``inf``)."""
    distance = jax.vmap(jax.vmap(lambda point: clearance(obstacles, point)))(rollouts)
    nearest = jnp.min(distance, axis=1)  # (K,)
    return jnp.exp(-(nearest - robot_radius) / scale)


def danger_cost(rollouts, humans, valid, radius_sum, params: CostParams) -> jax.Array:
    """``J_d = max_{h,i} exp(-(d_ih - r_i) / σ_d)`` over valid humans (0 with none): ``(K, M)``;
    ``radius_sum (N,)`` metres, ``r_i``: the robot's radius plus human ``i``'s."""
    return _danger(*offsets(rollouts, humans), _per_human(valid), _per_human(radius_sum), params)


def _danger(x, y, valid, radius_sum, params: CostParams) -> jax.Array:
    """:func:`danger_cost` of offsets laid out ``(H, N, ...)``, ``valid`` and ``radius_sum``
    broadcast against them (``(1, N, ...)``); computed as ``exp(-min_i (min_h d_ih - r_i) /
    σ_d)`` (the exponential and the square root are monotone): one square root per human,
    candidate and sample, one exponential per candidate and sample. With one radius for every
    human this is ``exp(-(min_{h,i} d_ih - r) / σ_d)`` to the bit."""
    squared = jnp.where(valid, x * x + y * y, jnp.inf)
    nearest_squared = jnp.min(squared, axis=0)  # (N, ...): each human's closest approach
    gap = jnp.sqrt(jnp.minimum(nearest_squared, 1e12)) - radius_sum[0]
    return jnp.where(
        jnp.isfinite(jnp.min(nearest_squared, axis=0)),
        jnp.exp(-jnp.min(gap, axis=0) / params.danger_scale),
        0.0,
    )


def personal_space_cost(rollouts, humans, human_headings, valid, params: CostParams):
    """``J_p (K, M)``: asymmetric Gaussians around each predicted human, summed over steps and
    humans. ``human_headings``: each human's predicted unit heading ``(cos, sin)``, each ``(H,
    N, 1, M)`` (:func:`predicted_headings`)."""
    return _personal_space(*offsets(rollouts, humans), *human_headings, _per_human(valid), params)


def _personal_space(x, y, cos, sin, valid, params: CostParams) -> jax.Array:
    """:func:`personal_space_cost` of offsets and headings laid out ``(H, N, ...)``."""
    along = cos * x + sin * y
    across = -sin * x + cos * y
    inverse_front = 0.5 / jnp.square(params.sigma_front)
    inverse_rear = 0.5 / jnp.square(params.sigma_rear)
    inverse_along = jnp.where(along >= 0, inverse_front, inverse_rear)
    exponent = along * along * inverse_along + across * across * (0.5 / params.sigma_side**2)
    return jnp.sum(jnp.where(valid, jnp.exp(-exponent), 0.0), axis=(0, 1))


def consistency_cost(rollouts: jax.Array, ego_predictions: jax.Array) -> jax.Array:
    """``J_c (K, M) = (mean_h ||s[h] - ê[h]||)²`` in m², ``ego_predictions (M, H, 2)``."""
    x, y = (rollouts[:, None, :, c] - ego_predictions[None, :, :, c] for c in (0, 1))
    return jnp.mean(jnp.sqrt(x * x + y * y), axis=-1) ** 2


def predicted_headings(start: jax.Array, humans: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unit heading ``(cos, sin)``, each ``(H, N, 1, M)``, of each step of the samples ``humans
    (M, H, N, 2)`` that start from ``start (N, 2)``; a human predicted to stand still faces +x
    (as ``atan2(0, 0) = 0``)."""
    return _headings(_humans_steps_first(humans), [_per_human(start[:, c]) for c in (0, 1)])


def _headings(humans, start) -> tuple[jax.Array, jax.Array]:
    """:func:`predicted_headings` of ``humans (x, y)`` laid out ``(H, N, ...)`` from ``start (x,
    y)`` laid out ``(1, N, ...)``."""
    step_x, step_y = (
        h - jnp.concatenate([jnp.broadcast_to(s, h[:1].shape), h[:-1]])
        for h, s in zip(humans, start)
    )
    length = jnp.sqrt(step_x * step_x + step_y * step_y)
    moving = length > 1e-9
    inverse = 1.0 / jnp.maximum(length, 1e-9)
    return jnp.where(moving, step_x * inverse, 1.0), jnp.where(moving, step_y * inverse, 0.0)


@custom_vmap
def proximity_costs(rollouts, humans, human_start, valid, radius_sum, params: CostParams):
    """``(J_d, J_p)``, each ``(K, M)``: :func:`danger_cost` and :func:`personal_space_cost` of
    ``rollouts (K, H, 2)`` under ``humans (M, H, N, 2)`` that start from ``human_start (N,
    2)``, ``radius_sum (N,)`` metres the robot's radius plus each human's.

    Batched over trials (``vmap``) with one sample (``M = 1``), the terms are computed with the
    trial axis last (:func:`_proximity_trials_last`): every array then has the batch as its
    contiguous axis instead of a candidate or human axis of 3 to 10 (the cost of a 512-trial
    control step 1.2-1.4 times as fast on this project's CPU); its personal-space sum runs in
    another order, equal to the plain ``vmap``'s to 1e-6. With more samples the sample axis is
    contiguous already, and the plain ``vmap`` is the faster."""
    return _proximity(*_steps_first(rollouts, humans, human_start, valid, radius_sum), params)


def _steps_first(rollouts, humans, human_start, valid, radius_sum):
    """The arguments of :func:`proximity_costs` laid out for its terms: robot ``(x, y)`` ``(H,
    1, K, 1)``, humans ``(x, y)`` ``(H, N, 1, M)``, their start ``(x, y)``, ``valid`` and
    ``radius_sum`` ``(1, N, 1, 1)``."""
    start = tuple(_per_human(human_start[:, c]) for c in (0, 1))
    robot, people = _robot_steps_first(rollouts), _humans_steps_first(humans)
    return robot, people, start, _per_human(valid), _per_human(radius_sum)


def _proximity(robot, humans, start, valid, radius_sum, params: CostParams):
    """``(J_d, J_p)`` of arguments laid out by :func:`_steps_first`, with any trailing axes
    (``params`` broadcast against them)."""
    x, y = robot[0] - humans[0], robot[1] - humans[1]
    headings = _headings(humans, start)
    danger = _danger(x, y, valid, radius_sum, params)
    return danger, _personal_space(x, y, *headings, valid, params)


@proximity_costs.def_vmap
def _proximity_batched(
    axis_size, in_batched, rollouts, humans, human_start, valid, radius_sum, params
):
    args = (rollouts, humans, human_start, valid, radius_sum, params)
    args = jax.tree.map(
        lambda x, batched: x if batched else jnp.broadcast_to(x, (axis_size, *jnp.shape(x))),
        args,
        tuple(in_batched),
    )
    if args[1].shape[1] == 1:
        return _proximity_trials_last(*args), (True, True)
    return jax.vmap(proximity_costs.fun)(*args), (True, True)


def _proximity_trials_last(rollouts, humans, human_start, valid, radius_sum, params: CostParams):
    """:func:`proximity_costs` of a batch (``(P, ...)`` arguments, every parameter ``(P,)``;
    ``(P, K, M)`` results), computed with the trial axis last (``(H, N, K, M, P)``)."""
    laid_out = jax.vmap(_steps_first, out_axes=-1)(rollouts, humans, human_start, valid, radius_sum)
    return tuple(jnp.moveaxis(term, -1, 0) for term in _proximity(*laid_out, params))
