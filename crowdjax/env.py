"""The simulated world as a reinforcement-learning environment (the gymnax interface).

``env, params = crowdjax.env.make("cooperative")`` gives a
:class:`gymnax.environments.environment.Environment` whose transition is the study's own
:func:`crowdjax.sim.world.world_step` under the profile's world (:mod:`crowdjax.profiles`): the
same ORCA humans and scripted behaviours, the same collision and goal rules and time limit.
A reset draws the scene of the condition from the reset key with
:func:`crowdjax.sim.scenarios.make_scene`, so ``reset(scene_key)`` is the scene of the study's
trial whose scene key is ``scene_key`` (:func:`crowdjax.evaluate.scene_and_key`).

Everything that fixes a shape (the world config: humans, steps, dt, the registered conditions it
generates) is static data of :class:`EnvParams`; the rest (simulation, scenario, reward numbers,
the condition id) is swept: ``vmap`` over params mixes conditions and world parameters in one
compile. The condition id must be one the world generates: a built-in, or a registered
condition named in ``params.world.generated`` (``make`` names its own).

**Observation** ``(6 + 5 N,)`` float32, ``N = params.world.max_humans`` (the profile's 3,
widened to a registered condition's crowd as a study widens it: 5 for ``circle-crossing-5``),
metres and m/s in the world frame; :func:`observation` and, from a controller's input,
:func:`observation_from_inputs`:

====================  ==========================================================
``[0:2]``             robot position
``[2:4]``             robot velocity (the last applied command)
``[4:6]``             goal - robot position
``[6 + 5i : 8 + 5i]`` human ``i``'s position - robot position
``[8 + 5i : 10+ 5i]`` human ``i``'s velocity (of its last step)
``[10 + 5i]``         human ``i``'s mask: 1 present, 0 padded or absent (its four
                      entries are then 0)
====================  ==========================================================

**Action** ``(2,)`` the robot's velocity command, m/s: ``Box(-v, v)`` per component with
``v = params.sim.robot_max_speed``; the world clips its norm to ``v`` (``world_step``).

**Episode end.** ``terminated`` on success (``|p - goal| < goal_tolerance``) or, with
``end_on_collision`` (the default, as in CrowdNav), on a collision (a present human closer than
``robot_radius + human_radius``): the world's ``WorldConfig.end_on_collision`` rule;
``end_on_collision=False`` (the ``crowdjax`` profile's study rule) records collisions and goes
on. ``truncated`` at the time limit (the world's ``timeout``, after ``num_steps`` steps, or
``params.max_steps_in_episode`` if smaller). gymnax's ``step`` resets a finished episode (its last
observation is ``info["final_observation"]``).

**Reward** (replaceable: ``make(..., reward=function, reward_params=pytree)``; the function is
``reward(transition: Transition, params: EnvParams) -> ()`` and reads its numbers from
``params.reward``). The default, :func:`crowdnav_reward` with :class:`CrowdNavReward`, is
CrowdNav's (Chen et al., "Crowd-Robot Interaction", ICRA 2019, ``crowd_sim.py``), in this order:
0 at the time limit; ``-0.25`` on a collision; ``+1`` on reaching the goal; else, where the
closest surface distance ``d = |p_robot - p_human| - r_robot - r_human`` to a present human is
below ``0.2`` m, ``(d - 0.2) · 0.5 · dt``; else 0. CrowdNav measures ``d`` along the step's
relative motion; here it is measured after the step, where the world's collision rule measures.

:func:`goal_action` is the head-to-goal baseline: full speed at the goal, landing on it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from crowdjax.config import ScenarioParams, SimParams, WorldConfig
from crowdjax.profiles import Profile, get_profile
from crowdjax.sim.scenarios import (
    CONDITIONS,
    MODEL_CROWD,
    Condition,
    condition_names,
    get_condition,
    is_replay,
    make_scene,
)
from crowdjax.sim.world import humans_present, initial_state, robot_human_distances, world_step
from crowdjax.types import ControllerInput, Scene, WorldState

ROBOT_FEATURES = 6  # robot position, velocity, goal offset
HUMAN_FEATURES = 5  # offset, velocity, mask


@struct.dataclass
class CrowdNavReward:
    """The numbers of CrowdNav's reward (:func:`crowdnav_reward`)."""

    success_reward: jax.Array | float = 1.0  # () at the goal
    collision_penalty: jax.Array | float = -0.25  # () on a collision
    discomfort_distance: jax.Array | float = 0.2  # () metres of surface distance
    discomfort_penalty_factor: jax.Array | float = 0.5  # () per metre inside it, per second


