"""One closed-loop trial: observe -> predict -> plan -> step humans -> step robot.

The robot's controller is a plug-in (:class:`crowdjax.mpc.controller.Controller`) over a motion
predictor (:mod:`crowdjax.predict`); both are static data of :class:`TrialConfig`, so every
profile of a study (:mod:`crowdjax.profiles`) runs through this one loop. Time runs on three
grids:

* the control grid, ``dt`` (0.1 s): the controller plans and the world steps (:mod:`crowdjax.sim`);
* the history grid, ``history_stride · dt`` (0.4 s, ETH/UCY's): the predictor sees the agents'
  positions every ``history_stride`` control steps, ``history_length`` of them ending now, and
  predicts on the same grid; the robot is agent 0 (its predicted future is the ego-prediction);
* the prediction cadence, every ``steps_per_prediction`` control steps (a "tick"): the predictor
  runs, and the following control steps plan on its samples, linearly interpolated to the
  controller's rollout times (:func:`crowdjax.predict.resample.resample_samples`). A
  predictor that ``needs_future`` (an oracle) is also given what is known then of the humans'
  next ``pred_len`` grid steps (:func:`crowdjax.sim.future.known_future`; the robot unknown).

No history is invented: before ``history_length`` positions exist, the history grows from the
first observation (t = 0) and the missing steps are masked per agent (``valid (T, 1 + N)``), as
the authors' released code does; a scene's recorded past (replayed people, ``past_frames``)
fills the history before t = 0, and a person who appears later is observed from then on. A
prediction made from fewer than two observed positions has no velocity to go on; the metrics
leave it out (:mod:`crowdjax.metrics`).

A batch of trials runs in lockstep (:func:`run_trials`): one ``lax.while_loop`` over ticks
(predict once) of a ``lax.scan`` over ``steps_per_prediction`` control steps (plan and step),
with the ``vmap`` over trials inside the tick, so the predictor runs once per tick without
``lax.cond``, the loop's predicate is one scalar (some trial still running), and every tick
writes its records in place at one slot shared by the batch. A trial that is over keeps its
state and records; the records keep their full length, later steps marked inactive.
Predictions are recorded every ``record_every`` ticks (one per history step: the online error
is scored on the history grid).

The controller plans with one parameter pytree, ``ControllerParams(weights, cost)``, built here
from the trial's swept weights and the profile's fixed cost scales, a fresh key every control
step and a state of its own carried in the loop (``LoopState.controller``: its
``init_state(params, scene)`` at the start, then what each ``plan`` returns). Random streams of
trial ``p`` (key ``k = keys[p]``) at tick ``τ`` and control step ``t = τ S + s`` (``S =
steps_per_prediction``, ``0 <= s < S``): the predictor's ``k_τ = fold_in(k, τ)``, the crowd
model's ``fold_in(k_τ, CROWD_STREAM)``, the controller's ``fold_in(fold_in(k_τ,
CONTROLLER_STREAM), s)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp

from crowdjax.config import SimParams, WorldConfig
from crowdjax.mpc.controller import Controller, sampling_mpc
from crowdjax.predict import Predictor
from crowdjax.predict.resample import resample_samples
from crowdjax.sim.behaviours import MODEL_WALKER, replay_frame
from crowdjax.sim.future import known_future
from crowdjax.sim.world import humans_present, initial_state, world_step
from crowdjax.types import (
    ControllerInput,
    ControllerParams,
    ControlRecord,
    LoopState,
    Scene,
    TickRecord,
    TrialRecord,
)


@dataclasses.dataclass(frozen=True)
class TrialConfig:
    """Static shape of a closed-loop trial."""

    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    controller: Controller = dataclasses.field(default_factory=sampling_mpc)
    steps_per_prediction: int = 4  # control steps per prediction tick (the cadence)
    history_stride: int = 4  # control steps per history step (0.4 s / 0.1 s)
    history_length: int = 9  # positions fed to the predictor (8 displacements)
    # Per-trial online errors average the predictions whose horizon ends by this time (s): at
    # most the fastest possible trial (straight to the goal at full speed), so that every trial
    # is scored on the same prediction times (:class:`crowdjax.metrics.TrialMetrics`).
    score_window: float = 6.8
    snapshot_record: int = 6  # the recorded prediction kept for the scene figure (2.4 s)
    # The crowd model of model walkers (``behaviours.MODEL_WALKER``, the sgan-crowd
    # condition; its parameters are ``SimParams.crowd``); None: no model walks.
    crowd: Predictor | None = None
    # Keep every trial's per-step positions, commands and presence in its results
    # (``TrialMetrics.trajectory``; ``crowdjax run --save-trajectories``).
    keep_trajectories: bool = False

    def __post_init__(self):
        if self.world.num_steps % self.steps_per_prediction:
            raise ValueError(
                f"num_steps={self.world.num_steps} is not a multiple of "
                f"steps_per_prediction={self.steps_per_prediction}"
            )
        if self.history_stride % self.steps_per_prediction:
            raise ValueError(
                f"history_stride={self.history_stride} is not a multiple of "
                f"steps_per_prediction={self.steps_per_prediction}"
            )

    @property
    def num_ticks(self) -> int:
        return self.world.num_steps // self.steps_per_prediction

    @property
    def record_every(self) -> int:
        """Ticks between recorded predictions (one per history step)."""
        return self.history_stride // self.steps_per_prediction

    @property
    def num_records(self) -> int:
        return -(-self.num_ticks // self.record_every)

    @property
    def grid_seconds(self) -> float:
        """The history and prediction grid (s)."""
        return self.history_stride * self.world.dt

    @property
    def mpc_horizon(self) -> int:
        """The controller's horizon in prediction-grid steps (rounded up)."""
        return math.ceil(self.controller.horizon / self.grid_seconds - 1e-9)

    @property
    def buffer_length(self) -> int:
        """Control steps of positions kept for the history."""
        return (self.history_length - 1) * self.history_stride + 1


