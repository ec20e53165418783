"""Social-navigation metrics (crowdjax.metrics, its last section) on hand-built cases with known
answers, and the robot-free counterfactual behind human_delay / human_detour."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax import metrics
from crowdjax.config import MpcWeights, SimParams, StudyParams, WorldConfig
from crowdjax.evaluate import evaluate, scene_and_key, stack_weights
from crowdjax.rollout import TrialConfig
from crowdjax.sim.world import humans_without_robot, initial_state, world_step

INF = np.inf


def test_spl_is_straight_distance_over_the_longer_path_and_zero_without_success():
    start, goal = jnp.zeros(2), jnp.array([3.0, 4.0])  # 5 m apart
    np.testing.assert_allclose(metrics.spl(True, start, goal, 10.0), 0.5, rtol=1e-6)
    np.testing.assert_allclose(metrics.spl(True, start, goal, 6.25), 0.8, rtol=1e-6)
    # a path shorter than the straight distance (the goal tolerance): 1, never more
    np.testing.assert_allclose(metrics.spl(True, start, goal, 4.7), 1.0, rtol=1e-6)
    assert float(metrics.spl(False, start, goal, 5.0)) == 0.0


def test_path_irregularity_averages_heading_error_over_moving_active_steps():
    positions = jnp.zeros((5, 2))  # the goal is straight along +x from every position
    velocity = jnp.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])
    active = jnp.array([True, True, True, True, False])  # the last (pi / 2) is after the end
    goal = jnp.array([2.0, 0.0])
    # angles 0, pi/2, pi; the standing step is left out, the inactive step too
    value = metrics.path_irregularity(positions, velocity, goal, active)
    np.testing.assert_allclose(value, math.pi / 2, rtol=1e-6)
    # 45 degrees off from a moved position: to the goal (2, 0) from (1, 1) is (1, -1)
    one = metrics.path_irregularity(
        jnp.array([[1.0, 1.0]]), jnp.array([[1.0, 0.0]]), goal, jnp.array([True])
    )
    np.testing.assert_allclose(one, math.pi / 4, rtol=1e-6)
    still = metrics.path_irregularity(positions, jnp.zeros((5, 2)), goal, active)
    assert np.isnan(still)


def test_space_fractions_count_steps_with_a_present_human_inside_the_zone():
    edge = jnp.array([[2.0, 0.3], [1.0, 5.0], [0.1, 0.1], [3.0, 3.0], [0.0, 0.0]])
    present = jnp.array([[True, False], [True, True], [False, False], [True, True], [True, True]])
    active = jnp.array([True, True, True, True, False])
    # personal (1.2 m): step 1 (human 0 at 1.0); step 0's 0.3 m is an absent human; step 2
    # nobody present; step 4 inactive -> 1 of 4
    np.testing.assert_allclose(metrics.space_fraction(edge, present, active, 1.2), 0.25)
    np.testing.assert_allclose(metrics.space_fraction(edge, present, active, 0.45), 0.0)
    everyone = jnp.ones_like(present)
    np.testing.assert_allclose(metrics.space_fraction(edge, everyone, active, 0.45), 0.5)


@pytest.mark.parametrize(
    "offset, relative_velocity, expected",
    [
        ((5.0, 0.0), (-2.0, 0.0), (5.0 - 0.6) / 2.0),  # head-on, closing at 2 m/s
        ((5.0, 0.3), (-2.0, 0.0), (5.0 - math.sqrt(0.6**2 - 0.3**2)) / 2.0),  # off-centre
        ((5.0, 1.0), (-2.0, 0.0), INF),  # passes 1 m wide of a 0.6 m contact
        ((5.0, 0.0), (2.0, 0.0), INF),  # parting
        ((5.0, 0.0), (0.0, 0.0), INF),  # same velocity
        ((0.5, 0.0), (2.0, 0.0), 0.0),  # already in contact
    ],
)
def test_time_to_collision_by_hand(offset, relative_velocity, expected):
    value = metrics.time_to_collision(jnp.array(offset), jnp.array(relative_velocity), 0.6)
    np.testing.assert_allclose(value, expected, rtol=1e-5)


def test_min_time_to_collision_takes_the_smallest_present_active_and_caps_at_the_limit():
    robot = jnp.zeros((3, 2))
    robot_velocity = jnp.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    humans = jnp.array([[[4.0, 0.0], [2.0, 0.0]], [[4.0, 0.0], [1.0, 0.0]], [[1.0, 0.0]] * 2])
    human_velocity = jnp.zeros((3, 2, 2))
    contact = jnp.array([0.6, 0.6])
    active = jnp.array([True, True, False])
    present = jnp.array([[True, False], [True, False], [True, True]])
    # human 0, step 0 or 1: (4 - 0.6) / 1; human 1 (nearer) is absent; step 2 inactive
    value = metrics.min_time_to_collision(
        robot, robot_velocity, humans, human_velocity, present, contact, active, 30.0
    )
    np.testing.assert_allclose(value, 3.4, rtol=1e-6)
    standing = metrics.min_time_to_collision(
        robot, jnp.zeros((3, 2)), humans, human_velocity, present, contact, active, 30.0
    )
    np.testing.assert_allclose(standing, 30.0)  # no collision course: the limit


def test_freeze_fraction_counts_slow_active_steps():
    speed = jnp.array([0.0, 0.01, 0.5, 0.04, 0.0])
    active = jnp.array([True, True, True, True, False])
    np.testing.assert_allclose(metrics.freeze_fraction(speed, active), 0.75)


def _contact_trial(robot_speed: float, human_speed: float):
    """One step: robot at the origin moving +x, a human at (0.65, 0) moving -x; contact 0.6."""
    robot = jnp.zeros((1, 2))
    robot_velocity = jnp.array([[robot_speed, 0.0]])
    humans = jnp.array([[[0.65, 0.0]]])
    human_velocity = jnp.array([[[-human_speed, 0.0]]])
    after = 0.65 - 0.1 * (robot_speed + human_speed) - 0.6  # edge distance after dt = 0.1
    return robot, robot_velocity, humans, human_velocity, jnp.array([[after]])


def test_robot_at_fault_compares_the_speeds_toward_each_other_at_first_contact():
    assert bool(metrics.robot_at_fault(*_contact_trial(0.8, 0.0), jnp.asarray(True)))
    assert not bool(metrics.robot_at_fault(*_contact_trial(0.0, 1.2), jnp.asarray(True)))
    assert bool(metrics.robot_at_fault(*_contact_trial(0.8, 0.5), jnp.asarray(True)))
    assert not bool(metrics.robot_at_fault(*_contact_trial(0.8, 0.0), jnp.asarray(False)))
    # two steps, the first without contact: the human walks into the standing robot at step 1
    robot = jnp.zeros((2, 2))
    humans = jnp.array([[[2.0, 0.0]], [[0.7, 0.0]]])
    human_velocity = jnp.array([[[0.0, 0.0]], [[-1.0, 0.0]]])
    robot_velocity = jnp.array([[0.8, 0.0], [0.0, 0.0]])  # it moved toward him before, not then
    touching = jnp.array([[1.0], [-0.1]])
    args = (robot, robot_velocity, humans, human_velocity, touching, jnp.asarray(True))
    assert not bool(metrics.robot_at_fault(*args))


def test_human_delay_and_detour_by_hand():
    start, goal = jnp.zeros((1, 2)), jnp.array([[3.0, 0.0]])
    alone = jnp.array([[[1.0, 0.0]], [[2.0, 0.0]], [[3.0, 0.0]], [[3.0, 0.0]]])
    present = jnp.ones((4, 1), bool)
    counted = jnp.array([True])

    def effect(with_robot, end_step):
        return metrics.human_delay_and_detour(
            with_robot, present, alone, present, start, goal, counted, end_step, 1.0
        )

    # waited one step, same way: 1 s later, no detour
    waited = jnp.array([[[1.0, 0.0]], [[1.0, 0.0]], [[2.0, 0.0]], [[3.0, 0.0]]])
    np.testing.assert_allclose(effect(waited, 4), (1.0, 0.0), atol=1e-6)
    # stepped aside: 1 + 2 sqrt(2) m instead of 3, on time
    aside = jnp.array([[[1.0, 0.0]], [[2.0, 1.0]], [[3.0, 0.0]], [[3.0, 0.0]]])
    np.testing.assert_allclose(effect(aside, 4), (0.0, 2 * math.sqrt(2) - 2), rtol=1e-5)
    # the trial ends (step 2) before either arrives: arrival is the end for both; the way
    # counts what is still to go, so waiting is no detour
    np.testing.assert_allclose(effect(waited, 2), (0.0, 0.0), atol=1e-6)
    # the same walk: exactly zero
    assert tuple(map(float, effect(alone, 4))) == (0.0, 0.0)
    nobody = metrics.human_delay_and_detour(
        waited, present, alone, present, start, goal, jnp.array([False]), 4, 1.0
    )
    assert np.isnan(nobody[0]) and np.isnan(nobody[1])


def test_an_absent_robot_is_a_robot_out_of_everyone_s_reach():
    """``humans_without_robot`` on a cooperative scene (ORCA humans) gives exactly the world
    with the robot parked far beyond every human's neighbour distance."""
    config = WorldConfig(num_steps=40)
    study = StudyParams()
    scene, _ = scene_and_key(jax.random.key(3), jnp.asarray(0), study, TrialConfig(world=config))
    far = scene.replace(robot_position=jnp.array([500.0, 500.0]), robot_goal=jnp.zeros(2) - 500)

    @jax.jit
    def both(scene, far):
        one = jax.tree.map(lambda x: x[None], scene)  # a batch of one
        alone, present = humans_without_robot(one, study.sim, config, jnp.asarray(40))
        alone, present = alone[0], present[0]
        free = WorldConfig(num_steps=40, freeze_when_done=False)
        state = initial_state(far)

        def step(state, _):
            state, output = world_step(far, state, jnp.zeros(2), study.sim, free)
            return state, output.human_positions

        _, parked = jax.lax.scan(step, state, None, length=40)
        return alone, present, parked

    alone, present, parked = jax.device_get(both(scene, far))
    np.testing.assert_array_equal(alone, parked)
    assert present.all()
    assert np.abs(alone[-1] - alone[0]).max() > 1.0  # they walked


