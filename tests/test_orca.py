"""crowdjax.sim.orca: hand-built cases, invariants, and parity with RVO2 (pyrvo)."""

from __future__ import annotations

import functools
import json
import platform

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from without_fma import run_without_fma

from crowdjax.config import OrcaParams
from crowdjax.sim import orca
from crowdjax.sim.orca import Lines, orca_step, orca_velocities

pyrvo = pytest.importorskip("pyrvo")

DT = 0.1
PARAMS = OrcaParams(
    neighbor_dist=10.0, max_neighbors=10, time_horizon=5.0, radius=0.3, max_speed=1.2
)
PAD = 12  # every parity scene is padded to 12 agents: one compile
STEPS = 100
SEPARATION_TOLERANCE = 0.01  # metres below 2 r, from the 3-D fallback in dense scenes


# --- hand-built cases --------------------------------------------------------------------------


def _lines(points, directions):
    points = jnp.asarray(points, jnp.float32)
    return Lines(points, jnp.asarray(directions, jnp.float32), jnp.ones(points.shape[0], bool))


def test_lone_agent_takes_its_preferred_velocity_clipped_to_max_speed():
    positions = jnp.array([[0.0, 0.0], [50.0, 0.0]])  # the other one is out of range
    preferred = jnp.array([[0.5, 0.0], [3.0, 4.0]])
    _, velocities = orca_step(
        positions, jnp.zeros((2, 2)), preferred, jnp.ones(2, bool), PARAMS, DT
    )
    np.testing.assert_allclose(velocities, [[0.5, 0.0], [0.72, 0.96]], rtol=1e-6)


def test_linear_program_2_projects_onto_the_violated_half_plane():
    # Permitted side is the left of d = (1, 0) through (0, 0.5): v_y >= 0.5.
    lines = _lines([[0.0, 0.5]], [[1.0, 0.0]])
    result, failed, _ = orca.linear_program_2(lines, 1.2, jnp.array([0.3, 0.0]), False)
    np.testing.assert_allclose(result, [0.3, 0.5], atol=1e-7)
    assert not failed
    # Two half-planes: v_y >= 0.5 and v_x <= -0.2 (left of (0, 1) through (-0.2, 0)).
    lines = _lines([[0.0, 0.5], [-0.2, 0.0]], [[1.0, 0.0], [0.0, 1.0]])
    result, failed, _ = orca.linear_program_2(lines, 1.2, jnp.array([0.3, 0.0]), False)
    np.testing.assert_allclose(result, [-0.2, 0.5], atol=1e-7)


def test_infeasible_program_falls_back_to_the_least_violation():
    # v_y >= 0.5 and v_y <= -0.5 cannot both hold: the 3-D program balances them at v_y = 0.
    lines = _lines([[0.0, 0.5], [0.0, -0.5]], [[1.0, 0.0], [-1.0, 0.0]])
    result, failed, fail_index = orca.linear_program_2(lines, 1.2, jnp.array([0.0, 0.0]), False)
    assert failed and int(fail_index) == 1
    result = orca.linear_program_3(lines, fail_index, 1.2, result)
    assert abs(float(result[1])) < 1e-6
    assert float(jnp.linalg.norm(result)) <= 1.2 + 1e-6


def test_head_on_pair_avoids_symmetrically():
    positions = jnp.array([[-2.0, 0.0], [2.0, 0.0]])
    velocities = jnp.array([[1.0, 0.0], [-1.0, 0.0]])
    _, new = orca_step(positions, velocities, velocities, jnp.ones(2, bool), PARAMS, DT)
    np.testing.assert_allclose(new[0], -new[1], atol=1e-6)
    assert abs(float(new[0, 1])) > 1e-3  # it turns


def test_coincident_agents_push_apart_without_nan():
    positions = jnp.zeros((3, 2))
    _, new = orca_step(
        positions, jnp.zeros((3, 2)), jnp.zeros((3, 2)), jnp.ones(3, bool), PARAMS, DT
    )
    assert np.all(np.isfinite(new))
    assert float(jnp.max(jnp.linalg.norm(new, axis=-1))) > 0.1


def test_neighbours_are_the_nearest_within_range_in_distance_order():
    positions = jnp.array([[0.0, 0.0], [3.0, 0.0], [1.0, 0.0], [0.0, -2.0], [20.0, 0.0]])
    valid = jnp.array([True, True, True, False, True])
    order, active = orca.nearest_neighbors(0, positions, valid, 10.0, 3)
    assert order[:2].tolist() == [2, 1] and active.tolist() == [True, True, False]


