"""The sgan-crowd condition: humans walk one sample of a crowd model 0.4 s ahead every tick."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import StudyParams, WorldConfig
from crowdjax.mpc.controller import StraightToGoalWeights, straight_to_goal
from crowdjax.predict import get_predictor, load_params
from crowdjax.request import replay_trial_config
from crowdjax.rollout import CROWD_STREAM, TrialConfig, run_trials
from crowdjax.sim import behaviours, scenarios

NUM_TRIALS = 3
BASE = TrialConfig(world=WorldConfig(num_steps=40), controller=straight_to_goal())


def _crowd_trials(crowd, crowd_params):
    config = replay_trial_config(BASE, None, crowd)
    study = StudyParams()
    sim = study.sim.replace(crowd=crowd_params)
    keys = scenarios.trial_keys(jax.random.key(5), NUM_TRIALS)
    make = jax.jit(  # compiled, not op by op
        jax.vmap(
            lambda k: scenarios.make_scene(k, scenarios.MODEL_CROWD, study.scenario, config.world)
        )
    )
    scenes = make(keys)
    weights = jax.tree.map(lambda x: jnp.full((NUM_TRIALS,), x), StraightToGoalWeights())
    run = jax.jit(run_trials, static_argnames=("predictor", "config"))
    cv = get_predictor("cv")
    records = run(keys, scenes, sim, weights, study.cost, {}, predictor=cv, config=config)
    return jax.device_get((keys, scenes, records, config))


def test_a_constant_velocity_crowd_walks_on_from_its_past():
    """With constant velocity as the crowd model, each human keeps walking straight at the
    velocity of its recorded past (towards its corner at its preferred speed)."""
    _, scenes, records, config = _crowd_trials(get_predictor("cv"), {})
    assert config.world.past_frames == 8
    for trial in range(NUM_TRIALS):
        scene = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], scenes)
        world = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], records.control.world)
        assert (scene.behaviour.kind[:3] == behaviours.MODEL_WALKER).all()
        end = int(world.active.sum())
        seconds = np.arange(1, end + 1)[:, None, None] * config.world.dt
        expected = scene.human_position[None] + seconds * scene.human_velocity[None]
        np.testing.assert_allclose(world.human_positions[:end], expected, atol=2e-5)
        speed = np.linalg.norm(scene.human_velocity, axis=-1)
        np.testing.assert_allclose(speed, scene.behaviour.preferred_speed, rtol=1e-5)
        # the past they came with: straight, behind them
        past = scene.behaviour.trajectory[:, : config.world.past_frames]
        steps = np.diff(past, axis=1)
        np.testing.assert_allclose(steps, np.broadcast_to(steps[:, :1], steps.shape), atol=1e-5)


@pytest.mark.slow  # compiles the closed loop with an S-GAN crowd
def test_an_sgan_crowd_walks_to_its_own_sample_every_tick():
    """Every tick, each human ends the tick where one S-GAN sample (key fold_in(fold_in(key,
    tick), CROWD_STREAM)) put it 0.4 s ahead, from everyone's history (the robot's too)."""
    from crowdjax.request import default_checkpoint

    crowd = get_predictor("sgan-1", checkpoint=default_checkpoint())
    params = load_params(crowd, default_checkpoint(), jax.random.key(0))
    keys, scenes, records, config = _crowd_trials(crowd, params)
    stride = config.history_stride
    checked = 0
    for trial in range(NUM_TRIALS):
        record = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], records)
        scene = jax.tree.map(lambda x, t=trial: np.asarray(x)[t], scenes)
        world, ticks = record.control.world, record.ticks
        end = int(world.active.sum())
        # positions on the history grid: the recorded past, then the ticks' positions
        past = np.concatenate(
            [
                np.zeros((config.world.past_frames, 1, 2)),
                scene.behaviour.trajectory[:, :-1].swapaxes(0, 1),
            ],
            axis=1,
        )[: config.world.past_frames]
        grid = np.concatenate([past, ticks.positions[: end // stride]], axis=0)
        seen = np.ones(grid.shape[:2], bool)
        seen[: config.world.past_frames, 0] = False  # the robot has no past
        for tick in range(end // stride):
            now = config.world.past_frames + tick
            history = grid[now - config.history_length + 1 : now + 1]
            valid = seen[now - config.history_length + 1 : now + 1]
            key = jax.random.fold_in(jax.random.fold_in(keys[trial], tick), CROWD_STREAM)
            sample = np.asarray(crowd.predict(params, key, history, valid))[0, 0, 1:]
            after = world.human_positions[stride * (tick + 1) - 1]
            np.testing.assert_allclose(after[:3], sample[:3], atol=1e-4)
            checked += 1
    assert checked >= 2 * NUM_TRIALS
