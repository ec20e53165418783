import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.config import CostParams, MpcConfig, MpcWeights
from crowdjax.mpc import candidate_rollouts, costs, plan
from crowdjax.predict.resample import resample_future
from crowdjax.types import ControllerParams

CONFIG = MpcConfig()
PARAMS = CostParams()
GOAL = jnp.array([3.6, 4.5])
RADIUS = jnp.float32(0.3)  # the robot's and every human's (the study's default bodies)
CONTACT = jnp.array([0.6])  # robot + human radius of one human, metres


def test_candidates_fan_out_from_the_goal_heading():
    candidates = candidate_rollouts(jnp.zeros(2), GOAL, CONFIG)
    assert candidates.rollouts.shape == (10, 10, 2)
    speeds = jnp.linalg.norm(candidates.velocities, axis=-1)
    np.testing.assert_allclose(speeds, 0.8, rtol=1e-6)
    direction = GOAL / jnp.linalg.norm(GOAL)
    np.testing.assert_allclose(candidates.velocities[0] / 0.8, direction, rtol=1e-6)
    np.testing.assert_allclose(candidates.rollouts[0, -1], 0.8 * direction, rtol=1e-5)
    # Candidate 5 points away from the goal (heading + pi).
    np.testing.assert_allclose(candidates.velocities[5] / 0.8, -direction, atol=1e-6)


def test_hand_computed_cost_terms():
    rollout = jnp.stack([jnp.array([0.1 * h, 0.0]) for h in range(1, 11)])  # (H, 2)
    human = jnp.broadcast_to(jnp.array([1.0, 0.6]), (10, 1, 2))  # standing still
    valid = jnp.array([True])
    # Closest approach at (1.0, 0): distance 0.6 -> exp(0) = 1.
    # Every term is (candidates, samples): one of each here.
    rollouts, humans = rollout[None], human[None]
    danger = costs.danger_cost(rollouts, humans, valid, CONTACT, PARAMS)
    assert danger.shape == (1, 1)
    np.testing.assert_allclose(danger, 1.0, rtol=1e-5)
    np.testing.assert_allclose(costs.danger_cost(rollouts, humans, ~valid, CONTACT, PARAMS), 0.0)
    np.testing.assert_allclose(costs.goal_cost(rollouts, jnp.array([2.0, 0.0]), 1.0), 1.0)
    ego = rollout + jnp.array([0.0, 0.3])
    np.testing.assert_allclose(costs.consistency_cost(rollouts, ego[None]), 0.09, rtol=1e-5)
    # Personal space: a human at the origin walking +x; the robot at (x, y) relative to it.
    walker = jnp.array([[[[0.1, 0.0]]]])  # (M, H, N, 2): one step of 0.1 m along +x ...
    heading = costs.predicted_headings(jnp.zeros((1, 2)), walker)  # ... from the origin
    np.testing.assert_allclose(jnp.stack(heading).ravel(), [1.0, 0.0], atol=1e-6)
    here = jnp.zeros((1, 1, 1, 2))

    def personal(robot):
        cost = costs.personal_space_cost(jnp.array([[robot]]), here, heading, valid, PARAMS)
        return cost[0, 0]

    ahead, behind, side = personal([0.5, 0.0]), personal([-0.5, 0.0]), personal([0.0, 0.5])
    np.testing.assert_allclose(ahead, np.exp(-0.25 / 2), rtol=1e-5)
    np.testing.assert_allclose(behind, np.exp(-0.25 / (2 * 0.33**2)), rtol=1e-5)
    np.testing.assert_allclose(side, np.exp(-0.25 / (2 * 0.66**2)), rtol=1e-5)


