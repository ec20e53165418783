"""The paper's three crowd conditions, simulated, generated from a trial key.

Workspace ``W x H = 3.6 x 4.5`` m; the robot goes from ``(0, 0)`` to ``(W, H)``. Every scene has
``N = config.max_humans`` (3) human slots; the unused ones are padded (``human_valid`` false).

* ``cooperative`` (id 0): 3 ORCA goal seekers across the corners,
  ``(W, H) -> (0, 0)``, ``(W, 0) -> (0, H)``, ``(0, H) -> (W, 0)``.
* ``aggressive`` (id 1): 1 non-reactive straight walker ``(W, H) -> (0, 0)``, head-on with the
  robot.
* ``distracted`` (id 2): 1 non-reactive distracted walker from the left side ``(0, y)`` towards
  the right side ``(W, y)``; at the fraction ``f`` of the way, ``(f W, y)``, it turns and walks back
  to its start.

Randomisation of a trial (``ScenarioParams``; ``U`` uniform, independent per human and axis):

* start jitter: each human start ``+ U[-start_jitter, start_jitter]^2`` (0.1 m);
* goal jitter: each goal ``+ U[-goal_jitter, goal_jitter]^2`` (0.1 m);
* preferred speed ``U[speed - speed_jitter, speed + speed_jitter]`` (0.8 +- 0.1 m/s);
* distracted height ``y ~ U[distracted_low, distracted_high]`` (1.75 .. 2.75 m), then jittered
  as a start; turn fraction ``f ~ U[turn_low, turn_high]`` (0.35 .. 0.75).

The robot's start and goal are not randomised. The key of a trial is split into one named subkey
per condition and per quantity, so a trial key gives the same scene to every predictor and
weight (paired comparisons), and the condition is data: ``make_scene`` under ``vmap`` over
condition ids batches the three conditions in one compile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.sim import behaviours
from crowdjax.sim.world import WorldConfig
from crowdjax.types import BehaviourParams, Scene

COOPERATIVE = 0
AGGRESSIVE = 1
DISTRACTED = 2
CONDITIONS = ("cooperative", "aggressive", "distracted")


@struct.dataclass
class ScenarioParams:
    """The distribution of scenes (swept like any parameter; module docstring)."""

    width: jax.Array | float = 3.6  # () metres, workspace x extent
    height: jax.Array | float = 4.5  # () metres, workspace y extent
    start_jitter: jax.Array | float = 0.1  # () metres, half-width of the uniform start noise
    goal_jitter: jax.Array | float = 0.1  # () metres, half-width of the uniform goal noise
    speed: jax.Array | float = 0.8  # () m/s, mean preferred speed of the humans
    speed_jitter: jax.Array | float = 0.1  # () m/s, half-width of the uniform speed noise
    distracted_low: jax.Array | float = 1.75  # () metres, lowest start height of the distracted
    distracted_high: jax.Array | float = 2.75  # () metres, highest
    turn_low: jax.Array | float = 0.35  # () fraction of the width where it may turn, lowest
    turn_high: jax.Array | float = 0.75  # () highest


def _scene(
    condition: int,
    kind: jax.Array,
    start: jax.Array,
    goal: jax.Array,
    turn_point: jax.Array,
    speed: jax.Array,
    num_valid: int,
    params: ScenarioParams,
    config: WorldConfig,
) -> Scene:
    """Pad ``num_valid`` humans to ``config.max_humans`` and build the scene."""
    n = config.max_humans

    def pad(x, fill=0.0):
        x = jnp.asarray(x)
        widths = [(0, n - x.shape[0])] + [(0, 0)] * (x.ndim - 1)
        return jnp.pad(x, widths, constant_values=fill)

    start = pad(start).astype(jnp.float32)
    behaviour = BehaviourParams(
        kind=pad(kind, behaviours.GOAL_SEEKER).astype(jnp.int32),
        start=start,
        goal=pad(goal).astype(jnp.float32),
        turn_point=pad(turn_point).astype(jnp.float32),
        preferred_speed=pad(speed).astype(jnp.float32),
        trajectory=jnp.broadcast_to(start[:, None], (n, config.replay_length, 2)),
    )
    return Scene(
        condition=jnp.asarray(condition, jnp.int32),
        human_valid=jnp.arange(n) < num_valid,
        human_position=start,
        human_velocity=jnp.zeros((n, 2), jnp.float32),
        behaviour=behaviour,
        robot_position=jnp.zeros((2,), jnp.float32),
        robot_goal=jnp.stack([jnp.asarray(params.width), jnp.asarray(params.height)]).astype(
            jnp.float32
        ),
    )


def _jitter(key: jax.Array, shape, half_width) -> jax.Array:
    return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0) * half_width


def _speeds(key: jax.Array, count: int, params: ScenarioParams) -> jax.Array:
    return params.speed + _jitter(key, (count,), params.speed_jitter)


def cooperative(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """3 ORCA humans across the corners and diagonals."""
    start_key, goal_key, speed_key = jax.random.split(key, 3)
    w, h = params.width, params.height
    start = jnp.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]) * jnp.stack([w, h])
    goal = jnp.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]) * jnp.stack([w, h])
    start = start + _jitter(start_key, (3, 2), params.start_jitter)
    goal = goal + _jitter(goal_key, (3, 2), params.goal_jitter)
    kind = jnp.full((3,), behaviours.GOAL_SEEKER)
    return _scene(
        COOPERATIVE, kind, start, goal, start, _speeds(speed_key, 3, params), 3, params, config
    )


def aggressive(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """1 non-reactive human exchanging corners with the robot, head-on."""
    start_key, goal_key, speed_key = jax.random.split(key, 3)
    start = jnp.stack([params.width, params.height])[None] + _jitter(
        start_key, (1, 2), params.start_jitter
    )
    goal = _jitter(goal_key, (1, 2), params.goal_jitter)
    kind = jnp.full((1,), behaviours.STRAIGHT_WALKER)
    return _scene(
        AGGRESSIVE, kind, start, goal, start, _speeds(speed_key, 1, params), 1, params, config
    )


def distracted(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """1 non-reactive human walking right from the left side, turning back part-way."""
    height_key, start_key, turn_key, speed_key = jax.random.split(key, 4)
    y = jax.random.uniform(
        height_key, (), minval=params.distracted_low, maxval=params.distracted_high
    )
    start = jnp.stack([jnp.zeros(()), y])[None] + _jitter(start_key, (1, 2), params.start_jitter)
    fraction = jax.random.uniform(turn_key, (), minval=params.turn_low, maxval=params.turn_high)
    turn_point = start + jnp.stack([fraction * params.width, jnp.zeros(())])[None]
    right_side = start + jnp.stack([params.width, jnp.zeros(())])[None]
    kind = jnp.full((1,), behaviours.DISTRACTED_WALKER)
    return _scene(
        DISTRACTED,
        kind,
        start,
        right_side,
        turn_point,
        _speeds(speed_key, 1, params),
        1,
        params,
        config,
    )


def make_scene(
    key: jax.Array, condition: jax.Array, params: ScenarioParams, config: WorldConfig
) -> Scene:
    """The scene of condition ``condition`` (int id, may be traced) for the trial ``key``.

    All three generators run and the condition selects one (cheap; no branch under ``vmap``).
    """
    cooperative_key, aggressive_key, distracted_key = jax.random.split(key, 3)
    scenes = [
        cooperative(cooperative_key, params, config),
        aggressive(aggressive_key, params, config),
        distracted(distracted_key, params, config),
    ]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves)[condition], *scenes)


def trial_keys(key: jax.Array, num_trials: int) -> jax.Array:
    """``fold_in(key, i)`` for ``i < num_trials``: the keys shared by every compared method."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num_trials))
