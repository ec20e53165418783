"""crowdjax.sim behaviours, scenarios and world step, run through the one closed-loop driver
(``crowdjax.rollout.run_trial``) with the straight-to-goal robot (ORCA itself: test_orca.py)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import OrcaParams, ScenarioParams, SimParams, StudyParams, WorldConfig
from crowdjax.evaluate import trial_record
from crowdjax.mpc.controller import StraightToGoalWeights, straight_to_goal
from crowdjax.predict import Predictor, get_predictor
from crowdjax.rollout import TrialConfig, run_trial
from crowdjax.sim import behaviours, scenarios, world
from crowdjax.sim.behaviours import BehaviourParams

WORLD = WorldConfig(num_steps=100)  # 10 s: the straight robot needs 7.2 m / 0.8 m/s
CONFIG = TrialConfig(world=WORLD, controller=straight_to_goal())
PREDICTOR = get_predictor("cv")  # the cheapest predictor; the straight robot ignores it
NUM_TRIALS = 3
SEPARATION_TOLERANCE = 0.01  # metres below 2 r between ORCA humans (see test_orca)
TRACES = {"trials": 0}


def _counted_trials(keys, conditions, study, weights):
    """Every trial key under every condition: scenes and records with axes ``(C, K)``."""
    TRACES["trials"] += 1

    def one(key, condition):
        return trial_record(PREDICTOR, CONFIG, {}, key, condition, weights, study)

    return jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(None, 0))(keys, conditions)


_trials = jax.jit(_counted_trials)


def run(sim_params=None, scenario_params=None, weights=None, seed=0):
    """``(scenes, records, steps)``: ``steps`` the records' per-step world output."""
    keys = scenarios.trial_keys(jax.random.key(seed), NUM_TRIALS)
    study = StudyParams(scenario=scenario_params or ScenarioParams(), sim=sim_params or SimParams())
    scenes, records = _trials(keys, jnp.arange(3), study, weights or StraightToGoalWeights())
    return scenes, records, records.control.world


@functools.cache
def default_run():
    return jax.device_get(run())


@functools.cache
def parked_run():
    """The robot cannot move (max speed 0): the humans' behaviours play out in full."""
    return jax.device_get(run(SimParams(robot_max_speed=0.0)))


# --- behaviours ---------------------------------------------------------------------------------


def test_towards_slows_to_land_on_the_target():
    position = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    target = jnp.array([[0.05, 0.0], [1.0, 1.0], [0.0, 0.0]])
    velocity = behaviours.towards(position, target, 0.8, 0.1)
    np.testing.assert_allclose(velocity, [[0.5, 0.0], [0.0, 0.0], [-0.8, 0.0]], atol=1e-6)


def test_distracted_walker_goes_out_turns_and_comes_back():
    scenes, _, outputs = parked_run()
    c = scenarios.DISTRACTED
    for k in range(NUM_TRIALS):
        start = scenes.behaviour.start[c, k, 0]
        turn = scenes.behaviour.turn_point[c, k, 0]
        path = outputs.human_positions[c, k, :, 0]
        assert np.max(path[:, 0]) == pytest.approx(turn[0], abs=1e-4)
        np.testing.assert_allclose(path[:, 1], start[1], atol=1e-5)  # non-reactive: straight
        np.testing.assert_allclose(path[-1], start, atol=1e-4)  # back home, stopped


def test_aggressive_walker_ignores_the_robot():
    scenes, _, outputs = parked_run()
    c = scenarios.AGGRESSIVE
    for k in range(NUM_TRIALS):
        start, goal = scenes.behaviour.start[c, k, 0], scenes.behaviour.goal[c, k, 0]
        path = outputs.human_positions[c, k, :, 0]
        direction = (goal - start) / np.linalg.norm(goal - start)
        offset = path - start
        off_line = offset[:, 0] * direction[1] - offset[:, 1] * direction[0]
        assert np.max(np.abs(off_line)) < 1e-4  # walks through the parked robot's disc
        np.testing.assert_allclose(path[-1], goal, atol=1e-4)
        assert outputs.min_distance[c, k].min() < 0.3


