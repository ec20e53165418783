"""The robot controller as a plug-in of the closed loop: a named, static set of pure functions.

A controller plans one control step from what the robot sees and the predictor's samples,
carrying a state of its own from one control step to the next (optax's ``init``/``update``
shape)::

    state = controller.init_state(params, scene)                    # a trial's start
    decision, state = controller.plan(params, inputs, key, state)   # (Decision, state)
    rollouts = controller.rollouts(inputs)                          # (K, H, 2), for figures

``inputs`` (:class:`ControllerInput`) carries the predictions already resampled to the
controller's own rollout times ``controller.rollout_times`` (seconds after now), so the loop
(:mod:`crowdjax.rollout`) never needs to know which MPC runs.

``params`` is one pytree, :class:`ControllerParams` ``(weights, cost)``, built in one place, the
loop (:func:`crowdjax.rollout.run_trials`), from the two it is given: ``weights`` is the swept
pytree of that controller (``MpcWeights`` for the sampling MPC of this package,
``ReleasedWeights`` for the authors' released MPC, ``StraightToGoalWeights`` for the
straight-to-goal robot that ignores predictions; one per trial, a sweep's setting) and ``cost``
the profile's fixed scales (``CostParams``, shared by the batch; read by the sampling MPC only,
the released MPC's scales being part of its weights). The weights keep their own types, fields,
files and sweep grids; a controller reads ``params.weights`` and, if it wants them,
``params.cost``.

``key`` is a fresh PRNG key every control step, derived from the trial's key
(``crowdjax.rollout.CONTROLLER_STREAM``), for a sampling controller (CEM, MPPI); ``state`` is
any pytree (its warm start: the previous plan, shifted), of the same shapes and dtypes at every
step: what ``init_state(params, scene)`` gives for the trial's :class:`Scene` (its start), then
what ``plan`` returns. A stateless controller keeps :func:`no_state` (``()``) and hands the state
back unchanged; the built-in controllers are stateless and ignore the key.

Controllers are built by cached factories from frozen configs, so the same config gives the
same (hashable) controller and a compiled batch is reused.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.config import (
    DT,
    ROBOT_SPEED,
    MpcConfig,
    MpcWeights,
    ReleasedMpcConfig,
    StraightToGoalConfig,
)
from crowdjax.mpc.candidates import candidate_rollouts
from crowdjax.mpc.plan import plan
from crowdjax.registry import Registry
from crowdjax.types import ControllerInput, ControllerParams, Decision, Scene


def no_state(params: ControllerParams, scene: Scene) -> tuple:
    """The initial state of a stateless controller: ``()``, an empty pytree."""
    del params, scene
    return ()


class Controller(NamedTuple):
    """A robot controller (hashable: a static argument of the compiled batch)."""

    name: str
    rollout_times: tuple[float, ...]  # (H,) seconds after now at which predictions are needed
    # plan(params, inputs, key, state) -> (Decision, state), one control step (module docstring)
    plan: Callable[[ControllerParams, ControllerInput, jax.Array, Any], tuple[Decision, Any]]
    rollouts: Callable[[ControllerInput], jax.Array]
    weights_type: type  # the pytree class of ``weights``
    config: Any  # the frozen config it was built from (for tables of settings)
    horizon: float  # seconds the cost looks ahead (the MPC horizon)
    # What ``crowdjax sweep`` varies when no field is named: (field of ``weights_type``,
    # values) pairs; () for none (then the fields to sweep must be named, ``--grid``).
    default_grid: tuple[tuple[str, tuple[float, ...]], ...] = ()
    # init_state(params, scene) -> state: the state of a trial's first control step
    init_state: Callable[[ControllerParams, Scene], Any] = no_state


# The default sweep grids of the two MPCs (field -> values; every combination is a setting).
SAMPLING_GRID = (
    ("goal", (1.0,)),
    ("danger", (4.0, 16.0, 64.0)),
    ("personal_space", (0.0, 0.1, 0.4)),
    ("consistency", (0.0, 1.0, 4.0, 16.0)),
)
RELEASED_GRID = (
    ("q_goal", (1.0, 5.0, 25.0)),
    ("q_obs", (0.2, 1.0, 5.0)),
    ("q_wind", (0.0, 5.0, 25.0)),
)


def _sampling_plan(
    config: MpcConfig, params: ControllerParams, inputs: ControllerInput, key, state
) -> tuple[Decision, tuple]:
    del key  # deterministic
    decision = plan(
        inputs.robot_position,
        inputs.goal,
        inputs.human_samples,
        inputs.human_position,
        inputs.ego_samples,
        inputs.human_valid,
        inputs.robot_radius,
        inputs.human_radius,
        params.weights,
        config,
        params.cost,
        inputs.obstacles,
    )
    return Decision(decision.velocity, decision.choice.astype(jnp.int32), decision.total), state


def _sampling_rollouts(config: MpcConfig, inputs: ControllerInput) -> jax.Array:
    return candidate_rollouts(inputs.robot_position, inputs.goal, config).rollouts


@functools.lru_cache(maxsize=None)
def sampling_mpc(config: MpcConfig | None = None) -> Controller:
    """This package's sampling MPC (:mod:`crowdjax.mpc.plan`): ``config.num_headings``
    rollouts around the goal heading, ``config.horizon`` steps of ``config.dt``."""
    if config is None:
        return sampling_mpc(MpcConfig())
    times = tuple(config.dt * (h + 1) for h in range(config.horizon))
    return Controller(
        "sampling-mpc",
        times,
        functools.partial(_sampling_plan, config),
        functools.partial(_sampling_rollouts, config),
        MpcWeights,
        config,
        times[-1],
        SAMPLING_GRID,
    )


def _released_plan(
    config, params: ControllerParams, inputs: ControllerInput, key, state
) -> tuple[Decision, tuple]:
    from crowdjax.mpc.released import released_plan

    del key  # deterministic; params.cost unused: the released scales are part of its weights
    plan = released_plan(
        inputs.robot_position,
        inputs.robot_velocity,
        inputs.goal,
        inputs.human_samples,
        inputs.human_position,
        inputs.human_velocity,
        inputs.robot_radius,
        inputs.human_radius,
        inputs.ego_samples,
        inputs.human_valid,
        params.weights,
        config,
        obstacles=inputs.obstacles,
    )
    return Decision(plan.velocity, plan.choice.astype(jnp.int32), plan.total), state


def _released_rollouts(config, inputs: ControllerInput) -> jax.Array:
    from crowdjax.mpc.released import current_heading, released_candidates

    position, goal = inputs.robot_position, inputs.goal
    heading = current_heading(position, inputs.robot_velocity, goal, config)
    return released_candidates(position, heading, goal, config)[..., :2]


@functools.lru_cache(maxsize=None)
def released_mpc(config) -> Controller:
    """The authors' released MPC (:mod:`crowdjax.mpc.released`) for a ``ReleasedMpcConfig``.

    Predictions are resampled to ``T + 1`` rollout steps so that the predicted velocities are
    the released forward differences at every one of the ``T`` steps the cost reads."""
    from crowdjax.mpc.released import ReleasedWeights

    times = tuple(config.dt * (t + 1) for t in range(config.steps + 1))
    return Controller(
        "released-mpc",
        times,
        functools.partial(_released_plan, config),
        functools.partial(_released_rollouts, config),
        ReleasedWeights,
        config,
        config.dt * config.steps,
        RELEASED_GRID,
    )


# --- the straight-to-goal robot -----------------------------------------------------------------


@struct.dataclass
class StraightToGoalWeights:
    """Swept parameters of the straight-to-goal robot."""

    speed: jax.Array | float = ROBOT_SPEED  # () m/s, preferred speed
    arrival_time: jax.Array | float = DT  # () s: slows down to reach the goal in this time


def _straight_plan(params: ControllerParams, inputs: ControllerInput, key, state):
    """Towards the goal at ``min(speed, distance / arrival_time)`` (zero on the goal)."""
    del key
    weights: StraightToGoalWeights = params.weights
    offset = inputs.goal - inputs.robot_position
    distance_sq = jnp.sum(offset * offset)
    distance = jnp.sqrt(jnp.where(distance_sq > 0, distance_sq, 1.0))
    gain = jnp.minimum(weights.speed / distance, 1.0 / weights.arrival_time)
    velocity = jnp.where(distance_sq > 0, offset * gain, 0.0)
    return Decision(velocity, jnp.asarray(0, jnp.int32), jnp.zeros((1,), velocity.dtype)), state


def _straight_rollouts(config: StraightToGoalConfig, inputs: ControllerInput) -> jax.Array:
    """The one candidate, for figures: the segment to the goal at ``horizon`` even steps,
    ``(1, horizon, 2)`` (its speed is a weight, not known here)."""
    fraction = jnp.arange(1, config.horizon + 1, dtype=jnp.float32) / config.horizon
    offset = inputs.goal - inputs.robot_position
    return (inputs.robot_position + fraction[:, None] * offset)[None]


@functools.lru_cache(maxsize=None)
def straight_to_goal(config: StraightToGoalConfig | None = None) -> Controller:
    """The reference robot: straight at the goal, ignoring every prediction (its speed and
    arrival time are :class:`StraightToGoalWeights`, swept like any weights)."""
    if config is None:
        return straight_to_goal(StraightToGoalConfig())
    times = tuple(config.dt * (h + 1) for h in range(config.horizon))
    return Controller(
        "straight-to-goal",
        times,
        _straight_plan,
        functools.partial(_straight_rollouts, config),
        StraightToGoalWeights,
        config,
        times[-1],
    )


# --- the registry ---------------------------------------------------------------------------

CONTROLLERS = Registry("controller")  # name -> factory(**options) -> Controller


def register_controller(name: str):
    """Decorator: register a factory ``factory(**options) -> Controller`` under ``name``.

    The factory must return equal (hashable) controllers for equal options, e.g. by building
    them from a frozen config behind ``functools.lru_cache``, so that a compiled batch is
    reused; its ``weights_type()`` is the controller's default weight setting."""
    return CONTROLLERS.decorator(name)


def get_controller(name: str, **options) -> Controller:
    """Build the controller registered as ``name`` (``sampling-mpc``, ``released-mpc``,
    ``straight-to-goal``, or a plugin's)."""
    return CONTROLLERS.get(name)(**options)


def controllers() -> list[str]:
    """Names of the registered controllers."""
    return CONTROLLERS.names()


@register_controller("sampling-mpc")
def _sampling_mpc_factory(**options) -> Controller:
    return sampling_mpc(MpcConfig(**options))


@register_controller("released-mpc")
def _released_mpc_factory(**options) -> Controller:
    return released_mpc(ReleasedMpcConfig(**options))


@register_controller("straight-to-goal")
def _straight_to_goal_factory(**options) -> Controller:
    return straight_to_goal(StraightToGoalConfig(**options))
