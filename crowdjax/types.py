"""The state types of crowdjax, in one place: what a trial is made of at run time.

All are pytrees (``flax.struct`` dataclasses or ``NamedTuple``), batched with leading axes by
``vmap``. The configs that fix their shapes live with their modules (``WorldConfig``,
``TrialConfig``, ...; :mod:`crowdjax.config` for the MPC's).

* the crowd: :class:`BehaviourParams` (what each human does), :class:`BehaviourState`;
* the world: :class:`Scene` (a trial's initial conditions), :class:`WorldState`,
  :class:`StepOutput` (one control step's record);
* the controller: :class:`ControllerInput` (what it sees), :class:`ControllerParams` (its one
  parameter pytree), :class:`Decision`;
* the closed loop: :class:`LoopState` (its carry), :class:`ControlRecord`, :class:`TickRecord`,
  :class:`TrialRecord` (what a trial leaves for the metrics).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
from flax import struct


@struct.dataclass
class BehaviourParams:
    """What each human does; fixed for a trial."""

    kind: jax.Array  # (N,) int32 behaviour id
    start: jax.Array  # (N, 2) metres: where the human starts (distracted walkers return here)
    goal: jax.Array  # (N, 2) metres: goal of goal seekers and straight walkers
    turn_point: jax.Array  # (N, 2) metres: where a distracted walker turns back
    preferred_speed: jax.Array  # (N,) m/s
    trajectory: jax.Array  # (N, F, 2) metres: replayed positions and past, one per frame
    # (N, F) bool: the human is in the scene at each frame; None: always from step 0
    # (:mod:`crowdjax.sim.behaviours`)
    present: jax.Array | None = None


@struct.dataclass
class BehaviourState:
    """What changes during a trial."""

    phase: jax.Array  # (N,) int32: distracted walkers 0 outbound, 1 returning; 0 otherwise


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
    # The static map (walls, pillars): a ``crowdjax.sim.obstacles.Obstacles`` of V padded
    # vertex slots, or None (an open floor, the world as without the field)
    obstacles: Any = None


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
    wall_collided: jax.Array | None = None  # () bool: the robot touched a wall (None: no map)

    @property
    def done(self) -> jax.Array:
        return self.success | self.timeout | self.stopped


class StepOutput(NamedTuple):
    """Per-step record of ``world_step``; the closed loop stacks it time-first ``(T, ...)``."""

    robot_position: jax.Array  # (2,) metres after the step
    robot_velocity: jax.Array  # (2,) m/s applied during the step
    human_positions: jax.Array  # (N, 2) metres after the step
    min_distance: jax.Array  # () metres robot-to-nearest valid human centre (inf if none)
    active: jax.Array  # () bool: the trial was running during this step
    done: jax.Array  # () bool: the trial is over after this step
    finite: jax.Array  # () bool: the whole state is finite (failure flag, never a silent NaN)
    orca_infeasible: jax.Array  # (N,) bool: ORCA used its 3-D fallback for this human
    human_present: jax.Array  # (N,) bool: valid humans in the scene after the step
    # With a map (``Scene.obstacles``), else None: metres from the robot's centre to the
    # nearest wall after the step; whether the robot has touched a wall (closer than its radius)
    wall_clearance: jax.Array | None = None  # ()
    wall_collided: jax.Array | None = None  # () bool


class ControllerInput(NamedTuple):
    """What a controller sees at one control step (one trial; metres, m/s)."""

    robot_position: jax.Array  # (2,)
    robot_velocity: jax.Array  # (2,) the last applied command
    goal: jax.Array  # (2,)
    human_position: jax.Array  # (N, 2)
    human_velocity: jax.Array  # (N, 2)
    human_valid: jax.Array  # (N,) bool
    human_samples: jax.Array  # (M, H, N, 2) predicted humans at the rollout times
    ego_samples: jax.Array  # (M, H, 2) predicted robot (ego-prediction) at the rollout times
    robot_radius: jax.Array  # ()
    human_radius: jax.Array  # () or (N,)
    # The scene's static map (``Scene.obstacles``: a ``crowdjax.sim.obstacles.Obstacles``), or
    # None on an open floor; a controller may score its rollouts against it
    obstacles: Any = None


class ControllerParams(NamedTuple):
    """The one parameter pytree a controller plans with, built by the closed loop
    (:func:`crowdjax.rollout.run_trials`) from the two it is given: ``weights`` varies per
    trial (a sweep's setting: ``MpcWeights``, ``ReleasedWeights``, ... of the controller's
    ``weights_type``), ``cost`` is the profile's fixed scales, shared by the batch (``CostParams``;
    read by the sampling MPC only)."""

    weights: Any  # the controller's swept weights (its ``weights_type``), () leaves
    cost: Any  # the profile's ``CostParams``, () leaves


class Decision(NamedTuple):
    velocity: jax.Array  # (2,) m/s to apply for one control step
    choice: jax.Array  # () int32 index of the chosen candidate
    total: jax.Array  # (K,) total cost of every candidate


class ControlRecord(NamedTuple):
    """Per control step, stacked ``(T, ...)``: the world's record and the controller's choice."""

    world: StepOutput
    choice: jax.Array  # () int32 chosen candidate
    velocity: jax.Array  # (2,) m/s commanded


class TickRecord(NamedTuple):
    """Per recorded prediction, stacked ``(num_records, ...)``; agent 0 is the robot."""

    positions: jax.Array  # (1 + N, 2) metres at prediction time
    samples: jax.Array  # (K, pred_len, 1 + N, 2) metres, predicted on the history grid
    step: jax.Array  # () int32 control step of the prediction
    observed: jax.Array  # (1 + N,) int32 per agent: its observed history positions ending now


class TrialRecord(NamedTuple):
    control: ControlRecord
    ticks: TickRecord
    success: jax.Array  # () bool
    collided: jax.Array  # () bool
    timeout: jax.Array  # () bool


class LoopState(NamedTuple):
    """The carry of the control loop."""

    world: WorldState
    buffer: jax.Array  # (buffer_length, 1 + N, 2) positions of the last control steps
    observed: jax.Array  # (buffer_length, 1 + N) bool: the agent was seen at the buffer step
    # The controller's state pytree, carried from one control step to the next
    # (``Controller.init_state``, then ``Controller.plan``); () for a stateless controller
    controller: Any = ()