@struct.dataclass
class EnvState(environment.EnvState):
    """One episode: the scene (fixed) and the world's state. ``time`` () int32 control steps."""

    scene: Scene
    world: WorldState


@struct.dataclass
class EnvParams(environment.EnvParams):
    """The environment's parameters; ``world`` is static (it fixes shapes), the rest is swept."""

    world: WorldConfig = struct.field(pytree_node=False, default_factory=WorldConfig)
    sim: SimParams = struct.field(default_factory=SimParams)
    scenario: ScenarioParams = struct.field(default_factory=ScenarioParams)
    condition: jax.Array | int = 0  # () int32 condition id (scenarios.CONDITIONS)
    reward: Any = struct.field(default_factory=CrowdNavReward)  # the reward function's numbers
    max_steps_in_episode: int = 300  # truncation (at most world.num_steps)


class Transition(NamedTuple):
    """What a reward function sees of one step."""

    previous: EnvState
    state: EnvState
    command: jax.Array  # (2,) m/s, the applied (clipped) robot velocity
    gap: jax.Array  # () metres: closest robot-human surface distance after the step (inf: none)
    contact: jax.Array  # () bool: a robot-human collision after the step
    dt: float  # s, the control step


RewardFunction = Callable[[Transition, EnvParams], jax.Array]


def crowdnav_reward(transition: Transition, params: EnvParams) -> jax.Array:
    """CrowdNav's reward (module docstring), numbers from ``params.reward``
    (:class:`CrowdNavReward`). Returns () float32."""
    numbers = params.reward
    world = transition.state.world
    reached = world.success & ~transition.previous.world.success
    discomfort = (
        (transition.gap - numbers.discomfort_distance)
        * numbers.discomfort_penalty_factor
        * transition.dt
    )
    reward = jnp.where(transition.gap < numbers.discomfort_distance, discomfort, 0.0)
    reward = jnp.where(reached, numbers.success_reward, reward)
    reward = jnp.where(transition.contact, numbers.collision_penalty, reward)
    reward = jnp.where(world.timeout & ~transition.previous.world.timeout, 0.0, reward)
    return jnp.asarray(reward, jnp.float32)


def _flat_observation(
    robot_position: jax.Array,
    robot_velocity: jax.Array,
    goal: jax.Array,
    human_position: jax.Array,
    human_velocity: jax.Array,
    present: jax.Array,
) -> jax.Array:
    """The layout of the module docstring, ``(6 + 5 N,)``."""
    mask = present[:, None]
    humans = jnp.concatenate(
        [
            jnp.where(mask, human_position - robot_position, 0.0),
            jnp.where(mask, human_velocity, 0.0),
            present[:, None].astype(jnp.float32),
        ],
        axis=1,
    )
    robot = jnp.concatenate([robot_position, robot_velocity, goal - robot_position])
    return jnp.concatenate([robot, humans.reshape(-1)]).astype(jnp.float32)


def observation(state: EnvState, params: EnvParams) -> jax.Array:
    """One environment's observation ``(6 + 5 N,)`` (module docstring)."""
    world = state.world
    return _flat_observation(
        world.robot_position,
        world.robot_velocity,
        state.scene.robot_goal,
        world.human_position,
        world.human_velocity,
        humans_present(state.scene, world.step, params.world),
    )