# --- scenarios ----------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames="config")
def _scenes(keys, condition, params, config):
    return jax.vmap(lambda key: scenarios.make_scene(key, condition, params, config))(keys)


def test_scenes_follow_the_documented_distribution():
    params = ScenarioParams()
    keys = scenarios.trial_keys(jax.random.key(1), 64)
    corners = np.array([[3.6, 4.5], [3.6, 0.0], [0.0, 4.5]])
    goals = np.array([[0.0, 0.0], [0.0, 4.5], [3.6, 0.0]])
    shapes = None
    for condition in range(3):
        scene = jax.device_get(_scenes(keys, condition, params, WORLD))
        tree_shapes = jax.tree.map(np.shape, scene)
        assert shapes is None or tree_shapes == shapes  # one shape for every condition
        shapes = tree_shapes
        valid = scene.human_valid
        speed = scene.behaviour.preferred_speed[valid]
        assert np.all((speed >= 0.7 - 1e-6) & (speed <= 0.9 + 1e-6)) and speed.std() > 0.02
        np.testing.assert_array_equal(scene.robot_position, 0.0)
        np.testing.assert_allclose(scene.robot_goal, np.broadcast_to([3.6, 4.5], (64, 2)))
        assert np.all(scene.condition == condition)
        start, kind = scene.behaviour.start, scene.behaviour.kind
        if condition == scenarios.COOPERATIVE:
            assert valid.all() and np.all(kind == behaviours.GOAL_SEEKER)
            assert np.abs(start - corners).max() <= 0.1 + 1e-6
            assert np.abs(scene.behaviour.goal - goals).max() <= 0.1 + 1e-6
        else:
            assert valid[:, 0].all() and not valid[:, 1:].any()
        if condition == scenarios.AGGRESSIVE:
            assert np.all(kind[:, 0] == behaviours.STRAIGHT_WALKER)
            assert np.abs(start[:, 0] - corners[0]).max() <= 0.1 + 1e-6
            assert np.abs(scene.behaviour.goal[:, 0]).max() <= 0.1 + 1e-6
        if condition == scenarios.DISTRACTED:
            assert np.all(kind[:, 0] == behaviours.DISTRACTED_WALKER)
            assert np.all(np.abs(start[:, 0, 0]) <= 0.1 + 1e-6)
            assert np.all((start[:, 0, 1] >= 1.65 - 1e-6) & (start[:, 0, 1] <= 2.85 + 1e-6))
            fraction = (scene.behaviour.turn_point[:, 0, 0] - start[:, 0, 0]) / 3.6
            assert np.all((fraction >= 0.35 - 1e-6) & (fraction <= 0.75 + 1e-6))
    again = jax.device_get(_scenes(keys, scenarios.DISTRACTED, params, WORLD))
    np.testing.assert_array_equal(again.behaviour.turn_point, scene.behaviour.turn_point)
    other = jax.device_get(_scenes(keys[::-1], scenarios.DISTRACTED, params, WORLD))
    assert not np.array_equal(other.behaviour.turn_point, scene.behaviour.turn_point)


# --- trials through the one driver --------------------------------------------------------------


def test_rollout_outputs_are_time_first_and_finite():
    scenes, records, outputs = default_run()
    c, k, t, n = 3, NUM_TRIALS, WORLD.num_steps, WORLD.max_humans
    assert outputs.robot_position.shape == (c, k, t, 2)
    assert outputs.human_positions.shape == (c, k, t, n, 2)
    assert outputs.min_distance.shape == (c, k, t)
    assert all(
        np.all(np.isfinite(x))
        for x in jax.tree.leaves((scenes, records.control.velocity, outputs.robot_position))
        if np.issubdtype(np.asarray(x).dtype, np.floating)
    )
    assert outputs.finite.all()


