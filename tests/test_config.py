"""crowdjax.config: every config of the closed loop in one module that imports nothing above it,
and the numbers they share defined once."""

import ast
import importlib
from pathlib import Path

import pytest

from crowdjax import config

MOVED = {  # where each config lived before it moved to crowdjax.config
    "crowdjax.sim.world": ("WorldConfig", "SimParams"),
    "crowdjax.sim.orca": ("OrcaParams",),
    "crowdjax.sim.scenarios": ("ScenarioParams",),
    "crowdjax.evaluate": ("StudyParams",),
    "crowdjax.mpc.released": ("ReleasedMpcConfig",),
    "crowdjax.mpc.controller": ("StraightToGoalConfig",),
}


def test_config_imports_nothing_of_crowdjax_but_types():
    tree = ast.parse(Path(config.__file__).read_text())
    imported = {
        node.module if isinstance(node, ast.ImportFrom) else alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in node.names
    }
    assert {name for name in imported if name.startswith("crowdjax")} <= {"crowdjax.types"}


@pytest.mark.parametrize("module", sorted(MOVED))
def test_each_config_has_one_home(module):
    """The configs are crowdjax.config's; their old modules use them, they do not define them."""
    for name in MOVED[module]:
        cls = getattr(config, name)
        assert cls.__module__ == "crowdjax.config"
        assert getattr(importlib.import_module(module), name, cls) is cls  # no copy of its own


def test_shared_numbers_are_defined_once():
    """The control step, radii and speeds every config reads are config's constants."""
    sim, world, mpc = config.SimParams(), config.WorldConfig(), config.MpcConfig()
    assert world.dt == mpc.dt == sim.arrival_time == config.StraightToGoalConfig().dt == config.DT
    assert sim.robot_radius == config.ROBOT_RADIUS
    assert sim.human_radius == sim.orca.radius == config.HUMAN_RADIUS
    assert sim.robot_max_speed == mpc.speed == config.ReleasedMpcConfig().speed
    assert mpc.speed == config.ROBOT_SPEED and config.ScenarioParams().speed == config.HUMAN_SPEED
    assert sim.goal_tolerance == config.GOAL_TOLERANCE
    scenario = config.ScenarioParams()
    assert (scenario.width, scenario.height) == config.WORKSPACE
    from crowdjax.mpc.controller import StraightToGoalWeights

    weights = StraightToGoalWeights()
    assert weights.speed == config.ROBOT_SPEED and weights.arrival_time == config.DT
