"""crowdjax.sim.obstacles and ORCA with static obstacles: the processed map, hand-built cases,
invariants, and parity with RVO2 (pyrvo) on corridors, pillars and doorways."""

from __future__ import annotations

import json
import platform

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from without_fma import run_without_fma

from crowdjax.config import OrcaParams, SimParams, WorldConfig
from crowdjax.sim import obstacles as obstacles_module
from crowdjax.sim.obstacles import obstacles_from_polygons, stack_obstacles
from crowdjax.sim.orca import orca_velocities

pyrvo = pytest.importorskip("pyrvo")

DT = 0.1
PARAMS = OrcaParams(
    neighbor_dist=10.0,
    max_neighbors=10,
    time_horizon=5.0,
    time_horizon_obst=2.0,
    radius=0.3,
    max_speed=1.2,
)
PAD = 10  # agents of every parity scene, padded: one compile
STEPS = 100
MAX_VERTICES = 40  # vertex slots of every parity map, splits included
MAX_DEPTH = 12


def _box(x0, y0, x1, y1):
    """A rectangle, counter-clockwise."""
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _regular(centre, radius, sides, phase=0.0):
    angle = phase + 2 * np.pi * np.arange(sides) / sides
    return list(zip(centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle)))


MAPS = {
    # A 2.5 m wide corridor between two wall segments, and the same between thick walls.
    "corridor-segments": [[(-6.0, -1.25), (6.0, -1.25)], [(6.0, 1.25), (-6.0, 1.25)]],
    "corridor-walls": [_box(-6.0, -1.65, 6.0, -1.25), _box(-6.0, 1.25, 6.0, 1.65)],
    # A square column and an octagonal one.
    "pillar-square": [_box(-0.5, -0.5, 0.5, 0.5)],
    "pillars": [_regular((0.0, 0.0), 0.6, 8, 0.1), _box(1.2, 1.2, 1.7, 1.7)],
    # A wall across x = 0 with a 1 m opening; a wall and a crossing segment (the tree splits).
    "doorway": [_box(-0.1, -5.0, 0.1, -0.5), _box(-0.1, 0.5, 0.1, 5.0)],
    "doorway-segments": [[(0.0, -5.0), (0.0, -0.5)], [(0.0, 0.5), (0.0, 5.0)], [(-3, 3), (3, -3)]],
    # A non-convex (L-shaped) room corner.
    "corner": [[(-3.0, -3.0), (1.0, -3.0), (1.0, -2.6), (-2.6, -2.6), (-2.6, 1.0), (-3.0, 1.0)]],
}


def _scene_agents(name, rng):
    """Start and goal positions of the agents of map ``name`` (metres)."""
    if name.startswith("corridor"):
        n = 6
        side = np.where(np.arange(n) % 2 == 0, -4.5, 4.5)
        start = np.stack([side + rng.uniform(-0.3, 0.3, n), rng.uniform(-0.8, 0.8, n)], -1)
        goal = np.stack([-side, rng.uniform(-0.8, 0.8, n)], -1)
    elif name.startswith("pillar"):
        n = 8
        angle = np.arange(n) / n * 2 * np.pi + rng.uniform(-0.1, 0.1, n)
        start = 3.0 * np.stack([np.cos(angle), np.sin(angle)], -1)
        goal = -start
    elif name.startswith("doorway"):
        n = 6
        side = np.where(np.arange(n) % 2 == 0, -3.0, 3.0)
        start = np.stack([side + rng.uniform(-0.5, 0.5, n), rng.uniform(-2.0, 2.0, n)], -1)
        goal = np.stack([-side, rng.uniform(-2.0, 2.0, n)], -1)
    else:  # corner: agents walk along and into the corner
        n = 5
        start = np.stack([rng.uniform(-2.0, 0.5, n), rng.uniform(-2.0, 0.5, n)], -1)
        goal = np.stack([rng.uniform(-3.5, -2.0, n), rng.uniform(-3.5, -2.0, n)], -1)
    return start.astype(np.float32), goal.astype(np.float32)


