"""The known future: where the humans will be, for those whose motion does not depend on the robot.

A human's future is determined without the robot when it does not react to it:

* ``REPLAY``: the recorded track (:func:`crowdjax.sim.behaviours.replay_frame`);
* ``STRAIGHT_WALKER`` and ``DISTRACTED_WALKER``: their script, rolled forward exactly as
  :func:`crowdjax.sim.world.world_step` moves them (``update_phase``, ``desired_velocities``,
  ``p <- p + v dt`` every control step);
* ``GOAL_SEEKER`` (ORCA, reacts to the robot) and ``MODEL_WALKER`` (a velocity the closed loop
  sets from a crowd model) are unknown, and so are padded humans.

The future is given on a grid of ``stride`` control steps after the state's step ``s``: grid step
``j = 1..horizon`` is control step ``s + stride · j``. A human is known at grid step ``j`` only if
it is present (:func:`crowdjax.sim.world.humans_present`) at every grid step from now (``j = 0``)
to ``j``: a person who left, or has not appeared yet, is not known, as the online error does not
score them (:func:`crowdjax.metrics.online_prediction_errors`).

Shapes: ``N`` humans, ``J = horizon``; metres.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crowdjax.config import WorldConfig
from crowdjax.sim import behaviours
from crowdjax.sim.world import humans_present
from crowdjax.types import Scene, WorldState

KNOWN_KINDS = (behaviours.REPLAY, behaviours.STRAIGHT_WALKER, behaviours.DISTRACTED_WALKER)


def _is_kind(kind: jax.Array, kinds) -> jax.Array:
    return jnp.any(jnp.stack([kind == k for k in kinds]), axis=0)


def scripted_future(
    scene: Scene, state: WorldState, num_steps: int, config: WorldConfig
) -> jax.Array:
    """The scripted walkers' positions after each of the next ``num_steps`` control steps,
    ``(num_steps, N, 2)``, as ``world_step`` moves them (other humans: meaningless)."""
    params = scene.behaviour

    def step(carry, _):
        position, velocity, phase, now = carry
        phase = behaviours.update_phase(params, phase, position)
        velocity = behaviours.desired_velocities(
            params,
            phase,
            position,
            velocity,
            now,
            config.dt,
            stride=config.replay_stride,
            past_frames=config.past_frames,
        )
        position = position + velocity * config.dt
        return (position, velocity, phase, now + 1), position

    start = (state.human_position, state.human_velocity, state.behaviour, state.step)
    _, positions = jax.lax.scan(step, start, None, length=num_steps)
    return positions


def known_future(
    scene: Scene, state: WorldState, horizon: int, stride: int, config: WorldConfig
) -> tuple[jax.Array, jax.Array]:
    """Each human's position at control steps ``state.step + stride · j``, ``j = 1..horizon``,
    where it is determined without the robot (module docstring).

    Returns ``positions (horizon, N, 2)`` metres and ``known (horizon, N)`` bool; positions
    where ``known`` is false are meaningless."""
    with jax.named_scope("known_future"):
        grid = state.step + stride * jnp.arange(horizon + 1)  # (J + 1,) control steps
        replayed = jax.vmap(
            lambda step: behaviours.replay_frame(
                scene.behaviour, step, config.replay_stride, config.past_frames
            )
        )(grid[1:])  # (J, N, 2)
        scripted = scripted_future(scene, state, horizon * stride, config)[stride - 1 :: stride]
        kind = scene.behaviour.kind
        positions = jnp.where((kind == behaviours.REPLAY)[:, None], replayed, scripted)
        here = jax.vmap(lambda step: humans_present(scene, step, config))(grid)  # (J + 1, N)
        stayed = jnp.cumprod(here.astype(jnp.int32), axis=0)[1:] > 0
        known = stayed & _is_kind(kind, KNOWN_KINDS)[None] & scene.human_valid[None]
    return positions, known