def test_a_larger_human_radius_raises_the_danger_of_the_same_scene():
    """The danger term's contact distance is the robot's radius plus the human's, as the
    controller is handed them: a human of 0.5 m instead of 0.3 m, 1 m from the rollout's
    closest step, is 20 cm nearer contact (``e²`` times the danger, σ_d = 0.1 m); the sampling
    MPC's cost of the same scene rises with it, and so does each human's own term where their
    radii differ."""
    from crowdjax.mpc.controller import sampling_mpc

    rollout = jnp.stack([jnp.array([0.1 * h, 0.0]) for h in range(1, 11)])[None]  # (1, H, 2)
    human = jnp.broadcast_to(jnp.array([1.0, 1.0]), (1, 10, 1, 2))  # 1 m from (1, 0)
    valid = jnp.array([True])

    def danger(human_radius):
        return costs.danger_cost(rollout, human, valid, 0.3 + jnp.array([human_radius]), PARAMS)

    small, large = danger(0.3), danger(0.5)
    np.testing.assert_allclose(small, np.exp(-(1.0 - 0.6) / 0.1), rtol=1e-5)
    np.testing.assert_allclose(large / small, np.exp(2.0), rtol=1e-4)
    # Per-human radii: the nearest contact counts, whichever human it is.
    pair = jnp.concatenate([human, human + jnp.array([0.0, 0.5])], axis=2)  # 1 m and 1.5 m
    both = jnp.array([True, True])
    near_small = costs.danger_cost(rollout, pair, both, jnp.array([0.6, 1.4]), PARAMS)
    np.testing.assert_allclose(near_small, np.exp(-(1.5 - 1.4) / 0.1), rtol=1e-5)
    # The controller reads the radii of its inputs (here two samples of a standing human).
    controller = sampling_mpc(CONFIG)
    params = ControllerParams(MpcWeights(), PARAMS)
    inputs = _straight_inputs([0.0, 0.0])

    def totals(human_radius):
        bigger = inputs._replace(human_radius=jnp.asarray(human_radius, jnp.float32))
        return controller.plan(params, bigger, jax.random.key(0), ())[0].total

    base, wider = totals(0.3), totals(0.6)
    assert bool(jnp.all(wider >= base)) and bool(jnp.any(wider > base))
    np.testing.assert_array_equal(totals(jnp.full((1,), 0.3)), base)  # () or (N,): the same


@jax.jit  # one compilation per shape (op by op, a plan dispatches and compiles every op)
def _plan(humans, valid, weights=None):
    """humans: (M, H, N, 2) predicted; ego-prediction = straight at the goal."""
    straight = candidate_rollouts(jnp.zeros(2), GOAL, CONFIG).rollouts[0]
    ego = jnp.broadcast_to(straight, (humans.shape[0], *straight.shape))
    weights = MpcWeights() if weights is None else weights
    start = humans[0, 0]
    return plan(
        jnp.zeros(2), GOAL, humans, start, ego, valid, RADIUS, RADIUS, weights, CONFIG, PARAMS
    )


def test_free_path_goes_straight_to_the_goal():
    far = jnp.broadcast_to(jnp.array([-3.0, 4.0]), (1, 10, 1, 2))
    result = _plan(far, jnp.array([True]))
    assert int(result.choice) == 0
    np.testing.assert_allclose(result.velocity, 0.8 * GOAL / jnp.linalg.norm(GOAL), rtol=1e-5)
    # An invalid (padded) human standing on the straight line changes nothing.
    blocker = jnp.broadcast_to(0.5 * GOAL / jnp.linalg.norm(GOAL), (1, 10, 1, 2))
    assert int(_plan(blocker, jnp.array([False])).choice) == 0


def test_human_blocking_the_straight_line_makes_it_turn():
    blocker = jnp.broadcast_to(0.7 * GOAL / jnp.linalg.norm(GOAL), (1, 10, 1, 2))
    result = _plan(blocker, jnp.array([True]))
    # Headings +-36 deg pass 0.7 sin(36) = 0.41 m from it (< 0.6 m): the nearest clear heading
    # on either side is +-72 deg.
    assert int(result.choice) in (2, 8)
    assert float(result.terms.danger[0]) > 1.0


def test_expectation_over_samples_is_the_mean():
    blocker = jnp.broadcast_to(0.7 * GOAL / jnp.linalg.norm(GOAL), (10, 1, 2))
    far = jnp.broadcast_to(jnp.array([-3.0, 4.0]), (10, 1, 2))
    both = _plan(jnp.stack([blocker, far]), jnp.array([True]))
    one = _plan(blocker[None], jnp.array([True]))
    other = _plan(far[None], jnp.array([True]))
    np.testing.assert_allclose(
        both.terms.danger, (one.terms.danger + other.terms.danger) / 2, rtol=1e-5
    )


def test_new_weights_do_not_retrace():
    traces = []

    @jax.jit
    def decide(weights):
        traces.append(1)
        blocker = jnp.broadcast_to(0.7 * GOAL / jnp.linalg.norm(GOAL), (1, 10, 1, 2))
        return _plan(blocker, jnp.array([True]), weights).choice

    decide(MpcWeights(1.0, 1.0, 0.1, 0.1))
    decide(MpcWeights(2.0, 0.0, 0.0, 3.0))
    assert len(traces) == 1
    # With no danger weight the straight line wins again.
    assert int(decide(MpcWeights(1.0, 0.0, 0.0, 0.0))) == 0


