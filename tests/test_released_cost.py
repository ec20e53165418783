"""The released MPC (crowdjax.mpc.released): parity with the authors' NumPy cost on every
fixture file, and hand-built cases with known answers.

Tolerances. The fixtures are float64 NumPy. Under ``jax.enable_x64`` every term matches to
``1e-12`` of the term's largest magnitude in the case (measured: 3e-15). In float32 (the default)
the goal cost loses most, from ``d_t - (d_0 - s_t)`` with ``d ~ 5`` m divided by
``2 s_1 = 0.16`` m; every term is held to ``2e-5`` of its largest magnitude (measured: 1.2e-6),
and the chosen candidates are compared exactly (the closest fixture margin is 7e-6 of the cost).
A term whose largest magnitude is below 1e-4 is held to the tolerance of 1e-4: the entropy of
samples that all agree is ``-log(1 + 1e-8)`` in float64 (a cost of 1e-15) and 0 in float32.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import ReleasedMpcConfig
from crowdjax.mpc import released
from crowdjax.mpc.released import (
    ReleasedWeights,
    prediction_velocities,
    released_candidates,
    released_cost_terms,
    released_plan,
)

FIXTURES = Path(
    os.environ.get(
        "CROWDJAX_PRED2NAV_FIXTURES",
        Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "pred2nav_cost",
    )
)
FLOAT32_TOLERANCE = 2e-5  # of the term's largest magnitude in the case
FLOAT64_TOLERANCE = 1e-12
MIN_SCALE = 1e-4  # terms smaller than this (entropy of agreeing samples, 1e-15) count as 1e-4


def _fixture_cases():
    files = sorted(FIXTURES.glob("*.npz"))
    cases = []
    for path in files:
        with np.load(path) as data:
            cases += [(path, c) for c in range(int(data["cases"]))]
    return cases


CASES = _fixture_cases()
PLAN = jax.jit(released_plan, static_argnums=11)  # the hand-built cases' (one config, shape)
CASE_IDS = [f"{path.stem}-case{c}" for path, c in CASES]


def _case_parameters() -> list:
    """The fixture cases as test parameters. Every case is its own configuration and shapes
    (one compilation each): the first case of each discrete cost, control step and number of
    candidates runs by default, the others with the slow tests."""
    seen, parameters = set(), []
    for (path, index), name in zip(CASES, CASE_IDS):
        with np.load(path) as data:
            prefix = f"case{index}_"
            kind = (
                str(data[prefix + "discrete_cost_type"]),
                float(data[prefix + "dt"]),
                data[prefix + "actions"].shape[0],
            )
        marks = [pytest.mark.slow] if kind in seen else []
        seen.add(kind)
        parameters.append(pytest.param(path, index, id=name, marks=marks))
    return parameters


CASE_PARAMETERS = _case_parameters()


def _case(path: Path, index: int) -> dict:
    prefix = f"case{index}_"
    with np.load(path) as data:
        return {k[len(prefix) :]: data[k] for k in data.files if k.startswith(prefix)}


def _config(case, **changes) -> ReleasedMpcConfig:
    return ReleasedMpcConfig(
        num_headings=case["actions"].shape[0],
        dt=float(case["dt"]),
        horizon=float(case["horizon"]),
        speed=float(case["vpref"]),
        discrete_cost=str(case["discrete_cost_type"]),
        **changes,
    )


def _weights(case) -> ReleasedWeights:
    return ReleasedWeights(
        q_obs=float(case["q_obs"]),
        q_goal=float(case["q_goal"]),
        q_wind=float(case["q_wind"]),
        q_dev=float(case["q_dev"]),
        sigma_ahead=float(case["sigma_h"]),
        sigma_side=float(case["sigma_s"]),
        sigma_behind=float(case["sigma_r"]),
    )


def _centre_heading(case) -> float:
    """The heading the fixture's candidates fan around (the released ``sim_heading``, which
    the fixture does not store): first candidate's heading + span / 2."""
    first = case["actions"][0, 0]
    return math.atan2(first[3], first[2]) + _config(case).span / 2


