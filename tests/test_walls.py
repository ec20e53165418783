"""Walls in the study: the trial record (wall collision, wall clearance), the walled conditions
(corridor, doorway, pillar) and their batching, the MPC's wall cost, scene files with walls."""

from __future__ import annotations

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax import tables
from crowdjax.config import ReleasedMpcConfig, ScenarioParams, WorldConfig
from crowdjax.metrics import wall_metrics
from crowdjax.sim import scenarios
from crowdjax.sim.obstacles import clearance, obstacles_from_polygons

WALLED = ("corridor", "doorway", "pillar")


def _record(active, clearance_steps, collided_steps):
    world = types.SimpleNamespace(
        active=jnp.asarray(active),
        wall_clearance=jnp.asarray(clearance_steps, jnp.float32),
        wall_collided=jnp.asarray(collided_steps),
    )
    return types.SimpleNamespace(control=types.SimpleNamespace(world=world))


def test_wall_metrics_over_active_steps_only():
    record = _record([True, True, True, False], [1.0, 0.45, 0.7, 0.1], [False, False, False, True])
    metrics = wall_metrics(record, 0.3)
    assert float(metrics["wall_clearance"]) == pytest.approx(0.15)
    assert not bool(metrics["wall_collision"])  # the touch is after the trial ended
    touched = wall_metrics(_record([True, True], [0.5, 0.2], [False, True]), 0.3)
    assert bool(touched["wall_collision"])
    assert float(touched["wall_clearance"]) == pytest.approx(-0.1)
    empty = wall_metrics(_record([True], [np.inf], [False]), 0.3)
    assert float(empty["wall_clearance"]) == np.inf  # an empty map: no wall to be near


def test_no_map_no_wall_metrics_no_columns():
    none = types.SimpleNamespace(
        control=types.SimpleNamespace(world=types.SimpleNamespace(wall_collided=None))
    )
    assert wall_metrics(none, 0.3) == {}
    host = {"safety": np.zeros((1, 1, 2)), "success": np.ones((1, 1, 2), bool)}
    frame = tables.trials_frame(host, "cv", ["cooperative"])
    assert "wall_collision" not in frame and "wall_clearance" not in frame
    host.update(wall_collision=np.array([[[True, False]]]), wall_clearance=np.ones((1, 1, 2)))
    frame = tables.trials_frame(host, "cv", ["corridor"])
    assert list(frame.wall_collision) == [True, False]
    assert list(frame.columns[-2:]) == ["wall_collision", "wall_clearance"]


def _scenes(conditions, generated, num_trials=8, max_humans=5):
    ids = [scenarios.get_condition(c).id for c in conditions]
    config = WorldConfig(max_humans=max_humans, generated=tuple(generated))
    keys = scenarios.trial_keys(jax.random.key(3), num_trials)
    params = ScenarioParams()

    def make(condition):
        return jax.vmap(lambda k: scenarios.make_scene(k, condition, params, config))(keys)

    return [make(jnp.asarray(i)) for i in ids], config


def test_open_floor_batches_have_no_map():
    crossing = scenarios.get_condition("circle-crossing-5").id
    (scenes,), _ = _scenes(["cooperative"], [crossing])
    assert scenes.obstacles is None
    assert scenarios.scene_obstacle_slots(WorldConfig(generated=(crossing,))) is None


def test_walled_batch_pads_every_map_to_one_size():
    ids = [scenarios.get_condition(c).id for c in WALLED]
    crossing = scenarios.get_condition("circle-crossing-5").id
    generated = ids + [crossing]
    slots = scenarios.scene_obstacle_slots(WorldConfig(generated=tuple(generated)))
    assert slots == (8, 7)  # the pillar's octagon: 8 edges, a tree 7 deep
    conditions = ["cooperative", "circle-crossing-5", *WALLED]
    all_scenes, _ = _scenes(conditions, generated)
    structure = jax.tree.structure(all_scenes[0])
    for name, scenes in zip(conditions, all_scenes):
        assert jax.tree.structure(scenes) == structure, name
        assert scenes.obstacles.point.shape == (8, 8, 2), name
        edges = int(np.asarray(scenes.obstacles.valid[0]).sum())
        own = scenarios.get_condition(name).walls
        assert edges == (0 if own is None else sum(len(p) for p in own)), name
    corridor = all_scenes[2]
    start = corridor.robot_position[0]
    assert float(clearance(jax.tree.map(lambda x: x[0], corridor.obstacles), start)) == (
        pytest.approx(1.25)
    )
    # The same trial key gives the same corridor scene whatever else the batch generates.
    (alone,), _ = _scenes(["corridor"], [ids[0]])
    np.testing.assert_array_equal(alone.human_position, corridor.human_position)