def observation_from_inputs(inputs: ControllerInput) -> jax.Array:
    """The same observation from what a closed-loop controller sees (``ControllerInput``), so a
    policy learned here runs as a controller of :mod:`crowdjax.rollout`."""
    return _flat_observation(
        inputs.robot_position,
        inputs.robot_velocity,
        inputs.goal,
        inputs.human_position,
        inputs.human_velocity,
        inputs.human_valid,
    )


def observation_size(config: WorldConfig) -> int:
    return ROBOT_FEATURES + HUMAN_FEATURES * config.max_humans


def head_to_goal(
    robot_position: jax.Array, goal: jax.Array, max_speed: jax.Array, dt: float
) -> jax.Array:
    """``(2,)`` m/s: towards the goal at ``min(max_speed, distance / dt)`` (zero on it)."""
    offset = goal - robot_position
    distance_sq = jnp.sum(offset * offset)
    distance = jnp.sqrt(jnp.where(distance_sq > 0, distance_sq, 1.0))
    gain = jnp.minimum(max_speed / distance, 1.0 / dt)
    return jnp.where(distance_sq > 0, offset * gain, 0.0)


def goal_action(state: EnvState, params: EnvParams) -> jax.Array:
    """The head-to-goal baseline policy for one environment's state: ``(2,)`` m/s."""
    return head_to_goal(
        state.world.robot_position,
        state.scene.robot_goal,
        jnp.asarray(params.sim.robot_max_speed, jnp.float32),
        params.world.dt,
    )