def _terms_arguments(case) -> tuple:
    """``released_cost_terms``' arrays for the fixture's candidates (the config comes apart)."""
    state, predictions = case["state"], jnp.asarray(case["predictions"])
    return (
        jnp.asarray(case["actions"]),
        jnp.asarray(state[0, :2]),
        jnp.asarray(case["goal"]),
        predictions[..., :2],
        predictions[..., 2:],
        jnp.asarray(state[1:, :2]),
        jnp.asarray(state[1:, 2:4]),
        jnp.asarray(state[0, 4] + state[1:, 4]),
        jnp.asarray(case["ego"]),
        jnp.ones(state.shape[0] - 1, bool),
        _weights(case),
    )


def _plan_arguments(case, use_deviation: bool) -> tuple:
    """``released_plan``'s arrays from the robot's state alone: its velocity points along the
    heading the fixture's candidates fan around; the predictions' velocities are the
    fixture's (the config comes apart)."""
    state, predictions = case["state"], case["predictions"]
    heading = _centre_heading(case)
    velocity = float(case["vpref"]) * np.array([math.cos(heading), math.sin(heading)])
    return (
        jnp.asarray(state[0, :2]),
        jnp.asarray(velocity),
        jnp.asarray(case["goal"]),
        jnp.asarray(predictions[..., :2]),
        jnp.asarray(state[1:, :2]),
        jnp.asarray(state[1:, 2:4]),
        float(state[0, 4]),
        jnp.asarray(state[1:, 4]),
        jnp.asarray(case["ego"]) if use_deviation else None,
        jnp.ones(state.shape[0] - 1, bool),
        _weights(case),
        jnp.asarray(predictions[..., 2:]),
    )


def _candidate_arguments(case) -> tuple:
    state = case["state"]
    return jnp.asarray(state[0, :2]), jnp.asarray(_centre_heading(case)), jnp.asarray(case["goal"])


@functools.cache
def _float32_results(path: Path, index: int) -> dict:
    """Everything the float32 tests read of one fixture case, from one compiled program: the
    cost terms of the fixture's candidates, the candidates themselves and ``released_plan``
    without and with deviation. The cases differ in shapes and configs (one compilation each);
    the tests of a case share it."""
    case = _case(path, index)
    plan_configs = [_config(case, use_deviation=d) for d in (False, True)]

    @jax.jit
    def run(terms_arguments, plans_arguments, candidate_arguments):
        return dict(
            terms=released_cost_terms(*terms_arguments, _config(case, use_deviation=True)),
            plans=[
                released_plan(*arguments[:-1], config, sample_velocities=arguments[-1])
                for arguments, config in zip(plans_arguments, plan_configs)
            ],
            candidates=released_candidates(*candidate_arguments, _config(case)),
        )

    plans = [_plan_arguments(case, use_deviation) for use_deviation in (False, True)]
    return jax.device_get(run(_terms_arguments(case), plans, _candidate_arguments(case)))


@functools.cache
def _float64_results(path: Path, index: int) -> dict:
    """The float64 (``jax.enable_x64``) terms, candidates and prediction velocities of one
    fixture case, from one compiled program."""
    case = _case(path, index)
    with jax.enable_x64(True):
        predictions = jnp.asarray(case["predictions"])

        @jax.jit
        def run(terms_arguments, candidate_arguments, current, samples):
            return dict(
                terms=released_cost_terms(*terms_arguments, _config(case, use_deviation=True)),
                candidates=released_candidates(*candidate_arguments, _config(case)),
                velocities=prediction_velocities(current, samples, float(case["dt"])),
            )

        current = jnp.asarray(case["state"][1:, :2])
        arguments = (_terms_arguments(case), _candidate_arguments(case), current)
        return jax.device_get(run(*arguments, predictions[..., :2]))


