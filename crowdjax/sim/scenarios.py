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

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from crowdjax.config import ScenarioParams, WorldConfig
from crowdjax.geometry import rotate
from crowdjax.registry import Registry
from crowdjax.sim import behaviours
from crowdjax.sim.obstacles import (
    Obstacles,
    host_obstacles,
    obstacles_from_polygons,
    pad_obstacles,
)
from crowdjax.types import BehaviourParams, Scene

COOPERATIVE = 0
AGGRESSIVE = 1
DISTRACTED = 2
REPLAY_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
FIRST_REPLAY = 3  # condition id of replay-eth; replay-<scene> is FIRST_REPLAY + its index
SIMULATED = ("cooperative", "aggressive", "distracted")  # the paper's three conditions
CONDITIONS = SIMULATED + tuple(f"replay-{scene}" for scene in REPLAY_SCENES) + ("sgan-crowd",)
MODEL_CROWD = CONDITIONS.index("sgan-crowd")
REACTIVE = ("cooperative",)  # the conditions whose humans run ORCA (react to the robot)


def is_replay(condition: str) -> bool:
    return condition.startswith("replay-")


class Condition(NamedTuple):
    """A registered condition: its id in scenes (``Scene.condition``) and how scenes are made."""

    id: int
    # (key, ScenarioParams, WorldConfig) -> Scene padded to config.max_humans; None for the
    # built-ins (made by :func:`make_scene` itself) and for a scene file (:func:`episode_scene`)
    generator: Callable[..., Scene] | None
    max_humans: int  # humans its scenes need (the batch is padded to the largest)
    reactive: bool  # some of its humans run ORCA (react to the robot)
    summary: str
    # Its static map: polygons (vertices counter-clockwise, metres; two vertices: a wall
    # segment) that :func:`make_scene` gives every scene of it; None: an open floor
    walls: tuple | None = None
    # (V, D) vertex slots and tree depth its maps need (from ``walls``, or declared by a
    # generator that makes its own maps); None: no map. A batch pads every map to the largest.
    obstacle_slots: tuple[int, int] | None = None


CONDITION_REGISTRY = Registry("condition")  # name -> Condition
FIRST_REGISTERED = 16  # id of the first condition registered after the built-ins


def register_condition(
    name: str,
    *,
    max_humans: int,
    reactive: bool = True,
    walls=None,
    obstacle_slots: tuple[int, int] | None = None,
):
    """Decorator: register a scene generator ``generator(key, params, config) -> Scene`` as
    condition ``name``: ``max_humans`` humans at most (padded to ``config.max_humans`` with
    ``human_valid`` false: use :func:`agents_scene`), ``reactive`` if some run ORCA. Its key
    is the trial's scene key folded with the condition's id, the same for every predictor.

    ``walls``: the condition's static map, polygons as :func:`~crowdjax.sim.obstacles.
    obstacles_from_polygons` takes them (checked here, a bad polygon raises ``ValueError``);
    :func:`make_scene` sets it on every scene whose ``obstacles`` the generator left None. A
    generator that makes its own maps (``scene.replace(obstacles=...)``) declares the
    ``obstacle_slots (V, D)`` they fit instead. Either way every scene of a batch that
    generates a walled condition carries a map of one padded size (open floors an empty one)."""

    def decorate(generator):
        summary = (generator.__doc__ or "").strip().split("\n")[0]
        add_condition(
            name,
            max_humans=max_humans,
            reactive=reactive,
            summary=summary,
            module=generator.__module__,
            generator=generator,
            walls=walls,
            obstacle_slots=obstacle_slots,
        )
        return generator

    return decorate


def add_condition(
    name: str,
    *,
    max_humans: int,
    reactive: bool,
    summary: str,
    module: str,
    generator: Callable[..., Scene] | None = None,
    walls=None,
    obstacle_slots: tuple[int, int] | None = None,
) -> Condition:
    """Register condition ``name`` with the next free id: a ``generator``'s
    (:func:`register_condition`), or one whose scenes come from data (``generator`` None: a
    scene file's, :mod:`crowdjax.episodes`)."""
    identity = FIRST_REGISTERED + len(CONDITION_REGISTRY.names()) - len(CONDITIONS)
    if walls is not None:
        walls = tuple(tuple((float(x), float(y)) for x, y in polygon) for polygon in walls)
        ancestor = host_obstacles(walls).ancestor  # NumPy: registering never starts JAX
        own = tuple(int(size) for size in ancestor.shape)
        if obstacle_slots is not None:
            own = tuple(max(a, b) for a, b in zip(own, obstacle_slots))
        obstacle_slots = own
    elif obstacle_slots is not None:
        obstacle_slots = (int(obstacle_slots[0]), int(obstacle_slots[1]))
    entry = Condition(
        identity,
        generator,
        int(max_humans),
        bool(reactive),
        summary,
        walls,
        obstacle_slots,
    )
    CONDITION_REGISTRY.add(name, entry, module)
    return entry


