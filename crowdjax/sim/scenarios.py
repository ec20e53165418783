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

from crowdjax.geometry import rotate
from crowdjax.sim import behaviours
from crowdjax.sim.world import WorldConfig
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
    # Replay conditions (:func:`replay`): the recorded windows and the robot's route.
    replay: ReplayData | None = None
    route_length: jax.Array | float = 6.0  # () metres from the robot's start to its goal
    route_jitter: jax.Array | float = 1.0  # () metres, half-width of the route centre's noise
    route_spread_degrees: jax.Array | float = 90.0  # () the route is against the flow +- this
    start_clearance: jax.Array | float = 1.0  # () metres from the start to anyone present then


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
    key: jax.Array, condition: jax.Array, params: ScenarioParams, config: WorldConfig
) -> Scene:
    """The scene of condition ``condition`` (int id, may be traced) for the trial ``key``.

    Every generator runs and the condition selects one (cheap; no branch under ``vmap``); the
    replay generator only where ``params.replay`` holds recorded windows.
    """
    cooperative_key, aggressive_key, distracted_key = jax.random.split(key, 3)
    scenes = [
        cooperative(cooperative_key, params, config),
        aggressive(aggressive_key, params, config),
        distracted(distracted_key, params, config),
        model_crowd(jax.random.fold_in(key, MODEL_CROWD), params, config),
    ]
    ids = [COOPERATIVE, AGGRESSIVE, DISTRACTED, MODEL_CROWD]
    if params.replay is not None:
        replay_key = jax.random.fold_in(key, FIRST_REPLAY)
        scenes.append(replay(replay_key, condition - FIRST_REPLAY, params, config))
    index = jnp.argmax(jnp.asarray(ids) == condition)
    if params.replay is not None:
        index = jnp.where(
            (condition >= FIRST_REPLAY) & (condition < FIRST_REPLAY + len(REPLAY_SCENES)),
            len(scenes) - 1,
            index,
        )
    return jax.tree.map(lambda *leaves: jnp.stack(leaves)[index], *scenes)


def trial_keys(key: jax.Array, num_trials: int) -> jax.Array:
    """``fold_in(key, i)`` for ``i < num_trials``: the keys shared by every compared method."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num_trials))
