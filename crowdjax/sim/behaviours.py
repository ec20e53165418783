"""Scripted human behaviours as data: a per-human behaviour id and parameters.

Every human of a scene carries ``kind`` (one of the ids below) and the parameters of every
behaviour; one batch mixes behaviours, no behaviour is a separate compile.

* ``GOAL_SEEKER``: ORCA agent; preferred velocity towards ``goal`` at ``preferred_speed``,
  slowing in the last step so as to stop on the goal (``towards``).
* ``STRAIGHT_WALKER``: non-reactive (the "aggressive" human): walks ``towards(goal)`` and ignores
  everyone; others still see it and avoid it.
* ``DISTRACTED_WALKER``: non-reactive: walks towards ``turn_point``, turns back there, returns to
  ``start`` and stops (``phase`` 0 outbound, 1 returning).
* ``REPLAY``: follows ``trajectory`` (positions every control step from step 0; held at the last
  frame), e.g. a recorded ETH/UCY track; non-reactive.

Shapes: ``N`` humans, ``R`` replay frames; metres, seconds, m/s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crowdjax.types import BehaviourParams, BehaviourState

GOAL_SEEKER = 0
STRAIGHT_WALKER = 1
DISTRACTED_WALKER = 2
REPLAY = 3
BEHAVIOUR_NAMES = ("goal_seeker", "straight_walker", "distracted_walker", "replay")

# A distracted walker turns back when it is this close to its turn point (metres).
ARRIVAL_TOLERANCE = 1e-3


def init_state(params: BehaviourParams) -> BehaviourState:
    return BehaviourState(phase=jnp.zeros(params.kind.shape, jnp.int32))


def is_reactive(params: BehaviourParams) -> jax.Array:
    """``(N,)`` bool: the humans whose velocity comes from ORCA."""
    return params.kind == GOAL_SEEKER


def towards(position: jax.Array, target: jax.Array, speed: jax.Array, dt: float) -> jax.Array:
    """Velocity from ``position`` to ``target`` at ``speed``, capped so one step of ``dt`` lands
    on the target: ``delta * min(speed / |delta|, 1 / dt)``; 0 on the target. ``(..., 2)``."""
    delta = target - position
    distance_sq = jnp.sum(delta * delta, axis=-1)
    distance = jnp.sqrt(jnp.where(distance_sq > 0, distance_sq, 1.0))
    gain = jnp.where(distance_sq > 0, jnp.minimum(speed / distance, 1.0 / dt), 0.0)
    return delta * gain[..., None]


def update_phase(
    params: BehaviourParams, state: BehaviourState, positions: jax.Array
) -> BehaviourState:
    """Distracted walkers that reached their turn point start walking back."""
    offset = positions - params.turn_point
    arrived = jnp.sum(offset * offset, axis=-1) <= ARRIVAL_TOLERANCE**2
    turn = (params.kind == DISTRACTED_WALKER) & (state.phase == 0) & arrived
    return BehaviourState(phase=jnp.where(turn, 1, state.phase))


def replay_frame(params: BehaviourParams, step: jax.Array) -> jax.Array:
    """Replayed positions at control step ``step`` (clamped to the last frame). ``(N, 2)``."""
    frames = params.trajectory.shape[1]
    return params.trajectory[:, jnp.clip(step, 0, frames - 1)]


def desired_velocities(
    params: BehaviourParams,
    state: BehaviourState,
    positions: jax.Array,
    step: jax.Array,
    dt: float,
    arrival_time: jax.Array | float | None = None,
) -> jax.Array:
    """Each human's wish for this step ``(N, 2)`` m/s: the preferred velocity of a goal seeker
    (fed to ORCA), the velocity of a non-reactive walker (applied as is).

    Walkers land on their targets (``towards`` with ``dt``); a goal seeker slows down to
    ``distance / arrival_time`` near its goal (``arrival_time = dt``, the default, lands on it;
    CrowdNav's ORCA humans use 1 s: unit preferred speed beyond 1 m, proportional within)."""
    target = jnp.where(
        (params.kind == DISTRACTED_WALKER)[:, None],
        jnp.where((state.phase == 0)[:, None], params.turn_point, params.start),
        params.goal,
    )
    walking = towards(positions, target, params.preferred_speed, dt)
    if arrival_time is not None:
        seeking = towards(positions, target, params.preferred_speed, arrival_time)
        walking = jnp.where((params.kind == GOAL_SEEKER)[:, None], seeking, walking)
    replay = (replay_frame(params, step + 1) - positions) / dt
    return jnp.where((params.kind == REPLAY)[:, None], replay, walking)