def parity_scenes():
    rng = np.random.default_rng(26)
    return [(name, polygons, *_scene_agents(name, rng)) for name, polygons in MAPS.items()]


def _padded_map(polygons):
    return obstacles_from_polygons(polygons, max_vertices=MAX_VERTICES, max_depth=MAX_DEPTH)


def _simulator(polygons, params=PARAMS):
    simulator = pyrvo.RVOSimulator(
        DT,
        float(params.neighbor_dist),
        params.max_neighbors,
        float(params.time_horizon),
        float(params.time_horizon_obst),
        float(params.radius),
        float(params.max_speed),
    )
    for polygon in polygons:
        simulator.add_obstacle([tuple(map(float, vertex)) for vertex in polygon])
    simulator.process_obstacles()
    return simulator


# --- the processed map ---------------------------------------------------------------------------


def test_processed_map_is_rvo2s_with_its_splits():
    """Vertices (splits included, in RVO2's order), neighbours, directions and convexity equal
    RVO2's after ``processObstacles``, on every parity map and one that splits several edges."""
    crossing = [_box(-1.0, -1.0, 1.0, 1.0), [(-3.0, 0.5), (3.0, 0.5)], [(0.2, -3.0), (0.3, 3.0)]]
    for polygons in [*MAPS.values(), crossing]:
        simulator = _simulator(polygons)
        processed = obstacles_from_polygons(polygons)
        count = simulator.get_num_obstacle_vertices()
        assert int(np.sum(processed.valid)) == count
        points = np.array([simulator.get_obstacle_vertex(i).to_tuple() for i in range(count)])
        np.testing.assert_array_equal(
            np.asarray(processed.point)[:count], points.astype(np.float32)
        )
        following = [simulator.get_next_obstacle_vertex(i) for i in range(count)]
        previous = [simulator.get_prev_obstacle_vertex(i) for i in range(count)]
        np.testing.assert_array_equal(np.asarray(processed.next_vertex)[:count], following)
        np.testing.assert_array_equal(np.asarray(processed.previous_vertex)[:count], previous)
    assert int(np.sum(obstacles_from_polygons(crossing).valid)) > 4 + 2 + 2  # it did split
    square = obstacles_from_polygons([_box(0.0, 0.0, 2.0, 1.0)])
    np.testing.assert_array_equal(square.unit_direction, [[1, 0], [0, 1], [-1, 0], [0, -1]])
    corner = obstacles_from_polygons(MAPS["corner"])
    convex = np.asarray(corner.is_convex)[np.asarray(corner.valid)].tolist()
    assert convex[:6] == [True, True, True, False, True, True]  # the inner corner; then splits
    assert all(convex[6:])


def test_bad_polygons_are_refused():
    for polygon, message in [
        ([(0.0, 0.0)], "fewer than two"),
        ([(0.0, 0.0), (0.0, 1.0), (1.0, 0.0)], "clockwise"),
        ([(0.0, 0.0), (np.nan, 1.0)], "not finite"),
    ]:
        with pytest.raises(ValueError, match=message):
            obstacles_from_polygons([polygon])
    with pytest.raises(ValueError, match="max_vertices"):
        obstacles_from_polygons([_box(0, 0, 1, 1)], max_vertices=3)


# --- hand-built cases ----------------------------------------------------------------------------


_orca_jit = jax.jit(orca_velocities)  # every test runs PAD agents and MAX_VERTICES slots