def test_straight_robot_reaches_its_goal_and_the_trial_ends_there():
    _, records, outputs = default_run()
    assert records.success.all() and not records.timeout.any()
    done_step = np.argmax(outputs.done, axis=-1)  # first step after which it is over
    for c in range(3):
        for k in range(NUM_TRIALS):
            d = done_step[c, k]
            assert outputs.active[c, k, : d + 1].all() and not outputs.active[c, k, d + 1 :].any()
            end = outputs.robot_position[c, k, d]
            assert np.linalg.norm(end - np.array([3.6, 4.5])) < 0.3
            assert 0.3 < np.linalg.norm(outputs.robot_position[c, k, d - 1] - [3.6, 4.5])
    assert (done_step + 1 >= np.hypot(3.6, 4.5) / 0.8 / WORLD.dt - 0.3 / 0.08).all()
    speeds = np.linalg.norm(outputs.robot_velocity, axis=-1)
    assert speeds.max() <= 0.8 + 1e-6


def test_timeout_when_the_robot_cannot_move():
    _, records, outputs = parked_run()
    assert records.timeout.all() and not records.success.any()
    np.testing.assert_array_equal(outputs.robot_position, 0.0)
    assert outputs.active.all() and outputs.done[..., -1].all()


@pytest.mark.parametrize("which", ["default", "parked"])
def test_humans_keep_speed_limits_separation_and_padding(which):
    """Over the steps of each trial (the records after a trial's end are inactive)."""
    scenes, _, outputs = default_run() if which == "default" else parked_run()
    paths = np.concatenate(
        [
            np.broadcast_to(
                scenes.human_position[:, :, None], outputs.human_positions[:, :, :1].shape
            ),
            outputs.human_positions,
        ],
        axis=2,
    )
    speeds = np.linalg.norm(np.diff(paths, axis=2), axis=-1) / WORLD.dt
    valid = np.broadcast_to(scenes.human_valid[:, :, None], speeds.shape)
    active = np.broadcast_to(outputs.active[..., None], speeds.shape)
    assert active.sum() > 0.6 * active.size
    assert speeds[valid & active].max() <= 1.2 * (1 + 1e-4)
    assert np.all(speeds[~valid & active] == 0.0)  # padded humans never move
    coop = paths[scenarios.COOPERATIVE, :, 1:]  # (K, T, 3, 2), all ORCA humans
    gaps = np.linalg.norm(coop[:, :, :, None] - coop[:, :, None], axis=-1) + np.eye(3) * 1e3
    assert gaps[outputs.active[scenarios.COOPERATIVE]].min() >= 0.6 - SEPARATION_TOLERANCE


def test_vmapped_batch_equals_a_loop_over_trials():
    _, records, outputs = default_run()
    single = jax.jit(run_trial, static_argnames=("predictor", "config"))
    make_scene = jax.jit(scenarios.make_scene, static_argnames="config")  # not op by op
    keys = scenarios.trial_keys(jax.random.key(0), NUM_TRIALS)
    for c in range(3):
        for k in range(NUM_TRIALS):
            scene_key, predictor_key = jax.random.split(keys[k])
            scene = make_scene(scene_key, c, ScenarioParams(), config=WORLD)
            alone = single(
                predictor_key,
                scene,
                SimParams(),
                StraightToGoalWeights(),
                StudyParams().cost,
                {},
                predictor=PREDICTOR,
                config=CONFIG,
            )
            np.testing.assert_allclose(
                alone.control.world.human_positions, outputs.human_positions[c, k], atol=1e-4
            )
            np.testing.assert_allclose(
                alone.control.world.robot_position, outputs.robot_position[c, k], atol=1e-4
            )
            assert bool(alone.success) == bool(records.success[c, k])


def test_rollout_traces_once_for_new_swept_values():
    run()
    before = TRACES["trials"]
    assert before >= 1
    _, _, slower = run(
        SimParams(
            orca=OrcaParams(max_speed=1.0, time_horizon=3.0, radius=0.25),
            robot_radius=0.25,
            goal_tolerance=0.2,
        ),
        ScenarioParams(speed=0.9, start_jitter=0.2, turn_low=0.5),
        StraightToGoalWeights(speed=0.6),
        seed=5,
    )
    run(SimParams(robot_max_speed=0.5), seed=6)
    assert TRACES["trials"] == before
    speed = np.linalg.norm(np.asarray(slower.robot_velocity), axis=-1).max()
    assert 0.55 < speed <= 0.6 + 1e-6  # the new weights were used