def test_stable_order_is_a_stable_argsort():
    """The neighbour order (``orca.stable_order``) equals NumPy's stable argsort, NaNs last, on
    keys with ties, infinities, NaNs and signed zeros, for every length a scene pads to."""
    rng = np.random.default_rng(0)
    special = np.array([0.0, -0.0, 1.0, 2.0, np.inf, -np.inf, np.nan], np.float32)
    for length in range(1, 10):
        ties = rng.choice(special, size=(2000, length))
        keys = np.where(rng.uniform(size=ties.shape) < 0.5, ties, rng.normal(size=ties.shape))
        keys = keys.astype(np.float32)
        got = jax.jit(jax.vmap(orca.stable_order))(jnp.asarray(keys))
        np.testing.assert_array_equal(got, np.argsort(keys, axis=1, kind="stable"))


# --- invariants (hypothesis) ---------------------------------------------------------------------

N_PROP = 6
_orca_jit = jax.jit(orca_velocities)

coordinate = st.sampled_from([0.0, 0.0, 0.3, -0.3, 0.6, 1.0, -1.5, 4.0]) | st.floats(
    -3, 3, width=32
)
speed_value = st.sampled_from([0.0, 1.2, 5.0]) | st.floats(-2, 2, width=32)


@st.composite
def scenes(draw):
    positions = np.array(
        draw(st.lists(st.tuples(coordinate, coordinate), min_size=N_PROP, max_size=N_PROP)),
        np.float32,
    )
    if draw(st.booleans()):  # force coincident agents
        positions[1] = positions[0]
    velocities = np.array(
        draw(st.lists(st.tuples(speed_value, speed_value), min_size=N_PROP, max_size=N_PROP)),
        np.float32,
    )
    velocities = velocities.clip(-0.848, 0.848).astype(np.float32)  # |v| <= max_speed 1.2
    preferred = np.array(
        draw(st.lists(st.tuples(speed_value, speed_value), min_size=N_PROP, max_size=N_PROP)),
        np.float32,
    )
    valid = np.array(draw(st.lists(st.booleans(), min_size=N_PROP, max_size=N_PROP)))
    max_speed = np.array(
        draw(st.lists(st.sampled_from([0.0, 0.5, 1.2]), min_size=N_PROP, max_size=N_PROP)),
        np.float32,
    )
    return positions, velocities, preferred, valid, max_speed


@settings(max_examples=25, deadline=None)
@given(scenes())
@example(
    scene=(
        np.array(
            [[0.0, 0.0], [0.0, 0.0], [0.6, 0.0], [-0.75, -1.5], [0.0, 0.0], [0.3, -0.3]],
            dtype=np.float32,
        ),
        np.array(
            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            dtype=np.float32,
        ),
        np.array(
            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            dtype=np.float32,
        ),
        np.array([False, False, True, True, False, True]),
        np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5], dtype=np.float32),
    ),
).via("discovered failure: the 3-D program's rounding exceeded max_speed by 5e-5")
def test_finite_bounded_and_padding_inert(scene):
    positions, velocities, preferred, valid, max_speed = scene
    params = OrcaParams(max_speed=max_speed)
    new, _ = _orca_jit(positions, velocities, preferred, valid, params, DT)
    new = np.asarray(new)
    assert np.all(np.isfinite(new))
    speeds = np.linalg.norm(new, axis=-1)
    assert np.all(speeds[valid] <= max_speed[valid] * (1 + 1e-5) + 1e-6)
    np.testing.assert_array_equal(new[~valid], velocities[~valid])
    # Padded agents anywhere, with any velocity, change nothing for the real ones.
    moved = np.where(valid[:, None], positions, positions[::-1] + 0.25)
    other = np.where(valid[:, None], velocities, -velocities[::-1])
    again, _ = _orca_jit(moved, other, preferred, valid, params, DT)
    np.testing.assert_array_equal(np.asarray(again)[valid], new[valid])
    # orca_step moves the real agents by v dt and never the padded ones.
    stepped, _ = orca_step(positions, velocities, preferred, valid, params, DT)
    np.testing.assert_array_equal(np.asarray(stepped)[~valid], positions[~valid])