class CrowdEnv(environment.Environment[EnvState, EnvParams]):
    """The crowd-navigation world of one profile and condition (module docstring); build it with
    :func:`make`. ``reward`` is a :data:`RewardFunction` (static)."""

    def __init__(self, params: EnvParams, reward: RewardFunction, label: str):
        self._default_params = params
        self._reward = reward
        self._label = label

    def _key(self):
        return self._reward

    # Environments of one reward function are equal and share compiled programs (gymnax jits
    # ``step`` and ``reset`` with the environment static): the condition, the profile's numbers
    # and the world config are in the params, arguments (the world config static in them).
    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._key() == self._key()

    def __hash__(self) -> int:
        return hash((type(self), self._key()))

    @property
    def default_params(self) -> EnvParams:
        return self._default_params

    @property
    def name(self) -> str:
        return self._label

    @property
    def num_actions(self) -> int:
        return 2

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        scene = make_scene(
            key, jnp.asarray(params.condition, jnp.int32), params.scenario, params.world
        )
        state = EnvState(time=jnp.asarray(0, jnp.int32), scene=scene, world=initial_state(scene))
        return observation(state, params), state

    def step_env(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        del key  # the world is deterministic given its scene
        with jax.named_scope("env_step"):
            world, output = world_step(state.scene, state.world, action, params.sim, params.world)
            new = EnvState(time=state.time + 1, scene=state.scene, world=world)
            distances = robot_human_distances(state.scene, world, params.world)
            human_radius = jnp.broadcast_to(
                jnp.asarray(params.sim.human_radius, jnp.float32), distances.shape
            )
            gaps = distances - params.sim.robot_radius - human_radius
            gap = jnp.min(gaps, initial=jnp.inf)
            contact = gap < 0.0  # the world's collision rule
            transition = Transition(
                state, new, output.robot_velocity, gap, contact, params.world.dt
            )
            reward = self._reward(transition, params)
            terminated = world.success | world.stopped
            info = {
                "success": world.success,
                "collided": world.collided,
                "contact": contact,
                "timeout": world.timeout,
                "gap": gap,
                "finite": output.finite,
            }
        return observation(new, params), new, reward, terminated, info

    def is_truncated(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The world's time limit, or ``max_steps_in_episode`` if it comes first."""
        natural = state.world.success | state.world.stopped
        return state.world.timeout | (~natural & (state.time >= params.max_steps_in_episode))

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return state.world.success | state.world.stopped

    def observe(self, key, state: EnvState, action, params: EnvParams) -> jax.Array:
        del key, action
        return observation(state, params)

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        params = self.default_params if params is None else params
        speed = params.sim.robot_max_speed
        try:  # a Python float where it is known (hashable: RL libraries keep it in modules)
            speed = float(speed)
        except TypeError:  # traced (a jitted caller's params): the array itself
            pass
        return spaces.Box(-speed, speed, (2,), jnp.float32)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        params = self.default_params if params is None else params
        return spaces.Box(-jnp.inf, jnp.inf, (observation_size(params.world),), jnp.float32)


def as_arrays(tree: Any) -> Any:
    """Every leaf as a float32, int32 or bool array (not weakly typed), so that params replaced
    with arrays of the same dtypes reuse the compiled programs."""

    def canonical(leaf):
        value = jnp.asarray(leaf)
        if jnp.issubdtype(value.dtype, jnp.floating):
            return value.astype(jnp.float32)
        if jnp.issubdtype(value.dtype, jnp.integer):
            return value.astype(jnp.int32)
        return value

    return jax.tree.map(canonical, tree)


OPTIONS = ("end_on_collision", "num_steps", "reward", "reward_params")


def condition_entry(condition: str | int) -> tuple[str, Condition]:
    """The name and registry entry of a condition the environment can build from a key alone:
    a built-in simulated one or a registered generator's (not a replay, which needs recorded
    data, nor ``sgan-crowd``, which needs a crowd model, nor a scene file's episodes)."""
    name = CONDITIONS[condition] if isinstance(condition, int) else condition
    if name not in condition_names():
        raise ValueError(f"unknown condition {name!r}; available: {', '.join(condition_names())}")
    entry = get_condition(name)
    builtin = name in CONDITIONS
    if is_replay(name) or entry.id == MODEL_CROWD or (not builtin and entry.generator is None):
        raise ValueError(
            f"condition {name!r} needs recorded data, a crowd model or a scene file, which the "
            "environment does not load; use a simulated or registered condition"
        )
    return name, entry


def make(
    condition: str | int, profile: str | Profile = "crowdjax", **options
) -> tuple[CrowdEnv, EnvParams]:
    """The environment of ``condition`` under ``profile``'s world, and its default params.

    Options: ``end_on_collision`` (bool, default True: a collision ends the episode; None: the
    profile's rule), ``num_steps`` (the time limit in control steps, default the profile's),
    ``reward`` (a :data:`RewardFunction`, default :func:`crowdnav_reward`) and
    ``reward_params`` (its numbers, default :class:`CrowdNavReward`).

    Every leaf of the params is a float32, int32 or bool array: replace one with an array of
    its dtype (``params.replace(condition=jnp.asarray(2, jnp.int32))``) and the compiled
    programs are reused; a Python float (weakly typed) traces them again."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)}; available: {', '.join(OPTIONS)}")
    profile = get_profile(profile) if isinstance(profile, str) else profile
    world = profile.world
    end_on_collision = options.get("end_on_collision", True)
    if end_on_collision is not None:
        world = dataclasses.replace(world, end_on_collision=bool(end_on_collision))
    if options.get("num_steps") is not None:
        world = dataclasses.replace(world, num_steps=int(options["num_steps"]))
    name, entry = condition_entry(condition)
    if entry.max_humans > world.max_humans:  # the condition's crowd, as a study widens it
        world = dataclasses.replace(world, max_humans=entry.max_humans)
    if name not in CONDITIONS:  # a registered generator runs only where the world asks for it
        world = dataclasses.replace(world, generated=tuple({*world.generated, entry.id}))
    params = EnvParams(
        world=world,
        sim=profile.sim,
        scenario=profile.scenario,
        condition=jnp.asarray(entry.id, jnp.int32),
        reward=options.get("reward_params") or CrowdNavReward(),
        max_steps_in_episode=world.num_steps,
    )
    params = as_arrays(params)
    reward = options.get("reward") or crowdnav_reward
    return CrowdEnv(params, reward, f"crowdjax-{profile.name}-{name}"), params
