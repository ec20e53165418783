"""Configs of the closed loop, in one module: frozen dataclasses fix array shapes and are read at
trace time (``WorldConfig``, ``MpcConfig``, ``ReleasedMpcConfig``, ``StraightToGoalConfig``;
``crowdjax.rollout.TrialConfig`` composes them with a controller and a predictor); ``flax.struct``
pytrees hold what is swept (``SimParams``, ``OrcaParams``, ``ScenarioParams``, ``MpcWeights``,
``CostParams``, their bundle ``StudyParams``) and are passed as arguments, so a sweep is a
``vmap`` and a new value never recompiles.

The numbers several of them share are defined once, here (the ``crowdjax`` profile's defaults;
a profile replaces them field by field): the control step ``DT``, the robot's and the humans'
radii, the robot's speed and the humans' preferred speed, the success radius, the workspace.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import struct

DT = 0.1  # s: the control step (the world's, the sampling MPC's rollout step)
ROBOT_RADIUS = 0.3  # m
HUMAN_RADIUS = 0.3  # m: a human's body (contact, Safety; ORCA's radius)
ROBOT_SPEED = 0.8  # m/s: the robot's preferred speed and its speed limit
HUMAN_SPEED = 0.8  # m/s: the humans' mean preferred speed (their v_pref)
GOAL_TOLERANCE = 0.3  # m: the robot has reached its goal within it
WORKSPACE = (3.6, 4.5)  # m: width and height of the simulated conditions' workspace


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Static shape of the sampling MPC (the paper's Sec. V; the `crowdjax` profile).

    num_headings candidate headings ``goal_heading + k * heading_step``; each rollout moves at
    ``speed`` m/s for ``horizon`` steps of ``dt`` s.
    """

    num_headings: int = 10
    heading_step: float = jnp.pi / 5  # radians
    horizon: int = 10  # steps
    dt: float = DT  # s
    speed: float = ROBOT_SPEED  # m/s
    subgoal_distance: float = 10.0  # m


@struct.dataclass
class MpcWeights:
    """Weights of the MPC cost ``J = a_g J_g + mean_m[a_d J_d + a_p J_p + a_c J_c]``.

    Scalars, or arrays with a leading sweep axis once vmapped.
    """

    goal: jnp.ndarray | float = 1.0  # a_g, multiplies J_g (dimensionless)
    danger: jnp.ndarray | float = 1.0  # a_d, multiplies J_d (dimensionless)
    personal_space: jnp.ndarray | float = 0.05  # a_p, multiplies J_p (Gaussian-steps)
    consistency: jnp.ndarray | float = 0.1  # a_c, multiplies J_c (m^2)


@struct.dataclass
class CostParams:
    """Scales of the cost terms (metres). The danger term's contact distance is not one of
    them: it is the robot's radius plus each human's, as the controller is handed them."""

    danger_scale: jnp.ndarray | float = 0.1  # sigma_d of J_d
    sigma_front: jnp.ndarray | float = 1.0  # personal space ahead of a human
    sigma_side: jnp.ndarray | float = 0.66
    sigma_rear: jnp.ndarray | float = 0.33
    # The wall term ``a_w J_w`` (:func:`crowdjax.mpc.costs.wall_cost`), added only where the
    # scene has a static map (no map, no term: open-floor results never depend on these).
    wall: jnp.ndarray | float = 2.0  # a_w, multiplies J_w (dimensionless)
    wall_scale: jnp.ndarray | float = 0.05  # sigma_w of J_w (metres)


