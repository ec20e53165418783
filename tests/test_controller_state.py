"""A controller's key and state (crowdjax.mpc.controller, crowdjax.rollout): the closed loop
carries each trial's controller state from one control step to the next, and hands it a fresh
key each step derived from the trial's, so a sampling controller (tests/plugin_mppi.py's MPPI)
is a plug-in like any other."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from test_open_benchmark import SCENES

from crowdjax import cli
from crowdjax.mpc.controller import get_controller
from crowdjax.plugins import load_plugin
from crowdjax.predict import get_predictor
from crowdjax.profiles import get_profile
from crowdjax.rollout import run_trials
from crowdjax.sim.scenarios import make_scene
from crowdjax.types import ControllerInput, ControllerParams

PLUGIN = str(Path(__file__).resolve().parent / "plugin_mppi.py")


def _inputs(human_samples) -> ControllerInput:
    """The robot at the origin heading for (4, 0); ``human_samples (M, 10, 1, 2)``."""
    return ControllerInput(
        robot_position=jnp.zeros(2),
        robot_velocity=jnp.zeros(2),
        goal=jnp.array([4.0, 0.0]),
        human_position=human_samples[0, 0],
        human_velocity=jnp.zeros((1, 2)),
        human_valid=jnp.array([True]),
        human_samples=human_samples,
        ego_samples=jnp.zeros((human_samples.shape[0], 10, 2)),
        robot_radius=jnp.asarray(0.3),
        human_radius=jnp.asarray(0.3),
    )


def test_mppi_samples_with_its_key_and_warm_starts_from_its_state():
    load_plugin(PLUGIN)
    controller = get_controller("mppi")
    params = ControllerParams(controller.weights_type(), None)
    far = jnp.full((1, 10, 1, 2), 50.0)
    scene = SimpleNamespace(robot_position=jnp.zeros(2), robot_goal=jnp.array([4.0, 0.0]))
    state = controller.init_state(params, scene)
    np.testing.assert_allclose(state.plan, np.tile([0.8, 0.0], (10, 1)), atol=1e-6)
    plan = jax.jit(controller.plan)
    decision, after = plan(params, _inputs(far), jax.random.key(0), state)
    same, _ = plan(params, _inputs(far), jax.random.key(0), state)
    other, _ = plan(params, _inputs(far), jax.random.key(1), state)
    np.testing.assert_array_equal(decision.total, same.total)  # the key is its only randomness
    assert not np.allclose(decision.total, other.total)  # and it is used
    assert int(after.steps) == 1 and after.plan.shape == (10, 2)
    assert np.linalg.norm(decision.velocity) <= 0.8 + 1e-6 and decision.velocity[0] > 0.5
    # the warm start: the next plan starts from this one, so a plan pointing away turns slowly
    away = state.replace(plan=-state.plan)
    turned, _ = plan(params, _inputs(far), jax.random.key(0), away)
    assert turned.velocity[0] < 0.0
    # a person predicted standing on the straight path pushes the plan aside
    blocker = jnp.broadcast_to(jnp.array([1.0, 0.0]), (1, 10, 1, 2))
    dodged, _ = plan(params, _inputs(blocker), jax.random.key(0), state)
    assert dodged.total.min() > decision.total.min()


@pytest.mark.slow  # a closed loop of a controller no default test compiles
def test_the_loop_carries_the_controller_state_from_step_to_step():
    """The step counter's state counts its control steps, across the steps of a tick and
    across ticks: its recorded choice is 0, 1, 2, ... over every step a trial runs."""
    load_plugin(PLUGIN)
    profile = get_profile("crowdjax")
    controller = get_controller("step-counter")
    config = dataclasses.replace(profile.trial_config("cv", smoke=True), controller=controller)
    predictor = get_predictor("cv", **dict(profile.wiring("cv").options))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(3), i))(jnp.arange(2))
    scenes = jax.vmap(make_scene, in_axes=(0, 0, None, None))(
        keys, jnp.array([0, 2], jnp.int32), profile.scenario, config.world
    )
    weights = jax.tree.map(lambda w: jnp.full((2,), w), controller.weights_type())
    run = jax.jit(run_trials, static_argnames=("predictor", "config"))
    record = jax.device_get(
        run(
            keys, scenes, profile.sim, weights, profile.cost, {}, predictor=predictor, config=config
        )
    )
    for trial in range(2):
        steps = int(record.control.world.active[trial].sum())
        assert steps > 2 * config.steps_per_prediction  # the count crosses ticks
        np.testing.assert_array_equal(record.control.choice[trial, :steps], np.arange(steps))
    first = controller.init_state(ControllerParams(controller.weights_type(), profile.cost), None)
    assert int(first) == 0


def _run(tmp_path, scenes, controller: str, seed: int, name: str) -> pd.DataFrame:
    out = tmp_path / name
    arguments = ["run", "--plugin", PLUGIN, "--smoke", "--scenes", str(scenes), "--out", str(out)]
    arguments += ["--predictors", "cv", "--controller", controller, "--seed", str(seed)]
    assert cli.main(arguments) == 0
    return pd.read_csv(out / "trials.csv")


@pytest.mark.slow  # five end-to-end runs of two plugin controllers from the command line
def test_mppi_from_the_command_line_is_reproducible_and_uses_its_key(tmp_path):
    """On given episodes (the same scenes for every seed) with the deterministic CV predictor,
    the seed reaches a trial only through the controller's key: the same seed gives the same
    MPPI trials, another seed other ones, and a controller that ignores its key the same."""
    scenes = tmp_path / "given.csv"
    scenes.write_text(SCENES)
    first = _run(tmp_path, scenes, "mppi", 0, "mppi-0")
    again = _run(tmp_path, scenes, "mppi", 0, "mppi-0-again")
    other = _run(tmp_path, scenes, "mppi", 1, "mppi-1")
    pd.testing.assert_frame_equal(first, again)
    assert first.finite.all() and first.success.any()  # it drives to a goal
    assert not np.allclose(first.path_length, other.path_length, rtol=0, atol=1e-6)
    counted = _run(tmp_path, scenes, "step-counter", 0, "counter-0")
    pd.testing.assert_frame_equal(counted, _run(tmp_path, scenes, "step-counter", 1, "counter-1"))
