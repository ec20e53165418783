"""Crowd simulator: ORCA (RVO2's algorithm), scripted human behaviours, the paper's conditions
and one world step (the closed loop over it is :mod:`crowdjax.rollout`).

``orca`` (one RVO2 ``doStep``), ``obstacles`` (static walls and pillars as RVO2 processes them:
``obstacles_from_polygons``), ``behaviours`` (per-human behaviour ids and parameters),
``world`` (state, ``world_step``), ``scenarios`` (``make_scene`` for the cooperative /
aggressive / distracted conditions, ``trial_keys``).
"""

from crowdjax.sim.obstacles import Obstacles, obstacles_from_polygons, stack_obstacles
from crowdjax.sim.orca import OrcaInfo, orca_step, orca_velocities
from crowdjax.sim.scenarios import CONDITIONS, make_scene, trial_keys
from crowdjax.sim.world import world_step
from crowdjax.types import Scene, StepOutput, WorldState

__all__ = [
    "CONDITIONS",
    "Obstacles",
    "OrcaInfo",
    "Scene",
    "StepOutput",
    "WorldState",
    "make_scene",
    "obstacles_from_polygons",
    "orca_step",
    "orca_velocities",
    "stack_obstacles",
    "trial_keys",
    "world_step",
]
