"""Two controllers with a key and a state of their own, loaded with ``--plugin
tests/plugin_mppi.py`` (tests/test_controller_state.py): plug-ins of the closed loop that need
what a sampling controller needs, without any change to the loop.

``mppi``: model-predictive path integral control (Williams et al., "Information theoretic MPC
for model-based reinforcement learning", ICRA 2017) over velocity sequences. Notation: ``H``
rollout steps of ``dt`` s, ``K`` samples, ``M`` predicted samples of ``N`` humans;
``u (H, 2)`` m/s the nominal plan (the state, warm-started with the previous step's plan shifted
by one step, its last step repeated); ``ε_k ~ N(0, σ² I)`` ``(H, 2)`` m/s drawn from the step's
key; ``v_k = clip(u + ε_k)`` (speed at most ``max_speed``); ``p_kh = p_0 + dt Σ_{j≤h} v_kj``;

    S_k = goal Σ_h |p_kh − g| / H + danger Σ_{h, m, n} valid_n relu(r − |p_kh − q_mhn|) / M

with ``r`` the robot and human radii plus ``margin``; ``w = softmax(−(S − min S) / λ)``,
``u' = Σ_k w_k v_k``: the command is ``u'_0`` and the next state ``u'`` shifted. Its first
plan (``init_state``) is straight at the goal at ``max_speed``.

``step-counter``: straight at the goal at 0.5 m/s; its state counts the control steps it has
planned, and its decision's ``choice`` is that count (0 at the first step), so the trial's
record (``ControlRecord.choice``) shows whether the state was carried.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.mpc.controller import Controller, register_controller
from crowdjax.types import ControllerInput, ControllerParams, Decision, Scene


@dataclasses.dataclass(frozen=True)
class MppiConfig:
    horizon: int = 10  # H rollout steps
    dt: float = 0.1  # s per rollout step
    num_samples: int = 32  # K perturbed plans per control step
    max_speed: float = 0.8  # m/s


@struct.dataclass
class MppiWeights:
    goal: jax.Array | float = 1.0  # () per metre of mean distance to the goal
    danger: jax.Array | float = 20.0  # () per metre of overlap, per predicted sample
    margin: jax.Array | float = 0.1  # () m kept beyond the radii
    noise: jax.Array | float = 0.3  # () m/s, σ of the perturbations
    temperature: jax.Array | float = 0.05  # () λ, in units of the cost


class MppiState(struct.PyTreeNode):
    plan: jax.Array  # (H, 2) m/s the nominal velocity plan
    steps: jax.Array  # () int32 control steps planned


def _clip_speed(velocity: jax.Array, max_speed: float) -> jax.Array:
    """``(..., 2)`` m/s scaled down to at most ``max_speed``."""
    speed = jnp.sqrt(jnp.sum(velocity * velocity, axis=-1, keepdims=True) + 1e-12)
    return velocity * jnp.minimum(1.0, max_speed / speed)


def _toward(position: jax.Array, goal: jax.Array, speed: float, dt: float) -> jax.Array:
    """``(2,)`` m/s at the goal at ``speed``, landing on it within ``dt``."""
    offset = goal - position
    distance = jnp.sqrt(jnp.sum(offset * offset) + 1e-12)
    return offset / distance * jnp.minimum(speed, distance / dt)


def _mppi_init(config: MppiConfig, params: ControllerParams, scene: Scene) -> MppiState:
    velocity = _toward(scene.robot_position, scene.robot_goal, config.max_speed, config.dt)
    plan = jnp.broadcast_to(velocity, (config.horizon, 2))
    return MppiState(plan.astype(jnp.float32), jnp.asarray(0, jnp.int32))


def _mppi_costs(config: MppiConfig, weights: MppiWeights, inputs, velocities) -> jax.Array:
    """``S (K,)`` of the velocity sequences ``(K, H, 2)`` (module docstring)."""
    paths = inputs.robot_position + config.dt * jnp.cumsum(velocities, axis=1)  # (K, H, 2)
    goal = jnp.linalg.norm(paths - inputs.goal, axis=-1).mean(axis=1)  # (K,)
    gaps = paths[:, None, :, None] - inputs.human_samples[None]  # (K, M, H, N, 2)
    distance = jnp.sqrt(jnp.sum(gaps * gaps, axis=-1) + 1e-12)  # (K, M, H, N)
    reach = inputs.robot_radius + inputs.human_radius + weights.margin
    overlap = jnp.where(inputs.human_valid, jax.nn.relu(reach - distance), 0.0)
    danger = overlap.sum(axis=(2, 3)).mean(axis=1)  # (K,)
    return weights.goal * goal + weights.danger * danger


def _mppi_plan(config: MppiConfig, params: ControllerParams, inputs: ControllerInput, key, state):
    weights: MppiWeights = params.weights
    noise = weights.noise * jax.random.normal(key, (config.num_samples, config.horizon, 2))
    velocities = _clip_speed(state.plan + noise, config.max_speed)  # (K, H, 2)
    total = _mppi_costs(config, weights, inputs, velocities)
    mix = jax.nn.softmax(-(total - total.min()) / weights.temperature)
    plan = jnp.einsum("k,khd->hd", mix, velocities)
    shifted = jnp.concatenate([plan[1:], plan[-1:]])
    decision = Decision(plan[0], jnp.argmin(total).astype(jnp.int32), total)
    return decision, MppiState(shifted, state.steps + 1)


def _mppi_rollouts(config: MppiConfig, inputs: ControllerInput) -> jax.Array:
    """For figures: the straight path at ``max_speed``, ``(1, H, 2)``."""
    velocity = _toward(inputs.robot_position, inputs.goal, config.max_speed, config.dt)
    times = jnp.arange(1, config.horizon + 1, dtype=jnp.float32) * config.dt
    return (inputs.robot_position + times[:, None] * velocity)[None]


@functools.lru_cache(maxsize=None)
def mppi(config: MppiConfig) -> Controller:
    times = tuple(config.dt * (h + 1) for h in range(config.horizon))
    return Controller(
        "mppi",
        times,
        functools.partial(_mppi_plan, config),
        functools.partial(_mppi_rollouts, config),
        MppiWeights,
        config,
        times[-1],
        (("noise", (0.2, 0.4)),),
        functools.partial(_mppi_init, config),
    )


@register_controller("mppi")
def _mppi_factory(**options) -> Controller:
    return mppi(MppiConfig(**options))


# --- the step counter ------------------------------------------------------------------------


@struct.dataclass
class CounterWeights:
    speed: jax.Array | float = 0.5  # () m/s


def _counter_init(params: ControllerParams, scene: Scene) -> jax.Array:
    return jnp.asarray(0, jnp.int32)  # () control steps planned


def _counter_plan(params: ControllerParams, inputs: ControllerInput, key, count):
    velocity = _toward(inputs.robot_position, inputs.goal, params.weights.speed, 0.1)
    return Decision(velocity, count, jnp.zeros((1,))), count + 1


@functools.lru_cache(maxsize=None)
def step_counter() -> Controller:
    times = tuple(0.1 * (h + 1) for h in range(10))
    rollouts = functools.partial(_mppi_rollouts, MppiConfig(max_speed=0.5))
    return Controller(
        "step-counter",
        times,
        _counter_plan,
        rollouts,
        CounterWeights,
        None,
        times[-1],
        init_state=_counter_init,
    )


@register_controller("step-counter")
def _counter_factory() -> Controller:
    return step_counter()
