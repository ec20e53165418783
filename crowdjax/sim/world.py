"""The simulated world: humans (ORCA or scripted) and one holonomic robot, stepped at ``dt``.

One step (``world_step``) of a trial, given the robot's velocity command ``u``:

1. distracted walkers at their turn point turn back (``behaviours.update_phase``);
2. each human's desired velocity (``behaviours.desired_velocities``);
3. ORCA for the goal seekers over the ``N + 1`` agents ``[humans..., robot]``: the robot is
   agent ``N``, seen with velocity ``u`` and radius ``robot_radius``; it does not run ORCA;
   non-reactive humans are seen with their current velocity and move as scripted;
4. ``p <- p + v dt`` for humans and robot (replayed humans land on their recorded frame);
5. success when ``|p_robot - goal| < goal_tolerance``; timeout after ``num_steps`` steps; a
   collision when a valid human is closer than ``robot_radius + human radius``, recorded and the
   trial goes on (``config.end_on_collision``: it ends there, a failure). Only the humans present
   at a step (``humans_present``: replayed people appear and leave, :mod:`behaviours`) take part
   in ORCA, collisions and distances. With a static map (``scene.obstacles``, else an open
   floor) the ORCA humans avoid its walls (RVO2's obstacle lines, :mod:`obstacles`), the robot
   closer than ``robot_radius`` to a wall is a wall collision (``wall_collided``, its own flag,
   ending the trial like a collision under ``end_on_collision``), and the robot's distance to
   the nearest wall is recorded (``StepOutput.wall_clearance``). A finished trial is
   frozen: further steps return the state unchanged (unless ``config.freeze_when_done`` is
   false; the flags stay set).

The closed loop that scans ``world_step`` under a robot controller is :mod:`crowdjax.rollout`.

Shapes: ``N = config.max_humans`` (padded, ``Scene.human_valid``); metres, seconds, m/s.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from crowdjax.config import OrcaParams, SimParams, WorldConfig
from crowdjax.sim import behaviours
from crowdjax.sim.obstacles import clearance as wall_clearance
from crowdjax.sim.orca import OrcaInfo, orca_velocities
from crowdjax.types import Scene, StepOutput, WorldState


def initial_state(scene: Scene) -> WorldState:
    return WorldState(
        step=jnp.asarray(0, jnp.int32),
        human_position=scene.human_position,
        human_velocity=scene.human_velocity,
        behaviour=behaviours.init_state(scene.behaviour),
        robot_position=scene.robot_position,
        robot_velocity=jnp.zeros_like(scene.robot_position),
        success=jnp.asarray(False),
        timeout=jnp.asarray(False),
        collided=jnp.asarray(False),
        stopped=jnp.asarray(False),
        wall_collided=None if scene.obstacles is None else jnp.asarray(False),
    )


def clip_speed(velocity: jax.Array, max_speed: jax.Array) -> jax.Array:
    """Scale ``(..., 2)`` velocities down to at most ``max_speed``."""
    speed_sq = jnp.sum(velocity * velocity, axis=-1, keepdims=True)
    speed = jnp.sqrt(jnp.where(speed_sq > 0, speed_sq, 1.0))
    return jnp.where(speed > max_speed, velocity * (max_speed / speed), velocity)


def humans_present(scene: Scene, step: jax.Array, config: WorldConfig) -> jax.Array:
    """``(N,)`` bool: the scene's valid humans that are in it at control step ``step``."""
    return scene.human_valid & behaviours.present(
        scene.behaviour, step, config.replay_stride, config.past_frames
    )


def robot_human_distances(scene: Scene, state: WorldState, config: WorldConfig) -> jax.Array:
    """Distance from the robot to each human, ``inf`` for padded and absent humans. ``(N,)``
    metres."""
    offset = state.human_position - state.robot_position
    distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    return jnp.where(humans_present(scene, state.step, config), distance, jnp.inf)


def _orca_params_with_robot(params: SimParams, num_humans: int) -> OrcaParams:
    """Per-agent ORCA parameters over ``[humans..., robot]``: radii are the body radii plus
    ``orca_margin``; of the robot only its radius matters."""
    orca = params.orca

    def extend(value, robot_value):
        value = jnp.broadcast_to(jnp.asarray(value, jnp.float32), (num_humans,))
        return jnp.concatenate([value, jnp.asarray(robot_value, jnp.float32)[None]])

    return OrcaParams(
        neighbor_dist=extend(orca.neighbor_dist, 0.0),
        time_horizon=extend(orca.time_horizon, 1.0),
        time_horizon_obst=extend(orca.time_horizon_obst, 1.0),
        radius=extend(
            params.human_radius + params.orca_margin, params.robot_radius + params.orca_margin
        ),
        max_speed=extend(orca.max_speed, 0.0),
        max_neighbors=orca.max_neighbors,
    )


