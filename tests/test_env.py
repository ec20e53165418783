"""The gymnax environment (crowdjax.env): shapes, jit and vmap, the baseline policy, episode
ends and rewards, and parity with the study's closed loop (rollout.run_trials) under the MPC."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments import environment

from crowdjax import env as crowd_env
from crowdjax.config import ScenarioParams
from crowdjax.predict import get_predictor
from crowdjax.predict.resample import resample_samples
from crowdjax.profiles import get_profile
from crowdjax.rollout import CONTROLLER_STREAM, run_trials
from crowdjax.sim.scenarios import CONDITIONS, get_condition, make_scene
from crowdjax.sim.world import humans_present
from crowdjax.types import ControllerInput, ControllerParams

REPOSITORY = Path(__file__).resolve().parents[1]


def _episode(env, params, key, policy, num_steps):
    """``num_steps`` steps of ``env.step`` (auto-reset) under ``policy(state) -> action``;
    per-step outputs, time first."""

    def body(state, step_key):
        action = policy(state)
        obs, state, reward, terminated, truncated, info = env.step(step_key, state, action, params)
        out = dict(info, reward=reward, terminated=terminated, truncated=truncated, obs=obs)
        return state, out

    reset_key, steps_key = jax.random.split(key)
    _, state = env.reset(reset_key, params)
    return jax.lax.scan(body, state, jax.random.split(steps_key, num_steps))[1]


EPISODE_STEPS = 305  # past the crowdjax profile's 300-step time limit


@pytest.fixture(scope="module")
def episode():
    """``run(key, params, scale)``: an episode of ``EPISODE_STEPS`` steps under ``scale ·
    goal_action`` (0: standing still), device_get. One compiled program for every test of this
    module (the condition, the scenario and the numbers are params); ``run.traces`` counts its
    traces."""
    env, _ = crowd_env.make("cooperative")
    traces = []

    @jax.jit
    def compiled(key, params, scale):
        traces.append(1)
        policy = lambda state: scale * crowd_env.goal_action(state, params)  # noqa: E731
        return _episode(env, params, key, policy, EPISODE_STEPS)

    def run(key, params, scale=1.0):
        return jax.device_get(compiled(key, params, jnp.asarray(scale, jnp.float32)))

    run.traces = traces
    return run


def _first_end(out):
    return int(np.nonzero(out["terminated"] | out["truncated"])[0][0])


def test_reset_and_step_shapes_and_layout(episode):
    env, params = crowd_env.make("cooperative")
    assert isinstance(env, environment.Environment)
    n = params.world.max_humans
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (6 + 5 * n,) == env.observation_space(params).shape
    assert obs.dtype == jnp.float32
    assert bool(env.observation_space(params).contains(obs))
    space = env.action_space(params)
    assert space.shape == (2,)
    assert float(space.high) == pytest.approx(float(params.sim.robot_max_speed))
    assert bool(space.contains(space.sample(jax.random.key(1))))
    # the layout of the module docstring
    world = state.world
    np.testing.assert_allclose(obs[0:2], world.robot_position)
    np.testing.assert_allclose(obs[4:6], state.scene.robot_goal - world.robot_position)
    humans = obs[6:].reshape(n, 5)
    present = np.asarray(humans_present(state.scene, world.step, params.world))
    np.testing.assert_array_equal(humans[:, 4], present.astype(np.float32))
    np.testing.assert_allclose(
        humans[present, 0:2], (world.human_position - world.robot_position)[present], rtol=1e-6
    )
    out = episode(jax.random.key(2), params)
    assert out["obs"].shape == (EPISODE_STEPS, 6 + 5 * n)
    assert out["reward"].shape == (EPISODE_STEPS,) and out["reward"].dtype == np.float32
    assert out["terminated"].dtype == bool and out["truncated"].dtype == bool
    assert out["final_observation"].shape == out["obs"].shape
    assert np.isfinite(out["obs"]).all() and out["finite"].all()


def test_padded_humans_are_masked_out():
    env, params = crowd_env.make("aggressive")  # one human, two padded slots
    obs, _ = env.reset(jax.random.key(3), params.replace(condition=jnp.asarray(1, jnp.int32)))
    humans = obs[6:].reshape(params.world.max_humans, 5)
    np.testing.assert_array_equal(humans[:, 4], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(humans[1:], 0.0)


def test_commands_are_clipped_to_the_profile_speed(episode):
    _, params = crowd_env.make("cooperative")
    out = episode(jax.random.key(4), params, scale=10.0)  # ten times the top speed
    speed = float(params.sim.robot_max_speed)
    np.testing.assert_allclose(np.linalg.norm(out["obs"][:20, 2:4], axis=-1), speed, rtol=1e-5)
    # the applied velocity moved the robot
    np.testing.assert_allclose(out["obs"][0, 0:2], out["obs"][0, 2:4] * params.world.dt, rtol=1e-5)


def test_vmap_over_keys_and_conditions_equals_one_at_a_time(episode):
    """A batch of mixed conditions (the condition is data of params) under goal actions: each
    environment's first steps are the ones it takes alone."""
    env, params = crowd_env.make("cooperative")
    keys = jax.random.split(jax.random.key(6), 4)
    conditions = jnp.array([0, 1, 2, 0], jnp.int32)
    axes = params.replace(sim=None, scenario=None, condition=0, reward=None)
    axes = axes.replace(max_steps_in_episode=None)

    def first_steps(key, params):
        return _episode(env, params, key, lambda s: crowd_env.goal_action(s, params), 3)

    batched = jax.device_get(
        jax.jit(jax.vmap(first_steps, in_axes=(0, axes)))(
            keys, params.replace(condition=conditions)
        )
    )
    for i in range(4):
        alone = episode(keys[i], params.replace(condition=conditions[i]))
        for name in ("obs", "reward", "gap", "terminated"):
            np.testing.assert_allclose(batched[name][i], alone[name][:3], rtol=1e-5, atol=1e-6)
    assert len({tuple(batched["obs"][i, 0, 6:8]) for i in range(3)}) == 3  # three scenes


