"""The open benchmark: registries, plugins, profiles' default wiring, scene files, CrowdNav's
conditions and trajectories (crowdjax.registry, crowdjax.plugins, crowdjax.episodes,
crowdjax.sim.scenarios, crowdjax.trajectories)."""

from __future__ import annotations

import textwrap

import jax
import numpy as np
import pandas as pd
import pytest

from crowdjax import cli
from crowdjax.config import ScenarioParams, WorldConfig
from crowdjax.data import DataError
from crowdjax.episodes import read_episodes
from crowdjax.metrics import Trajectory
from crowdjax.plugins import PluginError, load_plugin
from crowdjax.profiles import factory_options, get_profile
from crowdjax.registry import Registry, RegistryError
from crowdjax.sim import behaviours, scenarios
from crowdjax.trajectories import TrajectoryFolder, write_trajectories

PLUGIN = '''
"""A user's plugin: one name of every kind."""
import dataclasses
import functools

from crowdjax.mpc.controller import register_controller, straight_to_goal
from crowdjax.predict import get_predictor, register
from crowdjax.profiles import get_profile, register_profile
from crowdjax.sim.scenarios import agents_scene, register_condition
import jax.numpy as jnp


@register("still-{tag}")
@functools.lru_cache(maxsize=None)
def still(pred_len: int = 12, num_samples: int = 1):
    """Everyone stays where they are."""
    cv = get_predictor("cv", pred_len=pred_len, num_samples=num_samples)

    def predict(params, key, history, valid):
        return jnp.broadcast_to(history[-1], (num_samples, pred_len, *history.shape[1:]))

    return cv._replace(name="still-{tag}", predict=predict)


@register_controller("walker-{tag}")
def walker(**options):
    return straight_to_goal()


@register_condition("lone-{tag}", max_humans=1)
def lone(key, params, config):
    """One ORCA human crossing."""
    return agents_scene(0, jnp.zeros(2), jnp.array([3.0, 3.0]), jnp.array([[3.0, 0.0]]),
                        jnp.array([[0.0, 3.0]]), jnp.array([0.8]), config)


@register_profile("mine-{tag}")
def mine():
    return dataclasses.replace(get_profile("crowdjax"), name="mine-{tag}")
'''


def _plugin(tmp_path, tag: str):
    path = tmp_path / f"plugin_{tag}.py"
    path.write_text(PLUGIN.replace("{tag}", tag))
    return path


def test_a_name_registered_twice_names_both_modules():
    registry = Registry("widget")
    registry.add("a", object(), "first.module")
    with pytest.raises(RegistryError, match="widget 'a' is registered twice: by first.module"):
        registry.add("a", object(), "second.module")
    with pytest.raises(ValueError, match="unknown widget 'b'; available: a"):
        registry.get("b")
    assert registry.origin("a") == "first.module" and registry.names() == ["a"]


def test_a_plugin_fills_every_registry_and_plugins_lists_it(tmp_path, capsys):
    path = _plugin(tmp_path, "listed")
    assert cli.main(["plugins", "--plugin", str(path)]) == 0
    listing = capsys.readouterr().out
    for name in ("still-listed", "walker-listed", "mine-listed", "lone-listed"):
        line = next(line for line in listing.splitlines() if line.split()[:1] == [name])
        assert line.split()[1] == "crowdjax_plugin_plugin_listed", line
    assert "cv " in listing and "crowdjax.predict.constant_velocity" in listing
    assert "circle-crossing-5" in listing and "square-crossing-10" in listing
    # The same plugin loaded again (an entry point and --plugin): imported once, no error.
    load_plugin(str(path))


def test_a_plugin_that_fails_is_one_error_naming_it(tmp_path):
    path = tmp_path / "raising.py"
    path.write_text("raise RuntimeError('no GPU here')\n")
    with pytest.raises(PluginError, match=r"plugin .*raising.py: RuntimeError: no GPU here"):
        load_plugin(str(path))