# --- mixed behaviours, replay, the driver's history, padding at the world level -----------------

SMALL = WorldConfig(max_humans=3, num_steps=40, replay_length=41)
SMALL_CONFIG = TrialConfig(world=SMALL, controller=straight_to_goal())
HIDDEN = -100.0  # what the history predictor returns for unobserved entries


def _history_predict(params, key, history, valid):
    """The history the driver hands to the predictor, returned as its one sample."""
    del params, key
    return jnp.where(valid[..., None], history, HIDDEN)[None]


HISTORY_PREDICTOR = Predictor(
    "history", 1, SMALL_CONFIG.history_length, lambda key: {}, _history_predict
)


def mixed_scene(padded_position):
    """Goal seeker, replayed human, padded slot; the robot drives across."""
    frames = np.arange(SMALL.replay_length) * 0.1
    replay = np.stack([1.0 + 0.5 * np.cos(frames), 1.0 + 0.5 * np.sin(frames)], -1)
    start = np.array([[2.0, 0.0], replay[0], padded_position], np.float32)
    trajectory = np.zeros((3, SMALL.replay_length, 2), np.float32)
    trajectory[1] = replay
    params = BehaviourParams(
        kind=jnp.array([behaviours.GOAL_SEEKER, behaviours.REPLAY, behaviours.GOAL_SEEKER]),
        start=jnp.asarray(start),
        goal=jnp.array([[0.0, 2.0], [0.0, 0.0], [0.0, 0.0]]),
        turn_point=jnp.asarray(start),
        preferred_speed=jnp.full((3,), 0.8),
        trajectory=jnp.asarray(trajectory),
    )
    return world.Scene(
        condition=jnp.asarray(0),
        human_valid=jnp.array([True, True, False]),
        human_position=jnp.asarray(start),
        human_velocity=jnp.zeros((3, 2)),
        behaviour=params,
        robot_position=jnp.array([0.0, 0.0]),
        robot_goal=jnp.array([3.0, 3.0]),
    )


_small_trial = jax.jit(run_trial, static_argnames=("predictor", "config"))


def test_mixed_behaviours_replay_padding_and_the_drivers_history():
    records = []
    for padded in ([1.1, 0.1], [50.0, -3.0]):
        record = _small_trial(
            jax.random.key(0),
            mixed_scene(np.array(padded)),
            SimParams(),
            StraightToGoalWeights(),
            StudyParams().cost,
            {},
            predictor=HISTORY_PREDICTOR,
            config=SMALL_CONFIG,
        )
        records.append(jax.device_get(record))
    record, other = (r.control.world for r in records)
    out = record
    replay = np.asarray(mixed_scene(np.zeros(2)).behaviour.trajectory[1])
    np.testing.assert_array_equal(out.human_positions[:, 1], replay[1 : SMALL.num_steps + 1])
    np.testing.assert_array_equal(
        out.human_positions[:, 2], np.broadcast_to(np.float32([1.1, 0.1]), (SMALL.num_steps, 2))
    )
    # The padded slot's position changes nothing for anyone else.
    np.testing.assert_array_equal(out.human_positions[:, :2], other.human_positions[:, :2])
    np.testing.assert_array_equal(out.robot_position, other.robot_position)
    # The goal seeker heads for its goal and never exceeds its maximum speed.
    seeker = np.concatenate([[[2.0, 0.0]], out.human_positions[:, 0]])
    assert np.linalg.norm(seeker[-1] - [0.0, 2.0]) < np.linalg.norm(seeker[0] - [0.0, 2.0]) - 1.5
    assert (np.linalg.norm(np.diff(seeker, axis=0), axis=-1) / SMALL.dt).max() <= 1.2 + 1e-4
    # The driver keeps the history: the last 9 positions, one every 4 control steps, growing
    # from t = 0 (earlier entries masked), the robot first, a padded human never observed.
    ticks = records[0].ticks
    assert out.active.all() and ticks.samples.shape == (SMALL_CONFIG.num_records, 1, 9, 4, 2)
    assert records[0].control.choice.shape == (SMALL.num_steps,)  # per-step records time-first
    robot = np.concatenate([[[0.0, 0.0]], out.robot_position])  # after 0..T control steps
    for index, step in enumerate(ticks.step):
        steps = step - SMALL_CONFIG.history_stride * np.arange(8, -1, -1)
        seen = steps >= 0
        history = ticks.samples[index, 0]  # (9, 1 + N, 2)
        np.testing.assert_array_equal(history[seen, 0], robot[steps[seen]])
        np.testing.assert_array_equal(history[~seen], HIDDEN)
        np.testing.assert_array_equal(history[:, 3], HIDDEN)
        np.testing.assert_array_equal(ticks.observed[index], [seen.sum()] * 3 + [0])
    assert ticks.observed.max() == 9 and ticks.step[-1] == SMALL.num_steps - 4