def test_new_parameter_values_do_not_retrace(episode):
    _, params = crowd_env.make("cooperative")
    episode(jax.random.key(0), params)
    slower = params.replace(
        sim=params.sim.replace(robot_max_speed=jnp.asarray(0.5, jnp.float32)),
        condition=jnp.asarray(2, jnp.int32),
        reward=params.reward.replace(collision_penalty=jnp.asarray(-1.0, jnp.float32)),
    )
    out = episode(jax.random.key(1), slower)
    assert len(episode.traces) == 1
    speeds = np.linalg.norm(out["obs"][:20, 2:4], axis=-1)
    assert speeds.max() == pytest.approx(0.5, rel=1e-5)


def test_goal_action_reaches_the_goal_in_an_empty_scene(episode):
    """The distracted condition with its walker 100 m away: nobody near the robot's route."""
    _, params = crowd_env.make("distracted")
    far = ScenarioParams(distracted_low=100.0, distracted_high=100.0)
    params = params.replace(scenario=crowd_env.as_arrays(far))
    out = episode(jax.random.key(8), params)
    distance = math.hypot(float(params.scenario.width), float(params.scenario.height))
    step = float(params.sim.robot_max_speed) * params.world.dt
    expected = math.ceil((distance - float(params.sim.goal_tolerance)) / step)  # steps
    done = _first_end(out)
    assert done + 1 == expected
    assert out["terminated"][done] and not out["truncated"][done]
    assert out["success"][done] and not out["collided"][: done + 1].any()
    # +1 at the goal, nothing else (nobody within the discomfort distance)
    assert out["reward"][done] == pytest.approx(1.0)
    assert out["reward"][:done].sum() == 0.0
    # the finished episode's last observation, then a fresh episode back at the start
    final = out["final_observation"][done]
    assert np.linalg.norm(final[4:6]) < float(params.sim.goal_tolerance)
    np.testing.assert_allclose(out["obs"][done, 0:2], 0.0)


def test_goal_action_heads_to_the_goal_and_lands_on_it():
    env, params = crowd_env.make("cooperative")
    _, state = env.reset(jax.random.key(9), params)
    action = crowd_env.goal_action(state, params)
    offset = state.scene.robot_goal - state.world.robot_position
    np.testing.assert_allclose(
        action, offset / jnp.linalg.norm(offset) * params.sim.robot_max_speed, rtol=1e-6
    )
    goal = state.scene.robot_goal
    near = state.replace(world=state.world.replace(robot_position=goal - jnp.array([0.03, 0.04])))
    np.testing.assert_allclose(
        crowd_env.goal_action(near, params), np.array([0.03, 0.04]) / params.world.dt, rtol=1e-4
    )
    on = state.replace(world=state.world.replace(robot_position=goal))
    np.testing.assert_array_equal(crowd_env.goal_action(on, params), 0.0)


