"""A policy learned on ``crowdjax.env`` as a controller of the closed-loop study.

The controller is registered as ``ppo-policy`` (``crowdjax.mpc.controller.register_controller``):
``get_controller("ppo-policy", hidden_layer_sizes=(64, 64), activation="tanh")``. Its weights are
the policy itself (:class:`PolicyWeights`: the actor's parameters and the observation
normaliser's statistics), passed as an argument like the MPC's weights, never closed over, so
one compiled batch serves every checkpoint. At each control step it builds the environment's
observation from what the closed loop hands a controller
(``crowdjax.env.observation_from_inputs``) and commands the Gaussian actor's mean, clipped to
the action box. It ignores the predictions (like the straight-to-goal robot).

Saved as ``policy.msgpack`` (``flax.serialization``) beside ``config.json`` (what rebuilds the
network, the environment and the training's provenance); writes are atomic.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import serialization, struct
from rejax.networks import GaussianPolicy

from crowdjax.env import observation_from_inputs
from crowdjax.mpc.controller import Controller, register_controller
from crowdjax.types import ControllerInput, Decision


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """What rebuilds the actor network (rejax's ``GaussianPolicy``)."""

    hidden_layer_sizes: tuple[int, ...] = (64, 64)
    activation: str = "tanh"  # a flax.linen activation's name
    max_speed: float = 0.8  # m/s: the action box (the profile's robot speed)
    horizon: int = 10  # steps of 0.1 s at which it is handed predictions (ignored)

    def actor(self) -> GaussianPolicy:
        return GaussianPolicy(
            2,
            (-self.max_speed, self.max_speed),
            tuple(self.hidden_layer_sizes),
            getattr(nn, self.activation),
        )


@struct.dataclass
class PolicyWeights:
    """The learned policy: actor parameters and the observation normaliser (identity: mean 0,
    variance 1)."""

    actor: Any  # the actor network's parameters (a pytree)
    observation_mean: jax.Array  # (D,)
    observation_var: jax.Array  # (D,)


def policy_velocity(config: PolicyConfig, weights: PolicyWeights, observation: jax.Array):
    """The actor's mean action for one observation ``(D,)``, clipped to the box: ``(2,)`` m/s."""
    normalised = (observation - weights.observation_mean) / jnp.sqrt(weights.observation_var + 1e-8)
    mean = config.actor().apply(
        weights.actor, normalised[None], method=lambda module, x: module._action_dist(x).mean()
    )[0]
    return jnp.clip(mean, -config.max_speed, config.max_speed)


def _plan(config: PolicyConfig, params, inputs: ControllerInput, key, state):
    """One control step, ``(Decision, state)``: the actor's mean (deterministic, stateless)."""
    del key
    velocity = policy_velocity(config, params.weights, observation_from_inputs(inputs))
    return Decision(velocity, jnp.asarray(0, jnp.int32), jnp.zeros((1,), velocity.dtype)), state


def _rollouts(config: PolicyConfig, inputs: ControllerInput) -> jax.Array:
    """No rollouts to draw: the robot's position held, ``(1, horizon, 2)``."""
    return jnp.broadcast_to(inputs.robot_position, (1, config.horizon, 2))


@functools.lru_cache(maxsize=None)
def policy_controller(config: PolicyConfig) -> Controller:
    times = tuple(0.1 * (h + 1) for h in range(config.horizon))
    return Controller(
        "ppo-policy",
        times,
        functools.partial(_plan, config),
        functools.partial(_rollouts, config),
        PolicyWeights,
        config,
        times[-1],
    )


@register_controller("ppo-policy")
def _factory(**options) -> Controller:
    if "hidden_layer_sizes" in options:
        options["hidden_layer_sizes"] = tuple(options["hidden_layer_sizes"])
    return policy_controller(PolicyConfig(**options))


def _atomic_write(path: Path, data: bytes) -> None:
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_bytes(data)
    os.replace(temporary, path)


def save_policy(workdir: Path, config: PolicyConfig, weights: PolicyWeights, info: dict) -> None:
    """``policy.msgpack`` (the weights) and ``config.json`` (``PolicyConfig`` + ``info``)."""
    workdir.mkdir(parents=True, exist_ok=True)
    _atomic_write(workdir / "policy.msgpack", serialization.to_bytes(jax.device_get(weights)))
    document = {"policy": dataclasses.asdict(config), **info}
    _atomic_write(workdir / "config.json", (json.dumps(document, indent=2) + "\n").encode())


def load_policy(workdir: Path) -> tuple[PolicyConfig, PolicyWeights]:
    document = json.loads((workdir / "config.json").read_text())
    settings = dict(document["policy"])
    settings["hidden_layer_sizes"] = tuple(settings["hidden_layer_sizes"])
    config = PolicyConfig(**settings)
    size = int(document["observation_size"])
    template = PolicyWeights(
        actor=config.actor().init(jax.random.key(0), jnp.zeros((1, size)), jax.random.key(0)),
        observation_mean=jnp.zeros((size,)),
        observation_var=jnp.ones((size,)),
    )
    weights = serialization.from_bytes(template, (workdir / "policy.msgpack").read_bytes())
    return config, weights