def test_conditions_figure(tmp_path):
    from crowdjax import plots, tables

    scenes, records, outputs = default_run()
    trials = tables.condition_trials(scenes, records, outputs, SimParams(), scenarios.SIMULATED)
    assert [t["name"] for t in trials] == list(scenarios.SIMULATED)
    assert all(t["end"] <= WORLD.num_steps and t["success"] for t in trials)
    path = tmp_path / "conditions.png"
    plots.simulated_conditions(trials, path, dt=WORLD.dt)
    assert path.stat().st_size > 10_000


_world_step = jax.jit(world.world_step, static_argnames="config")


def test_orca_humans_avoid_the_robot_and_non_reactive_humans():
    """A goal seeker walking at an obstacle 1 m ahead turns when the obstacle is the robot or a
    straight walker, and walks straight when the obstacle is a padded slot."""
    scene = mixed_scene(np.zeros(2))
    behaviour = scene.behaviour.replace(
        kind=jnp.array([behaviours.GOAL_SEEKER, behaviours.STRAIGHT_WALKER, 0]),
        start=jnp.array([[2.0, 0.0], [1.0, 0.0], [1.0, 0.0]]),
        goal=jnp.array([[-2.0, 0.0], [1.0, 0.0], [1.0, 0.0]]),  # the walker stands still
    )
    base = scene.replace(behaviour=behaviour, human_position=behaviour.start)

    def first_velocity(valid, robot_position):
        s = base.replace(human_valid=jnp.array(valid), robot_position=jnp.array(robot_position))
        state, _ = _world_step(s, world.initial_state(s), jnp.zeros(2), SimParams(), config=SMALL)
        return np.asarray(state.human_velocity[0])

    alone = first_velocity([True, False, False], [30.0, 30.0])  # padded slots at (1, 0)
    np.testing.assert_allclose(alone, [-0.8, 0.0], atol=1e-6)
    blocked = [
        first_velocity([True, True, False], [30.0, 30.0]),  # straight walker standing there
        first_velocity([True, False, True], [30.0, 30.0]),  # an ORCA human standing there
        first_velocity([True, False, False], [1.0, 1e-3]),  # the robot standing there
    ]
    print("blocked velocities:", blocked)
    for velocity in blocked:
        assert abs(velocity[1]) > 0.05 or velocity[0] > -0.6  # swerves or brakes


def test_a_finished_trial_is_frozen_unless_the_world_runs_on():
    """``world_step`` of a finished trial returns it unchanged (``freeze_when_done``); with
    ``freeze_when_done=False`` the world moves on and the flags stay set."""
    scene = mixed_scene(np.zeros(2))
    done = world.initial_state(scene).replace(success=jnp.asarray(True))
    command = jnp.array([0.5, 0.0])
    frozen, output = _world_step(scene, done, command, SimParams(), config=SMALL)
    jax.tree.map(np.testing.assert_array_equal, frozen, done)
    assert not output.active and output.done
    running_config = WorldConfig(**{**SMALL.__dict__, "freeze_when_done": False})
    running, _ = _world_step(scene, done, command, SimParams(), config=running_config)
    np.testing.assert_allclose(running.robot_position, [0.05, 0.0], atol=1e-7)
    assert not np.array_equal(running.human_position, done.human_position)
    assert running.success and running.step == 1
