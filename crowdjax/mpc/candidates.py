"""Candidate robot rollouts of the sampling MPC (the paper's Sec. V, after Brito et al. 2021).

Candidate ``k`` drives at constant velocity ``v_k = speed · (cos θ_k, sin θ_k)`` towards a subgoal
``subgoal_distance`` metres away at heading ``θ_k = θ_goal + k · heading_step``, ``k = 0..K-1``,
for ``horizon`` steps of ``dt``: ``s_k[h] = p + (h + 1) · dt · v_k``, ``h = 0..H-1``. (The subgoal
is farther than a rollout reaches, so each rollout is a straight segment of ``speed · H · dt``.)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.config import MpcConfig


class Candidates(NamedTuple):
    """``velocities (K, 2)`` m/s; ``rollouts (K, H, 2)`` metres at ``t + dt .. t + H dt``."""

    velocities: jax.Array
    rollouts: jax.Array


def candidate_rollouts(position: jax.Array, goal: jax.Array, config: MpcConfig) -> Candidates:
    """The ``config.num_headings`` constant-velocity rollouts from ``position (2,)``."""
    offset = goal - position
    goal_heading = jnp.arctan2(offset[1], offset[0])
    headings = goal_heading + config.heading_step * jnp.arange(config.num_headings)
    directions = jnp.stack([jnp.cos(headings), jnp.sin(headings)], axis=-1)
    subgoals = position + config.subgoal_distance * directions
    to_subgoal = subgoals - position
    velocities = config.speed * to_subgoal / jnp.linalg.norm(to_subgoal, axis=-1, keepdims=True)
    times = config.dt * jnp.arange(1, config.horizon + 1, dtype=position.dtype)
    rollouts = position + times[None, :, None] * velocities[:, None, :]
    return Candidates(velocities, rollouts)