def _human_velocities(
    scene: Scene,
    state: WorldState,
    command: jax.Array,
    params: SimParams,
    config: WorldConfig,
) -> tuple[Any, jax.Array, OrcaInfo, jax.Array]:
    """Steps 1 to 3 of the module docstring: the humans' phases and velocities this step.

    ``command (2,)`` m/s is the robot's clipped velocity (seen by ORCA where
    ``config.robot_seen_velocity == "command"``). Returns ``(phase, human_velocity (N, 2) m/s,
    info, reactive (N,))``: the behaviours' new state, every human's velocity (a padded slot
    keeps its own), ORCA's per-human flags and which humans ORCA steers."""
    num_humans = scene.human_valid.shape[0]
    phase = behaviours.update_phase(scene.behaviour, state.behaviour, state.human_position)
    desired = behaviours.desired_velocities(
        scene.behaviour,
        phase,
        state.human_position,
        state.human_velocity,
        state.step,
        config.dt,
        params.arrival_time,
        config.replay_stride,
        config.past_frames,
        params.seeker_speed,
    )
    here = humans_present(scene, state.step, config)
    positions = jnp.concatenate([state.human_position, state.robot_position[None]])
    seen = command if config.robot_seen_velocity == "command" else state.robot_velocity
    velocities = jnp.concatenate([state.human_velocity, seen[None]])
    preferred = jnp.concatenate([desired, jnp.zeros((1, 2), desired.dtype)])
    valid = jnp.concatenate([here, jnp.full((1,), not config.robot_absent)])
    if config.reactive_humans:
        orca, info = orca_velocities(
            positions,
            velocities,
            preferred,
            valid,
            _orca_params_with_robot(params, num_humans),
            config.dt,
            num_deciding=num_humans,
            obstacles=scene.obstacles,
        )
    else:  # no goal seeker in any scene of the batch: ORCA would decide nobody's velocity
        orca = desired
        info = OrcaInfo(jnp.zeros((num_humans,), jnp.int32), jnp.zeros((num_humans,), bool))
    reactive = behaviours.is_reactive(scene.behaviour)
    human_velocity = jnp.where(reactive[:, None], orca, desired)
    human_velocity = jnp.where(scene.human_valid[:, None], human_velocity, state.human_velocity)
    return phase, human_velocity, info, reactive


def _human_positions(
    scene: Scene, state: WorldState, human_velocity: jax.Array, config: WorldConfig
) -> jax.Array:
    """Step 4 for the humans: ``p + v dt``, replayed humans on their recorded frame, padded
    slots where they are. ``(N, 2)`` metres."""
    moved = state.human_position + human_velocity * config.dt
    replayed = behaviours.replay_frame(
        scene.behaviour, state.step + 1, config.replay_stride, config.past_frames
    )
    moved = jnp.where((scene.behaviour.kind == behaviours.REPLAY)[:, None], replayed, moved)
    return jnp.where(scene.human_valid[:, None], moved, state.human_position)


def _with_contacts(
    scene: Scene, state: WorldState, new: WorldState, params: SimParams, config: WorldConfig
) -> tuple[WorldState, WorldState]:
    """Step 5's collisions: ``new`` with ``collided``, ``wall_collided`` (with a map),
    ``stopped`` and ``timeout`` set, and ``state`` with a ``wall_collided`` flag where the scene
    has a map (so that both have one structure). Returns ``(state, new)``."""
    num_humans = scene.human_valid.shape[0]
    distances = robot_human_distances(scene, new, config)
    human_radius = jnp.broadcast_to(jnp.asarray(params.human_radius), (num_humans,))
    touching = jnp.any(distances < params.robot_radius + human_radius)
    touching = touching & (not config.robot_absent)
    collided = state.collided | touching
    ending = collided
    if scene.obstacles is not None:
        touching_wall = wall_clearance(scene.obstacles, new.robot_position) < params.robot_radius
        touching_wall = touching_wall & (not config.robot_absent)
        earlier = jnp.asarray(False) if state.wall_collided is None else state.wall_collided
        state = state.replace(wall_collided=earlier)
        new = new.replace(wall_collided=earlier | touching_wall)
        ending = collided | new.wall_collided
    stopped = (ending & ~new.success) if config.end_on_collision else jnp.asarray(False)
    new = new.replace(collided=collided, stopped=stopped, timeout=new.timeout & ~stopped)
    return state, new


