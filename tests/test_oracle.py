"""The known future (crowdjax.sim.future), the oracle predictors and the error dial in the loop."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from crowdjax.config import MpcWeights, ScenarioParams, SimParams, WorldConfig
from crowdjax.evaluate import evaluate, make_device_batch, stack_weights
from crowdjax.predict import get_predictor
from crowdjax.rollout import TrialConfig
from crowdjax.sim import behaviours, scenarios, world
from crowdjax.sim.future import known_future
from crowdjax.types import BehaviourParams, Scene

CONFIG = TrialConfig(world=WorldConfig(num_steps=88))  # 8.8 s, as test_rollout's
CONDITIONS = ["aggressive", "distracted"]
NUM_TRIALS = 3
LEVELS = (0.0, 0.5, 1.0)
WEIGHTS = stack_weights([MpcWeights()] * len(LEVELS))
HORIZON, STRIDE = 12, 4


@functools.partial(jax.jit, static_argnames=("config", "num_steps"))
def _world_run(scene: Scene, config: WorldConfig, num_steps: int):
    """The world under a parked robot: the state before every step and every step's record."""

    def step(state, _):
        new, output = world.world_step(scene, state, jnp.zeros(2), SimParams(), config)
        return new, (state, output)

    _, (states, outputs) = jax.lax.scan(step, world.initial_state(scene), None, length=num_steps)
    return states, outputs


@functools.partial(jax.jit, static_argnames=("config",))
def _futures(scene, states, config):
    return jax.vmap(lambda s: known_future(scene, s, HORIZON, STRIDE, config))(states)


def _expected_known(present_after: np.ndarray, present_now: np.ndarray, kinds) -> np.ndarray:
    """``known (S, J, N)`` from the world's own presence record, for prediction steps ``s``."""
    steps = present_after.shape[0]
    starts = range(steps - HORIZON * STRIDE + 1)
    known = np.zeros((len(starts), HORIZON, present_now.shape[1]), bool)
    for s in starts:
        stayed = present_now[s].copy()
        for j in range(HORIZON):
            stayed &= present_after[s + STRIDE * (j + 1) - 1]
            known[s, j] = stayed
    scripted = [behaviours.REPLAY, behaviours.STRAIGHT_WALKER, behaviours.DISTRACTED_WALKER]
    return known & np.isin(kinds, scripted)[None, None]


def _check_against_world(scene: Scene, config: WorldConfig, num_steps: int):
    states, outputs = jax.device_get(_world_run(scene, config, num_steps))
    positions, known = jax.device_get(_futures(scene, states, config))
    starts = num_steps - HORIZON * STRIDE + 1
    truth = np.stack(
        [
            outputs.human_positions[s + STRIDE - 1 : s + HORIZON * STRIDE : STRIDE]
            for s in range(starts)
        ]
    )  # (S, J, N, 2): after control steps s + 4 j
    present_now = np.concatenate(
        [[np.asarray(world.humans_present(scene, 0, config))], outputs.human_present[:-1]]
    )
    expected = _expected_known(outputs.human_present, present_now, np.asarray(scene.behaviour.kind))
    np.testing.assert_array_equal(known[:starts], expected)
    error = np.where(expected[..., None], np.abs(positions[:starts] - truth), 0.0)
    assert error.max() <= 1e-6
    return known[:starts], states.behaviour.phase[:starts]


@pytest.mark.parametrize("condition", ["aggressive", "distracted"])
def test_known_future_is_the_worlds_trajectory_for_scripted_walkers(condition):
    """Rolled forward from every state of a 10 s trial, the scripted walker's known future is
    where the world itself puts it 0.4 .. 4.8 s later (to 1e-6 m), known at every step (the
    walker is always present); the padded slots are never known."""
    config = WorldConfig(num_steps=100, freeze_when_done=False)
    keys = scenarios.trial_keys(jax.random.key(3), 3)
    condition_id = scenarios.CONDITIONS.index(condition)
    make_scene = jax.jit(scenarios.make_scene, static_argnames="config")  # not op by op
    for key in keys:
        scene = make_scene(key, condition_id, ScenarioParams(), config=config)
        known, phase = _check_against_world(scene, config, 100)
        assert known[:, :, 0].all() and not known[:, :, 1:].any()
        if condition == "distracted":  # the walker turns back inside the checked window
            assert (phase[:, 0] == 0).any() and (phase[:, 0] == 1).any()