def _assert_terms_match(case, terms, tolerance):
    references = {
        "goal": case["goal_cost"],
        "obstacle": case["obstacle_cost"],
        "discrete": case["discrete_cost"],
        "deviation": case["deviation_cost"],
    }
    for name, reference in references.items():
        mine = np.asarray(getattr(terms, name), np.float64)
        reference = np.broadcast_to(reference, mine.shape)
        scale = max(float(np.abs(reference).max()), MIN_SCALE)
        np.testing.assert_allclose(mine, reference, rtol=0, atol=tolerance * scale, err_msg=name)


def _best(terms):
    without = terms.goal[:, None] + terms.obstacle + terms.discrete
    return int(jnp.argmin(without.mean(1))), int(jnp.argmin((without + terms.deviation).mean(1)))


def test_fixtures_are_there():
    assert CASES, f"no fixture in {FIXTURES} (set CROWDJAX_PRED2NAV_FIXTURES)"


@pytest.mark.parametrize(("path", "index"), CASE_PARAMETERS)
def test_fixture_terms_and_choices_float32(path, index):
    case = _case(path, index)
    assert _config(case).steps == case["actions"].shape[1]
    terms = _float32_results(path, index)["terms"]
    assert terms.goal.dtype == np.float32
    _assert_terms_match(case, terms, FLOAT32_TOLERANCE)
    best_without, best_with = _best(terms)
    assert best_without == int(case["best_without_deviation"])
    assert best_with == int(case["best_with_deviation"])


@pytest.mark.parametrize(("path", "index"), CASE_PARAMETERS)
def test_fixture_terms_float64(path, index):
    case = _case(path, index)
    terms = _float64_results(path, index)["terms"]
    assert terms.goal.dtype == np.float64
    _assert_terms_match(case, terms, FLOAT64_TOLERANCE)
    with jax.enable_x64(True):
        assert _best(terms) == (
            int(case["best_without_deviation"]),
            int(case["best_with_deviation"]),
        )


@pytest.mark.parametrize(("path", "index"), CASE_PARAMETERS)
def test_fixture_candidates(path, index):
    """The fixture's actions, given the heading they fan around (not in the fixture)."""
    case = _case(path, index)
    candidates = _float64_results(path, index)["candidates"]
    assert candidates.dtype == np.float64
    np.testing.assert_allclose(candidates, case["actions"], rtol=0, atol=1e-12)
    candidates32 = _float32_results(path, index)["candidates"]
    assert candidates32.dtype == np.float32
    np.testing.assert_allclose(candidates32, case["actions"], rtol=0, atol=1e-5)


@pytest.mark.parametrize(("path", "index"), CASE_PARAMETERS)
def test_fixture_plan_end_to_end(path, index):
    """released_plan from the robot's state alone picks the fixture's candidate: the robot's
    velocity points along the heading the fixture's candidates fan around."""
    case = _case(path, index)
    plans = _float32_results(path, index)["plans"]
    for result, key in zip(plans, ("best_without_deviation", "best_with_deviation")):
        assert int(result.choice) == int(case[key])
        np.testing.assert_allclose(
            result.velocity, case["actions"][int(case[key]), 0, 2:], rtol=0, atol=1e-5
        )