def test_a_collision_ends_the_episode_with_the_penalty(episode):
    """Head-on with the aggressive straight walker, which does not avoid the robot."""
    _, params = crowd_env.make("aggressive")
    out = episode(jax.random.key(10), params)
    done = _first_end(out)
    assert out["contact"][done] and out["collided"][done] and out["terminated"][done]
    assert not out["success"][done] and out["gap"][done] < 0
    assert out["reward"][done] == pytest.approx(float(params.reward.collision_penalty))
    assert not out["contact"][:done].any()
    # the discomfort penalty on the way in, as CrowdNav defines it
    gap, reward = out["gap"][:done], out["reward"][:done]
    near = gap < 0.2
    assert near.any()
    np.testing.assert_allclose(reward[near], (gap[near] - 0.2) * 0.5 * params.world.dt, rtol=1e-5)
    np.testing.assert_array_equal(reward[~near], 0.0)


def test_the_time_limit_truncates(episode):
    _, params = crowd_env.make("cooperative")
    limit = params.world.num_steps
    # the robot stands still: the humans pass by (or not); the world's time limit ends it
    out = episode(jax.random.key(11), params, scale=0.0)
    if out["terminated"][:limit].any():  # a human walked into the robot: not this test's case
        pytest.skip("a collision ended the standing robot's episode")
    assert _first_end(out) == limit - 1
    assert out["timeout"][limit - 1] and out["reward"][limit - 1] == 0.0
    # a shorter max_steps_in_episode truncates first
    shorter = params.replace(max_steps_in_episode=jnp.asarray(7, jnp.int32))
    out = episode(jax.random.key(11), shorter, scale=0.0)
    assert _first_end(out) == 6 and out["truncated"][6] and not out["timeout"][6]


def test_the_reward_is_replaceable():
    def progress(transition, params):
        before = transition.previous.world.robot_position - transition.state.scene.robot_goal
        after = transition.state.world.robot_position - transition.state.scene.robot_goal
        return params.reward["scale"] * (jnp.linalg.norm(before) - jnp.linalg.norm(after))

    env, params = crowd_env.make(
        "cooperative", reward=progress, reward_params={"scale": jnp.asarray(2.0)}
    )
    assert env != crowd_env.make("cooperative")[0]
    _, state = env.reset(jax.random.key(12), params)
    action = crowd_env.goal_action(state, params)
    _, _, reward, *_ = env.step(jax.random.key(13), state, action, params)
    expected = 2.0 * float(params.sim.robot_max_speed) * params.world.dt
    assert float(reward) == pytest.approx(expected, rel=1e-5)


def test_crowdnav_reward_on_hand_built_transitions():
    env, params = crowd_env.make("cooperative")
    _, state = env.reset(jax.random.key(14), params)

    def reward(gap, contact=False, success=False, timeout=False):
        after = state.replace(world=state.world.replace(success=success, timeout=timeout))
        transition = crowd_env.Transition(
            state, after, jnp.zeros(2), jnp.asarray(gap), jnp.asarray(contact), 0.1
        )
        return float(crowd_env.crowdnav_reward(transition, params))

    assert reward(1.0) == 0.0
    assert reward(0.1) == pytest.approx((0.1 - 0.2) * 0.5 * 0.1)
    assert reward(0.0) == pytest.approx(-0.2 * 0.5 * 0.1)
    assert reward(-0.1, contact=True) == -0.25
    assert reward(-0.1, contact=True, success=True) == -0.25  # CrowdNav: collision first
    assert reward(0.1, success=True) == 1.0
    assert reward(-0.1, contact=True, timeout=True) == 0.0  # CrowdNav: the time limit first


def test_a_registered_condition_widens_the_crowd():
    env, params = crowd_env.make("circle-crossing-5")
    assert params.world.max_humans == 5
    assert env.observation_space(params).shape == (6 + 5 * 5,)
    obs, state = env.reset(jax.random.key(15), params)
    assert (
        int(state.scene.condition) == int(params.condition) == get_condition("circle-crossing-5").id
    )
    np.testing.assert_array_equal(obs[6:].reshape(5, 5)[:, 4], 1.0)
    np.testing.assert_allclose(obs[0:2], [0.0, -4.0])
    np.testing.assert_allclose(obs[4:6], [0.0, 8.0])