def test_known_future_of_replayed_people_who_leave_and_appear():
    """Replayed people are known while present since now: one leaves after its frame 7 (step
    20), one appears at frame 4 (step 8); an ORCA goal seeker is never known."""
    config = WorldConfig(
        max_humans=3,
        num_steps=60,
        replay_length=20,
        replay_stride=4,
        past_frames=2,
        freeze_when_done=False,
    )
    frames = np.arange(config.replay_length, dtype=np.float32)
    trajectory = np.zeros((3, config.replay_length, 2), np.float32)
    trajectory[0] = np.stack([0.1 * frames, 1.0 + 0.02 * frames**2], -1)
    trajectory[1] = np.stack([3.0 - 0.15 * frames, np.sin(frames)], -1)
    present = np.zeros((3, config.replay_length), bool)
    present[0, :8] = True
    present[1, 4:] = True
    present[2, config.past_frames :] = True
    now = trajectory[:, config.past_frames].copy()
    now[2] = [2.0, 2.0]
    params = BehaviourParams(
        kind=jnp.array([behaviours.REPLAY, behaviours.REPLAY, behaviours.GOAL_SEEKER]),
        start=jnp.asarray(now),
        goal=jnp.array([[0.0, 0.0], [0.0, 0.0], [0.0, -2.0]]),
        turn_point=jnp.asarray(now),
        preferred_speed=jnp.full((3,), 0.8),
        trajectory=jnp.asarray(trajectory),
        present=jnp.asarray(present),
    )
    scene = Scene(
        condition=jnp.asarray(scenarios.FIRST_REPLAY),
        human_valid=jnp.ones(3, bool),
        human_position=jnp.asarray(now),
        human_velocity=jnp.zeros((3, 2)),
        behaviour=params,
        robot_position=jnp.array([5.0, 5.0]),
        robot_goal=jnp.array([6.0, 6.0]),
    )
    known, _ = _check_against_world(scene, config, 60)
    assert known[0, :5, 0].all() and not known[0, 5:, 0].any()  # steps 4..20, gone at 24
    assert not known[0, :, 1].any() and known[8, :, 1].all()  # absent now; present from 8
    assert not known[:, :, 2].any()


# --- the oracles in the closed loop ------------------------------------------------------------


@pytest.fixture(scope="module")
def dial_predictor():
    return get_predictor("oracle-blend")._replace(per_setting_params=True)


def _levels(values) -> dict:
    return {"level": jnp.asarray(values, jnp.float32)}


@pytest.fixture(scope="module")
def dial_trials(dial_predictor):
    """``oracle-blend`` at a = 0, 0.5, 1 on the weight axis: 3 trials of aggressive and
    distracted, axes ``(C, W, B)``."""
    return jax.device_get(
        evaluate(dial_predictor, _levels(LEVELS), NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG)
    )


@pytest.fixture(scope="module")
def cv_trials(shared_predictor):
    """CV on the same trials and shapes (every weight setting the same)."""
    cv = shared_predictor("cv")
    return jax.device_get(evaluate(cv, {}, NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG))


def test_blend_of_one_has_zero_online_error_and_zero_does_not(dial_trials):
    oracle = jax.tree.map(lambda x: x[:, LEVELS.index(1.0)], dial_trials)
    assert oracle.finite.all()
    for metric in ("ade_mpc", "ade", "fde_mpc", "fde"):
        values = getattr(oracle, metric)
        assert np.isfinite(values).all() and np.abs(values).max() <= 1e-5, metric
    distracted = CONDITIONS.index("distracted")
    cv = dial_trials.ade_mpc[distracted, LEVELS.index(0.0)]  # a = 0: CV's future
    assert (cv > 0.05).all()  # the turn is not constant velocity
    # The blend's error sits between: at a = 0.5 about half of CV's on a scripted walker.
    half = dial_trials.ade_mpc[distracted, LEVELS.index(0.5)]
    np.testing.assert_allclose(half, 0.5 * cv, rtol=0.3)


@pytest.mark.slow  # compiles CV's closed loop of these shapes
def test_blend_of_zero_is_cv_exactly(dial_trials, cv_trials):
    """a = 0 is the CV future bit for bit: the same decisions, paths and metrics."""
    blend = jax.tree.map(lambda x: x[:, LEVELS.index(0.0)], dial_trials)
    cv = jax.tree.map(lambda x: x[:, 0], cv_trials)
    for field in (
        "success",
        "collision",
        "safety",
        "path_length",
        "time_to_goal",
        "ade_mpc",
        "ade",
        "fde",
        "ade_full",
    ):
        np.testing.assert_array_equal(getattr(blend, field), getattr(cv, field), err_msg=field)


def test_a_new_level_does_not_retrace_and_is_used(dial_predictor, dial_trials):
    batch = make_device_batch(dial_predictor, CONFIG, tuple(jax.devices()))
    compiled = batch._cache_size()
    other = jax.device_get(
        evaluate(dial_predictor, _levels((0.25, 0.5, 1.0)), NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG)
    )
    assert compiled >= 1 and batch._cache_size() == compiled
    np.testing.assert_array_equal(other.safety[:, 1:], dial_trials.safety[:, 1:])
    assert not np.array_equal(other.ade_mpc[:, 0], dial_trials.ade_mpc[:, 0])


@pytest.mark.slow  # compiles the one-level program of its own
def test_levels_on_the_weight_axis_equal_separate_calls(dial_trials):
    """Each level of the dial's one batched call gives the per-trial results of a call with
    that level alone (a plain predictor, params without the setting axis)."""
    blend = get_predictor("oracle-blend")
    one = stack_weights([MpcWeights()])
    for w, level in enumerate(LEVELS):
        alone = jax.device_get(evaluate(blend, _levels(level), NUM_TRIALS, CONDITIONS, one, CONFIG))
        for field in ("success", "safety", "path_length", "ade_mpc", "ade"):
            np.testing.assert_allclose(
                getattr(alone, field)[:, 0], getattr(dial_trials, field)[:, w], atol=1e-5
            )


