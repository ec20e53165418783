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
   trial goes on (``config.end_on_collision``: it ends there, a failure). A finished trial is frozen: further steps return the state unchanged (unless
   ``config.freeze_when_done`` is false; the flags stay set).

``rollout`` scans ``world_step`` for ``config.num_steps`` under a robot policy, a pair of pure
functions (``RobotPolicy``), and returns the final carry and a time-first ``StepOutput``.

Shapes: ``N = config.max_humans`` (padded, ``Scene.human_valid``); metres, seconds, m/s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.sim import behaviours
from crowdjax.sim.behaviours import BehaviourParams, BehaviourState
from crowdjax.sim.orca import OrcaParams, orca_velocities


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Static shape of a simulated trial."""

    max_humans: int = 3  # N: humans per scene, padded
    num_steps: int = 300  # scan length = timeout (30 s at dt)
    dt: float = 0.1  # s, control step
    replay_length: int = 1  # R: frames of a replayed trajectory
    freeze_when_done: bool = True  # a finished trial stops (False: the world runs on, for plots)
    end_on_collision: bool = False  # a collision ends the trial (a failure) instead of going on
    # The robot's velocity as the ORCA humans see it: "command" (this step's command: humans
    # react to what the robot does now) or "current" (the last applied one: everyone acts on the
    # pre-step state, as in CrowdNav).
    robot_seen_velocity: str = "command"

    def __post_init__(self):
        if self.robot_seen_velocity not in ("command", "current"):
            raise ValueError(
                f"robot_seen_velocity must be 'command' or 'current', got "
                f"{self.robot_seen_velocity!r}"
            )

    @property
    def timeout(self) -> float:
        """Seconds."""
        return self.num_steps * self.dt


@struct.dataclass
class SimParams:
    """Swept parameters of the world (pass as an argument; a new value never recompiles)."""

    orca: OrcaParams = struct.field(default_factory=OrcaParams)  # humans' ORCA, () or (N,)
    robot_radius: jax.Array | float = 0.3  # () metres
    human_radius: jax.Array | float = 0.3  # () or (N,) metres: body radius (contact, Safety)
    # Added to every body radius inside ORCA (``orca.radius`` is replaced by the body radii):
    # CrowdNav's humans keep 0.01 + a 0.15 m safety space.
    orca_margin: jax.Array | float = 0.0  # () metres
    # A goal seeker's preferred speed near its goal is ``distance / arrival_time``.
    arrival_time: jax.Array | float = 0.1  # () s: 0.1 = dt lands on the goal in one step
    robot_max_speed: jax.Array | float = 0.8  # () m/s: commands are clipped to this speed
    goal_tolerance: jax.Array | float = 0.3  # () metres: success radius around the goal


@struct.dataclass
class Scene:
    """The initial conditions of one trial."""

    condition: jax.Array  # () int32 condition id (scenarios.CONDITIONS)
    human_valid: jax.Array  # (N,) bool: real humans; padded ones never move nor matter
    human_position: jax.Array  # (N, 2) metres at t = 0
    human_velocity: jax.Array  # (N, 2) m/s at t = 0
    behaviour: BehaviourParams  # (N, ...) what each human does
    robot_position: jax.Array  # (2,) metres at t = 0
    robot_goal: jax.Array  # (2,) metres


@struct.dataclass
class WorldState:
    """The state after ``step`` control steps."""

    step: jax.Array  # () int32 control steps taken
    human_position: jax.Array  # (N, 2) metres
    human_velocity: jax.Array  # (N, 2) m/s, the velocity of the last step
    behaviour: BehaviourState  # (N,) behaviour phases
    robot_position: jax.Array  # (2,) metres
    robot_velocity: jax.Array  # (2,) m/s, the last applied command
    success: jax.Array  # () bool: robot reached its goal
    timeout: jax.Array  # () bool: time limit reached without success
    collided: jax.Array  # () bool: a robot-human collision has happened
    stopped: jax.Array  # () bool: the collision ended the trial (``end_on_collision``)

    @property
    def done(self) -> jax.Array:
        return self.success | self.timeout | self.stopped


class Observation(NamedTuple):
    """What a robot policy sees at the start of a step (fully observed world)."""

    step: jax.Array  # () int32
    robot_position: jax.Array  # (2,) metres
    robot_velocity: jax.Array  # (2,) m/s
    robot_goal: jax.Array  # (2,) metres
    human_positions: jax.Array  # (N, 2) metres
    human_velocities: jax.Array  # (N, 2) m/s
    human_valid: jax.Array  # (N,) bool


class RobotPolicy(NamedTuple):
    """A robot policy as a pair of pure functions (hashable: pass it as a static argument).

    ``init(params, observation, key) -> state``;
    ``act(params, state, observation, key) -> (velocity_command (2,), new_state, info)``,
    ``info`` a small pytree recorded every step.
    """

    init: Callable[[Any, Observation, jax.Array], Any]
    act: Callable[[Any, Any, Observation, jax.Array], tuple[jax.Array, Any, Any]]


class StepOutput(NamedTuple):
    """Per-step record; ``rollout`` stacks it time-first ``(T, ...)``."""

    robot_position: jax.Array  # (2,) metres after the step
    robot_velocity: jax.Array  # (2,) m/s applied during the step
    human_positions: jax.Array  # (N, 2) metres after the step
    min_distance: jax.Array  # () metres robot-to-nearest valid human centre (inf if none)
    active: jax.Array  # () bool: the trial was running during this step
    done: jax.Array  # () bool: the trial is over after this step
    finite: jax.Array  # () bool: the whole state is finite (failure flag, never a silent NaN)
    orca_infeasible: jax.Array  # (N,) bool: ORCA used its 3-D fallback for this human
    policy_info: Any  # what the policy's ``act`` returned as info


class RolloutCarry(NamedTuple):
    world: WorldState
    policy_state: Any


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
    )


def observe(scene: Scene, state: WorldState) -> Observation:
    return Observation(
        step=state.step,
        robot_position=state.robot_position,
        robot_velocity=state.robot_velocity,
        robot_goal=scene.robot_goal,
        human_positions=state.human_position,
        human_velocities=state.human_velocity,
        human_valid=scene.human_valid,
    )


def clip_speed(velocity: jax.Array, max_speed: jax.Array) -> jax.Array:
    """Scale ``(..., 2)`` velocities down to at most ``max_speed``."""
    speed_sq = jnp.sum(velocity * velocity, axis=-1, keepdims=True)
    speed = jnp.sqrt(jnp.where(speed_sq > 0, speed_sq, 1.0))
    return jnp.where(speed > max_speed, velocity * (max_speed / speed), velocity)


def robot_human_distances(scene: Scene, state: WorldState) -> jax.Array:
    """Distance from the robot to each human, ``inf`` for padded humans. ``(N,)`` metres."""
    offset = state.human_position - state.robot_position
    distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    return jnp.where(scene.human_valid, distance, jnp.inf)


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
        radius=extend(
            params.human_radius + params.orca_margin, params.robot_radius + params.orca_margin
        ),
        max_speed=extend(orca.max_speed, 0.0),
        max_neighbors=orca.max_neighbors,
    )


def world_step(
    scene: Scene,
    state: WorldState,
    robot_command: jax.Array,
    params: SimParams,
    config: WorldConfig,
) -> tuple[WorldState, StepOutput]:
    """Advance one control step under the robot's ``robot_command (2,)`` m/s (module docstring).

    Returns the new state and the step's record (``policy_info`` left as ``None``).
    """
    with jax.named_scope("world_step"):
        dt = config.dt
        num_humans = scene.human_valid.shape[0]
        command = clip_speed(jnp.asarray(robot_command, jnp.float32), params.robot_max_speed)

        phase = behaviours.update_phase(scene.behaviour, state.behaviour, state.human_position)
        desired = behaviours.desired_velocities(
            scene.behaviour, phase, state.human_position, state.step, dt, params.arrival_time
        )
        positions = jnp.concatenate([state.human_position, state.robot_position[None]])
        seen = command if config.robot_seen_velocity == "command" else state.robot_velocity
        velocities = jnp.concatenate([state.human_velocity, seen[None]])
        preferred = jnp.concatenate([desired, jnp.zeros((1, 2), desired.dtype)])
        valid = jnp.concatenate([scene.human_valid, jnp.ones((1,), bool)])
        orca, info = orca_velocities(
            positions,
            velocities,
            preferred,
            valid,
            _orca_params_with_robot(params, num_humans),
            dt,
            num_deciding=num_humans,
        )
        reactive = behaviours.is_reactive(scene.behaviour)
        human_velocity = jnp.where(reactive[:, None], orca, desired)
        human_velocity = jnp.where(scene.human_valid[:, None], human_velocity, state.human_velocity)
        moved = state.human_position + human_velocity * dt
        replayed = behaviours.replay_frame(scene.behaviour, state.step + 1)
        moved = jnp.where((scene.behaviour.kind == behaviours.REPLAY)[:, None], replayed, moved)
        human_position = jnp.where(scene.human_valid[:, None], moved, state.human_position)
        robot_position = state.robot_position + command * dt

        step = state.step + 1
        to_goal = robot_position - scene.robot_goal
        reached = jnp.sum(to_goal * to_goal) < jnp.asarray(params.goal_tolerance) ** 2
        success = state.success | reached
        new = WorldState(
            step=step,
            human_position=human_position,
            human_velocity=human_velocity,
            behaviour=phase,
            robot_position=robot_position,
            robot_velocity=command,
            success=success,
            timeout=state.timeout | (~success & (step >= config.num_steps)),
            collided=state.collided,
            stopped=state.stopped,
        )
        distances = robot_human_distances(scene, new)
        human_radius = jnp.broadcast_to(jnp.asarray(params.human_radius), (num_humans,))
        touching = jnp.any(distances < params.robot_radius + human_radius)
        collided = state.collided | touching
        stopped = (collided & ~success) if config.end_on_collision else jnp.asarray(False)
        new = new.replace(collided=collided, stopped=stopped, timeout=new.timeout & ~stopped)

        was_done = state.done
        if config.freeze_when_done:
            new = jax.tree.map(lambda old, fresh: jnp.where(was_done, old, fresh), state, new)
        floats = [x for x in jax.tree.leaves(new) if jnp.issubdtype(x.dtype, jnp.floating)]
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in floats]))
        output = StepOutput(
            robot_position=new.robot_position,
            robot_velocity=new.robot_velocity,
            human_positions=new.human_position,
            min_distance=jnp.min(robot_human_distances(scene, new)),
            active=~was_done,
            done=new.done,
            finite=finite,
            orca_infeasible=info.infeasible & reactive & ~was_done,
            policy_info=None,
        )
    return new, output


def rollout(
    key: jax.Array,
    scene: Scene,
    sim_params: SimParams,
    policy_params: Any,
    *,
    policy: RobotPolicy,
    config: WorldConfig,
) -> tuple[RolloutCarry, StepOutput]:
    """One trial: ``lax.scan`` of observe -> policy -> ``world_step`` for ``config.num_steps``.

    ``key`` feeds the policy (``init`` and one folded-in key per step). Returns the final carry
    and the ``StepOutput`` stacked time-first, ``(num_steps, ...)``. Jit it with ``policy`` and
    ``config`` static; vmap it over keys, scenes and parameters.
    """
    init_key, step_key = jax.random.split(key)
    world = initial_state(scene)
    carry = RolloutCarry(world, policy.init(policy_params, observe(scene, world), init_key))

    def body(carry: RolloutCarry, step: jax.Array):
        observation = observe(scene, carry.world)
        command, policy_state, info = policy.act(
            policy_params, carry.policy_state, observation, jax.random.fold_in(step_key, step)
        )
        world, output = world_step(scene, carry.world, command, sim_params, config)
        if config.freeze_when_done:
            was_done = carry.world.done
            policy_state = jax.tree.map(
                lambda old, fresh: jnp.where(was_done, old, fresh),
                carry.policy_state,
                policy_state,
            )
        return RolloutCarry(world, policy_state), output._replace(policy_info=info)

    with jax.named_scope("rollout"):
        return jax.lax.scan(body, carry, jnp.arange(config.num_steps))


# --- the reference policy ------------------------------------------------------------------------


@struct.dataclass
class StraightToGoalParams:
    speed: jax.Array | float = 0.8  # () m/s
    arrival_time: jax.Array | float = 0.1  # () s: slows down to reach the goal in this time


def _straight_init(params, observation, key):
    del params, observation, key
    return ()


def _straight_act(params, state, observation, key):
    del key
    offset = observation.robot_goal - observation.robot_position
    distance_sq = jnp.sum(offset * offset)
    distance = jnp.sqrt(jnp.where(distance_sq > 0, distance_sq, 1.0))
    gain = jnp.minimum(params.speed / distance, 1.0 / params.arrival_time)
    command = jnp.where(distance_sq > 0, offset * gain, 0.0)
    return command, state, ()


STRAIGHT_TO_GOAL = RobotPolicy(_straight_init, _straight_act)


def straight_to_goal() -> RobotPolicy:
    """Drive straight at the goal at ``StraightToGoalParams.speed``, stopping on it (speed
    ``min(speed, distance / arrival_time)``); stateless, empty info."""
    return STRAIGHT_TO_GOAL