def _crosses(a, b, c, d) -> bool:
    """Segments a-b and c-d intersect (proper or touching)."""

    def side(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    return side(a, b, c) != side(a, b, d) and side(c, d, a) != side(c, d, b)


@pytest.mark.parametrize("name", WALLED)
def test_every_human_line_to_its_goal_misses_the_walls(name):
    """The scenes are designed so that no ORCA human walks straight into a wall face (ORCA
    plans no path: it would stop there for good)."""
    condition = scenarios.get_condition(name)
    (scenes,), _ = _scenes([name], [condition.id], num_trials=64)
    edges = [
        (np.asarray(p[i]), np.asarray(p[(i + 1) % len(p)]))
        for p in condition.walls
        for i in range(len(p) if len(p) > 2 else 1)
    ]
    start = np.asarray(scenes.human_position)
    goal = np.asarray(scenes.behaviour.goal)
    valid = np.asarray(scenes.human_valid)
    assert valid.sum(axis=1).min() == condition.max_humans
    for trial, human in zip(*np.nonzero(valid)):
        for c, d in edges:
            assert not _crosses(start[trial, human], goal[trial, human], c, d), (trial, human)


def test_a_bad_wall_polygon_is_refused_at_registration():
    with pytest.raises(ValueError, match="clockwise"):
        scenarios.add_condition(
            "test-clockwise-walls",
            max_humans=1,
            reactive=True,
            summary="",
            module=__name__,
            walls=[[(0, 0), (0, 1), (1, 1), (1, 0)]],
        )
    assert "test-clockwise-walls" not in scenarios.condition_names()


def test_wall_cost_is_one_at_contact_and_zero_on_an_empty_map():
    from crowdjax.mpc.costs import wall_cost

    wall = obstacles_from_polygons([[(0.0, 1.0), (5.0, 1.0)]], max_vertices=4, max_depth=2)
    rollouts = jnp.array([[[1.0, 0.0], [1.0, 0.7]], [[1.0, 0.0], [1.0, -0.5]]])
    cost = wall_cost(rollouts, wall, 0.3, 0.05)
    np.testing.assert_allclose(cost, [1.0, np.exp(-(1.0 - 0.3) / 0.05)], rtol=1e-5)
    empty = scenarios.empty_obstacles((4, 2))
    np.testing.assert_array_equal(wall_cost(rollouts, empty, 0.3, 0.05), [0.0, 0.0])


def _plan_inputs():
    position, goal = jnp.zeros(2), jnp.array([4.0, 0.0])
    humans = jnp.full((1, 10, 1, 2), 50.0)  # one far-away human
    return position, goal, humans, jnp.full((1, 2), 50.0), jnp.zeros((1, 10, 2)), jnp.ones(1, bool)


def test_the_sampling_mpc_turns_away_from_a_wall_across_its_way():
    from crowdjax.config import CostParams, MpcConfig, MpcWeights
    from crowdjax.mpc.plan import plan

    args = (*_plan_inputs(), 0.3, 0.3, MpcWeights(consistency=0.0), MpcConfig(), CostParams())
    free = plan(*args)
    assert int(free.choice) == 0 and free.terms.wall is None  # straight at the goal
    wall = obstacles_from_polygons([[(0.5, -2.0), (0.5, 2.0)]])
    walled = plan(*args, obstacles=wall)
    assert int(walled.choice) != 0
    # The straight rollout's steps of 8 cm pass the wall at x = 0.5 within 2 cm of its line.
    nearest = np.min(np.abs(np.asarray(walled.candidates.rollouts[0, :, 0]) - 0.5))
    np.testing.assert_allclose(walled.terms.wall[0], np.exp(-(nearest - 0.3) / 0.05), rtol=1e-4)
    assert float(walled.terms.wall[0]) > 1.0  # deeper than contact
    # An empty map changes nothing (its term is 0 everywhere).
    empty = plan(*args, obstacles=scenarios.empty_obstacles((4, 2)))
    np.testing.assert_array_equal(empty.total, free.total)


def test_the_released_mpc_has_no_wall_term_unless_asked():
    from crowdjax.mpc.released import ReleasedWeights, released_plan

    position, goal, humans, start, _, valid = _plan_inputs()
    config = ReleasedMpcConfig(headings_around="goal")
    humans = humans[:, : config.steps + 1]
    wall = obstacles_from_polygons([[(0.5, -2.0), (0.5, 2.0)]])

    def choose(config, obstacles):
        return released_plan(
            position,
            jnp.zeros(2),
            goal,
            humans,
            start,
            jnp.zeros((1, 2)),
            0.3,
            0.3,
            None,
            valid,
            ReleasedWeights(),
            config,
            obstacles=obstacles,
        )

    free, ignored = choose(config, None), choose(config, wall)
    np.testing.assert_array_equal(free.total, ignored.total)  # wall_weight 0: as released
    asked = choose(dataclasses.replace(config, wall_weight=10.0), wall)
    assert int(asked.choice) != int(free.choice)
    candidates = free.candidates[int(free.choice), :, :2]
    assert float(jnp.min(jax.vmap(lambda p: clearance(wall, p))(candidates))) < 0.3


SCENE_FILE = """episode,agent,start_x,start_y,goal_x,goal_y,preferred_speed
a,0,-3,0,3,0,0.8
a,1,3,0.2,-3,0.2,1.0
"""
DOOR = """polygon,vertex,x,y
upper,0,0,0.5
upper,1,0,4
lower,0,0,-4
lower,1,0,-0.5
post,0,1,1
post,1,1.5,1
post,2,1.5,1.5
"""


def _scene_file(tmp_path, walls):
    path = tmp_path / "door.csv"
    path.write_text(SCENE_FILE)
    if walls is not None:
        (tmp_path / "door.walls.csv").write_text(walls)
    return path


def test_a_walls_file_beside_a_scene_file_is_every_episodes_map(tmp_path):
    from crowdjax.episodes import read_episodes

    assert read_episodes(_scene_file(tmp_path, None)).walls is None
    episodes = read_episodes(_scene_file(tmp_path, DOOR))
    assert [len(p) for p in episodes.walls] == [2, 2, 3]
    data = episodes.data(scenarios.FIRST_REGISTERED + 90, 1)
    config = WorldConfig(max_humans=3)
    params = ScenarioParams(episodes=data)
    assert scenarios.scene_obstacle_slots(config, params) == tuple(data.obstacles.ancestor.shape)
    scene = scenarios.make_scene(jax.random.key(0), data.condition, params, config)
    assert int(np.asarray(scene.obstacles.valid).sum()) == 7
    assert float(clearance(scene.obstacles, jnp.array([-0.5, 0.5]))) == pytest.approx(0.5)
    from crowdjax.show import wall_segments

    segments = wall_segments(scene.obstacles)
    assert segments.shape == (7, 2, 2)
    assert [0.0, 0.5] in segments[:, 0].tolist()


@pytest.mark.parametrize(
    "rows, line, message",
    [
        ("a,0,0,0\nb,0,1,1\nb,1,2,2\n", 2, "fewer than two vertices"),
        ("a,0,0,0\na,1,0,1\na,2,1,1\n", 2, "clockwise"),
        ("a,0,0,0\na,1,nan,1\n", 3, "not a finite number"),
        ("a,0,0,0\na,0,1,1\n", 3, "vertex 0 twice"),
    ],
)
def test_a_bad_polygon_is_one_line_naming_the_walls_file_and_line(tmp_path, rows, line, message):
    from crowdjax.data import DataError
    from crowdjax.episodes import read_episodes

    with pytest.raises(DataError) as error:
        read_episodes(_scene_file(tmp_path, "polygon,vertex,x,y\n" + rows))
    text = str(error.value)
    assert text.startswith(f"{tmp_path / 'door.walls.csv'}:{line}: ") and message in text
    assert "\n" not in text
