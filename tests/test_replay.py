"""Replay conditions in the closed loop: the recorded people move exactly as in the data, and
constant velocity's online error on a replay equals its offline ADE/FDE on the same frames and
pedestrians (nobody reacts to the robot, so the two protocols see the same futures)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import StudyParams, WorldConfig
from crowdjax.data.eth_ucy import load_split, read_file, split_files
from crowdjax.metrics import online_prediction_errors
from crowdjax.mpc.controller import StraightToGoalWeights, straight_to_goal
from crowdjax.offline import evaluate_windows
from crowdjax.predict import get_predictor
from crowdjax.request import load_replay, replay_trial_config
from crowdjax.rollout import TrialConfig, run_trials
from crowdjax.sim import scenarios

SCENE = "zara1"
NUM_TRIALS = 6
# 8 s: the straight-to-goal robot walks its 6 m route in about 7.5 s, so every trial holds
# predictions whose 12 steps (4.8 s) end inside it.
CONFIG = TrialConfig(world=WorldConfig(num_steps=80), controller=straight_to_goal())
CV = get_predictor("cv")


@pytest.fixture(scope="module")
def replayed(data_dir):
    """Six replay-zara1 trials of the straight-to-goal robot with constant velocity."""
    data, (table,) = load_replay([f"replay-{SCENE}"], CONFIG.world, str(data_dir))
    config = replay_trial_config(CONFIG, data)
    study = StudyParams()
    scenario = study.scenario.replace(replay=data)
    condition = scenarios.CONDITIONS.index(f"replay-{SCENE}")
    keys = scenarios.trial_keys(jax.random.key(3), NUM_TRIALS)
    scenes = jax.jit(  # compiled, not op by op
        jax.vmap(lambda k: scenarios.make_scene(k, condition, scenario, config.world))
    )(keys)
    weights = jax.tree.map(lambda x: jnp.full((NUM_TRIALS,), x), StraightToGoalWeights())
    run = jax.jit(run_trials, static_argnames=("predictor", "config"))
    records = run(keys, scenes, study.sim, weights, study.cost, {}, predictor=CV, config=config)
    return jax.device_get((table, scenes, records, config))


def _window_of(table, scene) -> int:
    """The table window a trial's scene replays (its trajectory is that window's)."""
    matches = [
        w
        for w in range(table.num_windows)
        if np.array_equal(table.positions[w], np.asarray(scene.behaviour.trajectory))
    ]
    assert len(matches) == 1
    return matches[0]


def _trial(tree, index):
    return jax.tree.map(lambda x: np.asarray(x)[index], tree)


def _recorded_rows(data_dir):
    rows = {}
    for path in split_files(str(data_dir), SCENE, "test"):
        for frame, ped, x, y in read_file(path):
            rows[(path.name, int(frame), int(ped))] = (x, y)
    return rows


def test_replayed_people_are_where_the_data_says_at_every_frame(replayed, data_dir):
    table, scenes, records, config = replayed
    rows = _recorded_rows(data_dir)
    stride, past = config.world.replay_stride, config.world.past_frames
    checked = 0
    for trial in range(NUM_TRIALS):
        scene, record = _trial(scenes, trial), _trial(records, trial)
        window = _window_of(table, scene)
        world = record.control.world
        for step in range(stride, int(world.active.sum()) + 1, stride):
            frame = past + step // stride
            for slot in np.flatnonzero(table.present[window, :, frame]):
                ped = table.pedestrians[window, slot, frame]
                frame_id = table.start_frames[window] + 10 * frame
                expected = rows[(table.sources[window], frame_id, ped)]
                np.testing.assert_allclose(
                    world.human_positions[step - 1, slot], expected, rtol=0, atol=1e-5
                )
                checked += 1
            # Only the people present then count for Safety (min_distance).
            here = world.human_present[step - 1]
            np.testing.assert_array_equal(here, table.present[window, :, frame])
            if here.any():
                distance = np.linalg.norm(
                    world.human_positions[step - 1, here] - world.robot_position[step - 1], axis=-1
                )
                np.testing.assert_allclose(world.min_distance[step - 1], distance.min(), rtol=1e-6)
    assert checked > 200


def test_people_appear_and_leave_as_recorded(replayed):
    """Some trial holds a person who enters after t = 0 and one who leaves before the end;
    the predictor sees a newcomer only from its first frame (observed run counts from there)."""
    table, scenes, records, config = replayed
    stride, past = config.world.replay_stride, config.world.past_frames
    entered = left = 0
    for trial in range(NUM_TRIALS):
        window = _window_of(table, _trial(scenes, trial))
        record_of_trial = _trial(records, trial)
        ticks, end = record_of_trial.ticks, record_of_trial.control.world.active.sum()
        present = table.present[window]
        for record, step in enumerate(ticks.step[ticks.step < end]):
            frame = past + step // stride
            for slot in range(present.shape[0]):
                run = 0
                while run < config.history_length and present[slot, frame - run]:
                    run += 1
                assert ticks.observed[record, 1 + slot] == run
        last = past + config.world.num_steps // stride
        entered += int((~present[:, past] & present[:, past + 1 : last + 1].any(axis=1)).sum())
        left += int((present[:, past] & ~present[:, last]).sum())
    assert entered > 0 and left > 0


def test_online_cv_error_on_a_replay_equals_its_offline_ade_fde(replayed, data_dir):
    table, scenes, records, config = replayed
    offline_windows = load_split(str(data_dir), SCENE, "test")
    offline = jax.device_get(
        evaluate_windows(CV, {}, offline_windows, jax.random.key(0), batch_size=256)
    )
    # Offline rows are the windows' pedestrians in increasing id order, window after window.
    rows = _recorded_rows(data_dir)
    offline_index, row = {}, 0
    for source, start, window in zip(
        offline_windows.sources, offline_windows.start_frames, offline_windows.windows
    ):
        frames = int(start) + 10 * np.arange(window.shape[0])
        peds = sorted(
            ped
            for (name, frame, ped) in rows
            if name == source.split("/")[-1] and frame == frames[0]
            if all((name, int(f), ped) in rows for f in frames)
        )
        assert len(peds) == window.shape[1]
        for ped in peds:
            offline_index[(source.split("/")[-1], int(start), ped)] = row
            row += 1
    assert row == len(offline.ade_per_agent)

    stride, past = config.world.replay_stride, config.world.past_frames
    compared = 0
    for trial in range(NUM_TRIALS):
        scene, record = _trial(scenes, trial), _trial(records, trial)
        window = _window_of(table, scene)
        world = record.control.world
        truth = np.concatenate(
            [
                np.concatenate([scene.robot_position[None], scene.human_position])[None],
                np.concatenate([world.robot_position[:, None], world.human_positions], axis=1),
            ]
        )
        present = np.concatenate([record.ticks.observed[:1, 1:] > 0, world.human_present])
        present = np.concatenate([np.ones((len(present), 1), bool), present], axis=1)
        agents = np.ones(truth.shape[1], bool)
        errors, available = jax.device_get(
            online_prediction_errors(
                truth, present, record.ticks, stride, world.active.sum(), agents
            )
        )
        for index, step in enumerate(record.ticks.step):
            frame = past + step // stride
            first_frame = table.start_frames[window] + 10 * (frame - 7)
            for slot in range(table.num_slots):
                ped = table.pedestrians[window, slot, frame]
                key = (table.sources[window], int(first_frame), int(ped))
                if ped < 0 or key not in offline_index or not available[index, :, 1 + slot].all():
                    continue
                online = errors[index, 0, :, 1 + slot]
                np.testing.assert_allclose(
                    online.mean(), offline.ade_per_agent[offline_index[key]], atol=1e-5
                )
                np.testing.assert_allclose(
                    online[-1], offline.fde_per_agent[offline_index[key]], atol=1e-5
                )
                compared += 1
    assert compared >= 20


def test_replay_needs_its_data():
    from crowdjax.evaluate import evaluate, stack_weights

    with pytest.raises(ValueError, match="replay"):
        evaluate(
            CV,
            {},
            2,
            ["replay-eth"],
            stack_weights([StraightToGoalWeights()]),
            dataclasses.replace(CONFIG),
        )


def test_the_robot_never_starts_inside_a_person(data_dir):
    """Over 300 trial keys of the densest scene the chosen start keeps the clearance (1 m)
    from everyone present at t = 0, the fallback (the clearest of 16 routes) included."""
    data, _ = load_replay(["replay-univ"], CONFIG.world, str(data_dir))
    config = replay_trial_config(CONFIG, data)
    scenario = StudyParams().scenario.replace(replay=data)
    condition = scenarios.CONDITIONS.index("replay-univ")
    keys = scenarios.trial_keys(jax.random.key(0), 300)
    scenes = jax.jit(
        jax.vmap(lambda k: scenarios.make_scene(k, condition, scenario, config.world))
    )(keys)
    here = np.asarray(scenes.behaviour.present[:, :, config.world.past_frames])
    offset = np.asarray(scenes.human_position) - np.asarray(scenes.robot_position)[:, None]
    clearance = np.where(here, np.linalg.norm(offset, axis=-1), np.inf).min(axis=1)
    assert clearance.min() > 0.6  # never in contact (radii 0.3 + 0.3)
    assert (clearance >= scenario.start_clearance).mean() > 0.99
    route = np.linalg.norm(np.asarray(scenes.robot_goal - scenes.robot_position), axis=-1)
    np.testing.assert_allclose(route, scenario.route_length, rtol=1e-5)


def test_a_batch_without_goal_seekers_skips_orca_and_gets_the_same_trials(replayed):
    """``WorldConfig.reactive_humans=False`` (what a study of non-reactive conditions runs):
    ORCA is not computed, and every record equals the one computed with it."""
    table, scenes, records, config = replayed
    study = StudyParams()
    skipping = dataclasses.replace(
        config, world=dataclasses.replace(config.world, reactive_humans=False)
    )
    keys = scenarios.trial_keys(jax.random.key(3), NUM_TRIALS)
    weights = jax.tree.map(lambda x: jnp.full((NUM_TRIALS,), x), StraightToGoalWeights())
    run = jax.jit(run_trials, static_argnames=("predictor", "config"))
    again = run(keys, scenes, study.sim, weights, study.cost, {}, predictor=CV, config=skipping)
    for a, b in zip(jax.tree.leaves(jax.device_get(again)), jax.tree.leaves(records)):
        np.testing.assert_array_equal(a, b)