def test_a_registered_predictor_gets_the_profiles_default_wiring(tmp_path):
    load_plugin(str(_plugin(tmp_path, "wired")))
    crowdjax, released = get_profile("crowdjax"), get_profile("released")
    assert not crowdjax.listed("still-wired") and crowdjax.listed("cv")
    wiring = crowdjax.wiring("still-wired")
    assert wiring.controller == crowdjax.wiring("cv").controller
    assert wiring.weights == crowdjax.wiring("cv").weights  # the weights swept for CV
    # The released profile's cadence: 4 prediction steps, CV's controller.
    assert released.wiring("oracle").options == (("pred_len", 4),)
    assert released.wiring("oracle").controller == released.wiring("cv").controller
    # An option the factory does not take is not passed.
    assert factory_options(lambda num_samples=1: None, (("pred_len", 4),)) == ()
    assert factory_options(lambda **options: None, (("pred_len", 4),)) == (("pred_len", 4),)
    with pytest.raises(ValueError, match="unknown predictor 'nobody'"):
        crowdjax.wiring("nobody")


def test_with_controller_drives_every_predictor_with_its_default_weights(tmp_path):
    from crowdjax.mpc.controller import StraightToGoalWeights, get_controller

    controller = get_controller("straight-to-goal")
    profile = get_profile("released").with_controller(controller)
    for name in ("cv", "sgan-20", "oracle"):
        assert profile.wiring(name).controller is controller
        assert profile.wiring(name).weights == StraightToGoalWeights()
    assert profile.wiring("cv").options == get_profile("released").wiring("cv").options


SCENES = textwrap.dedent(
    """\
    episode,agent,start_x,start_y,goal_x,goal_y,preferred_speed,radius,behaviour
    second,0,0,0,3.6,4.5,0.8,,
    second,2,3.6,0,0,4.5,0.9,0.25,straight
    second,1,3.6,4.5,0,0,0.7,0.25,
    first,0,1,1,4,4,0.8,,

    first,3,4,4,1,1,1.1,0.25,orca
    """
)


def test_a_scene_file_is_read_in_file_order_humans_by_number(tmp_path):
    path = tmp_path / "crossing.csv"
    path.write_text(SCENES)
    episodes = read_episodes(path)
    assert episodes.name == "crossing" and episodes.ids == ("second", "first")
    assert episodes.max_humans == 2 and episodes.human_radius == 0.25 and episodes.reactive
    np.testing.assert_array_equal(episodes.human_valid, [[True, True], [True, False]])
    np.testing.assert_array_equal(episodes.human_start[0], [[3.6, 4.5], [3.6, 0.0]])  # 1, 2
    np.testing.assert_array_equal(episodes.human_speed[0], [0.7, 0.9])
    np.testing.assert_array_equal(
        episodes.human_kind[0], [behaviours.GOAL_SEEKER, behaviours.STRAIGHT_WALKER]
    )
    np.testing.assert_array_equal(episodes.robot_start, [[0, 0], [1, 1]])
    np.testing.assert_array_equal(episodes.start_lines[1], [5, 7, 0])  # the blank line counts
    with pytest.raises(
        DataError, match=r"crossing.csv:3: episode 'second': .* the agent of line 2,"
    ):
        episodes.check_overlaps(robot_radius=4.0, human_radius=0.3)


@pytest.mark.parametrize("repeats", [1, 3])
def test_the_trials_of_a_scene_file_are_its_episodes(tmp_path, repeats):
    """make_scene of the file's condition gives trial b episode b // repeats, padded to the
    world's slots, whatever the scene key."""
    from crowdjax.episodes import scene_condition

    path = tmp_path / f"given{repeats}.csv"
    path.write_text(SCENES)
    episodes = read_episodes(path)
    condition = scene_condition(episodes)
    params = ScenarioParams(episodes=episodes.data(condition, repeats))
    config = WorldConfig(max_humans=3)
    make = jax.jit(scenarios.make_scene, static_argnames="config")
    for trial in range(2 * repeats):
        scene = make(jax.random.key(trial + 7), condition, params, config=config, trial=trial)
        e = trial // repeats
        np.testing.assert_allclose(scene.robot_position, episodes.robot_start[e])
        np.testing.assert_allclose(scene.robot_goal, episodes.robot_goal[e])
        np.testing.assert_array_equal(scene.human_valid, [*episodes.human_valid[e], False])
        np.testing.assert_allclose(scene.human_position[:2], episodes.human_start[e], atol=1e-6)
        np.testing.assert_allclose(scene.behaviour.goal[:2], episodes.human_goal[e], atol=1e-6)
        np.testing.assert_array_equal(scene.behaviour.kind[:2], episodes.human_kind[e])
        assert int(scene.condition) == condition
    # Another condition of the same batch is unchanged by the file.
    cooperative = make(jax.random.key(0), 0, params, config=config, trial=0)
    alone = make(jax.random.key(0), 0, ScenarioParams(), config=config)
    for a, b in zip(jax.tree.leaves(cooperative), jax.tree.leaves(alone)):
        np.testing.assert_array_equal(a, b)