@jax.jit
def _goal_rollout(positions, goals, valid, speed):
    def body(carry, _):
        p, v = carry
        offset = goals - p
        distance = jnp.linalg.norm(offset, axis=-1, keepdims=True)
        preferred = offset * jnp.minimum(speed / jnp.maximum(distance, 1e-9), 1.0 / DT)
        p, v = orca_step(p, v, preferred, valid, PARAMS, DT)
        return (p, v), (p, v)

    return jax.lax.scan(body, (positions, jnp.zeros_like(positions)), None, length=STEPS)[1]


@st.composite
def separated_scenes(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    points = []
    while len(points) < N_PROP:
        q = rng.uniform(-2.0, 2.0, 2)
        if all(np.linalg.norm(q - x) >= 0.6 for x in points):
            points.append(q)
    positions = np.array(points, np.float32)
    goals = -positions if draw(st.booleans()) else rng.uniform(-2.5, 2.5, (N_PROP, 2))
    valid = np.array(draw(st.lists(st.booleans(), min_size=N_PROP, max_size=N_PROP)))
    speed = draw(st.sampled_from([0.0, 0.8, 1.2, 3.0]))
    return positions, goals.astype(np.float32), valid, np.float32(speed)


@settings(max_examples=25, deadline=None)
@given(separated_scenes())
def test_rollouts_keep_separation_and_speed_limits(scene):
    positions, goals, valid, speed = scene
    trajectory, velocities = (np.asarray(x) for x in _goal_rollout(positions, goals, valid, speed))
    assert np.all(np.isfinite(trajectory)) and np.all(np.isfinite(velocities))
    assert np.all(np.linalg.norm(velocities[:, valid], axis=-1) <= 1.2 * (1 + 1e-5))
    np.testing.assert_array_equal(
        trajectory[:, ~valid], np.broadcast_to(positions[~valid], trajectory[:, ~valid].shape)
    )
    real = trajectory[:, valid]
    if real.shape[1] >= 2:
        distances = np.linalg.norm(real[:, :, None] - real[:, None], axis=-1)
        distances += np.eye(real.shape[1]) * 1e3
        assert distances.min() >= 0.6 - SEPARATION_TOLERANCE


@pytest.mark.slow  # ORCA op by op (every op dispatched and compiled on its own)
def test_jit_equals_no_jit():
    rng = np.random.default_rng(3)
    positions = rng.uniform(-1.0, 1.0, (4, 2)).astype(np.float32)
    velocities = rng.uniform(-0.8, 0.8, (4, 2)).astype(np.float32)
    preferred = rng.uniform(-1.5, 1.5, (4, 2)).astype(np.float32)
    valid = np.array([True, True, False, True])
    params = OrcaParams(max_neighbors=2)
    jitted, _ = _orca_jit(positions, velocities, preferred, valid, params, DT)
    eager, _ = orca_velocities(positions, velocities, preferred, valid, params, DT)  # op by op
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), atol=1e-5)


# --- parity with RVO2 ----------------------------------------------------------------------------