@pytest.mark.slow  # compiles the oracle's closed loop of its own
def test_oracle_has_zero_online_error_on_non_reactive_humans():
    oracle = get_predictor("oracle")
    trials = jax.device_get(
        evaluate(oracle, {}, NUM_TRIALS, CONDITIONS, stack_weights([MpcWeights()]), CONFIG)
    )
    assert trials.finite.all()
    for metric in ("ade_mpc", "ade", "fde"):
        values = getattr(trials, metric)
        assert np.isfinite(values).all() and np.abs(values).max() <= 1e-5, metric


def test_oracle_noise_is_truth_plus_noise_of_the_level():
    """Known agents: truth plus noise of std ``level`` (per sample, step, agent); the others
    (the robot, agent 0): constant velocity."""
    predictor = get_predictor("oracle-noise", pred_len=6, num_samples=400)
    history = jnp.stack([jnp.array([[0.0, 0.0], [1.0, 1.0]]) + t * 0.1 for t in range(3)])
    future = jnp.broadcast_to(jnp.array([[9.0, 9.0], [5.0, -5.0]]), (6, 2, 2))
    known = jnp.array([[False, True]] * 6)
    samples = predictor.predict(
        {"level": jnp.float32(0.3)}, jax.random.key(0), history, jnp.ones(2, bool), future, known
    )
    samples = np.asarray(samples)
    np.testing.assert_allclose(
        samples[:, :, 0],
        np.broadcast_to(0.2 + 0.1 * np.arange(1, 7)[:, None], (400, 6, 2)),
        rtol=1e-6,
    )
    noise = samples[:, :, 1] - np.array([5.0, -5.0])
    assert abs(noise.mean()) < 0.02 and abs(noise.std() - 0.3) < 0.02


# --- the dial study ----------------------------------------------------------------------------


def test_dial_refuses_reactive_conditions_and_bad_levels(capsys):
    from crowdjax.cli import main

    assert main(["dial", "--conditions", "aggressive,cooperative", "--out", "unused"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "cooperative" in error and "react" in error
    assert main(["dial", "--levels", "0,1.5", "--out", "unused"]) == 2
    assert "[0, 1]" in capsys.readouterr().err


@pytest.mark.slow  # two smoke-size closed loops of their own (the dial's and CV's)
def test_run_dial_writes_the_dial_paired_with_the_predictors(tmp_path):
    """One batched call of the levels; a = 0 is CV with CV's weights on the same trials, so
    its row equals CV's row (its errors to float32 rounding: the batches differ in shape);
    a = 1 has no online error."""
    from crowdjax.dial import DIAL, DIAL_COLUMNS, run_dial

    out = tmp_path / "dial"
    from crowdjax.request import Request

    request = Request(
        out, conditions=["distracted"], predictors=["cv"], num_trials=3, seed=2, smoke=True
    )
    frame = run_dial(request, [0.0, 1.0])
    assert {p.name for p in out.iterdir()} == {"dial.csv", "dial.md", "trials.csv", "dial.png"}
    assert list(frame.columns) == DIAL_COLUMNS and len(frame) == 3
    stored = pd.read_csv(out / "dial.csv")
    np.testing.assert_allclose(stored["safety"], frame["safety"])
    zero, one = (frame[(frame.predictor == DIAL) & (frame.level == a)].iloc[0] for a in (0, 1))
    cv = frame[frame.predictor == "cv"].iloc[0]
    for metric in ("safety", "success", "time_to_goal"):  # the same decisions
        assert zero[metric] == cv[metric], metric
    for metric in ("ade_mpc", "ade"):  # float32 means of other batch shapes: rounding apart
        assert zero[metric] == pytest.approx(cv[metric], rel=1e-6), metric
    assert one["ade_mpc"] <= 1e-5 and cv["ade_mpc"] > 0.05
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 9 and set(trials.trial) == {0, 1, 2}


@pytest.mark.slow  # a replay closed loop of its own (21 padded humans)
def test_oracle_has_zero_online_error_on_replayed_people(data_dir):
    """Replayed people appear and leave; the oracle knows each while present since the
    prediction, exactly the predictions and steps the online error scores."""
    from crowdjax.profiles import get_profile
    from crowdjax.request import load_replay, replay_trial_config, study_params

    profile = get_profile("crowdjax")
    base = profile.trial_config("cv", True)
    data, _ = load_replay(["replay-zara1"], base.world, str(data_dir))
    config = replay_trial_config(base, data)
    trials = jax.device_get(
        evaluate(
            get_predictor("oracle"), {}, 3, ["replay-zara1"], stack_weights([MpcWeights()]),
            config, study_params(profile, data),
        )
    )  # fmt: skip
    assert trials.finite.all() and (trials.steps_count.sum(axis=-1) > 0).all()
    assert np.abs(trials.steps_min).max() <= 1e-5
    assert np.nanmax(np.abs(trials.ade_mpc)) <= 1e-5
