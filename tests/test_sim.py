"""crowdjax.sim behaviours, scenarios, world step and rollout (ORCA itself: test_orca.py)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.sim import behaviours, scenarios, world
from crowdjax.sim.behaviours import BehaviourParams
from crowdjax.sim.orca import OrcaParams

CONFIG = world.WorldConfig(num_steps=100)  # 10 s: the straight robot needs 7.2 m / 0.8 m/s
NUM_TRIALS = 3
SEPARATION_TOLERANCE = 0.01  # metres below 2 r between ORCA humans (see test_orca)
TRACES = {"simulate": 0}


def _counted_simulate(*args, **kwargs):
    TRACES["simulate"] += 1
    return scenarios.simulate(*args, **kwargs)


_simulate = jax.jit(_counted_simulate, static_argnames=("policy", "config"))


def run(sim_params=None, scenario_params=None, policy_params=None, seed=0):
    keys = scenarios.trial_keys(jax.random.key(seed), NUM_TRIALS)
    return _simulate(
        keys,
        jnp.arange(3),
        scenario_params or scenarios.ScenarioParams(),
        sim_params or world.SimParams(),
        policy_params or world.StraightToGoalParams(),
        policy=world.straight_to_goal(),
        config=CONFIG,
    )


@functools.cache
def default_run():
    return jax.device_get(run())


@functools.cache
def parked_run():
    """The robot cannot move (max speed 0): the humans' behaviours play out in full."""
    return jax.device_get(run(world.SimParams(robot_max_speed=0.0)))


# --- behaviours ---------------------------------------------------------------------------------


def test_towards_slows_to_land_on_the_target():
    position = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    target = jnp.array([[0.05, 0.0], [1.0, 1.0], [0.0, 0.0]])
    velocity = behaviours.towards(position, target, 0.8, 0.1)
    np.testing.assert_allclose(velocity, [[0.5, 0.0], [0.0, 0.0], [-0.8, 0.0]], atol=1e-6)


def test_distracted_walker_goes_out_turns_and_comes_back():
    scenes, final, outputs = parked_run()
    c = scenarios.DISTRACTED
    for k in range(NUM_TRIALS):
        start = scenes.behaviour.start[c, k, 0]
        turn = scenes.behaviour.turn_point[c, k, 0]
        path = outputs.human_positions[c, k, :, 0]
        assert np.max(path[:, 0]) == pytest.approx(turn[0], abs=1e-4)
        np.testing.assert_allclose(path[:, 1], start[1], atol=1e-5)  # non-reactive: straight
        np.testing.assert_allclose(path[-1], start, atol=1e-4)  # back home, stopped
        assert final.behaviour.phase[c, k, 0] == 1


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
    params = scenarios.ScenarioParams()
    keys = scenarios.trial_keys(jax.random.key(1), 64)
    corners = np.array([[3.6, 4.5], [3.6, 0.0], [0.0, 4.5]])
    goals = np.array([[0.0, 0.0], [0.0, 4.5], [3.6, 0.0]])
    shapes = None
    for condition in range(3):
        scene = jax.device_get(_scenes(keys, condition, params, CONFIG))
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
    again = jax.device_get(_scenes(keys, scenarios.DISTRACTED, params, CONFIG))
    np.testing.assert_array_equal(again.behaviour.turn_point, scene.behaviour.turn_point)
    other = jax.device_get(_scenes(keys[::-1], scenarios.DISTRACTED, params, CONFIG))
    assert not np.array_equal(other.behaviour.turn_point, scene.behaviour.turn_point)


# --- rollouts ----------------------------------------------------------------------------------


def test_rollout_outputs_are_time_first_and_finite():
    scenes, final, outputs = default_run()
    c, k, t, n = 3, NUM_TRIALS, CONFIG.num_steps, CONFIG.max_humans
    assert outputs.robot_position.shape == (c, k, t, 2)
    assert outputs.human_positions.shape == (c, k, t, n, 2)
    assert outputs.min_distance.shape == (c, k, t)
    assert all(
        np.all(np.isfinite(x))
        for x in jax.tree.leaves((scenes, final, outputs))
        if np.issubdtype(np.asarray(x).dtype, np.floating)
    )
    assert outputs.finite.all()


def test_straight_robot_reaches_its_goal_and_the_trial_freezes():
    _, final, outputs = default_run()
    assert final.success.all() and not final.timeout.any()
    done_step = np.argmax(outputs.done, axis=-1)  # first step after which it is over
    np.testing.assert_array_equal(final.step, done_step + 1)
    for c in range(3):
        for k in range(NUM_TRIALS):
            d = done_step[c, k]
            assert outputs.active[c, k, : d + 1].all() and not outputs.active[c, k, d + 1 :].any()
            frozen = outputs.human_positions[c, k, d:]
            np.testing.assert_array_equal(frozen, np.broadcast_to(frozen[0], frozen.shape))
            end = outputs.robot_position[c, k, d]
            assert np.linalg.norm(end - np.array([3.6, 4.5])) < 0.3
    speeds = np.linalg.norm(outputs.robot_velocity, axis=-1)
    assert speeds.max() <= 0.8 + 1e-6