def test_make_refuses_what_it_cannot_build():
    with pytest.raises(ValueError, match="unknown option"):
        crowd_env.make("cooperative", max_humans=5)
    with pytest.raises(ValueError, match="unknown condition"):
        crowd_env.make("nowhere")
    with pytest.raises(ValueError, match="recorded data"):
        crowd_env.make("replay-eth")
    env, params = crowd_env.make(CONDITIONS.index("distracted"), profile="released")
    assert int(params.condition) == 2 and params.world.num_steps == 490
    assert float(params.sim.human_radius) == pytest.approx(0.2)
    assert params.world.end_on_collision
    _, params = crowd_env.make("cooperative", end_on_collision=None)  # the profile's rule
    assert not params.world.end_on_collision


# --- parity with the study's closed loop --------------------------------------------------------


def _mpc_episode(env, params, scene_key, predictor_key, wiring, predictor, config, cost):
    """Drive ``env`` (its public ``reset``/``step``) with the profile's predictor and controller,
    fed as :mod:`crowdjax.rollout` feeds them: positions every control step in a history
    buffer, the history grid every ``history_stride`` steps, a prediction every
    ``steps_per_prediction`` steps (tick ``τ`` with ``fold_in(predictor_key, τ)``), resampled
    to the controller's rollout times. Per-step outputs, time first."""
    controller, weights = wiring.controller, wiring.weights
    rollout_times = jnp.asarray(controller.rollout_times, jnp.float32)
    world = params.world
    _, state = env.reset(scene_key, params)
    scene = state.scene

    def agents(world_state):
        return jnp.concatenate([world_state.robot_position[None], world_state.human_position])

    steps = jnp.arange(1 - config.buffer_length, 1)  # the history before t = 0: the start
    seen = jax.vmap(lambda step: humans_present(scene, step, world))(steps)
    buffer = jnp.broadcast_to(
        agents(state.world), (config.buffer_length, *agents(state.world).shape)
    )
    observed = jnp.concatenate([(steps == 0)[:, None], seen], axis=1)
    samples = jnp.zeros((predictor.num_samples, predictor.pred_len, buffer.shape[1], 2))
    controller_params = ControllerParams(weights, cost)
    plan_state = controller.init_state(controller_params, scene)
    carry = (state, buffer, observed, agents(state.world), samples, plan_state)

    def body(carry, step):
        state, buffer, observed, now, samples, plan_state = carry
        offset = step % config.steps_per_prediction
        tick = step // config.steps_per_prediction
        tick_key = jax.random.fold_in(predictor_key, tick)
        fresh = predictor.predict(
            {},
            tick_key,
            buffer[:: config.history_stride],
            observed[:: config.history_stride],
        )
        samples = jnp.where(offset == 0, fresh, samples)
        now = jnp.where(offset == 0, agents(state.world), now)
        futures = resample_samples(
            now, samples, config.grid_seconds, offset * world.dt + rollout_times
        )
        inputs = ControllerInput(
            robot_position=state.world.robot_position,
            robot_velocity=state.world.robot_velocity,
            goal=scene.robot_goal,
            human_position=state.world.human_position,
            human_velocity=state.world.human_velocity,
            human_valid=humans_present(scene, state.world.step, world),
            human_samples=futures[:, :, 1:],
            ego_samples=futures[:, :, 0],
            robot_radius=jnp.asarray(params.sim.robot_radius, jnp.float32),
            human_radius=jnp.asarray(params.sim.human_radius, jnp.float32),
        )
        plan_key = jax.random.fold_in(jax.random.fold_in(tick_key, CONTROLLER_STREAM), offset)
        decision, plan_state = controller.plan(controller_params, inputs, plan_key, plan_state)
        command = decision.velocity
        obs, new, reward, terminated, truncated, info = env.step(
            jax.random.fold_in(scene_key, step), state, command, params
        )
        present = jnp.concatenate(
            [jnp.ones((1,), bool), humans_present(scene, new.world.step, world)]
        )
        buffer = jnp.concatenate([buffer[1:], agents(new.world)[None]])
        observed = jnp.concatenate([observed[1:], present[None]])
        out = dict(
            info,
            terminated=terminated,
            truncated=truncated,
            robot_position=info["final_observation"][0:2],
        )
        return (new, buffer, observed, now, samples, plan_state), out

    return jax.lax.scan(body, carry, jnp.arange(world.num_steps))[1]