def agent_positions(state) -> jax.Array:
    """``[robot, humans...]`` positions ``(1 + N, 2)``."""
    return jnp.concatenate([state.robot_position[None], state.human_position])


def run_trials(
    keys: jax.Array,
    scenes: Scene,
    sim_params: SimParams,
    weights: Any,
    cost_params: Any,
    predictor_params: Any,
    *,
    predictor: Predictor,
    config: TrialConfig,
) -> TrialRecord:
    """Run a batch of trials in lockstep for at most ``config.world.num_steps`` control steps.

    ``keys (P,)``, ``scenes`` and ``weights`` have a leading trial axis ``P``; the records too
    (:class:`TrialRecord` with ``(P, ...)`` leaves); ``predictor_params`` too where
    ``predictor.per_setting_params``; ``cost_params`` is shared by the batch. The controller
    plans with ``ControllerParams(weights[p], cost_params)``. Trial ``p``'s predictor uses
    ``fold_in(keys[p], τ)`` at tick ``τ`` (module docstring). The tick loop is outside the ``vmap`` over trials:
    its predicate is one scalar (a trial is still running), the ticks write their records at
    one shared slot, and a trial that is over keeps its state and records (every result is the
    one of a trial run alone, :func:`run_trial`).
    """
    # params (P, ...) where per_setting_params: trial p's setting's, like its weights
    params_axis = 0 if predictor.per_setting_params else None
    # The controller's one parameter pytree: trial p's weights, the batch's cost scales.
    controller_params = ControllerParams(weights, cost_params)
    controller_axes = ControllerParams(0, None)
    per_trial = functools.partial(_tick, predictor=predictor, config=config)
    mapped = jax.vmap(per_trial, in_axes=(None, params_axis, None, 0, 0, 0, controller_axes))
    # Jitted (and inlined) so that its trace serves both the records' shapes and the loop.
    mapped = jax.jit(mapped, inline=True)
    tick = functools.partial(mapped, sim_params, predictor_params)
    initial = functools.partial(_initial_loop, config=config)
    loop = jax.vmap(initial, in_axes=(0, controller_axes))(scenes, controller_params)
    ticks, control = _empty_records(
        jax.eval_shape(tick, jnp.asarray(0), loop, keys, scenes, controller_params)[1:], config
    )

    def still_running(carry):
        tick_index, loop = carry[0], carry[1]
        return (tick_index < config.num_ticks) & ~jnp.all(loop.world.done)

    def body(carry):
        tick_index, loop, ticks, control = carry
        running = ~loop.world.done  # (P,)
        updated, tick_record, control_record = tick(
            tick_index, loop, keys, scenes, controller_params
        )
        loop = _where(running, updated, loop)
        slot = tick_index // config.record_every
        keep = running & ((tick_index % config.record_every) == 0)
        ticks = jax.tree.map(
            lambda buffer, x: buffer.at[slot].set(_where(keep, x, buffer[slot])),
            ticks,
            tick_record,
        )
        begin = tick_index * config.steps_per_prediction
        control = jax.tree.map(
            lambda buffer, x: _write_steps(buffer, jnp.moveaxis(x, 1, 0), begin, running),
            control,
            control_record,
        )
        return tick_index + 1, loop, ticks, control

    with jax.named_scope("run_trials"):
        # Stops at the first tick that starts with every trial over: the rest of the time
        # limit costs nothing.
        _, final, ticks, control = jax.lax.while_loop(
            still_running, body, (jnp.asarray(0), loop, ticks, control)
        )
    world = final.world
    first = functools.partial(jnp.moveaxis, source=0, destination=1)
    return TrialRecord(
        jax.tree.map(first, control),
        jax.tree.map(first, ticks),
        world.success,
        world.collided,
        world.timeout,
    )