def test_timeout_when_the_robot_cannot_move():
    _, final, outputs = parked_run()
    assert final.timeout.all() and not final.success.any()
    np.testing.assert_array_equal(outputs.robot_position, 0.0)
    assert outputs.active.all() and outputs.done[..., -1].all()


@pytest.mark.parametrize("which", ["default", "parked"])
def test_humans_keep_speed_limits_separation_and_padding(which):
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
    speeds = np.linalg.norm(np.diff(paths, axis=2), axis=-1) / CONFIG.dt
    valid = np.broadcast_to(scenes.human_valid[:, :, None], speeds.shape)
    assert speeds[valid].max() <= 1.2 * (1 + 1e-4)
    assert np.all(speeds[~valid] == 0.0)  # padded humans never move
    coop = paths[scenarios.COOPERATIVE]  # (K, T, 3, 2), all ORCA humans
    gaps = np.linalg.norm(coop[:, :, :, None] - coop[:, :, None], axis=-1) + np.eye(3) * 1e3
    assert gaps.min() >= 0.6 - SEPARATION_TOLERANCE


def test_vmapped_batch_equals_a_loop_over_trials():
    _, final, outputs = default_run()
    rollout = jax.jit(world.rollout, static_argnames=("policy", "config"))
    keys = scenarios.trial_keys(jax.random.key(0), NUM_TRIALS)
    for c in range(3):
        for k in range(NUM_TRIALS):
            scene_key, policy_key = jax.random.split(keys[k])
            scene = scenarios.make_scene(scene_key, c, scenarios.ScenarioParams(), CONFIG)
            carry, single = rollout(
                policy_key,
                scene,
                world.SimParams(),
                world.StraightToGoalParams(),
                policy=world.straight_to_goal(),
                config=CONFIG,
            )
            np.testing.assert_allclose(
                single.human_positions, outputs.human_positions[c, k], atol=1e-4
            )
            np.testing.assert_allclose(
                single.robot_position, outputs.robot_position[c, k], atol=1e-4
            )
            assert bool(carry.world.success) == bool(final.success[c, k])


def test_rollout_traces_once_for_new_swept_values():
    run()
    before = TRACES["simulate"]
    assert before >= 1
    run(
        world.SimParams(
            orca=OrcaParams(max_speed=1.0, time_horizon=3.0, radius=0.25),
            robot_radius=0.25,
            goal_tolerance=0.2,
        ),
        scenarios.ScenarioParams(speed=0.9, start_jitter=0.2, turn_low=0.5),
        world.StraightToGoalParams(speed=0.6),
        seed=5,
    )
    run(world.SimParams(robot_max_speed=0.5), seed=6)
    assert TRACES["simulate"] == before


# --- mixed behaviours, replay, a stateful policy, padding at the world level ---------------------

SMALL = world.WorldConfig(max_humans=3, num_steps=40, replay_length=41)


def _history_init(params, observation, key):
    del params, key
    return (jnp.broadcast_to(observation.robot_position, (9, 2)), jnp.asarray(0, jnp.int32))


def _history_act(params, state, observation, key):
    """Straight to goal, keeping the MPC's history: 9 positions, one every 4 control steps."""
    history, count = state
    sample = (observation.step % 4) == 0
    history = jnp.where(
        sample, jnp.roll(history, -1, axis=0).at[-1].set(observation.robot_position), history
    )
    command, _, _ = world.straight_to_goal().act(params, (), observation, key)
    return command, (history, count + sample), {"samples": count + sample}


HISTORY_POLICY = world.RobotPolicy(_history_init, _history_act)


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


_small_rollout = jax.jit(world.rollout, static_argnames=("policy", "config"))


def test_mixed_behaviours_replay_padding_and_a_stateful_policy():
    outputs = []
    for padded in ([1.1, 0.1], [50.0, -3.0]):
        carry, out = _small_rollout(
            jax.random.key(0),
            mixed_scene(np.array(padded)),
            world.SimParams(),
            world.StraightToGoalParams(),
            policy=HISTORY_POLICY,
            config=SMALL,
        )
        outputs.append((jax.device_get(carry), jax.device_get(out)))
    (carry, out), (_, other) = outputs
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
    # The policy's state is carried (and frozen after the trial), its info is time-first.
    history, count = carry.policy_state
    assert out.policy_info["samples"].shape == (SMALL.num_steps,)
    assert int(count) == out.policy_info["samples"][-1] == (SMALL.num_steps + 3) // 4
    np.testing.assert_allclose(history[-1], out.robot_position[35], atol=1e-6)
    np.testing.assert_allclose(history[-2], out.robot_position[31], atol=1e-6)


def test_conditions_figure(tmp_path):
    from crowdjax import plots, tables

    scenes, final, outputs = default_run()
    trials = tables.condition_trials(
        scenes, final, outputs, world.SimParams(), scenarios.CONDITIONS
    )
    assert [t["name"] for t in trials] == list(scenarios.CONDITIONS)
    assert all(t["end"] <= CONFIG.num_steps for t in trials)
    path = tmp_path / "conditions.png"
    plots.simulated_conditions(trials, path, dt=CONFIG.dt)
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
        state, _ = _world_step(
            s, world.initial_state(s), jnp.zeros(2), world.SimParams(), config=SMALL
        )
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
