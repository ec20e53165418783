"""Configs. Frozen dataclasses fix array shapes and are read at trace time; ``flax.struct``
pytrees hold what is swept (weights, cost scales) and are passed as arguments, so a sweep is a
``vmap`` and a new value never recompiles."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Static shape of the sampling MPC (the paper's Sec. V; the `crowdjax` profile).

    num_headings candidate headings ``goal_heading + k * heading_step``; each rollout moves at
    ``speed`` m/s for ``horizon`` steps of ``dt`` s.
    """

    num_headings: int = 10
    heading_step: float = jnp.pi / 5  # radians
    horizon: int = 10  # steps
    dt: float = 0.1  # s
    speed: float = 0.8  # m/s
    subgoal_distance: float = 10.0  # m


@struct.dataclass
class MpcWeights:
    """Weights of the MPC cost ``J = a_g J_g + mean_m[a_d J_d + a_p J_p + a_c J_c]``.

    Scalars, or arrays with a leading sweep axis once vmapped.
    """

    goal: jnp.ndarray | float = 1.0  # a_g, multiplies J_g (dimensionless)
    danger: jnp.ndarray | float = 1.0  # a_d, multiplies J_d (dimensionless)
    personal_space: jnp.ndarray | float = 0.05  # a_p, multiplies J_p (Gaussian-steps)
    consistency: jnp.ndarray | float = 0.1  # a_c, multiplies J_c (m^2)


@struct.dataclass
class CostParams:
    """Scales of the cost terms (metres). The danger term's contact distance is not one of
    them: it is the robot's radius plus each human's, as the controller is handed them."""

    danger_scale: jnp.ndarray | float = 0.1  # sigma_d of J_d
    sigma_front: jnp.ndarray | float = 1.0  # personal space ahead of a human
    sigma_side: jnp.ndarray | float = 0.66
    sigma_rear: jnp.ndarray | float = 0.33
    # The wall term ``a_w J_w`` (:func:`crowdjax.mpc.costs.wall_cost`), added only where the
    # scene has a static map (no map, no term: open-floor results never depend on these).
    wall: jnp.ndarray | float = 2.0  # a_w, multiplies J_w (dimensionless)
    wall_scale: jnp.ndarray | float = 0.05  # sigma_w of J_w (metres)