def test_no_obstacles_and_an_empty_map_change_nothing():
    """A map whose walls are out of range, and an empty map, give the agent-only velocities bit
    for bit (the obstacle lines are inactive)."""
    rng = np.random.default_rng(1)
    positions = rng.uniform(-2, 2, (PAD, 2)).astype(np.float32)
    velocities = rng.uniform(-0.8, 0.8, (PAD, 2)).astype(np.float32)
    preferred = rng.uniform(-1.5, 1.5, (PAD, 2)).astype(np.float32)
    valid = np.arange(PAD) != 3
    plain, plain_info = _orca_jit(positions, velocities, preferred, valid, PARAMS, DT)
    for polygons in ([_box(50.0, 50.0, 51.0, 51.0)], []):
        walled, info = _orca_jit(
            positions, velocities, preferred, valid, PARAMS, DT, obstacles=_padded_map(polygons)
        )
        np.testing.assert_array_equal(np.asarray(walled), np.asarray(plain))
        np.testing.assert_array_equal(info.infeasible, plain_info.infeasible)


def test_an_agent_walking_into_a_wall_stops_short_of_it():
    """One agent heads at a wall 1 m ahead at full speed: it never gets closer than its radius
    (nor past the wall but round its end), and it slides along it when heading at an angle;
    without the wall it walks through."""
    wall = _padded_map([[(1.0, -3.0), (1.0, 3.0)]])
    valid = np.arange(PAD) == 0  # one agent; the others padding
    for heading, obstacles in (([1.2, 0.0], wall), ([0.85, 0.85], wall), ([1.2, 0.0], None)):
        position, velocity = np.zeros((PAD, 2), np.float32), np.zeros((PAD, 2), np.float32)
        preferred = np.zeros((PAD, 2), np.float32)
        preferred[0] = heading
        for _ in range(40):
            velocity, _ = _orca_jit(
                position, velocity, preferred, valid, PARAMS, DT, obstacles=obstacles
            )
            position = np.asarray(position + velocity * np.float32(DT))
            if obstacles is not None:
                assert float(obstacles_module.clearance(wall, position[0])) >= 0.3 - 1e-5
                assert position[0, 0] <= 1.0 - 0.3 + 1e-5 or position[0, 1] > 3.0
        if obstacles is None:
            assert position[0, 0] > 1.0  # through where the wall was
        elif heading[1] > 0:
            assert position[0, 1] > 2.0  # it slid along the wall


def test_obstacle_neighbours_are_rvo2s_in_order():
    """From random positions in every parity map: the obstacle neighbours (vertex ids, in order)
    are exactly RVO2's."""
    rng = np.random.default_rng(5)
    query = jax.jit(obstacles_module.obstacle_neighbors)
    for name, polygons in MAPS.items():
        simulator = _simulator(polygons)
        positions = rng.uniform(-5, 5, (12, 2)).astype(np.float32)
        for position in positions:
            simulator.add_agent(tuple(map(float, position)))
        simulator.do_step()
        processed = _padded_map(polygons)
        range_sq = np.float32(np.float32(2.0) * np.float32(1.2) + np.float32(0.3)) ** 2
        for i, position in enumerate(positions):
            theirs = [
                simulator.get_agent_obstacle_neighbor(i, k)
                for k in range(simulator.get_agent_num_obstacle_neighbors(i))
            ]
            order, active = query(processed, jnp.asarray(position), range_sq)
            assert np.asarray(order)[np.asarray(active)].tolist() == theirs, (name, i)


@pytest.mark.slow  # a compiled program no default test shares
def test_padded_maps_batch_under_vmap():
    """Three different maps, each padded only to the largest of the three, stacked and vmapped,
    equal each map run on its own (padded further)."""
    names = ["corridor-walls", "pillars", "doorway-segments"]
    maps = stack_obstacles([obstacles_from_polygons(MAPS[name]) for name in names])
    assert maps.point.shape[1] < MAX_VERTICES
    rng = np.random.default_rng(9)
    positions = rng.uniform(-3, 3, (3, PAD, 2)).astype(np.float32)
    velocities = rng.uniform(-0.8, 0.8, (3, PAD, 2)).astype(np.float32)
    preferred = rng.uniform(-1.2, 1.2, (3, PAD, 2)).astype(np.float32)
    valid = np.ones(PAD, bool)

    def one(p, v, u, obstacles):
        return orca_velocities(p, v, u, valid, PARAMS, DT, obstacles=obstacles)[0]

    batched = jax.jit(jax.vmap(one))(positions, velocities, preferred, maps)
    for k, name in enumerate(names):
        alone, _ = _orca_jit(
            positions[k],
            velocities[k],
            preferred[k],
            valid,
            PARAMS,
            DT,
            obstacles=_padded_map(MAPS[name]),
        )
        np.testing.assert_allclose(np.asarray(batched[k]), np.asarray(alone), atol=1e-6)


