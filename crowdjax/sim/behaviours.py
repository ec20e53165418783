"""Scripted human behaviours as data: a per-human behaviour id and parameters.

Every human of a scene carries ``kind`` (one of the ids below) and the parameters of every
behaviour; one batch mixes behaviours, no behaviour is a separate compile.

* ``GOAL_SEEKER``: ORCA agent; preferred velocity towards ``goal`` at ``preferred_speed``,
  slowing in the last step so as to stop on the goal (``towards``); or, where the world sets a
  ``seeker_speed`` (:func:`desired_velocities`), at that speed for every goal seeker.
* ``STRAIGHT_WALKER``: non-reactive (the "aggressive" human): walks ``towards(goal)`` and ignores
  everyone; others still see it and avoid it.
* ``DISTRACTED_WALKER``: non-reactive: walks towards ``turn_point``, turns back there, returns to
  ``start`` and stops (``phase`` 0 outbound, 1 returning).
* ``REPLAY``: follows ``trajectory``, e.g. a recorded ETH/UCY track; non-reactive.
* ``MODEL_WALKER``: keeps the velocity the closed loop sets at every prediction tick (one
  sample of a crowd model, e.g. S-GAN; :mod:`crowdjax.rollout`); non-reactive to ORCA.

Replayed frames and presence. ``trajectory (N, F, 2)`` holds positions on a frame grid of
``stride`` control steps, frame ``f`` at control step ``(f - past_frames) · stride`` (frames
before step 0 are the recorded past the predictors see from the first tick); between frames
the position is linearly interpolated, after the last frame held. ``present (N, F)`` says
whether the human is in the scene at each frame (``None``: always, from step 0): between two
frames a human is present only if it is at both, so it appears at its first recorded frame and
leaves after its last; before the first frame of the table nobody is present. A human that is
not present is invisible: no collision, no ORCA neighbour, not seen by the robot.

Shapes: ``N`` humans, ``F`` frames; metres, seconds, m/s.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from crowdjax.types import BehaviourParams, BehaviourState

GOAL_SEEKER = 0
STRAIGHT_WALKER = 1
DISTRACTED_WALKER = 2
REPLAY = 3
MODEL_WALKER = 4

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


def _frame(params: BehaviourParams, step: jax.Array, stride: int, past_frames: int):
    """Frame index ``f``, the next one and the fraction between them of control step ``step``
    (clamped to the table), and whether the step is at or after the table's first frame."""
    frames = params.trajectory.shape[1]
    offset = jnp.asarray(step) + past_frames * stride
    raw = jnp.floor_divide(offset, stride)
    index = jnp.clip(raw, 0, frames - 1)
    following = jnp.minimum(index + 1, frames - 1)
    fraction = jnp.where(raw >= frames - 1, 0.0, jnp.remainder(offset, stride) / stride)
    return index, following, fraction, raw >= 0


def replay_frame(
    params: BehaviourParams, step: jax.Array, stride: int = 1, past_frames: int = 0
) -> jax.Array:
    """Replayed positions at control step ``step`` (module docstring). ``(N, 2)``."""
    index, following, fraction, _ = _frame(params, step, stride, past_frames)
    here, there = params.trajectory[:, index], params.trajectory[:, following]
    return here + fraction * (there - here)


def present(
    params: BehaviourParams, step: jax.Array, stride: int = 1, past_frames: int = 0
) -> jax.Array:
    """``(N,)`` bool: each human is in the scene at control step ``step`` (module docstring)."""
    index, following, fraction, started = _frame(params, step, stride, past_frames)
    if params.present is None:
        return jnp.broadcast_to(started & (jnp.asarray(step) >= 0), params.kind.shape)
    both = params.present[:, index] & ((fraction == 0) | params.present[:, following])
    return both & started


def desired_velocities(
    params: BehaviourParams,
    state: BehaviourState,
    positions: jax.Array,
    velocities: jax.Array,
    step: jax.Array,
    dt: float,
    arrival_time: jax.Array | float | None = None,
    stride: int = 1,
    past_frames: int = 0,
    seeker_speed: jax.Array | float | None = None,
) -> jax.Array:
    """Each human's wish for this step ``(N, 2)`` m/s: the preferred velocity of a goal seeker
    (fed to ORCA), the velocity of a non-reactive walker (applied as is): a model walker keeps
    ``velocities``, a replayed human moves to its next frame (zero unless present now and then).

    Walkers land on their targets (``towards`` with ``dt``); a goal seeker slows down to
    ``distance / arrival_time`` near its goal (``arrival_time = dt``, the default, lands on it;
    CrowdNav's ORCA humans use 1 s).

    ``seeker_speed`` (m/s; None: each human's ``preferred_speed``) replaces the goal seekers'
    speed in their preferred velocity ``delta · min(seeker_speed / |delta|, 1 / arrival_time)``.
    CrowdNav's ORCA humans (``crowd_nav/policy/orca.py``: ``velocity / speed if speed > 1 else
    velocity``) want 1 m/s towards the goal beyond 1 m from it (``seeker_speed = 1``,
    ``arrival_time = 1``) while ORCA caps their speed at their v_pref (0.8 m/s): the two
    preferred velocities differ in length, so where an avoidance constraint binds ORCA's
    answer (the allowed velocity closest to the preferred one) differs too."""
    target = jnp.where(
        (params.kind == DISTRACTED_WALKER)[:, None],
        jnp.where((state.phase == 0)[:, None], params.turn_point, params.start),
        params.goal,
    )
    walking = towards(positions, target, params.preferred_speed, dt)
    if arrival_time is not None:
        speed = params.preferred_speed if seeker_speed is None else seeker_speed
        seeking = towards(positions, target, speed, arrival_time)
        walking = jnp.where((params.kind == GOAL_SEEKER)[:, None], seeking, walking)
    walking = jnp.where((params.kind == MODEL_WALKER)[:, None], velocities, walking)
    frames = functools.partial(replay_frame, params, stride=stride, past_frames=past_frames)
    moving = present(params, step, stride, past_frames) & present(
        params, step + 1, stride, past_frames
    )
    replay = jnp.where(moving[:, None], (frames(step + 1) - frames(step)) / dt, 0.0)
    return jnp.where((params.kind == REPLAY)[:, None], replay, walking)