def test_the_counterfactual_runs_a_batch_in_lockstep_to_its_bound():
    """Two scenes in one loop: each is the scene run alone, and nothing is run past the bound."""
    config = WorldConfig(num_steps=20)
    study = StudyParams()
    trial = TrialConfig(world=config)
    scenes = [scene_and_key(jax.random.key(k), jnp.asarray(0), study, trial)[0] for k in (0, 1)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *scenes)
    run = jax.jit(humans_without_robot, static_argnums=2)
    positions, present = run(batch, SimParams(), config, jnp.asarray(7))
    assert positions.shape == (2, 20, 3, 2)
    assert present[:, :7].all() and not present[:, 7:].any()
    np.testing.assert_array_equal(positions[:, 7:], 0.0)
    alone, _ = run(jax.tree.map(lambda x: x[None], scenes[1]), SimParams(), config, 7)
    np.testing.assert_allclose(positions[1], alone[0], atol=1e-6)
    assert np.abs(positions[0, 6] - positions[1, 6]).max() > 1e-3  # two different scenes


CONFIG = TrialConfig(world=WorldConfig(num_steps=88))  # test_rollout's trials (one compile)
CONDITIONS = ["cooperative", "aggressive", "distracted"]
WEIGHTS = stack_weights(
    [MpcWeights(danger=64.0, personal_space=0.0, consistency=1.0), MpcWeights(danger=4.0)]
)