def test_obstacle_line_slots_follow_the_agent_with_the_most_neighbour_edges():
    """A batch runs the obstacle lines in the fewest slots (8) that hold every agent's
    neighbour edges, else in all of them: an agent inside a ring of 12 short walls, heading for
    the farthest (its 12th line), gets RVO2's velocity (within 1e-4 m/s as in the one-step
    parity test) batched with three agents in the open; so do those three on their own."""
    angles = 2 * np.pi * np.arange(12) / 12
    ring = [  # 12 short walls tangent to a circle of 2.3 m, each facing its centre
        [(2.3 * c + 0.25 * s, 2.3 * s - 0.25 * c), (2.3 * c - 0.25 * s, 2.3 * s + 0.25 * c)]
        for c, s in zip(np.cos(angles), np.sin(angles))
    ]
    obstacles = obstacles_from_polygons(ring)
    positions = np.array([[0.2, 0.0], [6.0, 6.0], [-6.0, 3.0], [4.0, -4.0]], np.float32)
    velocities = np.array([[-0.3, 0.0], [-0.5, 0.0], [0.3, 0.3], [0.0, 0.6]], np.float32)
    preferred = np.array([[-1.2, 0.0], [-1.0, -1.0], [1.0, -0.3], [-0.5, 1.0]], np.float32)
    range_value = np.float32(PARAMS.time_horizon_obst) * np.float32(1.2) + np.float32(0.3)
    counts = [
        int(obstacles_module.obstacle_neighbors(obstacles, p, range_value**2)[1].sum())
        for p in positions
    ]
    assert counts[0] > 8 and max(counts[1:]) <= 8, counts

    for agents in ([0, 1, 2, 3], [1, 2, 3]):
        simulator = _simulator(ring)
        for i in agents:
            simulator.add_agent(tuple(map(float, positions[i])))
            simulator.set_agent_velocity(agents.index(i), tuple(map(float, velocities[i])))
            simulator.set_agent_pref_velocity(agents.index(i), tuple(map(float, preferred[i])))
        simulator.do_step()
        reference = [simulator.get_agent_velocity(k).to_tuple() for k in range(len(agents))]
        ours, _ = jax.jit(orca_velocities)(
            positions[agents],
            velocities[agents],
            preferred[agents],
            np.ones(len(agents), bool),
            PARAMS,
            DT,
            obstacles=obstacles,
        )
        np.testing.assert_allclose(np.asarray(ours), np.array(reference), atol=1e-4)


# --- parity with RVO2 ----------------------------------------------------------------------------


def _preferred(positions, goals):
    """RVO2's example rule, with the same float32 operations on both sides."""
    offset = (goals - positions).astype(np.float32)
    distance = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])[:, None]
    inverse = np.float32(1.0) / np.where(distance > 0, distance, np.float32(1.0))
    return np.where(distance > 1.0, offset * inverse.astype(np.float32), offset).astype(np.float32)


def _over_speed(velocity):
    """RVO2 velocities ``(n, 2)`` above v_max by more than 1e-6 relative: the 3-D program's
    rounding, which crowdjax clips (crowdjax.sim.orca, "deliberate departures")."""
    velocity = np.asarray(velocity, np.float32)
    speed_sq = velocity[:, 0] * velocity[:, 0] + velocity[:, 1] * velocity[:, 1]
    return speed_sq > np.square(np.float32(PARAMS.max_speed) * np.float32(1.0 + 1e-6))


