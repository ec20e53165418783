"""Crowd simulator: ORCA (RVO2's algorithm), scripted human behaviours, the paper's conditions,
and a scanned world rollout under a robot policy.

``orca`` (one RVO2 ``doStep``), ``behaviours`` (per-human behaviour ids and parameters),
``world`` (state, ``world_step``, ``rollout``, ``RobotPolicy``), ``scenarios`` (``make_scene``
for the cooperative / aggressive / distracted conditions, ``simulate`` over trials x
conditions).
"""

from crowdjax.sim.orca import OrcaInfo, OrcaParams, orca_step, orca_velocities
from crowdjax.sim.scenarios import (
    CONDITIONS,
    ScenarioParams,
    make_scene,
    simulate,
    trial_keys,
)
from crowdjax.sim.world import (
    Observation,
    RobotPolicy,
    Scene,
    SimParams,
    StepOutput,
    StraightToGoalParams,
    WorldConfig,
    WorldState,
    rollout,
    straight_to_goal,
    world_step,
)

__all__ = [
    "CONDITIONS",
    "Observation",
    "OrcaInfo",
    "OrcaParams",
    "RobotPolicy",
    "ScenarioParams",
    "Scene",
    "SimParams",
    "StepOutput",
    "StraightToGoalParams",
    "WorldConfig",
    "WorldState",
    "make_scene",
    "orca_step",
    "orca_velocities",
    "rollout",
    "simulate",
    "straight_to_goal",
    "trial_keys",
    "world_step",
]