def condition_names() -> list[str]:
    """Every registered condition's name (the built-ins first)."""
    return CONDITION_REGISTRY.names()


def get_condition(name: str) -> Condition:
    return CONDITION_REGISTRY.get(name)


@struct.dataclass
class ReplayData:
    """Recorded windows of the replay conditions (a pytree of arrays; see :func:`replay`).

    ``W`` windows of every replayed scene together, ``N`` slots, ``F`` frames (the trial's
    ``WorldConfig``: frame ``f`` at control step ``(f - past_frames) · replay_stride``)."""

    positions: jax.Array  # (W, N, F, 2) metres
    present: jax.Array  # (W, N, F) bool: the slot holds a recorded person at the frame
    center: jax.Array  # (W, 2) metres: the robot's route centre
    flow: jax.Array  # (W, 2) unit vector: the dominant walking direction there
    first: jax.Array  # (len(REPLAY_SCENES),) int32: each scene's first window
    count: jax.Array  # (len(REPLAY_SCENES),) int32: its number of windows (0: not loaded)


@struct.dataclass
class EpisodeData:
    """Given episodes (a scene file, :mod:`crowdjax.episodes`): ``E`` episodes of ``N`` human
    slots, one condition. Trial ``b`` runs episode ``b // repeats``."""

    condition: jax.Array  # () int32: the file's condition id
    repeats: jax.Array  # () int32: trials per episode
    robot_start: jax.Array  # (E, 2) metres
    robot_goal: jax.Array  # (E, 2) metres
    human_valid: jax.Array  # (E, N) bool
    human_start: jax.Array  # (E, N, 2) metres
    human_goal: jax.Array  # (E, N, 2) metres
    human_speed: jax.Array  # (E, N) m/s, preferred
    human_kind: jax.Array  # (E, N) int32 behaviour ids (GOAL_SEEKER or STRAIGHT_WALKER)
    obstacles: Obstacles | None = None  # the file's static map, every episode's (None: none)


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
    frames = jnp.arange(config.replay_length) >= config.past_frames  # no past: from step 0
    behaviour = BehaviourParams(
        kind=pad(kind, behaviours.GOAL_SEEKER).astype(jnp.int32),
        start=start,
        goal=pad(goal).astype(jnp.float32),
        turn_point=pad(turn_point).astype(jnp.float32),
        preferred_speed=pad(speed).astype(jnp.float32),
        trajectory=jnp.broadcast_to(start[:, None], (n, config.replay_length, 2)),
        present=jnp.broadcast_to(frames, (n, config.replay_length)),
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


def replay(
    key: jax.Array, scene_index: jax.Array, params: ScenarioParams, config: WorldConfig
) -> Scene:
    """A recorded window of replayed scene ``scene_index`` (``REPLAY_SCENES``), and a route.

    The window is uniform over the scene's windows. The people move as recorded
    (``behaviours.REPLAY``, present as in the data); the robot's route is ``route_length`` long,
    centred at the window's busiest place (``ReplayData.center``) jittered by
    ``U[-route_jitter, route_jitter]^2``, heading against the dominant flow rotated by
    ``U[-route_spread, route_spread]`` (90 degrees: against or across the flow, never with it).
    Of 16 such routes drawn from the key the first whose start is at least
    ``start_clearance`` from everyone present at t = 0 is taken (if none is, the clearest).
    """
    data = params.replay
    window_key, route_key = jax.random.split(key)
    scene_index = jnp.clip(scene_index, 0, data.first.shape[0] - 1)
    window = data.first[scene_index] + jax.random.randint(
        window_key, (), 0, jnp.maximum(data.count[scene_index], 1)
    )
    positions, present = data.positions[window], data.present[window]  # (N, F, 2), (N, F)
    now = positions[:, config.past_frames]
    here = present[:, config.past_frames]

    def route(route_key):
        angle_key, centre_key = jax.random.split(route_key)
        spread = jnp.deg2rad(params.route_spread_degrees)
        angle = jax.random.uniform(angle_key, (), minval=-spread, maxval=spread)
        direction = rotate(-data.flow[window], angle)
        centre = data.center[window] + _jitter(centre_key, (2,), params.route_jitter)
        start = centre - 0.5 * params.route_length * direction
        distance = jnp.sqrt(jnp.sum((now - start) ** 2, axis=-1))
        clearance = jnp.min(jnp.where(here, distance, jnp.inf))
        return start, centre + 0.5 * params.route_length * direction, clearance

    starts, goals, clearances = jax.vmap(route)(jax.random.split(route_key, 16))
    clear = clearances >= params.start_clearance
    pick = jnp.where(jnp.any(clear), jnp.argmax(clear), jnp.argmax(clearances))
    before = positions[:, config.past_frames - 1] if config.past_frames else now
    moving = here & (present[:, config.past_frames - 1] if config.past_frames else False)
    seconds = config.replay_stride * config.dt
    n = config.max_humans
    behaviour = BehaviourParams(
        kind=jnp.full((n,), behaviours.REPLAY, jnp.int32),
        start=now,
        goal=now,
        turn_point=now,
        preferred_speed=jnp.zeros((n,), jnp.float32),
        trajectory=positions.astype(jnp.float32),
        present=present,
    )
    return Scene(
        condition=(FIRST_REPLAY + scene_index).astype(jnp.int32),
        human_valid=jnp.any(present, axis=1),
        human_position=now.astype(jnp.float32),
        human_velocity=jnp.where(moving[:, None], (now - before) / seconds, 0.0).astype(
            jnp.float32
        ),
        behaviour=behaviour,
        robot_position=starts[pick].astype(jnp.float32),
        robot_goal=goals[pick].astype(jnp.float32),
    )


def model_crowd(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """The cooperative corners walked by a crowd model (``behaviours.MODEL_WALKER``, e.g.
    S-GAN; :mod:`crowdjax.rollout` sets their velocity every tick from one sample).

    Starts, goals and speeds as :func:`cooperative`; each human comes with a past: it walked
    straight towards its goal at its preferred speed for the ``past_frames`` frames before
    t = 0 (so the model sees a history from the first tick) and starts with that velocity."""
    scene = cooperative(key, params, config)
    behaviour = scene.behaviour
    heading = behaviour.goal - behaviour.start
    heading = heading / jnp.maximum(jnp.linalg.norm(heading, axis=-1, keepdims=True), 1e-6)
    velocity = heading * behaviour.preferred_speed[:, None]
    frames = jnp.arange(config.replay_length) - config.past_frames
    seconds = jnp.minimum(frames, 0) * config.replay_stride * config.dt
    trajectory = behaviour.start[:, None] + seconds[None, :, None] * velocity[:, None]
    kind = jnp.where(scene.human_valid, behaviours.MODEL_WALKER, behaviour.kind)
    present = jnp.broadcast_to(scene.human_valid[:, None], trajectory.shape[:2])
    return scene.replace(
        condition=jnp.asarray(MODEL_CROWD, jnp.int32),
        human_velocity=jnp.where(scene.human_valid[:, None], velocity, 0.0),
        behaviour=behaviour.replace(kind=kind, trajectory=trajectory, present=present),
    )


def make_scene(
    key: jax.Array,
    condition: jax.Array,
    params: ScenarioParams,
    config: WorldConfig,
    trial: jax.Array | int = 0,
) -> Scene:
    """The scene of condition ``condition`` (int id, may be traced) for the trial ``key``.

    Every generator runs and the condition selects one (cheap; no branch under ``vmap``): the
    built-in ones, the registered conditions named in ``config.generated``
    (:func:`register_condition`; their crowds must fit ``config.max_humans``), the replay generator only where ``params.replay`` holds
    recorded windows, and the episodes of a scene file (``params.episodes``: trial ``trial``
    runs episode ``trial // repeats``, :func:`episode_scene`).

    Where some of them has a static map (:func:`scene_obstacle_slots`), every scene carries
    one, padded to the same ``(V, D)`` (an empty map on an open floor), so that the scenes
    stack; otherwise ``Scene.obstacles`` stays None and nothing changes.
    """
    cooperative_key, aggressive_key, distracted_key = jax.random.split(key, 3)
    scenes = [
        cooperative(cooperative_key, params, config),
        aggressive(aggressive_key, params, config),
        distracted(distracted_key, params, config),
        model_crowd(jax.random.fold_in(key, MODEL_CROWD), params, config),
    ]
    ids = [COOPERATIVE, AGGRESSIVE, DISTRACTED, MODEL_CROWD]
    slots = scene_obstacle_slots(config, params)
    for entry in CONDITION_REGISTRY:
        registered = CONDITION_REGISTRY.get(entry)
        if registered.generator is not None and registered.id in config.generated:
            scene = registered.generator(jax.random.fold_in(key, registered.id), params, config)
            if registered.walls is not None and scene.obstacles is None:
                scene = scene.replace(obstacles=obstacles_from_polygons(registered.walls))
            scenes.append(scene.replace(condition=jnp.asarray(registered.id, jnp.int32)))
            ids.append(registered.id)
    if params.episodes is not None:
        scenes.append(episode_scene(params.episodes, trial, config))
        ids.append(params.episodes.condition)
    ids = jnp.stack([jnp.asarray(i, jnp.int32) for i in ids])
    if params.replay is not None:
        replay_key = jax.random.fold_in(key, FIRST_REPLAY)
        scenes.append(replay(replay_key, condition - FIRST_REPLAY, params, config))
    if slots is not None:
        scenes = [_padded_map(scene, slots) for scene in scenes]
    index = jnp.argmax(ids == condition)
    if params.replay is not None:
        index = jnp.where(
            (condition >= FIRST_REPLAY) & (condition < FIRST_REPLAY + len(REPLAY_SCENES)),
            len(scenes) - 1,
            index,
        )
    return jax.tree.map(lambda *leaves: jnp.stack(leaves)[index], *scenes)


def scene_obstacle_slots(
    config: WorldConfig, params: ScenarioParams | None = None
) -> tuple[int, int] | None:
    """The ``(V, D)`` every scene's map is padded to in a batch that generates
    ``config.generated`` (and the scene file of ``params.episodes``): the largest of their
    maps; None when none of them has a map (an open floor, ``Scene.obstacles`` None)."""
    sizes = [
        registered.obstacle_slots
        for registered in map(CONDITION_REGISTRY.get, CONDITION_REGISTRY)
        if registered.generator is not None
        and registered.id in config.generated
        and registered.obstacle_slots is not None
    ]
    episodes = None if params is None else params.episodes
    if episodes is not None and getattr(episodes, "obstacles", None) is not None:
        sizes.append(tuple(episodes.obstacles.ancestor.shape[-2:]))
    if not sizes:
        return None
    return max(size[0] for size in sizes), max(size[1] for size in sizes)


def empty_obstacles(slots: tuple[int, int]) -> Obstacles:
    """The map of an open floor with ``slots = (V, D)`` padded slots (every one invalid)."""
    return obstacles_from_polygons([], max_vertices=slots[0], max_depth=slots[1])


def _padded_map(scene: Scene, slots: tuple[int, int]) -> Scene:
    """``scene`` with its map (an empty one where it has none) padded to ``slots``."""
    if scene.obstacles is None:
        return scene.replace(obstacles=empty_obstacles(slots))
    return scene.replace(obstacles=pad_obstacles(scene.obstacles, *slots))


def trial_keys(key: jax.Array, num_trials: int) -> jax.Array:
    """``fold_in(key, i)`` for ``i < num_trials``: the keys shared by every compared method."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num_trials))


class AgentsScene(NamedTuple):
    """A scene of given agents (:func:`scene_from_agents`) and its humans' body radii."""

    scene: Scene
    human_radius: jax.Array | None  # (N,) metres for ``SimParams.human_radius`` (padding 0)


def scene_from_agents(
    robot_start,
    robot_goal,
    human_starts,
    human_goals,
    human_speeds,
    config: WorldConfig,
    *,
    human_radii=None,
    human_kinds=None,
    condition: int = COOPERATIVE,
) -> AgentsScene:
    """The scene of given agents, every one at rest at its start, padded to ``config.max_humans``.

    ``robot_start``, ``robot_goal (2,)`` metres; ``human_starts``, ``human_goals (H, 2)``
    metres and ``human_speeds (H,)`` m/s (preferred), ``H <= config.max_humans``;
    ``human_radii (H,)`` metres, returned padded for ``SimParams.human_radius`` (None when not
    given: the world's radius applies); ``human_kinds (H,)`` behaviour ids (default
    ``behaviours.GOAL_SEEKER``: ORCA humans walking to their goals; a ``STRAIGHT_WALKER`` walks
    there ignoring everyone; a ``DISTRACTED_WALKER`` turns back at its goal). ``condition``: the
    scene's condition id (for grouping results). The padded slots are invalid
    (``human_valid`` false) and never take part. Host-side arrays or device arrays; not traced.
    """
    starts = jnp.asarray(human_starts, jnp.float32).reshape(-1, 2)
    count = starts.shape[0]
    if count > config.max_humans:
        raise ValueError(f"{count} humans given, more than max_humans={config.max_humans}")
    goals = jnp.asarray(human_goals, jnp.float32).reshape(-1, 2)
    speeds = jnp.asarray(human_speeds, jnp.float32).reshape(-1)
    kinds = jnp.full((count,), behaviours.GOAL_SEEKER, jnp.int32)
    if human_kinds is not None:
        kinds = jnp.asarray(human_kinds, jnp.int32).reshape(-1)
    given = {"goals": goals, "speeds": speeds, "kinds": kinds}
    radii = None
    if human_radii is not None:
        radii = given["radii"] = jnp.asarray(human_radii, jnp.float32).reshape(-1)
    for name, value in given.items():
        if value.shape[0] != count:
            raise ValueError(f"{count} human starts but {value.shape[0]} human {name}")
    scene = agents_scene(
        condition,
        jnp.asarray(robot_start, jnp.float32).reshape(2),
        jnp.asarray(robot_goal, jnp.float32).reshape(2),
        starts,
        goals,
        speeds,
        config,
        human_kind=kinds,
    )
    if radii is not None:
        radii = jnp.pad(radii, (0, config.max_humans - count))
    return AgentsScene(scene, radii)


# --- scenes from given agents: scene files and registered conditions ------------------------


def agents_scene(
    condition: int | jax.Array,
    robot_start: jax.Array,
    robot_goal: jax.Array,
    human_start: jax.Array,
    human_goal: jax.Array,
    human_speed: jax.Array,
    config: WorldConfig,
    human_valid: jax.Array | None = None,
    human_kind: jax.Array | None = None,
) -> Scene:
    """The scene of given agents: the robot from ``robot_start (2,)`` to ``robot_goal (2,)``,
    ``M <= config.max_humans`` humans starting at rest at ``human_start (M, 2)`` and walking to
    ``human_goal (M, 2)`` at ``human_speed (M,)`` m/s, with behaviours ``human_kind (M,)``
    (default ORCA goal seekers; a distracted walker turns back at its goal) where
    ``human_valid (M,)`` (default all); padded to ``config.max_humans``. Traceable (the
    host-side, checked form with radii: :func:`scene_from_agents`)."""
    n, m = config.max_humans, human_start.shape[0]
    if m > n:
        raise ValueError(f"{m} humans do not fit a world of max_humans={n}")
    valid = jnp.ones((m,), bool) if human_valid is None else jnp.asarray(human_valid, bool)
    kind = jnp.full((m,), behaviours.GOAL_SEEKER) if human_kind is None else human_kind

    def pad(x, fill=0.0):
        x = jnp.asarray(x)
        return jnp.pad(x, [(0, n - m)] + [(0, 0)] * (x.ndim - 1), constant_values=fill)

    start = pad(human_start).astype(jnp.float32)
    goal = pad(human_goal).astype(jnp.float32)
    frames = jnp.arange(config.replay_length) >= config.past_frames  # no past: from step 0
    behaviour = BehaviourParams(
        kind=pad(kind, behaviours.GOAL_SEEKER).astype(jnp.int32),
        start=start,
        goal=goal,
        turn_point=jnp.where((pad(kind) == behaviours.DISTRACTED_WALKER)[:, None], goal, start),
        preferred_speed=pad(human_speed).astype(jnp.float32),
        trajectory=jnp.broadcast_to(start[:, None], (n, config.replay_length, 2)),
        present=jnp.broadcast_to(frames, (n, config.replay_length)),
    )
    return Scene(
        condition=jnp.asarray(condition, jnp.int32),
        human_valid=pad(valid, False),
        human_position=start,
        human_velocity=jnp.zeros((n, 2), jnp.float32),
        behaviour=behaviour,
        robot_position=jnp.asarray(robot_start, jnp.float32),
        robot_goal=jnp.asarray(robot_goal, jnp.float32),
    )


def episode_scene(episodes: EpisodeData, trial: jax.Array | int, config: WorldConfig) -> Scene:
    """Trial ``trial``'s scene of a scene file: its episode ``trial // repeats`` (the last
    episode for a trial past the end, e.g. a chunk's padding)."""
    count = episodes.robot_start.shape[0]
    e = jnp.minimum(jnp.asarray(trial) // episodes.repeats, count - 1)
    scene = agents_scene(
        episodes.condition,
        episodes.robot_start[e],
        episodes.robot_goal[e],
        episodes.human_start[e],
        episodes.human_goal[e],
        episodes.human_speed[e],
        config,
        episodes.human_valid[e],
        episodes.human_kind[e],
    )
    return scene.replace(obstacles=episodes.obstacles)


for _name in CONDITIONS:  # the built-ins, made by make_scene itself; ids are their indices
    CONDITION_REGISTRY.add(
        _name,
        Condition(
            CONDITIONS.index(_name),
            None,
            0 if is_replay(_name) else 3,  # a replay's crowd is its recording's
            _name in REACTIVE,
            "",
        ),
        __name__,
    )


# --- CrowdNav's standard scenarios ----------------------------------------------------------

CROWDNAV_RADIUS = 0.3  # m, CrowdNav's agent radius (placement spacing)
CROWDNAV_DISCOMFORT = 0.2  # m, CrowdNav's discomfort distance (circle-crossing spacing)
CROWDNAV_ROBOT = ((0.0, -4.0), (0.0, 4.0))  # the robot's start and goal (m)
CIRCLE_RADIUS = 4.0  # m
SQUARE_WIDTH = 10.0  # m
PLACEMENT_TRIES = 32  # candidate placements drawn per human (CrowdNav redraws until one fits)


def _first_fitting(candidates: jax.Array, fits: jax.Array) -> jax.Array:
    """The first candidate ``(K, ...)`` that ``fits (K,)`` (the last one when none does)."""
    index = jnp.where(jnp.any(fits), jnp.argmax(fits), fits.shape[0] - 1)
    return candidates[index]


def _place(key: jax.Array, count: int, draw, clear) -> tuple[jax.Array, jax.Array]:
    """Humans placed one after another, as CrowdNav does: ``draw(key) -> (K, 2, 2)`` candidate
    (start, goal) pairs, ``clear(candidates, starts, goals, placed) -> (K,)`` which of them
    keep their distance from the robot and the humans ``placed`` so far."""
    robot = jnp.asarray(CROWDNAV_ROBOT, jnp.float32)

    def one(carry, human_key):
        starts, goals, index = carry
        candidates = draw(human_key)
        placed = jnp.arange(count) < index
        fits = clear(candidates, starts, goals, placed, robot)
        chosen = _first_fitting(candidates, fits)
        return (starts.at[index].set(chosen[0]), goals.at[index].set(chosen[1]), index + 1), None

    empty = jnp.zeros((count, 2), jnp.float32)
    keys = jax.random.split(key, count)
    (starts, goals, _), _ = jax.lax.scan(one, (empty, empty, jnp.asarray(0)), keys)
    return starts, goals


def _far(points: jax.Array, others: jax.Array, mask: jax.Array, distance: float) -> jax.Array:
    """``(K,)``: each point ``(K, 2)`` at least ``distance`` from every masked other ``(M, 2)``."""
    gaps = jnp.linalg.norm(points[:, None] - others[None], axis=-1)
    return jnp.all((gaps >= distance) | ~mask[None], axis=-1)


def circle_crossing(count: int):
    """``count`` ORCA humans crossing a circle (CrowdNav's ``circle_crossing``)."""

    def generate(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
        place_key, speed_key = jax.random.split(key)
        speed = _speeds(speed_key, count, params)

        def draw(k):
            angle_key, noise_key = jax.random.split(k)
            angle = jax.random.uniform(angle_key, (PLACEMENT_TRIES,)) * 2 * jnp.pi
            noise = (jax.random.uniform(noise_key, (PLACEMENT_TRIES, 2)) - 0.5) * params.speed
            start = CIRCLE_RADIUS * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1) + noise
            return jnp.stack([start, -start], axis=1)

        def clear(candidates, starts, goals, placed, robot):
            # A start keeps its distance from every placed agent's start and goal (the robot's
            # included), as CrowdNav checks it; its goal is the opposite point.
            spacing = 2 * CROWDNAV_RADIUS + CROWDNAV_DISCOMFORT
            start = candidates[:, 0]
            fits = _far(start, starts, placed, spacing) & _far(start, goals, placed, spacing)
            return fits & _far(start, robot, jnp.ones(2, bool), spacing)

        start, goal = _place(place_key, count, draw, clear)
        robot_start, robot_goal = jnp.asarray(CROWDNAV_ROBOT, jnp.float32)
        return agents_scene(0, robot_start, robot_goal, start, goal, speed, config)

    generate.__doc__ = (
        f"{count} ORCA humans on a circle of radius {CIRCLE_RADIUS:g} m walking to the "
        "opposite point (CrowdNav's circle crossing); the robot from (0, -4) to (0, 4)."
    )
    return generate


def square_crossing(count: int):
    """``count`` ORCA humans crossing a square (CrowdNav's ``square_crossing``)."""

    def generate(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
        side_key, place_key, speed_key = jax.random.split(key, 3)
        speed = _speeds(speed_key, count, params)
        sides = jnp.where(jax.random.uniform(side_key, (count,)) > 0.5, -1.0, 1.0)

        def candidates_of(k, sign):  # (K, 2, 2): starts on the human's side, goals opposite
            start_key, goal_key = jax.random.split(k)
            u = jax.random.uniform(start_key, (PLACEMENT_TRIES, 2))
            v = jax.random.uniform(goal_key, (PLACEMENT_TRIES, 2))
            half = SQUARE_WIDTH * 0.5
            start = jnp.stack([u[:, 0] * half * sign, (u[:, 1] - 0.5) * SQUARE_WIDTH], -1)
            goal = jnp.stack([-v[:, 0] * half * sign, (v[:, 1] - 0.5) * SQUARE_WIDTH], -1)
            return jnp.stack([start, goal], axis=1)

        robot = jnp.asarray(CROWDNAV_ROBOT, jnp.float32)

        def one(carry, inputs):
            starts, goals, index = carry
            human_key, sign = inputs
            candidates = candidates_of(human_key, sign)
            placed = jnp.arange(count) < index
            spacing = 2 * CROWDNAV_RADIUS
            start_fits = _far(candidates[:, 0], starts, placed, spacing)
            start_fits &= _far(candidates[:, 0], robot[:1], jnp.ones(1, bool), spacing)
            goal_fits = _far(candidates[:, 1], goals, placed, spacing)
            goal_fits &= _far(candidates[:, 1], robot[1:], jnp.ones(1, bool), spacing)
            start = _first_fitting(candidates[:, 0], start_fits)  # start and goal drawn apart
            goal = _first_fitting(candidates[:, 1], goal_fits)
            return (starts.at[index].set(start), goals.at[index].set(goal), index + 1), None

        empty = jnp.zeros((count, 2), jnp.float32)
        keys = jax.random.split(place_key, count)
        (start, goal, _), _ = jax.lax.scan(one, (empty, empty, jnp.asarray(0)), (keys, sides))
        robot_start, robot_goal = robot
        return agents_scene(0, robot_start, robot_goal, start, goal, speed, config)

    generate.__doc__ = (
        f"{count} ORCA humans crossing a {SQUARE_WIDTH:g} m square from one side to the other "
        "(CrowdNav's square crossing); the robot from (0, -4) to (0, 4)."
    )
    return generate


for _count in (5, 10):
    register_condition(f"circle-crossing-{_count}", max_humans=_count)(circle_crossing(_count))
    register_condition(f"square-crossing-{_count}", max_humans=_count)(square_crossing(_count))


# --- conditions with walls (ORCA humans avoid them, RVO2's obstacle lines) -----------------
#
# ORCA plans no path: a human whose preferred velocity points straight into a wall face stops
# there for good. Each scene keeps every human's straight line to its goal clear of the walls
# (parallel to a corridor, through a doorway's opening, past a pillar's side), so that a human
# pushed against a wall slides along it towards its goal.

CORRIDOR_LENGTH = 10.0  # m, the corridor runs along x from 0 to this
CORRIDOR_WIDTH = 2.5  # m, its walls are y = 0 and y = CORRIDOR_WIDTH
CORRIDOR_WALLS = (
    ((0.0, 0.0), (CORRIDOR_LENGTH, 0.0)),
    ((CORRIDOR_LENGTH, CORRIDOR_WIDTH), (0.0, CORRIDOR_WIDTH)),
)
DOOR_WIDTH = 1.0  # m, the doorway's opening in the wall x = 0, centred on y = 0
DOOR_WALL_LENGTH = 4.0  # m, the wall reaches y = +-(DOOR_WIDTH / 2 + this)
DOORWAY_WALLS = (
    ((0.0, 0.5 * DOOR_WIDTH), (0.0, 0.5 * DOOR_WIDTH + DOOR_WALL_LENGTH)),
    ((0.0, -0.5 * DOOR_WIDTH - DOOR_WALL_LENGTH), (0.0, -0.5 * DOOR_WIDTH)),
)
PILLAR_RADIUS = 0.4  # m, circumradius of the octagonal column at the origin
PILLAR_WALLS = (
    tuple(
        (
            PILLAR_RADIUS * math.cos(2 * math.pi * (k + 0.5) / 8),
            PILLAR_RADIUS * math.sin(2 * math.pi * (k + 0.5) / 8),
        )
        for k in range(8)
    ),
)
# A pillar human's goal is the opposite point turned by this (either way): its straight line
# passes CIRCLE_RADIUS sin(angle / 2) = 0.5 m from the column's centre, so it meets the column
# (with its radius) obliquely and slides around it instead of stopping on its face.
PILLAR_GOAL_TURN = 2 * math.asin(0.5 / CIRCLE_RADIUS)  # radians


def _slots(key: jax.Array, slots, jitter: float) -> jax.Array:
    """Fixed start slots ``(M, 2)`` moved by ``U[-jitter, jitter]^2`` each."""
    slots = jnp.asarray(slots, jnp.float32)
    return slots + _jitter(key, slots.shape, jitter)


@register_condition("corridor", max_humans=4, walls=CORRIDOR_WALLS)
def corridor(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """A 2.5 m wide, 10 m long corridor: the robot along its middle from (1, 1.25) to
    (9, 1.25), 2 ORCA humans towards it and 2 slower ones ahead of it walking its way."""
    start_key, lane_key, speed_key = jax.random.split(key, 3)
    start = _slots(
        start_key, [[7.5, 0.8], [9.0, 1.7], [3.5, 1.7], [5.0, 0.8]], 0.2
    )  # two oncoming, two the robot's way
    lane = start[:, 1] + _jitter(lane_key, (4,), 0.1)  # each walks its lane, along the walls
    goal_x = jnp.array([-1.5, -1.5, CORRIDOR_LENGTH + 1.5, CORRIDOR_LENGTH + 1.5])
    goal = jnp.stack([goal_x, lane], axis=-1)
    speed = _speeds(speed_key, 4, params) * jnp.array([1.0, 1.0, 0.6, 0.6])
    half = 0.5 * CORRIDOR_WIDTH
    return agents_scene(
        0, jnp.array([1.0, half]), jnp.array([9.0, half]), start, goal, speed, config
    )


@register_condition("doorway", max_humans=4, walls=DOORWAY_WALLS)
def doorway(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """A wall at x = 0 with a 1 m opening: the robot from (-3, 0) to (3, 0) through it, 3 ORCA
    humans in single file through it the other way and 1 going the robot's way ahead of it."""
    start_key, goal_key, speed_key = jax.random.split(key, 3)
    # Those coming the other way start 2 m apart in file (one reaches the opening every
    # ~2.5 s; the robot gets there between the first and the second); the one going the
    # robot's way is through before the first comes.
    start = _slots(start_key, [[3.0, 0.0], [5.0, 0.0], [7.0, 0.0], [-1.2, 0.0]], 0.2)
    # Each goal is beyond the wall at a height inside the opening (|y| <= 0.2 m): from anywhere
    # on its side, a human pressed against the wall slides towards the opening. The goals are
    # 1 m apart along x, so that nobody's goal is taken by one who arrived before.
    goal_x = jnp.array([-4.5, -5.5, -6.5, 4.5])
    goal = jnp.stack([goal_x, _jitter(goal_key, (4,), 0.2)], axis=-1)
    # The file walks at one speed (a faster one behind would catch up and jam the opening).
    speed = _speeds(speed_key, 2, params)[jnp.array([0, 0, 0, 1])]
    return agents_scene(
        0, jnp.array([-3.0, 0.0]), jnp.array([3.0, 0.0]), start, goal, speed, config
    )


@register_condition("pillar", max_humans=5, walls=PILLAR_WALLS)
def pillar(key: jax.Array, params: ScenarioParams, config: WorldConfig) -> Scene:
    """5 ORCA humans crossing a 4 m circle around an octagonal column (0.4 m circumradius) at
    its centre, each to the opposite point turned by 14 degrees; the robot from (0, -4) to
    (0, 4), the column in its way."""
    crossing_key, turn_key = jax.random.split(key)
    scene = circle_crossing(5)(crossing_key, params, config)
    turn = jnp.where(jax.random.uniform(turn_key, (config.max_humans,)) < 0.5, -1.0, 1.0)
    goal = rotate(scene.behaviour.goal, turn * PILLAR_GOAL_TURN)
    goal = jnp.where(scene.human_valid[:, None], goal, scene.behaviour.goal)
    return scene.replace(behaviour=scene.behaviour.replace(goal=goal))