def _scenes(name: str, count: int = 64):
    condition = scenarios.get_condition(name)
    config = WorldConfig(max_humans=condition.max_humans, generated=(condition.id,))
    keys = jax.random.split(jax.random.key(3), count)
    make = jax.jit(
        jax.vmap(lambda k: scenarios.make_scene(k, condition.id, ScenarioParams(), config))
    )
    return make(keys)


def test_circle_crossing_is_crowdnavs_geometry():
    scenes = _scenes("circle-crossing-5")
    start, goal = np.asarray(scenes.behaviour.start), np.asarray(scenes.behaviour.goal)
    assert np.asarray(scenes.human_valid).all() and start.shape[1] == 5
    np.testing.assert_allclose(goal, -start, atol=1e-6)  # the opposite point
    radius = np.linalg.norm(start, axis=-1)  # 4 m, moved by at most half the speed per axis
    assert (np.abs(radius - 4.0) <= 0.5 * 0.8 * np.sqrt(2) + 1e-5).all()
    np.testing.assert_array_equal(scenes.robot_position, np.tile([0.0, -4.0], (64, 1)))
    np.testing.assert_array_equal(scenes.robot_goal, np.tile([0.0, 4.0], (64, 1)))
    gaps = np.linalg.norm(start[:, :, None] - start[:, None], axis=-1)
    gaps[:, np.arange(5), np.arange(5)] = np.inf
    assert (gaps >= 0.8 - 1e-6).all()  # 2 radii + the discomfort distance (all placed)
    assert (np.asarray(scenes.behaviour.kind) == behaviours.GOAL_SEEKER).all()


def test_square_crossing_is_crowdnavs_geometry():
    scenes = _scenes("square-crossing-10")
    start, goal = np.asarray(scenes.behaviour.start), np.asarray(scenes.behaviour.goal)
    assert start.shape[1] == 10 and (np.abs(start) <= 5.0).all() and (np.abs(goal) <= 5.0).all()
    assert (np.sign(start[..., 0]) * np.sign(goal[..., 0]) <= 0).all()  # crosses the square
    gaps = np.linalg.norm(start[:, :, None] - start[:, None], axis=-1)
    gaps[:, np.arange(10), np.arange(10)] = np.inf
    assert (gaps >= 0.6 - 1e-6).mean() > 0.99  # CrowdNav redraws; 32 tries almost always fit


def _trajectory(chunk: int, offset: float) -> Trajectory:
    steps, humans = 5, 2
    grid = offset + np.arange(chunk * steps * 2, dtype=np.float32).reshape(1, 1, chunk, steps, 2)
    return Trajectory(
        robot_start=grid[:, :, :, 0],
        human_start=np.repeat(grid[:, :, :, :1], humans, axis=3),
        robot_position=grid,
        human_position=np.repeat(grid[:, :, :, :, None], humans, axis=4),
        command=-grid,
        human_present=np.ones((1, 1, chunk, steps, humans), bool),
        active=np.arange(steps)[None, None, None].repeat(chunk, 2) < 3,
    )


def test_trajectories_are_streamed_chunk_by_chunk_into_one_file(tmp_path):
    folder = TrajectoryFolder(tmp_path / "chunks")
    sink = folder.sink("kf", ["given"])
    first, second = _trajectory(4, 0.0), _trajectory(3, 1000.0)
    sink(4, second)  # chunks may arrive in any order: the file is in trial order
    sink(0, first)
    path = tmp_path / "trajectories.npz"
    write_trajectories(path, folder, ["kf"], ["given"], np.arange(7), 0.1, list("aabbccd"))
    with np.load(path) as stored:
        for field in Trajectory._fields:
            expected = np.concatenate([getattr(first, field)[0, 0], getattr(second, field)[0, 0]])
            np.testing.assert_array_equal(stored[f"kf/given/{field}"], expected)
        assert list(stored["episode"]) == list("aabbccd") and float(stored["dt"]) == 0.1