@struct.dataclass
class OrcaParams:
    """ORCA parameters of the agents: each a scalar or a per-agent ``(N,)`` array, except
    ``max_neighbors``, one static int for all agents (it fixes the number of lines)."""

    neighbor_dist: jax.Array | float = 10.0  # () or (N,) metres: neighbour search radius
    time_horizon: jax.Array | float = 5.0  # () or (N,) seconds: truncation of the obstacles
    # () or (N,) seconds: truncation of the static obstacles' velocity obstacles (RVO2's name)
    time_horizon_obst: jax.Array | float = 5.0
    radius: jax.Array | float = HUMAN_RADIUS  # () or (N,) metres
    max_speed: jax.Array | float = 1.2  # () or (N,) m/s
    max_neighbors: int = struct.field(pytree_node=False, default=10)  # static: lines per agent


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Static shape of a simulated trial."""

    max_humans: int = 3  # N: humans per scene, padded
    num_steps: int = 300  # scan length = timeout (30 s at dt)
    dt: float = DT  # s, control step
    replay_length: int = 1  # F: frames of a replayed trajectory (``BehaviourParams.trajectory``)
    replay_stride: int = 1  # control steps per replayed frame
    past_frames: int = 0  # frames of the trajectory before step 0 (a recorded past)
    freeze_when_done: bool = True  # a finished trial stops (False: the world runs on, for plots)
    end_on_collision: bool = False  # a collision ends the trial (a failure) instead of going on
    # The robot's velocity as the ORCA humans see it: "command" (this step's command: humans
    # react to what the robot does now) or "current" (the last applied one: everyone acts on the
    # pre-step state, as in CrowdNav).
    robot_seen_velocity: str = "command"
    # Some scene may hold ORCA goal seekers. False (a batch of non-reactive people only, e.g.
    # replays): ORCA is not run; its result would decide nobody's velocity.
    reactive_humans: bool = True
    # Ids of the registered conditions whose scenes the batch generates
    # (:func:`crowdjax.sim.scenarios.make_scene`; the built-in conditions always are).
    generated: tuple[int, ...] = ()
    # The robot is out of the world: invisible to the ORCA humans, never in contact, its command
    # ignored (the robot-free counterfactual of the metrics, :func:`humans_without_robot`).
    robot_absent: bool = False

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
    robot_radius: jax.Array | float = ROBOT_RADIUS  # () metres
    human_radius: jax.Array | float = HUMAN_RADIUS  # () or (N,) metres: body (contact, Safety)
    # Added to every body radius inside ORCA (``orca.radius`` is replaced by the body radii):
    # CrowdNav's humans keep 0.01 + a 0.15 m safety space.
    orca_margin: jax.Array | float = 0.0  # () metres
    # A goal seeker's preferred speed near its goal is ``distance / arrival_time``.
    arrival_time: jax.Array | float = DT  # () s: one control step lands on the goal
    # The goal seekers' preferred speed fed to ORCA (``behaviours.desired_velocities``); None:
    # each human's own. CrowdNav's ORCA humans: 1 (a unit vector; ORCA caps them at v_pref).
    seeker_speed: jax.Array | float | None = None  # () m/s
    robot_max_speed: jax.Array | float = ROBOT_SPEED  # () m/s: commands are clipped to it
    goal_tolerance: jax.Array | float = GOAL_TOLERANCE  # () metres: success radius
    crowd: Any = None  # the crowd model's parameters (model walkers; ``TrialConfig.crowd``)


@struct.dataclass
class ScenarioParams:
    """The distribution of scenes (swept like any parameter; module docstring)."""

    width: jax.Array | float = WORKSPACE[0]  # () metres, workspace x extent
    height: jax.Array | float = WORKSPACE[1]  # () metres, workspace y extent
    start_jitter: jax.Array | float = 0.1  # () metres, half-width of the uniform start noise
    goal_jitter: jax.Array | float = 0.1  # () metres, half-width of the uniform goal noise
    speed: jax.Array | float = HUMAN_SPEED  # () m/s, mean preferred speed of the humans
    speed_jitter: jax.Array | float = 0.1  # () m/s, half-width of the uniform speed noise
    distracted_low: jax.Array | float = 1.75  # () metres, lowest start height of the distracted
    distracted_high: jax.Array | float = 2.75  # () metres, highest
    turn_low: jax.Array | float = 0.35  # () fraction of the width where it may turn, lowest
    turn_high: jax.Array | float = 0.75  # () highest
    # Replay conditions (:func:`replay`): the recorded windows and the robot's route.
    replay: Any = None  # a crowdjax.sim.scenarios.ReplayData, or None
    route_length: jax.Array | float = 6.0  # () metres from the robot's start to its goal
    route_jitter: jax.Array | float = 1.0  # () metres, half-width of the route centre's noise
    route_spread_degrees: jax.Array | float = 90.0  # () the route is against the flow +- this
    start_clearance: jax.Array | float = 1.0  # () metres from the start to anyone present then
    # Given episodes (a scene file, :class:`EpisodeData`): the scenes of its condition.
    episodes: Any = None  # a crowdjax.sim.scenarios.EpisodeData, or None


@struct.dataclass
class StudyParams:
    """Everything of a study that is not a shape (a pytree, passed as an argument)."""

    scenario: ScenarioParams = struct.field(default_factory=ScenarioParams)
    sim: SimParams = struct.field(default_factory=SimParams)
    cost: CostParams = struct.field(default_factory=CostParams)


@dataclasses.dataclass(frozen=True)
class ReleasedMpcConfig:
    """Static shape and switches of the released MPC.

    ``num_headings`` candidates (10 for CV/CVN, 20 for S-GAN) at ``speed`` m/s, rollouts of
    ``steps = ceil(horizon / dt)`` steps of ``dt`` s (6 of 0.2 s by default). ``discrete_cost``
    picks the winding or the entropy form; ``use_deviation`` adds the S-GAN deviation cost.
    ``obstacle_form``: ``"released"`` subtracts the radius sum from both offset components (as
    released), ``"corrected"`` from the distance along the offset (:func:`obstacle_cost`).
    ``headings_around``: the candidates fan around the robot's current heading (``"current"``,
    released) or around the goal heading (``"goal"``). ``heading_at_rest``: the current
    heading of a robot at rest (slower than ``ZERO_SPEED``): ``"zero"``, as released (a state at
    rest has ``arctan2(0, 0) = 0`` as its heading, CrowdNav_DSRNN ``crowd_sim/envs/utils/
    state.py``, and vecMPC's first ``sim_heading`` is that heading), so the first fan is centred
    on heading 0 and every later heading stays on that lattice; or ``"goal"``, the goal heading.
    """

    num_headings: int = 10
    dt: float = 0.2  # s, rollout step
    horizon: float = 1.2  # s, prediction horizon
    speed: float = ROBOT_SPEED  # m/s, vpref
    subgoal_factor: float = 10.0  # subgoals ``speed * horizon * subgoal_factor`` m away
    discrete_cost: Literal["winding", "entropy"] = "winding"
    use_deviation: bool = False
    obstacle_form: Literal["released", "corrected"] = "released"
    headings_around: Literal["current", "goal"] = "current"
    heading_at_rest: Literal["zero", "goal"] = "goal"
    # Not in the release, which knows no walls: ``wall_weight > 0`` adds ``wall_weight J_w`` to
    # every candidate's cost where the scene has a static map (:func:`crowdjax.mpc.costs.
    # wall_cost` of its positions, ``wall_scale`` m); 0 (the default): the released cost.
    wall_weight: float = 0.0
    wall_scale: float = 0.1  # m

    def __post_init__(self):
        if self.discrete_cost not in ("winding", "entropy"):
            raise ValueError(
                f"discrete_cost must be winding or entropy, not {self.discrete_cost!r}"
            )
        if self.obstacle_form not in ("released", "corrected"):
            raise ValueError(
                f"obstacle_form must be released or corrected, not {self.obstacle_form!r}"
            )
        if self.headings_around not in ("current", "goal"):
            raise ValueError(
                f"headings_around must be current or goal, not {self.headings_around!r}"
            )
        if self.heading_at_rest not in ("zero", "goal"):
            raise ValueError(f"heading_at_rest must be zero or goal, not {self.heading_at_rest!r}")

    @property
    def steps(self) -> int:
        """Rollout steps ``T = ceil(horizon / dt)`` (the released rule)."""
        return int(math.ceil(self.horizon / self.dt))

    @property
    def span(self) -> float:
        """Angle the headings cover: ``2π - 2π / n`` (360 degrees minus one step), radians."""
        return 2.0 * math.pi - 2.0 * math.pi / self.num_headings


@dataclasses.dataclass(frozen=True)
class StraightToGoalConfig:
    """Static shape of the straight-to-goal robot: the ``horizon`` steps of ``dt`` s at which it
    is handed predictions (it ignores them; the online errors at the MPC horizon are scored over
    the same span as the sampling MPC's) and at which its one figure rollout is drawn."""

    horizon: int = 10  # steps
    dt: float = DT  # s