def run_trial(
    key: jax.Array,
    scene: Scene,
    sim_params: SimParams,
    weights: Any,
    cost_params: Any,
    predictor_params: Any,
    *,
    predictor: Predictor,
    config: TrialConfig,
) -> TrialRecord:
    """One trial: :func:`run_trials` on a batch of one (``predictor_params`` of one setting
    where ``predictor.per_setting_params``)."""
    one = functools.partial(jax.tree.map, lambda x: jnp.asarray(x)[None])
    if predictor.per_setting_params:
        predictor_params = one(predictor_params)
    record = run_trials(
        key[None],
        one(scene),
        sim_params,
        one(weights),
        cost_params,
        predictor_params,
        predictor=predictor,
        config=config,
    )
    return jax.tree.map(lambda x: x[0], record)


def observed_run(observed: jax.Array) -> jax.Array:
    """``(T, A) -> (A,)`` int32: each agent's observed history steps in the run ending now."""
    run = jnp.cumprod(observed[::-1].astype(jnp.int32), axis=0)
    return run.sum(axis=0).astype(jnp.int32)


def _where(mask: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``mask (P,)``, else ``old`` (pytrees with a leading ``P`` axis)."""

    def select(n, o):
        return jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree.map(select, new, old)


def _write_steps(buffer, steps, begin, running):
    """Write ``steps (S, P, ...)`` into ``buffer (T, P, ...)`` from step ``begin``, for the
    running trials only."""
    old = jax.lax.dynamic_slice_in_dim(buffer, begin, steps.shape[0], axis=0)
    new = jax.vmap(_where, in_axes=(None, 0, 0))(running, steps, old)
    return jax.lax.dynamic_update_slice_in_dim(buffer, new, begin, axis=0)


def _initial_loop(scene: Scene, params: ControllerParams, *, config: TrialConfig) -> LoopState:
    """The loop's start: the history buffer holds the scene's recorded past (control steps
    ``1 - buffer_length .. 0``, observed where the human was present) and the start; the
    controller's state is its ``init_state(params, scene)``."""
    world = initial_state(scene)
    steps = jnp.arange(1 - config.buffer_length, 1)
    past = jax.vmap(
        lambda step: replay_frame(
            scene.behaviour, step, config.world.replay_stride, config.world.past_frames
        )
    )(steps)  # (buffer_length, N, 2)
    seen = jax.vmap(lambda step: humans_present(scene, step, config.world))(steps)
    humans = jnp.where(seen[:, :, None] & (steps < 0)[:, None, None], past, world.human_position)
    robot = jnp.broadcast_to(world.robot_position, (config.buffer_length, 2))
    robot_seen = steps == 0
    return LoopState(
        world,
        jnp.concatenate([robot[:, None], humans], axis=1),
        jnp.concatenate([robot_seen[:, None], seen], axis=1),
        config.controller.init_state(params, scene),
    )


def _empty_records(shapes, config: TrialConfig):
    """Time-first record buffers ``(num_records, P, ...)`` and ``(num_steps, P, ...)``; steps
    after a trial's end keep these values ("inactive")."""
    tick_shape, control_shape = shapes
    ticks = jax.tree.map(lambda x: jnp.zeros((config.num_records, *x.shape), x.dtype), tick_shape)
    steps = jnp.arange(config.num_records, dtype=jnp.int32) * config.history_stride
    ticks = ticks._replace(step=jnp.broadcast_to(steps[:, None], ticks.step.shape))
    control = jax.tree.map(
        lambda x: jnp.zeros((config.world.num_steps, x.shape[0], *x.shape[2:]), x.dtype),
        control_shape,
    )
    control = control._replace(
        world=control.world._replace(
            finite=jnp.ones_like(control.world.finite),
            min_distance=jnp.full_like(control.world.min_distance, jnp.inf),
        )
    )
    return ticks, control


CROWD_STREAM = 1  # the crowd model's key at tick τ: fold_in(fold_in(key, τ), CROWD_STREAM)
# The controller's key at control step s of tick τ:
# fold_in(fold_in(fold_in(key, τ), CONTROLLER_STREAM), s)
CONTROLLER_STREAM = 2


def _crowd_walks(crowd_params, key, loop: LoopState, scene: Scene, history, observed, config):
    """Model walkers take the velocity that brings them to one sample of the crowd model one
    history step (0.4 s) ahead; the model sees everyone's history, the robot's included."""
    sample = config.crowd.predict(crowd_params, key, history, observed)[0, 0, 1:]  # (N, 2)
    velocity = (sample - loop.world.human_position) / config.grid_seconds
    walking = (scene.behaviour.kind == MODEL_WALKER) & humans_present(
        scene, loop.world.step, config.world
    )
    world = loop.world.replace(
        human_velocity=jnp.where(walking[:, None], velocity, loop.world.human_velocity)
    )
    return loop._replace(world=world)


def _predict(
    predictor_params, key, loop: LoopState, scene: Scene, history, observed, predictor, config
) -> jax.Array:
    """The predictor's samples ``(K, pred_len, 1 + N, 2)`` from ``history (T, 1 + N, 2)``."""
    # The current velocities (the robot's: its last command), per grid step.
    extra = {}
    if predictor.needs_velocity:
        velocity = jnp.concatenate([loop.world.robot_velocity[None], loop.world.human_velocity])
        extra["velocity"] = velocity * config.grid_seconds
    if predictor.needs_map:  # the static map (None on an open floor)
        extra["obstacles"] = scene.obstacles
    # An oracle is given what is known of the humans' future, not the robot's.
    if predictor.needs_future:
        future, known = known_future(
            scene, loop.world, predictor.pred_len, config.history_stride, config.world
        )
        future = jnp.concatenate([jnp.zeros_like(future[:, :1]), future], axis=1)
        known = jnp.concatenate([jnp.zeros_like(known[:, :1]), known], axis=1)
        return predictor.predict(predictor_params, key, history, observed, future, known, **extra)
    return predictor.predict(predictor_params, key, history, observed, **extra)


def _controller_input(scene: Scene, state, futures, sim_params: SimParams, config):
    """What the controller sees at this control step; ``futures (K, H, 1 + N, 2)`` the
    predictions at its rollout times (agent 0 the robot)."""
    return ControllerInput(
        robot_position=state.robot_position,
        robot_velocity=state.robot_velocity,
        goal=scene.robot_goal,
        human_position=state.human_position,
        human_velocity=state.human_velocity,
        human_valid=humans_present(scene, state.step, config.world),
        human_samples=futures[:, :, 1:],
        ego_samples=futures[:, :, 0],
        robot_radius=jnp.asarray(sim_params.robot_radius, jnp.float32),
        human_radius=jnp.asarray(sim_params.human_radius, jnp.float32),
        obstacles=scene.obstacles,
    )


def _tick(
    sim_params: SimParams,
    predictor_params: Any,
    tick_index: jax.Array,
    loop: LoopState,
    key: jax.Array,
    scene: Scene,
    controller_params: ControllerParams,
    *,
    predictor: Predictor,
    config: TrialConfig,
):
    """One tick of one trial: predict once, then ``steps_per_prediction`` control steps
    (random streams: module docstring)."""
    controller = config.controller
    dt = config.world.dt
    rollout_times = jnp.asarray(controller.rollout_times, jnp.float32)
    now = agent_positions(loop.world)
    history = loop.buffer[:: config.history_stride]  # (history_length, 1 + N, 2)
    observed = loop.observed[:: config.history_stride]  # (history_length, 1 + N)
    predictor_key = jax.random.fold_in(key, tick_index)
    controller_key = jax.random.fold_in(predictor_key, CONTROLLER_STREAM)
    if config.crowd is not None:
        crowd_key = jax.random.fold_in(predictor_key, CROWD_STREAM)
        with jax.named_scope("crowd_model"):
            loop = _crowd_walks(sim_params.crowd, crowd_key, loop, scene, history, observed, config)
    with jax.named_scope("predict"):
        samples = _predict(
            predictor_params, predictor_key, loop, scene, history, observed, predictor, config
        )

    def control_step(loop: LoopState, offset):
        state = loop.world
        with jax.named_scope("resample"):
            futures = resample_samples(
                now, samples, config.grid_seconds, offset * dt + rollout_times
            )  # (K, H, 1 + N, 2)
        inputs = _controller_input(scene, state, futures, sim_params, config)
        step_key = jax.random.fold_in(controller_key, offset)
        decision, controller_state = controller.plan(
            controller_params, inputs, step_key, loop.controller
        )
        command = jnp.where(state.done, 0.0, decision.velocity)
        # A trial that is over keeps its controller's state, as it keeps its world's.
        controller_state = jax.tree.map(
            lambda new, old: jnp.where(state.done, old, new), controller_state, loop.controller
        )
        state, output = world_step(scene, state, command, sim_params, config.world)
        loop = LoopState(
            state,
            jnp.concatenate([loop.buffer[1:], agent_positions(state)[None]]),
            jnp.concatenate(
                [
                    loop.observed[1:],
                    jnp.concatenate([jnp.ones((1,), bool), output.human_present])[None],
                ]
            ),
            controller_state,
        )
        return loop, ControlRecord(output, decision.choice.astype(jnp.int32), command)

    loop, control = jax.lax.scan(control_step, loop, jnp.arange(config.steps_per_prediction))
    step = tick_index * config.steps_per_prediction
    record = TickRecord(now, samples, step, observed_run(observed))
    return loop, record, control
