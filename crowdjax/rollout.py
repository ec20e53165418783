"""One closed-loop trial: observe -> predict -> plan -> step humans -> step robot.

The robot's controller is the sampling MPC (:mod:`crowdjax.mpc`) over a motion predictor
(:mod:`crowdjax.predict`). Time runs on two grids:

* the control grid, ``dt = 0.1`` s: the MPC plans and the world steps (:mod:`crowdjax.sim`);
* the prediction grid, ``steps_per_prediction · dt = 0.4`` s: at every 4th control step (a
  "tick") the agents' positions are appended to a 9-position history (8 displacements) and the
  predictor samples futures of every agent, the robot included as agent 0 (its predicted future
  is the ego-prediction). The following 4 control steps plan on those samples, linearly
  interpolated to the times ``c · dt + h · dt``, ``h = 1..H``, after the tick
  (:func:`crowdjax.predict.resample.resample_samples`).

Before 9 positions exist the history is padded by repeating the first position (zero
displacements: constant-velocity models predict standing still at t = 0; no mask).

The loop is nested: a ``lax.while_loop`` over ticks (predict once) of a ``lax.scan`` over
``steps_per_prediction`` control steps (plan and step), so the predictor runs once per tick
without ``lax.cond``, and a trial stops at the first tick that begins after it ended (success
or timeout); the records keep their full time-first length, later steps marked inactive.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.config import CostParams, MpcConfig, MpcWeights
from crowdjax.mpc import plan
from crowdjax.predict import Predictor
from crowdjax.predict.resample import resample_samples
from crowdjax.sim.world import Scene, SimParams, StepOutput, WorldConfig, initial_state, world_step


@dataclasses.dataclass(frozen=True)
class TrialConfig:
    """Static shape of a closed-loop trial."""

    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    mpc: MpcConfig = dataclasses.field(default_factory=MpcConfig)
    steps_per_prediction: int = 4  # control steps per prediction tick (0.4 s / 0.1 s)
    history_length: int = 9  # positions fed to the predictor (8 displacements)

    def __post_init__(self):
        if self.world.num_steps % self.steps_per_prediction:
            raise ValueError(
                f"num_steps={self.world.num_steps} is not a multiple of "
                f"steps_per_prediction={self.steps_per_prediction}"
            )

    @property
    def num_ticks(self) -> int:
        return self.world.num_steps // self.steps_per_prediction

    @property
    def prediction_seconds(self) -> float:
        return self.steps_per_prediction * self.world.dt


class ControlRecord(NamedTuple):
    """Per control step, stacked ``(T, ...)``: the world's record and the MPC's choice."""

    world: StepOutput
    choice: jax.Array  # () int32 chosen candidate
    velocity: jax.Array  # (2,) m/s commanded


class TickRecord(NamedTuple):
    """Per prediction tick, stacked ``(num_ticks, ...)``; agent 0 is the robot."""

    positions: jax.Array  # (1 + N, 2) metres at the tick
    samples: jax.Array  # (K, pred_len, 1 + N, 2) metres, predicted on the 0.4 s grid
    step: jax.Array  # () int32 control step of the tick


class TrialRecord(NamedTuple):
    control: ControlRecord
    ticks: TickRecord
    success: jax.Array  # () bool
    collided: jax.Array  # () bool
    timeout: jax.Array  # () bool


def agent_positions(state) -> jax.Array:
    """``[robot, humans...]`` positions ``(1 + N, 2)``."""
    return jnp.concatenate([state.robot_position[None], state.human_position])


def run_trial(
    key: jax.Array,
    scene: Scene,
    sim_params: SimParams,
    weights: MpcWeights,
    cost_params: CostParams,
    predictor_params: Any,
    *,
    predictor: Predictor,
    config: TrialConfig,
) -> TrialRecord:
    """Run one trial for ``config.world.num_steps`` control steps (frozen once done).

    ``key`` drives the predictor: tick ``τ`` uses ``fold_in(key, τ)``.
    """
    mpc_config: MpcConfig = config.mpc
    dt = config.world.dt
    valid = jnp.concatenate([jnp.ones((1,), bool), scene.human_valid])
    world = initial_state(scene)
    history = jnp.broadcast_to(agent_positions(world), (config.history_length, *valid.shape, 2))
    horizon_seconds = dt * jnp.arange(1, mpc_config.horizon + 1, dtype=jnp.float32)

    def control_step(carry, offset, samples, origin):
        state = carry
        futures = resample_samples(
            origin, samples, config.prediction_seconds, offset * dt + horizon_seconds
        )  # (K, H, 1 + N, 2)
        decision = plan(
            state.robot_position,
            scene.robot_goal,
            futures[:, :, 1:],
            state.human_position,
            futures[:, :, 0],
            scene.human_valid,
            weights,
            mpc_config,
            cost_params,
        )
        command = jnp.where(state.done, 0.0, decision.velocity)
        state, output = world_step(scene, state, command, sim_params, config.world)
        return state, ControlRecord(output, decision.choice.astype(jnp.int32), command)

    def tick(tick_index, state, history):
        now = agent_positions(state)
        history = jnp.concatenate([history[1:], now[None]])
        samples = predictor.predict(
            predictor_params, jax.random.fold_in(key, tick_index), history, valid
        )
        state, control = jax.lax.scan(
            lambda s, c: control_step(s, c, samples, now),
            state,
            jnp.arange(config.steps_per_prediction),
        )
        return (
            state,
            history,
            TickRecord(now, samples, tick_index * config.steps_per_prediction),
            control,
        )

    # Buffers for the whole trial, filled tick by tick; steps after the end stay "inactive".
    tick_shape, control_shape = jax.eval_shape(lambda: tick(jnp.asarray(0), world, history)[2:])
    ticks = jax.tree.map(lambda x: jnp.zeros((config.num_ticks, *x.shape), x.dtype), tick_shape)
    ticks = ticks._replace(
        step=jnp.arange(config.num_ticks, dtype=jnp.int32) * config.steps_per_prediction
    )
    control = jax.tree.map(
        lambda x: jnp.zeros((config.world.num_steps, *x.shape[1:]), x.dtype), control_shape
    )
    control = control._replace(
        world=control.world._replace(
            finite=jnp.ones_like(control.world.finite),
            min_distance=jnp.full_like(control.world.min_distance, jnp.inf),
        )
    )

    def still_running(carry):
        tick_index, state = carry[0], carry[1]
        return (tick_index < config.num_ticks) & ~state.done

    def body(carry):
        tick_index, state, history, ticks, control = carry
        state, history, tick_record, control_record = tick(tick_index, state, history)
        ticks = jax.tree.map(lambda buffer, x: buffer.at[tick_index].set(x), ticks, tick_record)
        begin = tick_index * config.steps_per_prediction
        control = jax.tree.map(
            lambda buffer, x: jax.lax.dynamic_update_slice_in_dim(buffer, x, begin, axis=0),
            control,
            control_record,
        )
        return tick_index + 1, state, history, ticks, control

    with jax.named_scope("run_trial"):
        # Stops at the first tick that starts with the trial over (all trials of a vmapped
        # batch over): the rest of the time limit costs nothing.
        last_tick, final, _, ticks, control = jax.lax.while_loop(
            still_running, body, (jnp.asarray(0), world, history, ticks, control)
        )
    # The positions at the end, for the truth of the last predictions.
    ticks = ticks._replace(
        positions=ticks.positions.at[jnp.minimum(last_tick, config.num_ticks - 1)].set(
            jnp.where(
                last_tick < config.num_ticks,
                agent_positions(final),
                ticks.positions[config.num_ticks - 1],
            )
        )
    )
    return TrialRecord(control, ticks, final.success, final.collided, final.timeout)