def parity_scenes():
    """Named deterministic scenes (positions, goals, per-agent params or None)."""
    rng = np.random.default_rng(2024)
    out = []
    for n in (2, 5, 8, 12):
        out.append((f"crossing-{n}", rng.uniform(-4, 4, (n, 2)), rng.uniform(-4, 4, (n, 2)), None))
        side = np.where(np.arange(n) % 2 == 0, -4.0, 4.0)
        start = np.stack(
            [
                side + rng.uniform(-0.1, 0.1, n),
                (np.arange(n) // 2) * 0.8 + rng.uniform(-0.2, 0.2, n),
            ],
            -1,
        )
        out.append((f"head-on-{n}", start, start * np.array([-1.0, 1.0]), None))
        if n > 2:  # a 2-agent circle is the antipodal pair of SYMMETRIC_SCENES
            angle = np.arange(n) / n * 2 * np.pi + rng.uniform(-0.05, 0.05, n)
            circle = 1.5 * np.stack([np.cos(angle), np.sin(angle)], -1)
            out.append((f"dense-circle-{n}", circle, -circle, None))
        blob = rng.uniform(-0.5, 0.5, (n, 2))
        out.append((f"overlapping-{n}", blob, rng.uniform(-4, 4, (n, 2)), None))
        rest = rng.uniform(-2, 2, (n, 2))
        goals = rest.copy()
        goals[0] = -rest[0]
        out.append((f"at-rest-{n}", rest, goals, None))
    n = 7
    mixed = {
        "neighbor_dist": rng.uniform(1.0, 10.0, n),
        "time_horizon": rng.uniform(1.0, 5.0, n),
        "radius": rng.uniform(0.2, 0.4, n),
        "max_speed": rng.uniform(0.5, 1.5, n),
    }
    out.append(
        ("per-agent-params-7", rng.uniform(-3, 3, (n, 2)), rng.uniform(-3, 3, (n, 2)), mixed)
    )
    return out


# Documented gap (module docstring, cause 2): an exactly antipodal pair deadlocks head-on and the
# way the symmetry breaks follows the last bit; with FMA contraction in XLA it can drift by cm.
SYMMETRIC_SCENES = [
    (
        "antipodal-pair",
        np.array([[3.0, 0.0], [-3.0, 1e-3]]),
        np.array([[-3.0, 0.0], [3.0, 1e-3]]),
        None,
    )
]


def _preferred(positions, goals):
    """RVO2's example rule, computed with the same float32 operations on both sides."""
    offset = (goals - positions).astype(np.float32)
    distance = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])[:, None]
    inverse = np.float32(1.0) / np.where(distance > 0, distance, np.float32(1.0))
    return np.where(distance > 1.0, offset * inverse.astype(np.float32), offset).astype(np.float32)


def _per_agent(params, n):
    base = {"neighbor_dist": 10.0, "time_horizon": 5.0, "radius": 0.3, "max_speed": 1.2}
    if params:
        base.update(params)
    return {k: np.broadcast_to(np.asarray(v, np.float32), (n,)) for k, v in base.items()}


def _run_rvo2(positions, goals, params):
    n = len(positions)
    p = _per_agent(params, n)
    simulator = pyrvo.RVOSimulator()
    simulator.set_time_step(DT)
    for i in range(n):
        simulator.add_agent(
            (float(positions[i, 0]), float(positions[i, 1])),
            float(p["neighbor_dist"][i]),
            10,
            float(p["time_horizon"][i]),
            float(p["time_horizon"][i]),
            float(p["radius"][i]),
            float(p["max_speed"][i]),
            (0.0, 0.0),
        )
    trajectory = []
    for _ in range(STEPS):
        now = np.array([simulator.get_agent_position(i).to_tuple() for i in range(n)], np.float32)
        for i, v in enumerate(_preferred(now, goals)):
            simulator.set_agent_pref_velocity(i, (float(v[0]), float(v[1])))
        simulator.do_step()
        trajectory.append([simulator.get_agent_position(i).to_tuple() for i in range(n)])
    return np.array(trajectory, np.float32)


@jax.jit
def _run_jax(positions, goals, valid, params):
    """100 steps of ``orca_step``; also whether any agent needed the 3-D program."""

    def body(carry, _):
        p, v = carry
        offset = goals - p
        distance = jnp.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])[:, None]
        inverse = 1.0 / jnp.where(distance > 0, distance, 1.0)
        preferred = jnp.where(distance > 1.0, offset * inverse, offset)
        _, info = orca_velocities(p, v, preferred, valid, params, DT)
        p, v = orca_step(p, v, preferred, valid, params, DT)
        return (p, v), (p, jnp.any(info.infeasible))

    trajectory, fallback = jax.lax.scan(
        body, (positions, jnp.zeros_like(positions)), None, length=STEPS
    )[1]
    return trajectory, jnp.any(fallback)


def parity_errors(scenes_list, with_fallback=False):
    """Max position error (m) over 100 steps per scene, RVO2 versus ``orca_step``; with
    ``with_fallback`` also the names of the scenes where the 3-D program was used."""
    errors, fallback = {}, []
    for name, positions, goals, params in scenes_list:
        positions = positions.astype(np.float32)
        goals = goals.astype(np.float32)
        n = len(positions)
        reference = _run_rvo2(positions, goals, params)
        padded = lambda x: np.concatenate([x, np.zeros((PAD - n,) + x.shape[1:], x.dtype)])  # noqa
        per_agent = {k: padded(v) for k, v in _per_agent(params, n).items()}
        jax_params = OrcaParams(max_neighbors=10, **per_agent)
        ours, used = _run_jax(padded(positions), padded(goals), np.arange(PAD) < n, jax_params)
        errors[name] = float(np.abs(np.asarray(ours)[:, :n] - reference).max())
        if used:
            fallback.append(name)
    return (errors, fallback) if with_fallback else errors