def _clipped(velocity):
    """``velocity (n, 2)`` clipped as crowdjax clips it, in float32."""
    velocity = np.asarray(velocity, np.float32)
    speed_sq = velocity[:, 0] * velocity[:, 0] + velocity[:, 1] * velocity[:, 1]
    scale = np.float32(PARAMS.max_speed) / np.sqrt(speed_sq)
    return np.where(_over_speed(velocity)[:, None], velocity * scale[:, None], velocity)


def _run_rvo2(polygons, positions, goals):
    """RVO2's trajectory ``(T, n, 2)`` and whether a velocity was ever over v_max."""
    simulator = _simulator(polygons)
    n = len(positions)
    for i in range(n):
        simulator.add_agent(tuple(map(float, positions[i])))
    trajectory, over_speed = [], False
    for _ in range(STEPS):
        now = np.array([simulator.get_agent_position(i).to_tuple() for i in range(n)], np.float32)
        for i, v in enumerate(_preferred(now, goals)):
            simulator.set_agent_pref_velocity(i, (float(v[0]), float(v[1])))
        simulator.do_step()
        trajectory.append([simulator.get_agent_position(i).to_tuple() for i in range(n)])
        velocity = [simulator.get_agent_velocity(i).to_tuple() for i in range(n)]
        over_speed |= bool(np.any(_over_speed(velocity)))
    return np.array(trajectory, np.float32), over_speed


@jax.jit
def _run_jax(obstacles, positions, goals, valid):
    """100 steps of ``orca_step`` among the walls; also whether the 3-D program was used."""

    def body(carry, _):
        p, v = carry
        offset = goals - p
        distance = jnp.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])[:, None]
        inverse = 1.0 / jnp.where(distance > 0, distance, 1.0)
        preferred = jnp.where(distance > 1.0, offset * inverse, offset)
        new_v, info = orca_velocities(p, v, preferred, valid, PARAMS, DT, obstacles=obstacles)
        new_p = jnp.where(valid[:, None], p + new_v * DT, p)
        return (new_p, new_v), (new_p, jnp.any(info.infeasible))

    start = (positions, jnp.zeros_like(positions))
    trajectory, fallback = jax.lax.scan(body, start, None, length=STEPS)[1]
    return trajectory, jnp.any(fallback)


def _pad(agents):
    """``(n, 2)`` per-agent rows padded with zeros to ``PAD``."""
    return np.concatenate([agents, np.zeros((PAD - len(agents), 2), agents.dtype)])


def parity_errors():
    """Max position error (m) over 100 steps per parity scene, RVO2 versus ``orca_step``; the
    scenes where the 3-D program was used, and those where RVO2's speed ever exceeded v_max."""
    errors, fallback, over_speed = {}, [], []
    for name, polygons, positions, goals in parity_scenes():
        n = len(positions)
        reference, over = _run_rvo2(polygons, positions, goals)
        valid = np.arange(PAD) < n
        ours, used = _run_jax(_padded_map(polygons), _pad(positions), _pad(goals), valid)
        errors[name] = float(np.abs(np.asarray(ours)[:, :n] - reference).max())
        fallback += [name] if used else []
        over_speed += [name] if over else []
    return errors, fallback, over_speed


def test_free_running_parity_with_rvo2():
    """Corridors, pillars, doorways, a non-convex corner, several agents, 100 steps: positions
    within 1e-3 m of RVO2's (in this process XLA may contract ``a * b + c`` into FMA; without it
    they are identical, ``test_parity_is_exact_without_fma``)."""
    errors, fallback, _ = parity_errors()
    print("obstacle parity errors (m):", json.dumps(errors), "3-D program used in:", fallback)
    assert len(fallback) >= 3  # the scenes exercise the 3-D program with obstacle lines
    assert max(errors.values()) <= 1e-3, errors