def _step_output(
    scene: Scene,
    new: WorldState,
    was_done: jax.Array,
    info: OrcaInfo,
    reactive: jax.Array,
    config: WorldConfig,
) -> StepOutput:
    """The record of one step, from the state ``new`` after it (``was_done``: the trial had
    ended before the step)."""
    floats = [x for x in jax.tree.leaves(new) if jnp.issubdtype(x.dtype, jnp.floating)]
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in floats]))
    output = StepOutput(
        robot_position=new.robot_position,
        robot_velocity=new.robot_velocity,
        human_positions=new.human_position,
        min_distance=jnp.min(robot_human_distances(scene, new, config)),
        active=~was_done,
        done=new.done,
        finite=finite,
        orca_infeasible=info.infeasible & reactive & ~was_done,
        human_present=humans_present(scene, new.step, config),
    )
    if scene.obstacles is not None:
        output = output._replace(
            wall_clearance=wall_clearance(scene.obstacles, new.robot_position),
            wall_collided=new.wall_collided,
        )
    return output


def world_step(
    scene: Scene,
    state: WorldState,
    robot_command: jax.Array,
    params: SimParams,
    config: WorldConfig,
) -> tuple[WorldState, StepOutput]:
    """Advance one control step under the robot's ``robot_command (2,)`` m/s (module docstring).

    Returns the new state and the step's record.
    """
    with jax.named_scope("world_step"):
        command = clip_speed(jnp.asarray(robot_command, jnp.float32), params.robot_max_speed)
        if config.robot_absent:
            command = jnp.zeros_like(command)
        phase, human_velocity, info, reactive = _human_velocities(
            scene, state, command, params, config
        )
        robot_position = state.robot_position + command * config.dt
        step = state.step + 1
        to_goal = robot_position - scene.robot_goal
        reached = jnp.sum(to_goal * to_goal) < jnp.asarray(params.goal_tolerance) ** 2
        success = state.success | reached
        new = WorldState(
            step=step,
            human_position=_human_positions(scene, state, human_velocity, config),
            human_velocity=human_velocity,
            behaviour=phase,
            robot_position=robot_position,
            robot_velocity=command,
            success=success,
            timeout=state.timeout | (~success & (step >= config.num_steps)),
            collided=state.collided,
            stopped=state.stopped,
        )
        state, new = _with_contacts(scene, state, new, params, config)
        was_done = state.done
        if config.freeze_when_done:
            new = jax.tree.map(lambda old, fresh: jnp.where(was_done, old, fresh), state, new)
        output = _step_output(scene, new, was_done, info, reactive, config)
    return new, output


def humans_without_robot(
    scenes: Scene, params: SimParams, config: WorldConfig, num_steps: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The scenes' humans with the robot absent (``WorldConfig.robot_absent``): the robot-free
    counterfactual of a batch of trials, from the same scenes, so the pairing with each trial
    is exact.

    ``scenes`` has a leading batch axis ``P``; they run in lockstep (one loop, the ``vmap``
    over scenes inside it, as :func:`crowdjax.rollout.run_trials` runs trials) for ``num_steps``
    control steps (a traced scalar, at most ``config.num_steps``: the batch's longest trial)
    and never freeze. Model walkers keep their initial velocity here (no crowd model runs).
    Returns ``positions (P, T, N, 2)`` metres after each step and ``present (P, T, N)`` bool,
    ``T = config.num_steps``; entries past ``num_steps`` are zeros (positions) and false."""
    alone = dataclasses.replace(
        config, robot_absent=True, freeze_when_done=False, end_on_collision=False
    )
    batch, num_humans = scenes.human_valid.shape
    positions = jnp.zeros((config.num_steps, batch, num_humans, 2), scenes.human_position.dtype)
    present = jnp.zeros((config.num_steps, batch, num_humans), bool)
    command = jnp.zeros_like(scenes.robot_position[0])
    step_all = jax.vmap(lambda scene, state: world_step(scene, state, command, params, alone))

    def body(carry):
        step, states, positions, present = carry
        states, output = step_all(scenes, states)
        positions = jax.lax.dynamic_update_index_in_dim(positions, output.human_positions, step, 0)
        present = jax.lax.dynamic_update_index_in_dim(present, output.human_present, step, 0)
        return step + 1, states, positions, present

    with jax.named_scope("humans_without_robot"):
        bound = jnp.minimum(num_steps, config.num_steps)
        carry = (jnp.asarray(0, jnp.int32), jax.vmap(initial_state)(scenes), positions, present)
        _, _, positions, present = jax.lax.while_loop(lambda c: c[0] < bound, body, carry)
    return jnp.moveaxis(positions, 0, 1), jnp.moveaxis(present, 0, 1)
