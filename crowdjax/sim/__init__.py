"""Crowd simulator: ORCA (RVO2's algorithm), scripted human behaviours, the paper's conditions,
and a scanned world rollout under a robot policy."""

from crowdjax.sim.orca import OrcaInfo, OrcaParams, orca_step, orca_velocities

__all__ = ["OrcaInfo", "OrcaParams", "orca_step", "orca_velocities"]