def one_step_errors():
    """From random states in every parity map (agents anywhere, in contact with walls
    included): the largest one-step velocity error (m/s) of feasible and infeasible agents,
    against RVO2's velocity, and against it clipped to v_max as crowdjax clips it."""
    rng = np.random.default_rng(11)
    worst = {"feasible": 0.0, "infeasible": 0.0, "clipped": 0.0}
    for polygons in MAPS.values():
        processed = _padded_map(polygons)
        for _ in range(4):
            n = PAD
            positions = rng.uniform(-4, 4, (n, 2)).astype(np.float32)
            velocities = rng.uniform(-0.8, 0.8, (n, 2)).astype(np.float32)
            preferred = rng.uniform(-1.2, 1.2, (n, 2)).astype(np.float32)
            simulator = _simulator(polygons)
            for i in range(n):
                simulator.add_agent(tuple(map(float, positions[i])))
                simulator.set_agent_velocity(i, tuple(map(float, velocities[i])))
                simulator.set_agent_pref_velocity(i, tuple(map(float, preferred[i])))
            simulator.do_step()
            reference = np.array([simulator.get_agent_velocity(i).to_tuple() for i in range(n)])
            ours, info = _orca_jit(
                positions, velocities, preferred, np.ones(n, bool), PARAMS, DT, obstacles=processed
            )
            error = np.abs(np.asarray(ours) - reference).max(axis=1)
            clipped = np.abs(np.asarray(ours) - _clipped(reference)).max()
            worst["clipped"] = max(worst["clipped"], float(clipped))
            infeasible = np.asarray(info.infeasible)
            worst["feasible"] = max(worst["feasible"], float(error[~infeasible].max(initial=0)))
            worst["infeasible"] = max(worst["infeasible"], float(error[infeasible].max(initial=0)))
    return worst


def test_one_step_parity_with_rvo2():
    """One step from random states: every agent within 1e-4 m/s of RVO2's velocity."""
    worst = one_step_errors()
    print("one-step velocity errors (m/s):", json.dumps(worst))
    assert max(worst.values()) <= 1e-4, worst


@pytest.mark.slow  # a second process: JAX imported and the parity scenes compiled again
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 ISA flag")
def test_parity_is_exact_without_fma():
    """With FMA off (``--xla_cpu_max_isa=AVX``) float32 arithmetic is RVO2's, op for op: one step
    gives RVO2's velocities bit for bit on feasible agents, and on the others up to crowdjax's
    clip of RVO2's over-speed rounding (within an ulp of it clipped in NumPy); 100 steps give
    RVO2's positions bit for bit in every scene where that clip never acts (within 1e-6 m where
    it does)."""
    expression = "[t.parity_errors(), t.one_step_errors()]"
    (free_running, _, over_speed), one_step = run_without_fma(
        "test_orca_obstacles", expression, timeout=600
    )
    print("without FMA: positions (m)", json.dumps(free_running), "clip acted in", over_speed)
    print("without FMA: one-step velocities (m/s)", json.dumps(one_step))
    assert len(over_speed) < len(free_running)
    assert all(error == 0.0 for name, error in free_running.items() if name not in over_speed)
    assert max(free_running.values()) <= 1e-6, free_running
    assert one_step["clipped"] <= 2.5e-7, one_step  # the clip's own rounding (XLA's rsqrt)
    assert one_step["feasible"] == 0.0, one_step


# --- invariants ----------------------------------------------------------------------------------


def test_agents_keep_clear_of_walls_in_every_parity_scene():
    """Over the free-running scenes no agent's centre comes closer to a wall than its radius
    (less 1e-3 m of rounding)."""
    clearance = jax.jit(jax.vmap(obstacles_module.clearance, in_axes=(None, 0)))
    for name, polygons, positions, goals in parity_scenes():
        n = len(positions)
        processed = _padded_map(polygons)
        trajectory, _ = _run_jax(processed, _pad(positions), _pad(goals), np.arange(PAD) < n)
        distances = clearance(processed, jnp.asarray(trajectory)[:, :n].reshape(-1, 2))
        assert float(jnp.min(distances)) >= 0.3 - 1e-3, name