@pytest.mark.slow  # two closed loops compiled (run_trials and the env's): about 40 s of CPU
@pytest.mark.parametrize("end_on_collision", [True, False])
def test_the_mpc_in_the_env_gives_the_trials_of_run_trials(end_on_collision):
    """The profile's cv wiring (predictor + sampling MPC + its weights) driving the env gives
    run_trials' outcome, steps and robot positions for the same scenes and keys."""
    profile = get_profile("crowdjax")
    wiring = profile.wiring("cv")
    predictor = get_predictor("cv", **dict(wiring.options))
    config = profile.trial_config("cv", smoke=True)  # 88 steps: some trials time out
    world = dataclasses.replace(config.world, end_on_collision=end_on_collision)
    config = dataclasses.replace(config, world=world)
    env, params = crowd_env.make(
        "cooperative", num_steps=world.num_steps, end_on_collision=end_on_collision
    )
    assert params.world == world

    conditions = jnp.array([0, 0, 1, 1, 2, 2], jnp.int32)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(5), i))(jnp.arange(6))
    scene_keys, predictor_keys = jax.vmap(jax.random.split, out_axes=1)(keys)
    scenes = jax.vmap(make_scene, in_axes=(0, 0, None, None))(
        scene_keys, conditions, profile.scenario, world
    )
    weights = jax.tree.map(lambda w: jnp.broadcast_to(jnp.asarray(w), (6,)), wiring.weights)
    run = jax.jit(run_trials, static_argnames=("predictor", "config"))
    record = jax.device_get(
        run(
            predictor_keys,
            scenes,
            profile.sim,
            weights,
            profile.cost,
            {},
            predictor=predictor,
            config=config,
        )
    )

    episodes = jax.jit(
        jax.vmap(
            lambda s, p, c: _mpc_episode(
                env, params.replace(condition=c), s, p, wiring, predictor, config, profile.cost
            )
        )
    )
    out = jax.device_get(episodes(scene_keys, predictor_keys, conditions))

    outcomes = []
    for i in range(6):
        ends = out["terminated"][i] | out["truncated"][i]
        steps = int(np.argmax(ends)) + 1 if ends.any() else world.num_steps
        assert ends.any()  # every trial ends within the time limit
        assert steps == int(record.control.world.active[i].sum())
        last = steps - 1
        assert bool(out["success"][i, last]) == bool(record.success[i])
        assert bool(out["collided"][i, last]) == bool(record.collided[i])
        assert bool(out["truncated"][i, last]) == bool(record.timeout[i])
        np.testing.assert_allclose(
            out["robot_position"][i, :steps],
            record.control.world.robot_position[i, :steps],
            atol=1e-5,
        )
        outcomes.append(
            (bool(record.success[i]), bool(record.collided[i]), bool(record.timeout[i]))
        )
    assert len(set(outcomes)) > 1, outcomes  # the comparison covers more than one outcome


@pytest.mark.slow
def test_the_ppo_example_runs_at_smoke_size(tmp_path):
    pytest.importorskip("rejax")
    result = subprocess.run(
        [
            sys.executable,
            str(REPOSITORY / "examples" / "ppo_rejax" / "main.py"),
            "--smoke",
            "--workdir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "policy.msgpack").is_file()
    assert (tmp_path / "config.json").is_file()
    study = json.loads((tmp_path / "results.json").read_text())
    assert set(study) == {"sampling-mpc", "straight-to-goal", "ppo-policy"}
    for arm in study.values():  # a trial reaches the goal or times out (or a collision ends it)
        row = arm["cooperative"]
        assert row["success"] + row["timeout"] <= 1.0
        assert 0.0 <= row["success"] <= 1.0 and 0.0 <= row["collision"] <= 1.0
    # the straight-to-goal robot reaches the goal in some of the smoke trials (8.8 s)
    assert study["straight-to-goal"]["cooperative"]["success"] > 0
