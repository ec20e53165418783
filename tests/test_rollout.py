"""Closed-loop trials, the batched evaluator and the trial metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import CostParams, MpcWeights, SimParams, StudyParams, WorldConfig
from crowdjax.evaluate import evaluate, make_device_batch, stack_weights
from crowdjax.metrics import trial_metrics
from crowdjax.predict import get_predictor
from crowdjax.rollout import ControlRecord, TickRecord, TrialConfig, TrialRecord
from crowdjax.sim.world import StepOutput

CONFIG = TrialConfig(world=WorldConfig(num_steps=88))  # 8.8 s: enough to reach the goal
CONDITIONS = ["cooperative", "aggressive", "distracted"]


SEED = 0
NUM_TRIALS = 3
WEIGHTS = stack_weights(
    [MpcWeights(danger=64.0, personal_space=0.0, consistency=1.0), MpcWeights(danger=4.0)]
)
AGGRESSIVE = CONDITIONS.index("aggressive")


@pytest.fixture(scope="module")
def cvn(shared_predictor):
    return shared_predictor("cvn", num_samples=4)


@pytest.fixture(scope="module")
def cvn_trials(cvn):
    """3 trials of every condition and 2 weight settings with CVN (the shapes of
    :func:`cv_trials`)."""
    return evaluate(cvn, {}, NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG, seed=SEED)


@pytest.fixture(scope="module")
def cv_trials(shared_predictor):
    """``run(sim=None)``: 3 trials of every condition and 2 weight settings with CV, axes
    ``(C, W, B)``. Every call, whatever ``sim``, and
    test_new_weight_values_and_seeds_do_not_retrace run the one compiled batch of these
    shapes: the only closed loop the default run of this module compiles."""

    cv, results = shared_predictor("cv"), {}

    def run(sim=None):
        sim = sim or SimParams()
        if sim not in results:
            study = StudyParams(sim=sim)
            results[sim] = evaluate(
                cv, {}, NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG, study, seed=SEED
            )
        return results[sim]

    return run


@pytest.mark.slow  # compiles two closed loops of its own (the batch's records, one trial)
def test_lockstep_batch_runs_each_trial_as_if_alone(cvn):
    """C x W x B trials run in lockstep in one batch (one tick loop; evaluate gives each
    condition a loop of its own, run_trials takes any mix): each one is the trial run alone,
    with its own scene, key and weights: the same decisions at every step, and the same path
    up to float rounding (XLA vectorises a batch differently). This caught XLA
    miscomputing a gather fused into the MPC costs at batch sizes above 4 (see
    :func:`crowdjax.predict.resample.resample_future`)."""
    from crowdjax.evaluate import scene_and_key, trial_record
    from crowdjax.rollout import run_trials

    study = StudyParams()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(SEED), i))(jnp.arange(3))
    settings = [(c, w, t) for c in range(len(CONDITIONS)) for w in range(2) for t in range(3)]
    conditions, weight_index, trials = (jnp.asarray(column) for column in zip(*settings))

    @jax.jit
    def lockstep(keys, conditions, trials, weights):  # conditions and weights in one batch
        scenes, predictor_keys = jax.vmap(lambda c, t: scene_and_key(keys[t], c, study, CONFIG))(
            conditions, trials
        )
        return run_trials(
            predictor_keys, scenes, study.sim, weights, study.cost, {}, predictor=cvn, config=CONFIG
        )

    alone = jax.jit(lambda key, c, w: trial_record(cvn, CONFIG, {}, key, c, w, study)[1])
    weights = jax.tree.map(lambda x: x[weight_index], WEIGHTS)
    batch = jax.device_get(lockstep(keys, conditions, trials, weights))  # sliced on the host
    host_weights = jax.device_get(WEIGHTS)
    for p, (c, w, t) in enumerate(settings):
        setting = jax.tree.map(lambda x, w=w: x[w], host_weights)
        record = jax.device_get(alone(keys[t], np.int32(c), setting))
        mine = jax.tree.map(lambda x, p=p: x[p], batch)
        np.testing.assert_array_equal(mine.ticks.positions[0], record.ticks.positions[0])
        np.testing.assert_array_equal(mine.control.choice, record.control.choice)
        np.testing.assert_allclose(
            mine.control.world.robot_position, record.control.world.robot_position, atol=1e-4
        )
        np.testing.assert_allclose(
            mine.control.world.human_positions, record.control.world.human_positions, atol=1e-4
        )
    # The weights reach their own trials: the two settings of one scene choose differently.
    choices = np.asarray(batch.control.choice).reshape(len(CONDITIONS), 2, 3, -1)
    assert (choices[:, 0] != choices[:, 1]).any()


def test_paired_trials_share_scenes_across_weights(cv_trials):
    """The aggressive human ignores the robot: its path depends on the trial key only."""
    cv = cv_trials()
    # Same trial keys give the same scene: the first prediction tick sees identical positions,
    # so the distances robot-human at t = 0 agree, whatever the weights.
    np.testing.assert_allclose(
        cv.distance[AGGRESSIVE, 0, :, 0], cv.distance[AGGRESSIVE, 1, :, 0], rtol=1e-6
    )
    assert not np.allclose(cv.distance[AGGRESSIVE, 0, 0, 0], cv.distance[AGGRESSIVE, 0, 1, 0])


@pytest.mark.slow  # compiles the CVN closed loop (the default run compiles CV's alone)
def test_paired_trials_share_scenes_across_predictors(cvn_trials, cv_trials):
    """The aggressive human ignores the robot: its path depends on the trial key only."""
    cv = cv_trials()
    cvn = cvn_trials
    # Same trial keys give the same scene: the first prediction tick sees identical positions,
    # so the distances robot-human at t = 0 agree, whatever the predictor and the weights.
    for w in range(2):
        np.testing.assert_allclose(
            cv.distance[AGGRESSIVE, 0, :, 0], cvn.distance[AGGRESSIVE, w, :, 0], rtol=1e-6
        )
    assert not np.allclose(cv.distance[AGGRESSIVE, 0, 0, 0], cv.distance[AGGRESSIVE, 0, 1, 0])


def test_new_weight_values_and_seeds_do_not_retrace(shared_predictor):
    """The program ``evaluate`` runs (one chunk of 3 trials per device, 3 conditions and 2
    weight settings: the shapes of ``cv_trials``' calls, compiled once for all)."""
    devices = tuple(jax.devices())
    batch = make_device_batch(shared_predictor("cv"), CONFIG, devices)
    trials = jnp.arange(NUM_TRIALS * len(devices)).reshape(len(devices), NUM_TRIALS)
    conditions = jnp.arange(len(CONDITIONS))
    first = batch({}, jax.random.key(0), trials, conditions, WEIGHTS, StudyParams())
    compiled = batch._cache_size()  # other tests may have called it with these shapes first
    second = batch(
        {},
        jax.random.key(5),
        trials,
        conditions,
        stack_weights([MpcWeights(goal=0.5, danger=9.0), MpcWeights(consistency=2.0)]),
        StudyParams(cost=CostParams(danger_scale=0.3)),
    )
    assert compiled >= 1 and batch._cache_size() == compiled
    assert first.safety.shape == second.safety.shape == (len(devices), 3, 2, NUM_TRIALS)
    assert not np.array_equal(first.safety, second.safety)  # the new values were used


def test_evaluate_returns_host_arrays_computed_or_stored(cv_trials, shared_predictor, tmp_path):
    """Every field of ``evaluate``'s result is a numpy array (the chunks came to the host once),
    and so is a rerun's that reads every chunk back from its store, with the same values."""
    from crowdjax.io import ChunkFolder

    def host_leaves(metrics):
        leaves = jax.tree.leaves(metrics)
        assert leaves and all(type(x) is np.ndarray for x in leaves), {type(x) for x in leaves}
        return leaves

    computed = cv_trials()
    store = ChunkFolder(tmp_path)
    cv = shared_predictor("cv")
    first = evaluate(cv, {}, NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG, seed=SEED, store=store)
    assert list(tmp_path.glob("*.npz"))
    resumed = evaluate(cv, {}, NUM_TRIALS, CONDITIONS, WEIGHTS, CONFIG, seed=SEED, store=store)
    for a, b, c in zip(*map(host_leaves, (computed, first, resumed)), strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(b, c)


def test_closed_loop_invariants_over_conditions(cv_trials):
    metrics = cv_trials()
    assert bool(metrics.finite.all())
    speed = np.asarray(metrics.mean_speed)
    assert (speed <= 0.8 + 1e-5).all() and (speed > 0.5).all()
    # Success means the robot covered at least start-to-goal minus the tolerance.
    success = np.asarray(metrics.success)
    assert success.any()
    assert (np.asarray(metrics.path_length)[success] >= np.hypot(3.6, 4.5) - 0.3 - 1e-3).all()
    time = np.asarray(metrics.time_to_goal)
    assert np.isnan(time[~success]).all() and (time[success] >= 6.5).all()
    assert np.isfinite(np.asarray(metrics.ade)).all()
    # Collision flag agrees with Safety below zero.
    np.testing.assert_array_equal(np.asarray(metrics.collision), np.asarray(metrics.safety) < 0)


def _hand_built_trial(leaves_after: int | None = None):
    """Robot walks +x at 1 m/s for 8 steps of 0.1 s from the origin; one human stands at
    (0.4, 1.0); the predictor (1 sample, 2 steps of 0.4 s) says the human stays put, except
    0.5 m off in +y in the first prediction (made from one observed position) and 0.3 m off in
    the second; the robot is predicted to stand still. ``leaves_after``: the human is in the
    scene for that many control steps only (a replayed person walking out)."""
    steps, ticks, horizon = 12, 3, 2
    dt = 0.1
    active = jnp.arange(steps) < 8
    robot = jnp.stack([dt * jnp.minimum(jnp.arange(1, steps + 1), 8), jnp.zeros(steps)], -1)
    human = jnp.broadcast_to(jnp.array([0.4, 1.0]), (steps, 1, 2))
    distance = jnp.linalg.norm(robot - human[:, 0], axis=-1)
    velocity = jnp.where(active[:, None], jnp.array([1.0, 0.0]), 0.0)
    world = StepOutput(
        robot,
        velocity,
        human,
        distance,
        active,
        ~active,
        jnp.ones(steps, bool),
        jnp.zeros((steps, 1), bool),
        (jnp.arange(1, steps + 1) <= (leaves_after or steps))[:, None],
    )
    tick_robot = jnp.stack([dt * jnp.minimum(4 * jnp.arange(ticks), 8), jnp.zeros(ticks)], -1)
    positions = jnp.stack([tick_robot, jnp.broadcast_to(jnp.array([0.4, 1.0]), (ticks, 2))], 1)
    samples = jnp.broadcast_to(positions[:, None, None], (ticks, 1, horizon, 2, 2))
    samples = samples.at[0, :, :, 1, 1].add(0.5).at[1, :, :, 1, 1].add(0.3)
    record = TrialRecord(
        ControlRecord(world, jnp.zeros(steps, jnp.int32), velocity),
        TickRecord(positions, samples, 4 * jnp.arange(ticks), jnp.array([[1, 1], [2, 2], [3, 3]])),
        jnp.asarray(True),
        jnp.asarray(False),
        jnp.asarray(False),
    )

    class Scene:
        robot_position = jnp.zeros(2)
        human_position = jnp.array([[0.4, 1.0]])
        human_valid = jnp.array([True])

    return record, Scene


def test_metrics_on_a_hand_built_trial():
    record, scene = _hand_built_trial()

    @jax.jit  # one program for the three scoring windows (op by op, it compiles every op)
    def three_windows(record):
        return [trial_metrics(record, scene, 0.3, 0.3, 0.1, 4, 1, w) for w in (0.8, 0.7, 0.9)]

    metrics, narrow, short = jax.device_get(three_windows(record))
    # Closest approach at x = 0.4: distance 1.0, minus both radii.
    np.testing.assert_allclose(metrics.safety, 0.4, rtol=1e-6)
    np.testing.assert_allclose(metrics.time_to_goal, 0.8, rtol=1e-6)
    np.testing.assert_allclose(metrics.path_length, 0.8, rtol=1e-5)
    np.testing.assert_allclose(metrics.mean_speed, 1.0, rtol=1e-6)
    # Prediction 0 has one observed position: never scored. Prediction 1 (step 4): its first
    # step (step 8) is inside the trial, its second (step 12) is not; prediction 2 starts at
    # the end. So the MPC horizon (1 step) scores prediction 1 alone, and the full horizon
    # (2 steps) has no prediction: ADE and FDE come from the same (empty) set.
    np.testing.assert_allclose(metrics.ade_mpc, 0.3, rtol=1e-5)
    np.testing.assert_allclose(metrics.fde_mpc, 0.3, rtol=1e-5)
    assert np.isnan(metrics.ade) and np.isnan(metrics.fde)
    np.testing.assert_array_equal(metrics.steps_count, [1, 0])
    np.testing.assert_allclose(metrics.steps_min[0], 0.3, rtol=1e-5)
    # Ego: predicted to stand still at x = 0.4; it was at 0.8 at step 8.
    np.testing.assert_allclose(metrics.ego_steps_min[0], 0.4, rtol=1e-5)
    assert not bool(metrics.collision)
    # A scoring window that ends before prediction 1's horizon (0.4 + 0.4 s) scores nothing.
    assert np.isnan(narrow.ade_mpc)
    np.testing.assert_array_equal(narrow.steps_count, [1, 0])  # per-step sums keep everything
    # A trial that ended (step 8) before the window (0.9 s) has no per-trial error.
    assert np.isnan(short.ade_mpc) and np.isnan(short.ego_ade)


def test_a_person_who_left_is_not_scored_after_leaving():
    """The hand-built trial with the human gone after step 6: prediction 1 (step 4) has its
    truth at step 8, when the human is no longer there; it is not scored, the robot still is,
    and the human no longer counts for Safety once gone (min_distance is the world's)."""
    record, scene = _hand_built_trial(leaves_after=6)
    score = jax.jit(lambda record: trial_metrics(record, scene, 0.3, 0.3, 0.1, 4, 1, 0.8))
    metrics = jax.device_get(score(record))
    np.testing.assert_array_equal(metrics.steps_count, [0, 0])
    assert np.isnan(metrics.ade_mpc)
    np.testing.assert_allclose(metrics.ego_steps_min[0], 0.4, rtol=1e-5)
    assert not bool(metrics.prediction_valid.any())


@pytest.mark.parametrize("num_trials", [0, -3])
def test_evaluate_rejects_empty_batches(num_trials):
    with pytest.raises(ValueError, match="num_trials"):
        evaluate(
            get_predictor("cv"),
            {},
            num_trials,
            CONDITIONS[:1],
            stack_weights([MpcWeights()]),
            CONFIG,
        )


def test_unknown_condition_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown condition 'crowded'"):
        evaluate(get_predictor("cv"), {}, 2, ["crowded"], stack_weights([MpcWeights()]), CONFIG)
    with pytest.raises(ValueError, match="no condition given"):
        evaluate(get_predictor("cv"), {}, 2, [], stack_weights([MpcWeights()]), CONFIG)


def test_one_setting_of_scalars_is_one_weight_setting():
    from crowdjax.evaluate import as_settings

    one = MpcWeights(danger=64.0)
    for a, b in zip(jax.tree.leaves(as_settings(one)), jax.tree.leaves(stack_weights([one]))):
        assert a.shape == (1,) and np.array_equal(a, b)
    assert as_settings(WEIGHTS) is WEIGHTS


def test_cv_online_error_on_the_straight_walker_is_near_zero(cv_trials):
    """The aggressive walker is straight and non-reactive: CV, scored only on predictions made
    from a real history (two observed positions), is nearly exact at every horizon."""
    metrics = jax.tree.map(lambda x: x[AGGRESSIVE], cv_trials())  # both weight settings
    for name in ("ade", "fde", "ade_mpc", "fde_mpc"):
        values = np.asarray(getattr(metrics, name))
        assert np.isfinite(values).all() and (values < 0.1).all(), (name, values)


def test_per_trial_errors_do_not_depend_on_how_long_the_trial_lasted(cv_trials):
    """A tighter goal tolerance makes every trial last longer with the same robot path until
    the old end (the plan does not read the tolerance): the per-trial errors stay the same."""

    short, long = (
        jax.tree.map(lambda x: x[AGGRESSIVE], cv_trials(SimParams(goal_tolerance=tolerance)))
        for tolerance in (0.3, 0.05)
    )
    assert (np.asarray(long.time_to_goal) > np.asarray(short.time_to_goal)).all()
    for name in ("ade", "fde", "ade_mpc", "fde_mpc", "ade_mean"):
        np.testing.assert_array_equal(getattr(long, name), getattr(short, name), err_msg=name)