# --- the world with walls ------------------------------------------------------------------------


def _walled_scene(obstacles):
    """Two ORCA goal seekers crossing past a pillar above a wall; the robot below it."""
    from crowdjax.sim import behaviours
    from crowdjax.types import BehaviourParams, Scene

    start = jnp.array([[-2.5, 0.2], [2.5, 0.4]])
    goal = jnp.array([[2.5, 1.5], [-2.5, -1.0]])  # at an angle: round the top, the bottom
    return Scene(
        condition=jnp.asarray(0),
        human_valid=jnp.ones(2, bool),
        human_position=start,
        human_velocity=jnp.zeros((2, 2)),
        behaviour=BehaviourParams(
            kind=jnp.full((2,), behaviours.GOAL_SEEKER),
            start=start,
            goal=goal,
            turn_point=start,
            preferred_speed=jnp.full((2,), 1.0),
            trajectory=jnp.zeros((2, 1, 2)),
        ),
        robot_position=jnp.array([0.0, -2.5]),
        robot_goal=jnp.array([0.0, 5.0]),
        obstacles=obstacles,
    )


WALLED = [[(3.0, -1.6), (-3.0, -1.6)], _box(-0.4, -0.2, 0.4, 0.6)]


def _distance_to_edges(point, polygons):
    """Distance (m) from ``point`` to the nearest polygon edge, in float64."""
    best = np.inf
    for polygon in polygons:
        vertices = np.asarray(polygon, float)
        for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
            t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(point - (a + t * (b - a)))))
    return best


@pytest.mark.slow  # a compiled program no default test shares
def test_world_walls_collide_with_the_robot_and_steer_the_humans():
    """The robot driven at a wall: a wall collision (its own flag; not a collision with people)
    from the first step closer than its radius, which ends the trial under end_on_collision;
    the clearance is recorded every step; the ORCA humans pass the pillar without touching it.
    Without a map nothing of this exists (the fields stay None)."""
    from crowdjax.sim import world

    config = WorldConfig(max_humans=2, num_steps=60, end_on_collision=True, freeze_when_done=False)
    params = SimParams(robot_max_speed=0.8)
    obstacles = obstacles_from_polygons(WALLED)
    scene = _walled_scene(obstacles)

    @jax.jit
    def rollout(scene):
        def body(state, _):
            return world.world_step(scene, state, jnp.array([0.0, 0.8]), params, config)

        return jax.lax.scan(body, world.initial_state(scene), None, length=config.num_steps)

    final, steps = jax.device_get(rollout(scene))
    expected = [_distance_to_edges(p, WALLED) for p in steps.robot_position]
    np.testing.assert_allclose(steps.wall_clearance, expected, atol=1e-5)
    touching = steps.wall_clearance < 0.3
    first = int(np.argmax(touching))
    assert touching.any() and not touching[:first].any()
    np.testing.assert_array_equal(steps.wall_collided, np.arange(config.num_steps) >= first)
    assert final.wall_collided and final.stopped and not final.collided and not final.success
    assert steps.done[first] and not steps.done[first - 1]
    humans = steps.human_positions.reshape(-1, 2)
    clearance = jax.vmap(obstacles_module.clearance, in_axes=(None, 0))(obstacles, humans)
    assert float(jnp.min(clearance)) >= 0.3 - 1e-3
    final_x = steps.human_positions[-1, :, 0]
    assert final_x[0] > 0.4 and final_x[1] < -0.4  # both beyond the pillar's far face

    open_floor = scene.replace(obstacles=None)
    state = jax.eval_shape(world.initial_state, open_floor)
    _, output = jax.eval_shape(
        lambda s: world.world_step(open_floor, s, jnp.zeros(2), params, config), state
    )
    assert state.wall_collided is None and output.wall_clearance is None