@pytest.mark.parametrize(("path", "index"), CASE_PARAMETERS)
def test_fixture_prediction_velocities(path, index):
    """Velocities are forward differences of the predicted positions over the rollout step:
    exact at steps 1..T-1; the last step (its successor is not stored) is exact for the
    constant-velocity cases."""
    case = _case(path, index)
    predictions, state = case["predictions"], case["state"]
    velocities = _float64_results(path, index)["velocities"]
    assert velocities.dtype == np.float64
    np.testing.assert_allclose(velocities[:, :-1], predictions[:, :-1, :, 2:], atol=1e-9)
    times = float(case["dt"]) * np.arange(1, predictions.shape[1] + 1)[:, None, None]
    constant = state[1:, :2] + times * state[1:, 2:4]
    if np.allclose(predictions[..., :2], constant, atol=1e-9):
        np.testing.assert_allclose(velocities, predictions[..., 2:], atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Hand-built cases

CONFIG = ReleasedMpcConfig(num_headings=9, headings_around="goal")  # candidate 4 = straight
WEIGHTS = ReleasedWeights()
GOAL = jnp.array([6.0, 0.0])


def _scene(humans, velocities, valid, config=CONFIG, weights=WEIGHTS, samples=None, plan=PLAN):
    """Robot at the origin moving towards +x; humans (H, 2) at constant velocity (H, 2)."""
    humans = jnp.asarray(humans, jnp.float32)
    velocities = jnp.asarray(velocities, jnp.float32)
    if samples is None:
        times = config.dt * jnp.arange(1, config.steps + 1)[:, None, None]
        samples = (humans + times * velocities)[None]
    ego = jnp.zeros((samples.shape[0], config.steps, 2))
    return plan(
        jnp.zeros(2),
        jnp.array([0.8, 0.0]),
        GOAL,
        samples,
        humans,
        velocities,
        0.3,
        0.3,
        ego,
        jnp.asarray(valid),
        weights,
        config,
    )


def test_candidates_fan_and_speed():
    config = ReleasedMpcConfig()  # 10 headings around the current heading
    heading = 0.3
    candidates = released_candidates(jnp.zeros(2), jnp.float32(heading), GOAL, config)
    assert candidates.shape == (10, 6, 4)
    headings = np.arctan2(candidates[:, 0, 3], candidates[:, 0, 2])
    step = (2 * np.pi - 2 * np.pi / 10) / 9
    np.testing.assert_allclose(np.diff(np.unwrap(headings)), step, atol=1e-5)
    np.testing.assert_allclose(headings[0], heading - (2 * np.pi - 2 * np.pi / 10) / 2, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(candidates[..., 2:], axis=-1), 0.8, rtol=1e-6)
    times = 0.2 * np.arange(1, 7)[:, None]
    np.testing.assert_allclose(candidates[:, :, :2], times * candidates[:, :1, 2:], atol=1e-6)
    # No straight-ahead candidate for an even count: the nearest is half a step off.
    assert np.min(np.abs(headings - heading)) == pytest.approx(step / 2, abs=1e-5)
    goal_centred = released_candidates(jnp.zeros(2), jnp.float32(heading), GOAL, CONFIG)
    np.testing.assert_allclose(goal_centred[4, 0, 2:], [0.8, 0.0], atol=1e-6)


def test_goal_cost_known_values():
    config = ReleasedMpcConfig()
    times = 0.2 * jnp.arange(1, 7)[:, None]
    toward = times * jnp.array([0.8, 0.0])
    away = -toward
    q_goal = WEIGHTS.q_goal / (2 / config.horizon) ** 2
    assert float(released.goal_cost(toward, jnp.zeros(2), GOAL, WEIGHTS, config)) == pytest.approx(
        0.0, abs=1e-9
    )
    # Moving straight away: every summand is 1.
    away_cost = released.goal_cost(away, jnp.zeros(2), GOAL, WEIGHTS, config)
    assert float(away_cost) == pytest.approx(q_goal * 36, rel=1e-5)
    # At the goal: finite (the released code divides by zero).
    at_goal = released.goal_cost(toward, GOAL, GOAL, WEIGHTS, config)
    assert np.isfinite(float(at_goal))


def test_obstacle_cost_forms():
    config = ReleasedMpcConfig()
    rollout = jnp.zeros((6, 2))
    human = jnp.full((6, 1, 2), 0.0)
    still = jnp.zeros((6, 1, 2))
    valid = jnp.array([True])
    radius = jnp.array([0.6])
    q_obs = WEIGHTS.q_obs / 0.25
    # Released: offset (-0.6, -0.6) from a static human, isotropic sigma 1: G = exp(-0.36).
    cost = released.obstacle_cost(rollout, human, still, radius, valid, WEIGHTS, config)
    assert float(cost) == pytest.approx(q_obs * (6 * math.exp(-0.36)) ** 2, rel=1e-5)
    # Corrected: overlapping discs, clearance 0, G = 1 at every step.
    corrected = ReleasedMpcConfig(obstacle_form="corrected")
    cost = released.obstacle_cost(rollout, human, still, radius, valid, WEIGHTS, corrected)
    assert float(cost) == pytest.approx(q_obs * 36, rel=1e-5)
    # Corrected is symmetric: the robot 1 m left or right of a static human costs the same;
    # released is not (the Gaussian's peak sits up and to the right).
    left = jnp.full((6, 2), jnp.array([-1.0, 0.0]))
    right = jnp.full((6, 2), jnp.array([1.0, 0.0]))
    costs = {
        form: [
            float(
                released.obstacle_cost(
                    side,
                    human,
                    still,
                    radius,
                    valid,
                    WEIGHTS,
                    ReleasedMpcConfig(obstacle_form=form),
                )
            )
            for side in (left, right)
        ]
        for form in ("released", "corrected")
    }
    assert costs["corrected"][0] == pytest.approx(costs["corrected"][1], rel=1e-6)
    assert costs["corrected"][0] == pytest.approx(q_obs * (6 * math.exp(-0.16 / 2)) ** 2, rel=1e-5)
    assert costs["released"][1] > 1.5 * costs["released"][0]


def test_obstacle_cost_is_asymmetric_around_a_walking_human():
    """A human walking +x: the same distance costs more ahead of it than behind it."""
    config = ReleasedMpcConfig(obstacle_form="corrected")
    human = jnp.zeros((6, 1, 2))
    walking = jnp.full((6, 1, 2), jnp.array([1.0, 0.0]))
    args = (human, walking, jnp.array([0.0]), jnp.array([True]), WEIGHTS, config)
    ahead = released.obstacle_cost(jnp.full((6, 2), jnp.array([0.5, 0.0])), *args)
    behind = released.obstacle_cost(jnp.full((6, 2), jnp.array([-0.5, 0.0])), *args)
    side = released.obstacle_cost(jnp.full((6, 2), jnp.array([0.0, 0.5])), *args)
    q_obs = WEIGHTS.q_obs / 0.25
    assert float(ahead) == pytest.approx(q_obs * (6 * math.exp(-0.125)) ** 2, rel=1e-5)
    assert float(side) == pytest.approx(q_obs * (6 * math.exp(-0.125 / 0.66**2)) ** 2, rel=1e-5)
    assert float(behind) == pytest.approx(q_obs * (6 * math.exp(-0.125 / 0.33**2)) ** 2, rel=1e-5)
    assert float(ahead) > float(side) > float(behind)


def test_winding_and_entropy_known_values():
    # Robot passes a static human at (1, 0.5) from (0, 0) to (2, 0): bearing from the human
    # goes from atan2(-0.5, -1) to atan2(-0.5, 1), counter-clockwise by +2 atan(2).
    rollout = jnp.stack([jnp.linspace(2 / 6, 2.0, 6), jnp.zeros(6)], -1)
    human = jnp.array([[1.0, 0.5]])
    humans = jnp.broadcast_to(human, (6, 1, 2))
    steps = released.winding_steps(rollout, jnp.zeros(2), human, humans)
    start, end = math.atan2(-0.5, -1.0), math.atan2(-0.5, 1.0)
    assert float(steps[0]) == pytest.approx((end - start) / 6, rel=1e-5)
    q_wind = WEIGHTS.q_wind / (0.1 * math.radians(350)) ** 2
    valid = jnp.array([True])
    # A human walking towards the robot (-x): the robot is in front of it.
    front = released.in_front(jnp.zeros(2), human, jnp.array([[-1.0, 0.0]]))
    assert bool(front[0])
    cost = released.winding_cost(steps, front, valid, WEIGHTS)
    assert float(cost) == pytest.approx(-q_wind * float(steps[0]) ** 2, rel=1e-5)
    # Walking away (+x): the robot is behind it, no winding reward.
    behind = released.in_front(jnp.zeros(2), human, jnp.array([[1.0, 0.0]]))
    assert not bool(behind[0])
    assert float(released.winding_cost(steps, behind, valid, WEIGHTS)) == 0.0
    # Entropy: samples that agree cost 0; a half-half split costs Q (ln 2)^2.
    agree = jnp.array([[0.1], [0.2]])
    split = jnp.array([[0.1], [-0.2]])
    assert float(released.entropy_cost(agree, valid, WEIGHTS)) == pytest.approx(0.0, abs=1e-6)
    assert float(released.entropy_cost(split, valid, WEIGHTS)) == pytest.approx(
        q_wind * math.log(2) ** 2, rel=1e-5
    )


def test_deviation_cost_known_value():
    rollout = jnp.zeros((6, 2))
    ego = jnp.full((6, 2), jnp.array([0.3, 0.4]))
    assert float(released.deviation_cost(rollout, ego, WEIGHTS)) == pytest.approx(0.25, rel=1e-6)


def test_free_path_goes_straight_and_human_ahead_makes_it_costlier():
    far = _scene([[-5.0, 5.0]], [[0.0, 0.0]], [True])
    assert int(far.choice) == 4
    np.testing.assert_allclose(far.velocity, [0.8, 0.0], atol=1e-6)
    ahead = _scene([[1.5, 0.0]], [[-0.5, 0.0]], [True])  # walking at the robot, on its line
    assert float(ahead.obstacle[4]) > float(far.obstacle[4]) + 1.0
    assert float(ahead.total[4]) > float(far.total[4])
    assert int(ahead.choice) != 4
    # Released: the Gaussian's peak sits R up and to the right of the human, so the candidate
    # 40 degrees left of straight costs most; corrected: the straight one does.
    assert int(jnp.argmax(ahead.obstacle)) == 5
    corrected = ReleasedMpcConfig(num_headings=9, headings_around="goal", obstacle_form="corrected")
    centred = _scene([[1.5, 0.0]], [[-0.5, 0.0]], [True], config=corrected)
    assert int(jnp.argmax(centred.obstacle)) == 4
    assert int(centred.choice) != 4


@pytest.mark.parametrize("discrete", ["winding", "entropy"])
@pytest.mark.parametrize("form", ["released", "corrected"])
def test_masked_human_changes_nothing(discrete, form):
    config = ReleasedMpcConfig(
        num_headings=9, headings_around="goal", discrete_cost=discrete, obstacle_form=form
    )
    real = ([[1.5, 0.4]], [[-0.5, 0.0]])
    alone = _scene(*real, [True], config=config)
    # A padded human standing on the straight line (and one with NaN, as padding may be).
    blocker = _scene(
        [[1.5, 0.4], [1.0, 0.0]], [[-0.5, 0.0], [0.0, 0.0]], [True, False], config=config
    )
    nan = _scene(
        [[1.5, 0.4], [np.nan, np.nan]],
        [[-0.5, 0.0], [np.nan, np.nan]],
        [True, False],
        config=config,
    )
    for padded in (blocker, nan):
        assert int(padded.choice) == int(alone.choice)
        for field in ("total", "goal", "obstacle", "discrete", "deviation"):
            np.testing.assert_allclose(getattr(padded, field), getattr(alone, field), rtol=1e-6)
    # And the blocker, made real, does change the decision's costs.
    real_blocker = _scene(
        [[1.5, 0.4], [1.0, 0.0]], [[-0.5, 0.0], [0.0, 0.0]], [True, True], config=config
    )
    assert not np.allclose(real_blocker.obstacle, alone.obstacle)


def test_zero_velocity_uses_goal_heading():
    config = ReleasedMpcConfig(num_headings=9)  # around the current heading
    args = (
        GOAL,
        jnp.zeros((1, 6, 1, 2)) + 20.0,
        jnp.full((1, 2), 20.0),
        jnp.zeros((1, 2)),
        0.3,
        0.3,
        None,
        jnp.array([True]),
        WEIGHTS,
        config,
    )
    still = PLAN(jnp.zeros(2), jnp.zeros(2), *args)
    np.testing.assert_allclose(still.candidates[4, 0, 2:], [0.8, 0.0], atol=1e-6)
    upward = PLAN(jnp.zeros(2), jnp.array([0.0, 0.8]), *args)
    np.testing.assert_allclose(upward.candidates[4, 0, 2:], [0.0, 0.8], atol=1e-6)


def test_prediction_velocities_with_one_extra_step_are_exact():
    """Given T + 1 predicted steps, released_plan's velocities are the released forward
    differences at steps 1..T, also when the motion is not constant."""
    config = ReleasedMpcConfig()
    times = config.dt * jnp.arange(1, config.steps + 2)
    path = jnp.stack([times**2, jnp.zeros_like(times)], -1)[None, :, None, :]  # accelerating
    velocities = prediction_velocities(jnp.zeros((1, 2)), path, config.dt)
    expected = (path[:, 1:] - path[:, :-1]) / config.dt
    np.testing.assert_allclose(velocities[:, : config.steps], expected, rtol=1e-5)
    human = jnp.array([[2.0, 0.3]])
    samples = path + human
    args = (human, jnp.array([[0.0, 0.0]]), 0.3, 0.3, None, jnp.array([True]), WEIGHTS, config)
    implicit = PLAN(jnp.zeros(2), jnp.array([0.8, 0.0]), GOAL, samples, *args)
    explicit = PLAN(
        jnp.zeros(2),
        jnp.array([0.8, 0.0]),
        GOAL,
        samples[:, : config.steps],
        *args,
        sample_velocities=expected,
    )
    np.testing.assert_allclose(implicit.total, explicit.total, rtol=1e-6)


def test_new_weights_do_not_retrace():
    traces = []
    humans = [[1.5, 0.2], [3.0, -0.5]]
    velocities = [[-0.5, 0.0], [0.0, 0.4]]

    @jax.jit
    def decide(weights):
        traces.append(1)
        return _scene(humans, velocities, [True, True], weights=weights, plan=released_plan)

    first = decide(WEIGHTS)
    other = decide(ReleasedWeights(q_obs=3.0, q_goal=1.0, sigma_side=0.4))
    assert len(traces) == 1
    assert not np.allclose(first.total, other.total)  # the new values were used


@pytest.mark.slow  # released_plan op by op (every op dispatched and compiled on its own)
def test_jit_equals_no_jit_and_weights_do_not_retrace():
    traces = []
    humans = [[1.5, 0.2], [3.0, -0.5]]
    velocities = [[-0.5, 0.0], [0.0, 0.4]]

    def decide(weights):
        traces.append(1)
        return _scene(humans, velocities, [True, True], weights=weights, plan=released_plan)

    jitted = jax.jit(decide)
    for weights in (WEIGHTS, ReleasedWeights(q_obs=3.0, q_goal=1.0, sigma_side=0.4)):
        with jax.disable_jit():
            eager = _scene(humans, velocities, [True, True], weights=weights, plan=released_plan)
        compiled = jitted(weights)
        assert int(compiled.choice) == int(eager.choice)
        np.testing.assert_allclose(compiled.total, eager.total, rtol=1e-5, atol=1e-6)
    assert len(traces) == 1


def test_weight_sweep_is_a_vmap():
    humans, velocities = [[1.5, 0.2]], [[-0.5, 0.0]]
    grid = jax.tree.map(
        lambda leaf: jnp.broadcast_to(jnp.float32(leaf), (3,)), ReleasedWeights()
    ).replace(q_obs=jnp.array([0.0, 1.0, 10.0]))
    swept = jax.vmap(lambda w: _scene(humans, velocities, [True], weights=w).total)(grid)
    for row, q_obs in zip(swept, (0.0, 1.0, 10.0)):
        one = _scene(humans, velocities, [True], weights=ReleasedWeights(q_obs=q_obs)).total
        np.testing.assert_allclose(row, one, rtol=1e-5, atol=1e-6)
