"""A user's controller with its own weight type, loaded with ``--plugin tests/plugin_stopgo.py``
(tests/test_sweep_grid.py): the robot heads for the goal at ``speed`` and stops while a human
is within ``stop_distance`` of it. It has no default grid, so a sweep names its fields."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.mpc.controller import Controller, register_controller
from crowdjax.types import ControllerInput, Decision


@dataclasses.dataclass(frozen=True)
class StopGoConfig:
    horizon: int = 10  # steps of dt at which it is handed predictions (it ignores them)
    dt: float = 0.1  # s


@struct.dataclass
class StopGoWeights:
    speed: jax.Array | float = 0.8  # () m/s
    stop_distance: jax.Array | float = 1.0  # () m, centre to centre


def _plan(weights: StopGoWeights, cost_params, inputs: ControllerInput) -> Decision:
    del cost_params
    offset = inputs.goal - inputs.robot_position
    distance = jnp.sqrt(jnp.maximum(jnp.sum(offset * offset), 1e-12))
    gaps = jnp.linalg.norm(inputs.human_position - inputs.robot_position, axis=-1)
    blocked = jnp.any(inputs.human_valid & (gaps < weights.stop_distance))
    speed = jnp.minimum(weights.speed, distance / 0.1)
    velocity = jnp.where(blocked, 0.0, offset / distance * speed)
    return Decision(velocity, jnp.asarray(0, jnp.int32), jnp.zeros((1,), velocity.dtype))


def _rollouts(config: StopGoConfig, inputs: ControllerInput) -> jax.Array:
    fraction = jnp.arange(1, config.horizon + 1, dtype=jnp.float32) / config.horizon
    offset = inputs.goal - inputs.robot_position
    return (inputs.robot_position + fraction[:, None] * offset)[None]


@functools.lru_cache(maxsize=None)
def stop_go(config: StopGoConfig) -> Controller:
    times = tuple(config.dt * (h + 1) for h in range(config.horizon))
    return Controller(
        "stop-go",
        times,
        _plan,
        functools.partial(_rollouts, config),
        StopGoWeights,
        config,
        times[-1],
    )


@register_controller("stop-go")
def _factory(**options) -> Controller:
    return stop_go(StopGoConfig(**options))
