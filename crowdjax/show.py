"""One closed-loop trial as frames to draw (``crowdjax show``): host arrays, one per frame.

Trial ``trial`` of seed ``seed`` is the trial of that index in ``crowdjax run``'s
``trials.csv`` (same profile, predictor weights, seed and ``--smoke``): its key is
``fold_in(key(seed), trial)`` (:mod:`crowdjax.evaluate`) and it runs through the same closed loop
(:func:`crowdjax.evaluate.trial_record`; a trial run alone gives the lockstep batch's result).
The trial's config, study parameters and predictor parameters are built as ``crowdjax run``
with ``--conditions <the condition>`` builds them (:func:`crowdjax.request.prepare` of the same
:class:`~crowdjax.request.Request`): a ``replay-<scene>`` condition's recorded windows
(``--data``, :func:`crowdjax.request.replay_setup`) and, for S-GAN, its leave-one-out checkpoint
(:func:`crowdjax.request.leave_one_out_checkpoints`); the ``sgan-crowd`` condition's crowd model
(:func:`crowdjax.request.crowd_setup`). A replayed scene
is padded to its own number of slots, not to the largest of a run's scenes: the trial (window,
route, people) is the same, only the masked padding differs.

Frame ``f`` shows the world after ``s_f = f · every`` control steps (the last frame after the
trial's last active step ``S``), at time ``s_f · dt``:

* the robot and every human present (``Scene.human_valid``, and ``StepOutput.human_present``
  where the world records presence: humans who appear and leave);
* each human's past track over the last ``TRACK_SECONDS`` (the steps it was present) and the
  samples of the latest recorded prediction (``TickRecord``: made at a step ``<= s_f``, on the
  history grid; for a human present then and now);
* the controller's candidate rollouts planned at step ``s_f`` and the chosen one
  (``ControlRecord.choice``), rebuilt with ``config.controller.rollouts`` from the state the
  controller saw (the study's scene figure is this call's too: :func:`scene_figure`); none at
  the last frame (the trial is over);
* Safety so far: ``min_{t < s_f} min_distance_t - r_robot - r_human`` (metres; the trial's
  Safety metric at the last frame, ``inf`` before the first step), and whether a collision
  (Safety so far ``< 0``) or the success has happened by then.

The drawn extent: the whole trial (the workspace, the robot and every human it shows) for the
simulated conditions; for a replayed scene (about 15 m across, people everywhere) the robot's
neighbourhood: the bounding box of its route (start, goal, the path it took) grown by
``REPLAY_MARGIN``. Only humans present and inside the extent are drawn.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.evaluate import condition_ids, trial_record
from crowdjax.predict import Predictor
from crowdjax.request import Request, prepare
from crowdjax.rollout import TrialConfig
from crowdjax.sim.scenarios import is_replay
from crowdjax.types import ControllerInput

TRACK_SECONDS = 3.2  # past track drawn behind each human (s)
REPLAY_MARGIN = 4.0  # m around the robot's route drawn for a replayed scene


class TrialFrames(NamedTuple):
    """Everything a frame of the animation draws (NumPy; ``F`` frames, ``N`` humans, ``K``
    candidates of ``H`` steps, ``M`` samples of ``J`` steps, ``L`` track positions; metres)."""

    time: np.ndarray  # (F,) s
    step: np.ndarray  # (F,) int: control steps taken
    robot_position: np.ndarray  # (F, 2)
    robot_path: np.ndarray  # (F, T + 1, 2) the robot's positions up to the frame (NaN after)
    human_position: np.ndarray  # (F, N, 2)
    human_visible: np.ndarray  # (F, N) bool: a real human, present at the frame, in the extent
    human_track: np.ndarray  # (F, L, N, 2) the last TRACK_SECONDS of positions (NaN: none)
    samples: np.ndarray  # (F, M, J + 1, N, 2) latest prediction, from the position it started
    has_prediction: np.ndarray  # (F, N) bool: the human has a recorded prediction to draw
    rollouts: np.ndarray  # (F, K, H, 2) the candidates planned at the frame's step
    choice: np.ndarray  # (F,) int: the chosen candidate (-1 where none is planned)
    safety: np.ndarray  # (F,) Safety so far (inf before the first step)
    collided: np.ndarray  # (F,) bool: a collision has happened by the frame
    success: np.ndarray  # (F,) bool: the robot has reached its goal by the frame
    goal: np.ndarray  # (2,)
    robot_radius: float
    human_radius: np.ndarray  # (N,)
    workspace: tuple[float, float]  # (width, height) of the simulated conditions' workspace
    extent: tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max) drawn
    draw_workspace: bool  # the workspace means something (not a replayed recording)
    outcome: str  # how it ended: "success", "timeout", "collision" (that ended it), or
    # "success after a collision" / "timeout after a collision"
    title: str  # condition, predictor, trial
    walls: np.ndarray | None = None  # (E, 2, 2) the static map's edges, start and end (E = 0: none)


def wall_segments(obstacles) -> np.ndarray:
    """The edges ``(E, 2, 2)`` (start, end; metres) of a scene's static map
    (:class:`crowdjax.sim.obstacles.Obstacles`, host or device), ``(0, 2, 2)`` for None."""
    if obstacles is None:
        return np.zeros((0, 2, 2))
    valid = np.asarray(obstacles.valid, bool)
    point = np.asarray(obstacles.point, float)
    end = point[np.asarray(obstacles.next_vertex)]
    return np.stack([point[valid], end[valid]], axis=1)


class TrialData(NamedTuple):
    """What :func:`trial_data` computes on the device (one trial)."""

    scene: Any  # Scene
    record: Any  # TrialRecord
    rollouts: jax.Array  # (T, K, H, 2) the candidates planned at every control step
    present: jax.Array  # (N,) bool: the humans in the scene at step 0


def step_inputs(record, scene, study) -> ControllerInput:
    """The :class:`ControllerInput` of every control step ``(T, ...)``: the robot's position and
    last applied velocity before the step (rollouts need no predictions: zeros)."""
    world = record.control.world
    robot = jnp.concatenate([scene.robot_position[None], world.robot_position[:-1]])
    velocity = jnp.concatenate([jnp.zeros((1, 2)), world.robot_velocity[:-1]])
    humans = jnp.concatenate([scene.human_position[None], world.human_positions[:-1]])
    steps = robot.shape[0]
    return ControllerInput(
        robot_position=robot,
        robot_velocity=velocity,
        goal=jnp.broadcast_to(scene.robot_goal, (steps, 2)),
        human_position=humans,
        human_velocity=jnp.zeros_like(humans),
        human_valid=jnp.broadcast_to(scene.human_valid, humans.shape[:2]),
        human_samples=jnp.zeros((steps, 1, 1, *humans.shape[1:])),
        ego_samples=jnp.zeros((steps, 1, 1, 2)),
        robot_radius=jnp.full((steps,), study.sim.robot_radius, jnp.float32),
        human_radius=jnp.full((steps,), study.sim.human_radius, jnp.float32),
    )


@functools.lru_cache(maxsize=8)
def _jitted_trial(predictor: Predictor, config: TrialConfig):
    def run(params, key, condition, weights, study, trial) -> TrialData:
        scene, record = trial_record(
            predictor, config, params, key, condition, weights, study, trial
        )
        inputs = step_inputs(record, scene, study)
        rollouts = jax.vmap(config.controller.rollouts)(inputs)
        return TrialData(scene, record, rollouts, initial_presence(scene, config))

    return jax.jit(run)


def trial_data(
    predictor: Predictor,
    config: TrialConfig,
    params: Any,
    key: jax.Array,
    condition: jax.Array,
    weights: Any,
    study,
    trial: int = 0,
) -> TrialData:
    """Scene, record and every step's candidate rollouts of one trial, in one jitted call
    (compiled once per predictor shape and config; ``trial`` picks a scene file's episode)."""
    with jax.named_scope("show_trial"):
        return _jitted_trial(predictor, config)(
            params, key, condition, weights, study, jnp.asarray(trial, jnp.int32)
        )


def scene_figure(data: TrialData, config: TrialConfig) -> dict:
    """The scene figure's state (:func:`crowdjax.plots.scene_snapshot`) of a trial's host
    :class:`TrialData`, at its recorded prediction ``config.snapshot_record``: the history up to
    it (``history_length`` entries, fewer at the start), the samples, the candidates planned
    then and the chosen one, the agents in the scene then (agent 0 the robot), the time (s)."""
    ticks, choice = data.record.ticks, data.record.control.choice
    index = min(config.snapshot_record, config.num_records - 1)
    step = int(ticks.step[index])
    valid = np.asarray(ticks.observed[index]) > 0
    valid[0] = True
    return dict(
        history=ticks.positions[max(index - config.history_length + 1, 0) : index + 1],
        samples=ticks.samples[index],
        rollouts=data.rollouts[step],
        choice=int(choice[step]),
        valid=valid,
        time=step * config.world.dt,
    )


def initial_presence(scene, config: TrialConfig) -> jax.Array:
    """``(N,)`` bool: the scene's humans present at step 0 (all valid ones where the world has
    no presence: ``crowdjax.sim.world.humans_present``)."""
    from crowdjax.sim import world

    present = getattr(world, "humans_present", None)
    if present is None:
        return scene.human_valid
    return present(scene, jnp.asarray(0, jnp.int32), config.world)


def _presence(world, initial: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(T + 1, N)``: real humans present after ``0..T`` steps (``StepOutput.human_present``
    where the world records it, else every valid human)."""
    present = getattr(world, "human_present", None)
    steps = world.min_distance.shape[0]
    if present is None:
        return np.broadcast_to(valid, (steps + 1, valid.shape[0])).copy()
    return np.concatenate([initial[None], present]).astype(bool) & valid[None]


def _extent(robot, humans, present, radius, workspace, route_margin):
    """``(x_min, y_min, x_max, y_max)`` drawn (module docstring): with ``route_margin`` (m), the
    robot's positions (its route: start, path, and the goal in ``robot``) grown by it; else
    everything the trial shows, the workspace included, as the figure always drew it."""
    if route_margin is not None:
        low, high = robot.min(axis=0) - route_margin, robot.max(axis=0) + route_margin
    else:
        points = np.concatenate([robot, humans[present], [[0.0, 0.0]]])
        margin = 0.3 + radius
        low = np.minimum(points.min(axis=0) - margin, -0.8)
        high = np.maximum(points.max(axis=0) + margin, np.asarray(workspace) + 0.8)
    return tuple(float(v) for v in (*low, *high))


def frames_of(
    data: TrialData,
    config: TrialConfig,
    study,
    every: int = 1,
    route_margin: float | None = None,
    **labels,
) -> TrialFrames:
    """The :class:`TrialFrames` of a trial's host :class:`TrialData` (module docstring):
    a frame every ``every`` control steps and one at the trial's end; ``route_margin`` (m):
    draw the robot's route grown by it (a replayed scene), not the whole trial. ``labels``:
    ``condition``, ``predictor``, ``trial`` for the title."""
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    scene, record, rollouts, initial = data
    world = record.control.world
    active = np.asarray(world.active, bool)
    end = int(active.sum())
    steps = np.unique(np.append(np.arange(0, end + 1, every), end))
    valid = np.asarray(scene.human_valid, bool)
    robot = np.concatenate([scene.robot_position[None], world.robot_position])  # (T + 1, 2)
    humans = np.concatenate([scene.human_position[None], world.human_positions])  # (T + 1, N, 2)
    radius = float(study.sim.robot_radius)
    human_radius = np.broadcast_to(np.asarray(study.sim.human_radius, float), valid.shape)
    workspace = (float(study.scenario.width), float(study.scenario.height))
    present, extent = _shown_humans(
        scene, robot, humans, _presence(world, np.asarray(initial, bool), valid), end,
        radius, human_radius, workspace, route_margin,
    )  # fmt: skip
    path = np.where(
        (np.arange(robot.shape[0])[None] <= steps[:, None])[..., None], robot[None], np.nan
    )
    samples, has_prediction = _latest_predictions(record.ticks, steps, end, present)
    planned = steps < end
    plan_step = np.minimum(steps, rollouts.shape[0] - 1)
    safety_steps = np.where(active, world.min_distance, np.inf)
    running = np.minimum.accumulate(np.concatenate([[np.inf], safety_steps]))
    safety = running[steps] - radius - float(np.min(human_radius))
    success = bool(record.success)
    condition, predictor, trial = (labels.get(k, "") for k in ("condition", "predictor", "trial"))
    return TrialFrames(
        time=steps * config.world.dt,
        step=steps,
        robot_position=robot[steps],
        robot_path=path,
        human_position=humans[steps],
        human_visible=present[steps],
        human_track=_tracks(humans, present, steps, config.world.dt),
        samples=samples,
        has_prediction=has_prediction,
        rollouts=rollouts[plan_step],
        choice=np.where(planned, record.control.choice[plan_step], -1),
        safety=safety,
        collided=safety < 0,
        success=success & (steps >= end),
        goal=np.asarray(scene.robot_goal),
        robot_radius=radius,
        human_radius=np.asarray(human_radius),
        workspace=workspace,
        extent=extent,
        draw_workspace=route_margin is None,
        outcome=_outcome(record),
        title=f"{condition}, {predictor}, trial {trial}",
        walls=wall_segments(scene.obstacles),
    )


def _shown_humans(
    scene, robot, humans, present, end, radius, human_radius, workspace, route_margin
):
    """``(T + 1, N)`` the humans drawn after each step (present; with ``route_margin``, only
    those in or touching the extent) and the extent drawn (:func:`_extent`)."""
    route = np.concatenate([robot[: end + 1], np.asarray(scene.robot_goal)[None]])
    reach = float(np.max(human_radius, initial=0.0))
    extent = _extent(
        route, humans[: end + 1], present[: end + 1], max(radius, reach), workspace, route_margin
    )
    if route_margin is not None:  # only the people in (or touching) the extent
        inside = np.all(
            (humans >= np.array(extent[:2]) - reach) & (humans <= np.array(extent[2:]) + reach),
            axis=-1,
        )
        present = present & inside
    return present, extent


def _tracks(humans: np.ndarray, present: np.ndarray, steps: np.ndarray, dt: float) -> np.ndarray:
    """``(F, L, N, 2)`` each human's positions over the last ``TRACK_SECONDS`` before each
    frame, oldest first (NaN where the human was not drawn)."""
    length = round(TRACK_SECONDS / dt) + 1
    window = steps[:, None] - np.arange(length)[::-1][None]  # (F, L) steps, oldest first
    inside = window >= 0
    track = humans[np.maximum(window, 0)]  # (F, L, N, 2)
    drawn = inside[:, :, None] & present[np.maximum(window, 0)]
    return np.where(drawn[..., None], track, np.nan)


def _latest_predictions(ticks, steps: np.ndarray, end: int, present: np.ndarray):
    """The samples ``(F, M, J + 1, N, 2)`` of the latest prediction made at or before each
    frame's step, from the positions it started at, and ``(F, N)`` whether a human has one to
    draw (present when it was made and at the frame)."""
    made = (ticks.step[None] <= steps[:, None]) & (ticks.step[None] < max(end, 1))  # (F, R)
    latest = np.where(made, np.arange(ticks.step.shape[0])[None], -1).max(axis=1)
    index = np.maximum(latest, 0)
    start = ticks.positions[index][:, None, None, 1:]  # (F, 1, 1, N, 2)
    predicted = ticks.samples[index][:, :, :, 1:]  # (F, M, J, N, 2)
    start = np.broadcast_to(start, (*predicted.shape[:2], 1, *predicted.shape[3:]))
    samples = np.concatenate([start, predicted], axis=2)
    predicted_for = present[ticks.step[index]] & present[steps]  # (F, N): present then and now
    return samples, (latest >= 0)[:, None] & predicted_for


def _outcome(record) -> str:
    """How a trial ended: ``success``, ``timeout``, ``collision`` (that ended it), or
    ``success after a collision`` / ``timeout after a collision``."""
    ending = (
        "success" if bool(record.success) else "timeout" if bool(record.timeout) else "collision"
    )
    collided = bool(record.collided)
    return f"{ending} after a collision" if collided and ending != "collision" else ending


def shown(request: Request) -> tuple[str, str]:
    """The one condition and the one predictor of a ``show`` request (with a scene file, its
    condition)."""
    if len(request.predictors) != 1:
        raise ValueError(f"show draws one predictor's trial, got {list(request.predictors)}")
    if request.scenes is not None:
        return Path(request.scenes).stem, request.predictors[0]
    if len(request.conditions) != 1:
        raise ValueError(f"show draws one condition's trial, got {list(request.conditions)}")
    return request.conditions[0], request.predictors[0]


def trial_setup(request: Request) -> tuple[Predictor, Any, TrialConfig, Any]:
    """The predictor, its parameters, the trial config and the study parameters of
    ``crowdjax run`` of ``request`` (its one condition and predictor: :func:`prepare`, the
    replay windows from ``data_dir``, the leave-one-out S-GAN checkpoint of a replayed scene,
    the sgan-crowd crowd model, a scene file's episodes)."""
    _, predictor = shown(request)
    batch = prepare(request)
    ((_, model),) = batch.predictors
    model, params = batch.condition_model(predictor, model, batch.conditions[0], request.seed)
    return model, params, batch.trial_config(predictor), batch.study_params()


def trial_host_data(request: Request, trial: int) -> tuple[TrialData, TrialConfig, Any]:
    """Trial ``trial`` of ``crowdjax run`` of ``request``'s condition and predictor (the
    profile's committed weights, key ``fold_in(key(seed), trial)``; :func:`trial_setup`) as
    host arrays (one ``device_get``), with its trial config and study parameters."""
    if trial < 0:
        raise ValueError(f"trial must be >= 0, got {trial}")
    model, params, config, study = trial_setup(request)
    condition, predictor = shown(request)
    weights = request.profile.wiring(predictor).weights
    condition_id = condition_ids([condition])[0]
    key = jax.random.fold_in(jax.random.key(request.seed), trial)
    data = trial_data(model, config, params, key, condition_id, weights, study, trial)
    return jax.device_get(data), config, study


def trial_frames(request: Request, trial: int, every: int = 1) -> TrialFrames:
    """The frames of trial ``trial`` of ``crowdjax run`` of ``request``'s condition and
    predictor (with the profile's committed weights): the trial runs on the device, then one
    ``device_get``; a replayed scene is drawn around the robot's route (``REPLAY_MARGIN``).
    With a scene file (``request.scenes``, :mod:`crowdjax.episodes`), the condition is the
    file's and ``trial`` runs episode ``trial // repeats``."""
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    data, config, study = trial_host_data(request, trial)
    condition, predictor = shown(request)
    margin = REPLAY_MARGIN if is_replay(condition) else None
    return frames_of(
        data, config, study, every, margin, condition=condition, predictor=predictor, trial=trial
    )


def show_trial(
    request: Request, trial: int = 0, every: int = 1, fps: float | None = None
) -> TrialFrames:
    """Write the animation of :func:`trial_frames` to ``request.out`` (``.gif``, or ``.mp4``
    with ffmpeg) at ``fps`` frames per second (default: real time); returns the frames."""
    from crowdjax import plots

    plots.check_animation_path(request.out)
    frames = trial_frames(request, trial, every)
    if fps is None:
        fps = 1.0 / float(np.diff(frames.time[:2])[0]) if len(frames.time) > 1 else 10.0
    plots.trial_animation(frames, request.out, fps=fps)
    return frames
