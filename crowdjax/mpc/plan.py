"""One MPC decision: score every candidate rollout under every prediction sample, pick the best.

``plan`` evaluates ``J[k] = a_g J_g[k] + mean_m (a_d J_d[k, m] + a_p J_p[k, m] + a_c J_c[k, m])``
(:mod:`crowdjax.mpc.costs`, every candidate ``k`` and sample ``m`` at once), plus ``a_w J_w[k]``
where the scene has a static map, and returns the velocity of ``argmin_k J`` for one control
step (receding horizon).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.config import CostParams, MpcConfig, MpcWeights
from crowdjax.mpc import costs
from crowdjax.mpc.candidates import Candidates, candidate_rollouts


class CostTerms(NamedTuple):
    """Per-candidate cost terms ``(K,)``: ``goal``, and the sample means of the others."""

    goal: jax.Array
    danger: jax.Array
    personal_space: jax.Array
    consistency: jax.Array
    wall: jax.Array | None = None  # J_w, where the scene has a map (added as a_w J_w)


class Plan(NamedTuple):
    """``velocity (2,)`` m/s to apply now; ``choice`` the candidate index; ``total (K,)``."""

    velocity: jax.Array
    choice: jax.Array
    total: jax.Array
    terms: CostTerms
    candidates: Candidates


def expected_costs(
    rollouts: jax.Array,
    goal: jax.Array,
    human_samples: jax.Array,
    human_start: jax.Array,
    ego_samples: jax.Array,
    valid: jax.Array,
    radius_sum: jax.Array,
    config: MpcConfig,
    params: CostParams,
) -> CostTerms:
    """Cost terms of ``rollouts (K, H, 2)`` under ``human_samples (M, H, N, 2)`` and
    ``ego_samples (M, H, 2)``; ``human_start (N, 2)`` the humans' current positions,
    ``radius_sum (N,)`` metres the robot's radius plus each human's (the contact distance)."""
    rollout_length = config.speed * config.horizon * config.dt
    danger, personal_space = costs.proximity_costs(
        rollouts, human_samples, human_start, valid, radius_sum, params
    )
    return CostTerms(
        costs.goal_cost(rollouts, goal, rollout_length),
        danger.mean(axis=1),
        personal_space.mean(axis=1),
        costs.consistency_cost(rollouts, ego_samples).mean(axis=1),
    )


def total_cost(terms: CostTerms, weights: MpcWeights) -> jax.Array:
    """``a_g J_g + a_d E[J_d] + a_p E[J_p] + a_c E[J_c]`` per candidate (the mean is linear)."""
    return (
        weights.goal * terms.goal
        + weights.danger * terms.danger
        + weights.personal_space * terms.personal_space
        + weights.consistency * terms.consistency
    )


@jax.named_scope("mpc_plan")
def plan(
    position: jax.Array,
    goal: jax.Array,
    human_samples: jax.Array,
    human_start: jax.Array,
    ego_samples: jax.Array,
    valid: jax.Array,
    robot_radius: jax.Array | float,
    human_radius: jax.Array | float,
    weights: MpcWeights,
    config: MpcConfig,
    params: CostParams,
    obstacles=None,
) -> Plan:
    """Choose the robot's velocity for the next control step (shapes as in
    :func:`expected_costs`; predictions on the control grid ``t + dt .. t + H dt``).
    ``robot_radius ()`` and ``human_radius ()`` or ``(N,)`` metres: the bodies whose contact the
    danger term measures. ``obstacles``: the scene's static map (None: an open floor, no wall
    term), scored for the robot's radius."""
    candidates = candidate_rollouts(position, goal, config)
    radius_sum = robot_radius + jnp.broadcast_to(human_radius, valid.shape)
    terms = expected_costs(
        candidates.rollouts,
        goal,
        human_samples,
        human_start,
        ego_samples,
        valid,
        radius_sum,
        config,
        params,
    )
    total = total_cost(terms, weights)
    if obstacles is not None:
        wall = costs.wall_cost(candidates.rollouts, obstacles, robot_radius, params.wall_scale)
        terms = terms._replace(wall=wall)
        total = total + params.wall * wall
    choice = jnp.argmin(total)
    return Plan(candidates.velocities[choice], choice, total, terms, candidates)