@pytest.mark.slow  # two predictors' programs, compiled, on a scene file
def test_run_on_a_scene_file_with_trajectories_and_an_oracle(tmp_path):
    path = tmp_path / "given.csv"
    path.write_text(SCENES)
    out = tmp_path / "out"
    arguments = ["run", "--smoke", "--scenes", str(path), "--repeats", "2", "--out", str(out)]
    assert cli.main([*arguments, "--predictors", "cv,oracle", "--save-trajectories"]) == 0
    trials = pd.read_csv(out / "trials.csv")
    assert list(trials.condition.unique()) == ["given"]
    assert list(trials.episode) == ["second"] * 2 + ["first"] * 2 + ["second"] * 2 + ["first"] * 2
    report = (out / "report.md").read_text()
    assert "oracle is not listed by profile 'crowdjax'" in report and "given.csv" in report
    with np.load(out / "trajectories.npz") as stored:
        for predictor in ("cv", "oracle"):
            rows = trials[trials.predictor == predictor].reset_index(drop=True)
            position = stored[f"{predictor}/given/robot_position"]
            active = stored[f"{predictor}/given/active"]
            start = stored[f"{predictor}/given/robot_start"]
            path_steps = np.diff(np.concatenate([start[:, None], position], axis=1), axis=1)
            length = (np.linalg.norm(path_steps, axis=-1) * active).sum(axis=1)
            np.testing.assert_allclose(length, rows.path_length, rtol=1e-4)
            np.testing.assert_allclose(start, [[0, 0], [0, 0], [1, 1], [1, 1]])
            ended = rows.success.to_numpy()
            np.testing.assert_allclose(
                active.sum(axis=1)[ended] * 0.1, rows.time_to_goal[ended], atol=1e-4
            )


@pytest.mark.slow  # one compiled program over a CrowdNav condition and a paper condition
def test_a_crowdnav_condition_runs_beside_the_papers_without_changing_them(tmp_path):
    """Padding the paper's cooperative scenes to the 5 slots of circle-crossing-5 changes none
    of their outcomes (padded humans never take part)."""
    base = ["run", "--smoke", "--trials", "2", "--predictors", "cv"]
    assert (
        cli.main(
            [
                *base,
                "--conditions",
                "circle-crossing-5,cooperative",
                "--out",
                str(tmp_path / "both"),
            ]
        )
        == 0
    )
    assert cli.main([*base, "--conditions", "cooperative", "--out", str(tmp_path / "one")]) == 0
    both = pd.read_csv(tmp_path / "both" / "trials.csv")
    one = pd.read_csv(tmp_path / "one" / "trials.csv")
    crowdnav = both[both.condition == "circle-crossing-5"]
    assert len(crowdnav) == 2 and crowdnav.finite.all()
    paper = both[both.condition == "cooperative"].reset_index(drop=True)
    for column in ("success", "collision", "timeout"):
        assert list(paper[column]) == list(one[column])
    np.testing.assert_allclose(paper.safety, one.safety, rtol=1e-4)
    np.testing.assert_allclose(paper.path_length, one.path_length, rtol=1e-4)


def test_importing_and_parsing_never_start_jax():
    """The command line builds its parser and loads plugins before it sets the CPU device count
    and joins jax.distributed, both of which must come before JAX starts its backends: nothing
    that runs at import (a condition's walls are checked when registered) may start them.
    (crowdjax.env is left out: gymnax starts JAX when it is imported.)"""
    import subprocess
    import sys

    check = (
        "import crowdjax.cli, crowdjax.episodes, crowdjax.plugins, crowdjax.study\n"
        "crowdjax.cli.build_parser()\n"
        "from jax._src import xla_bridge\n"
        "print(bool(xla_bridge._backends))\n"
    )
    done = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert done.stdout.strip() == "False", done.stderr