def test_parity_with_rvo2():
    """In this process XLA may contract ``a * b + c`` into FMA (RVO2 is built without): the
    scenes that never need the 3-D program agree within 1e-3 m; the others, and the symmetric
    dead-lock, within the documented 0.1 m (module docstring, causes 2 and 3)."""
    errors, fallback = parity_errors(parity_scenes(), with_fallback=True)
    print("parity errors (m):", json.dumps(errors), "3-D program used in:", fallback)
    assert max(v for k, v in errors.items() if k not in fallback) <= 1e-3, errors
    assert max(errors.values()) <= 0.1, errors
    symmetric = parity_errors(SYMMETRIC_SCENES)
    print("symmetric-scene errors (m):", json.dumps(symmetric))
    assert max(symmetric.values()) <= 0.1, symmetric


@pytest.mark.slow  # a second process: JAX imported and the parity scenes compiled again
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 ISA flag")
def test_parity_with_rvo2_is_exact_without_fma():
    """With FMA off (``--xla_cpu_max_isa=AVX``) float32 arithmetic is RVO2's, op for op."""
    expression = "t.parity_errors(t.parity_scenes() + t.SYMMETRIC_SCENES)"
    errors = run_without_fma("test_orca", expression, timeout=300)
    print("parity errors without FMA (m):", json.dumps(errors))
    assert max(errors.values()) <= 1e-6, errors


@functools.partial(jax.jit, static_argnums=1)
def _neighbours(positions, max_neighbors):
    valid = jnp.ones(positions.shape[0], bool)
    return jax.vmap(lambda i: orca.nearest_neighbors(i, positions, valid, 10.0, max_neighbors))(
        jnp.arange(positions.shape[0])
    )


def test_one_step_parity_and_neighbour_sets():
    """From the same random dense states, one step: feasible agents agree to rounding; the
    neighbours are RVO2's (same distances; same agents unless distances tie)."""
    rng = np.random.default_rng(7)
    n = 9
    worst = 0.0
    for trial in range(24):
        positions = rng.uniform(-2, 2, (n, 2)).astype(np.float32)
        if trial % 4 == 0:  # exact distance ties: a ring around agent 0 on the axes
            positions[1:5] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]
            positions[0] = 0.0
        velocities = rng.uniform(-0.8, 0.8, (n, 2)).astype(np.float32)
        preferred = rng.uniform(-1.2, 1.2, (n, 2)).astype(np.float32)
        max_neighbors = (2, 8)[trial % 2]
        simulator = pyrvo.RVOSimulator(DT, 10.0, max_neighbors, 5.0, 5.0, 0.3, 1.2)
        for i in range(n):
            simulator.add_agent(tuple(map(float, positions[i])))
            simulator.set_agent_velocity(i, tuple(map(float, velocities[i])))
            simulator.set_agent_pref_velocity(i, tuple(map(float, preferred[i])))
        simulator.do_step()
        reference = np.array([simulator.get_agent_velocity(i).to_tuple() for i in range(n)])
        params = OrcaParams(max_neighbors=max_neighbors)
        ours, info = _orca_jit(positions, velocities, preferred, np.ones(n, bool), params, DT)
        orders, actives = _neighbours(jnp.asarray(positions), max_neighbors)
        ours, infeasible = np.asarray(ours), np.asarray(info.infeasible)
        error = np.abs(ours - reference).max(axis=1)
        worst = max(worst, float(error[~infeasible].max(initial=0.0)))
        assert np.all(error[~infeasible] <= 1e-4), (trial, error)
        for i in range(n):
            theirs = [
                simulator.get_agent_agent_neighbor(i, k)
                for k in range(simulator.get_agent_num_agent_neighbors(i))
            ]
            mine = np.asarray(orders[i])[np.asarray(actives[i])].tolist()
            squared = np.sum((positions[i] - positions) ** 2, axis=-1)
            assert [squared[j] for j in mine] == [squared[j] for j in theirs]
            if len({squared[j] for j in range(n) if j != i}) == n - 1:
                assert mine == theirs
    print("one-step velocity error of feasible agents (m/s):", worst)