def test_resample_future_interpolates_and_clamps():
    origin = jnp.zeros((1, 2))
    future = jnp.stack([jnp.array([[0.4 * j, 0.0]]) for j in range(1, 13)])  # 1 m/s along x
    times = jnp.array([0.0, 0.1, 0.4, 1.3, 4.8, 6.0])
    resampled = resample_future(origin, future, 0.4, times)
    np.testing.assert_allclose(resampled[:, 0, 0], [0.0, 0.1, 0.4, 1.3, 4.8, 4.8], atol=1e-6)


def _straight_inputs(robot, humans_offset=0.0):
    """A ControllerInput with the robot at ``robot``, goal (3, 4), predictions shifted by
    ``humans_offset`` metres."""
    from crowdjax.mpc.controller import ControllerInput

    return ControllerInput(
        robot_position=jnp.asarray(robot, jnp.float32),
        robot_velocity=jnp.zeros(2),
        goal=jnp.array([3.0, 4.0]),
        human_position=jnp.array([[1.5, 2.0]]),
        human_velocity=jnp.zeros((1, 2)),
        human_valid=jnp.array([True]),
        human_samples=jnp.full((2, 10, 1, 2), 1.5) + humans_offset,
        ego_samples=jnp.zeros((2, 10, 2)) + humans_offset,
        robot_radius=jnp.asarray(0.3),
        human_radius=jnp.asarray(0.3),
    )


def test_straight_to_goal_ignores_predictions_and_lands_on_the_goal():
    from crowdjax.mpc.controller import StraightToGoalWeights, straight_to_goal

    controller = straight_to_goal()
    assert controller is straight_to_goal()  # cached: one compiled batch per config
    params = ControllerParams(StraightToGoalWeights(speed=0.5), PARAMS)
    assert controller.init_state(params, None) == ()  # stateless

    def decide(inputs):
        decision, state = controller.plan(params, inputs, jax.random.key(0), ())
        assert state == ()
        return decision

    far = decide(_straight_inputs([0.0, 0.0]))
    np.testing.assert_allclose(far.velocity, [0.3, 0.4], rtol=1e-6)  # 0.5 m/s at the goal
    moved = decide(_straight_inputs([0.0, 0.0], humans_offset=-1.2))
    np.testing.assert_array_equal(moved.velocity, far.velocity)  # predictions change nothing
    near = decide(_straight_inputs([2.985, 3.98]))  # 2.5 cm away
    np.testing.assert_allclose(near.velocity, [0.15, 0.2], rtol=1e-3)  # lands in arrival_time
    on = decide(_straight_inputs([3.0, 4.0]))
    np.testing.assert_array_equal(on.velocity, [0.0, 0.0])
    rollouts = controller.rollouts(_straight_inputs([0.0, 0.0]))
    assert rollouts.shape == (1, len(controller.rollout_times), 2)
    np.testing.assert_allclose(rollouts[0, -1], [3.0, 4.0])


def test_batched_proximity_costs_are_each_trial_alone():
    """``proximity_costs`` under ``vmap`` (trials last for one sample, the plain ``vmap`` for
    more) equals the function on each trial alone, padded humans and standing ones included."""
    rng = np.random.default_rng(3)
    trials, horizon, humans = 6, CONFIG.horizon, 3
    for samples in (1, 4):
        positions = jnp.asarray(rng.uniform(-3, 3, (trials, 2)), jnp.float32)
        rollouts = jax.vmap(lambda p: candidate_rollouts(p, GOAL, CONFIG).rollouts)(positions)
        start = rng.uniform(-3, 3, (trials, humans, 2)).astype(np.float32)
        steps = rng.normal(0, 0.1, (trials, samples, horizon, humans, 2)).astype(np.float32)
        steps[:, :, :, 1] = 0.0  # a human predicted to stand still (heading +x)
        predicted = jnp.asarray(start[:, None, None] + np.cumsum(steps, axis=2))
        valid = jnp.asarray(rng.uniform(size=(trials, humans)) > 0.3)
        start = jnp.asarray(start)
        contact = jnp.asarray(rng.uniform(0.4, 0.8, (trials, humans)), jnp.float32)
        batched = jax.jit(jax.vmap(costs.proximity_costs, in_axes=(0, 0, 0, 0, 0, None)))(
            rollouts, predicted, start, valid, contact, PARAMS
        )
        for p in range(trials):
            alone = jax.jit(costs.proximity_costs)(
                rollouts[p], predicted[p], start[p], valid[p], contact[p], PARAMS
            )
            for got, want in zip(batched, alone):
                assert got[p].shape == (CONFIG.num_headings, samples)
                np.testing.assert_allclose(got[p], want, rtol=1e-6, atol=1e-7)
