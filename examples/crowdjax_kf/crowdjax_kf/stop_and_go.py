"""A stop-and-go robot as a crowdjax controller (``stop-and-go``).

The robot drives straight at its goal at ``speed`` (slowing to reach it in one step) unless some
predicted person (any sample, any of the ``horizon`` rollout times) comes within
``stop_distance`` metres (centre to centre) of where the robot would be at that time; then it
stands still for this step. It has its own weight type, :class:`StopAndGoWeights`, and a default
sweep grid of its own, so ``crowdjax sweep --controller stop-and-go`` sweeps its fields.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.mpc.controller import Controller, register_controller
from crowdjax.types import ControllerInput, Decision


@dataclasses.dataclass(frozen=True)
class StopAndGoConfig:
    horizon: int = 10  # rollout steps checked against the predictions
    dt: float = 0.1  # s per rollout step


@struct.dataclass
class StopAndGoWeights:
    speed: jax.Array | float = 0.8  # () m/s
    stop_distance: jax.Array | float = 0.9  # () m, centre to centre


def _path(config: StopAndGoConfig, weights, inputs: ControllerInput) -> tuple:
    offset = inputs.goal - inputs.robot_position
    distance = jnp.sqrt(jnp.maximum(jnp.sum(offset * offset), 1e-12))
    speed = jnp.minimum(weights.speed, distance / config.dt)
    velocity = offset / distance * speed
    times = jnp.arange(1, config.horizon + 1, dtype=jnp.float32) * config.dt
    return velocity, inputs.robot_position + times[:, None] * velocity  # (2,), (H, 2)


def _plan(config: StopAndGoConfig, params, inputs: ControllerInput, key, state):
    """One control step: ``(Decision, state)``; stateless (``state`` is ``()``), no sampling."""
    del key
    weights = params.weights  # StopAndGoWeights
    velocity, path = _path(config, weights, inputs)
    gaps = jnp.linalg.norm(inputs.human_samples - path[None, :, None], axis=-1)  # (M, H, N)
    blocked = jnp.any(inputs.human_valid[None, None] & (gaps < weights.stop_distance))
    velocity = jnp.where(blocked, 0.0, velocity)
    decision = Decision(velocity, blocked.astype(jnp.int32), jnp.stack([~blocked, blocked]) * 1.0)
    return decision, state


def _rollouts(config: StopAndGoConfig, inputs: ControllerInput) -> jax.Array:
    _, path = _path(config, StopAndGoWeights(), inputs)
    return jnp.stack([path, jnp.broadcast_to(inputs.robot_position, path.shape)])  # go, stop


@functools.lru_cache(maxsize=None)
def stop_and_go(config: StopAndGoConfig) -> Controller:
    times = tuple(config.dt * (h + 1) for h in range(config.horizon))
    return Controller(
        "stop-and-go",
        times,
        functools.partial(_plan, config),
        functools.partial(_rollouts, config),
        StopAndGoWeights,
        config,
        times[-1],
        (("stop_distance", (0.6, 0.9, 1.2)), ("speed", (0.6, 0.8))),
    )


@register_controller("stop-and-go")
def _factory(**options) -> Controller:
    return stop_and_go(StopAndGoConfig(**options))