def test_study_trials_carry_the_social_metrics(shared_predictor):
    """Through the batch: people who ignore the robot (the aggressive and distracted walkers)
    have exactly zero delay and detour; ORCA people do not; every metric within its range."""
    cv = shared_predictor("cv")
    trials = jax.device_get(evaluate(cv, {}, 3, CONDITIONS, WEIGHTS, CONFIG, seed=0))
    for name in ("human_delay", "human_detour"):
        values = np.asarray(getattr(trials, name))
        assert np.isfinite(values).all(), name
        np.testing.assert_array_equal(values[1:], 0.0)  # aggressive, distracted
        assert np.any(values[0] != 0.0), name  # cooperative
    for name in ("spl", "intimate_space_fraction", "personal_space_fraction", "freeze_fraction"):
        values = np.asarray(getattr(trials, name))
        assert ((values >= 0) & (values <= 1)).all(), name
    assert (np.asarray(trials.intimate_space_fraction) <= trials.personal_space_fraction).all()
    np.testing.assert_array_equal(np.asarray(trials.spl) > 0, trials.success)
    ttc = np.asarray(trials.min_ttc)
    assert ((ttc >= 0) & (ttc <= CONFIG.world.timeout + 1e-6)).all()
    assert not np.asarray(trials.robot_at_fault)[~np.asarray(trials.collision)].any()
    irregularity = np.asarray(trials.path_irregularity)
    assert ((irregularity >= 0) & (irregularity <= math.pi)).all()
