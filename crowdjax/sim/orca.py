"""ORCA for agents, computed as the RVO2 library computes it, in pure JAX.

Reference: J. van den Berg, S. J. Guy, M. Lin, D. Manocha, "Reciprocal n-body collision
avoidance", Robotics Research (ISRR 2009), Springer 2011; the RVO2 library 2.0
(https://gamma.cs.unc.edu/RVO2/), ``Agent::computeNewVelocity``. This module is written from the
algorithm, not from the RVO2 source. Static obstacles (walls, pillars: their processed map, the
obstacle neighbours and ORCA lines) are :mod:`crowdjax.sim.obstacles`; given a map, each agent's
obstacle lines come first, before its agent lines, and the 3-D program keeps them as hard
constraints (below).

Notation (one agent ``i`` and a neighbour ``j``; vectors are 2-D, float32):

* ``p``, ``v``: position (m) and velocity (m/s); ``r``: radius (m); ``R = r_i + r_j``;
  ``tau``: time horizon (s); ``dt``: the simulation step (s); ``v_max``: maximum speed (m/s);
  ``v_pref``: preferred velocity (m/s).
* ``x = p_j - p_i`` relative position, ``u_rel = v_i - v_j`` relative velocity.
* ``det(a, b) = a_x b_y - a_y b_x``; ``a . b`` the dot product; ``eps = 1e-5`` (``RVO_EPSILON``).
* A line (half-plane) ``(q, d)``: point ``q``, unit direction ``d``; the permitted side is the
  left of ``d``: ``{v : det(d, q - v) <= 0}``.

Neighbours. Agent ``i`` sees the valid agents ``j != i`` with ``|p_i - p_j|^2 < neighbor_dist^2``,
keeps the ``max_neighbors`` nearest, and processes them in increasing squared distance (RVO2's
sorted insertion). Ties in distance are broken by agent index here, by k-d tree order in RVO2.

ORCA half-plane of neighbour ``j`` (velocity obstacle truncated at ``tau``). With
``w = u_rel - x / tau``:

* no collision (``|x|^2 > R^2``):

  - if ``w . x < 0`` and ``(w . x)^2 > R^2 |w|^2`` the closest boundary point of the velocity
    obstacle is on the cut-off circle (centre ``x / tau``, radius ``R / tau``):
    ``d = (w_hat_y, -w_hat_x)``, ``u = (R / tau - |w|) w_hat``;
  - otherwise it is on a leg, ``l = sqrt(|x|^2 - R^2)``; left leg when ``det(x, w) > 0``:
    ``d = (x_x l - x_y R, x_x R + x_y l) / |x|^2``, right leg otherwise:
    ``d = -(x_x l + x_y R, -x_x R + x_y l) / |x|^2``; then ``u = (u_rel . d) d - u_rel``;

* collision (``|x|^2 <= R^2``): the obstacle of one step, ``w = u_rel - x / dt``,
  ``d = (w_hat_y, -w_hat_x)``, ``u = (R / dt - |w|) w_hat``;

and the line is ``q = v_i + u / 2``, ``d`` (each agent takes half of the responsibility).

New velocity. The 2-D program ``v* = argmin_{|v| <= v_max, v on every permitted side} |v - v_pref|``
is solved incrementally over the lines (``linear_program_2``, Seidel style: when line ``k`` is
violated by the current optimum, the optimum moves onto line ``k``, ``linear_program_1``, which
clips the line to the speed disc and to the earlier lines). If line ``k`` cannot be satisfied the
program is infeasible, and the 3-D program (``linear_program_3``) minimises the largest violation
``max_k det(d_k, q_k - v)`` over the speed disc, by solving, for each line in turn that is violated
by more than the current maximum, a 2-D program on the bisector lines of that line with every
earlier one, optimising in the direction ``(-d_y, d_x)``. Then ``p <- p + v* dt``. With
obstacles the first ``O`` lines are the obstacle lines (``O = V`` slots of the map, inactive where
an edge gives none): the 2-D program visits them first, and the 3-D program's projected programs
take them as they are (never bisected, never relaxed; RVO2's ``numObstLines``), so only agent
lines are traded against each other. With obstacles the 3-D program, which far more agents need
among walls, runs batched only for the agents that need it (:func:`only_where`), and the
obstacle lines of a batch take the fewest slots (8, 32 or the map's ``V``) that hold every
agent's neighbour edges (:func:`batch_max_switch`): the same lines, in less padding.

Parity with RVO2 (``pyrvo`` 0.4.3 wraps RVO2 2.0.3, float, built without FMA): every expression
is evaluated with RVO2's operand order in float32 (``a / s`` for vectors is ``a * (1 / s)`` as in
RVO2's ``Vector2``; the example's preferred-velocity rule is reproduced the same way).
``tests/test_orca.py`` steps both 100 times on 20 scenes of 2 to 12 agents (crossing, head-on,
dense circle, overlapping, at rest, per-agent parameters) and an antipodal pair:

* with XLA's FMA contraction disabled (``XLA_FLAGS=--xla_cpu_max_isa=AVX``, run in a subprocess)
  the positions are bit-identical to RVO2's on every scene (max error 0.0 m);
* in a default process XLA contracts ``a * b + c`` into fused multiply-adds, so the last bit
  differs (one step: <= 1e-6 m/s on feasible agents); over 100 steps the max position error
  was 1e-6 .. 1e-4 m on most scenes and up to 9e-4 m on the densest (overlapping 12 agents).

Larger gaps are possible, and are bounded (0.1 m) in the tests, in three cases: (1) exact distance
ties, resolved by index here and by k-d tree order in RVO2, change the order of the lines or,
when ``max_neighbors`` truncates, the neighbour set itself (the tests check the distances agree);
the 2-D optimum does not depend on the order, its rounding and the 3-D fallback do; (2) rounding
differences are amplified in symmetric dead-locks (an exactly antipodal pair: up to 3e-2 m seen
with FMA, depending on how XLA fused the program); (3) the 3-D program is discontinuous in its
inputs (which line exceeds the running maximum violation), so a last-bit difference in a crowd
that needs it can select another line (one step from random dense states: up to 0.9 m/s seen
on infeasible agents; feasible agents stay within 1e-4 m/s, which the tests assert).

Deliberate departures, where RVO2 returns NaN: two agents at the same position with the same
velocity (``w = 0`` in the collision case) push apart along ``+x`` / ``-x`` by agent index.
Padded agents (``valid`` false) are neither seen nor moved; their velocity is returned unchanged.
The new velocity is clipped to ``v_max`` where it exceeds it by more than 1e-6 relative (RVO2
leaves the programs' float rounding, up to ~1e-4 relative after the 3-D program, in place).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.config import OrcaParams
from crowdjax.sim.obstacles import (
    RVO_EPSILON,
    Obstacles,
    neighbor_orca_lines,
    neighbor_range_sq,
    obstacle_neighbors,
)


class OrcaInfo(NamedTuple):
    """Per-agent diagnostics of one ORCA step, all ``(N,)``."""

    num_neighbors: jax.Array  # (N,) int32: ORCA lines used
    infeasible: jax.Array  # (N,) bool: the 2-D program failed, the 3-D fallback was used


class Lines(NamedTuple):
    """A fixed-size set of half-planes; ``active`` marks the lines that exist."""

    point: jax.Array  # (L, 2) m/s
    direction: jax.Array  # (L, 2) unit
    active: jax.Array  # (L,) bool


# --- float helpers with RVO2's operand order -------------------------------------------------


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _det(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _scale(vector: jax.Array, scalar: jax.Array) -> jax.Array:
    return vector * jnp.asarray(scalar)[..., None]


def _divide(vector: jax.Array, scalar: jax.Array) -> jax.Array:
    """``vector / scalar`` as RVO2 computes it (multiply by the reciprocal); finite at 0."""
    scalar = jnp.asarray(scalar)
    safe = jnp.where(scalar != 0, scalar, 1.0)
    return _scale(vector, 1.0 / safe)


def _safe_sqrt(value: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.maximum(value, 0.0))


# --- the half-planes ---------------------------------------------------------------------------


def orca_lines(
    position: jax.Array,
    velocity: jax.Array,
    radius: jax.Array,
    neighbor_position: jax.Array,
    neighbor_velocity: jax.Array,
    neighbor_radius: jax.Array,
    inv_time_horizon: jax.Array,
    inv_time_step: jax.Array,
    tie_sign: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """ORCA line ``(q, d)`` of one agent against ``L`` neighbours (module docstring formulas).

    ``position, velocity (2,)``, ``radius ()``; ``neighbor_* (L, 2)`` / ``(L,)``;
    ``tie_sign (L,)`` is +1 or -1, the push direction along x for coincident agents.
    Returns ``point (L, 2)``, ``direction (L, 2)``.
    """
    relative_position = neighbor_position - position
    relative_velocity = velocity - neighbor_velocity
    dist_sq = _dot(relative_position, relative_position)
    combined_radius = radius + neighbor_radius
    combined_radius_sq = combined_radius * combined_radius

    # No collision: truncated velocity obstacle.
    w = relative_velocity - _scale(relative_position, inv_time_horizon)
    w_length_sq = _dot(w, w)
    dot_product_1 = _dot(w, relative_position)
    on_cutoff = (dot_product_1 < 0.0) & (
        dot_product_1 * dot_product_1 > combined_radius_sq * w_length_sq
    )
    w_length = jnp.sqrt(w_length_sq)
    unit_w = _divide(w, w_length)
    cutoff_direction = jnp.stack([unit_w[:, 1], -unit_w[:, 0]], axis=-1)
    cutoff_u = _scale(unit_w, combined_radius * inv_time_horizon - w_length)

    leg = _safe_sqrt(dist_sq - combined_radius_sq)
    rx, ry = relative_position[:, 0], relative_position[:, 1]
    left = jnp.stack([rx * leg - ry * combined_radius, rx * combined_radius + ry * leg], axis=-1)
    right = -jnp.stack([rx * leg + ry * combined_radius, -rx * combined_radius + ry * leg], axis=-1)
    leg_direction = _divide(
        jnp.where((_det(relative_position, w) > 0.0)[:, None], left, right), dist_sq
    )
    dot_product_2 = _dot(relative_velocity, leg_direction)
    leg_u = _scale(leg_direction, dot_product_2) - relative_velocity

    # Collision: velocity obstacle of one time step.
    w_c = relative_velocity - _scale(relative_position, inv_time_step)
    w_c_length_sq = _dot(w_c, w_c)
    degenerate = w_c_length_sq <= 1e-20
    w_c_length = jnp.sqrt(w_c_length_sq)
    unit_w_c = _divide(w_c, w_c_length)
    fallback = jnp.stack([-tie_sign, jnp.zeros_like(tie_sign)], axis=-1)
    unit_w_c = jnp.where(degenerate[:, None], fallback, unit_w_c)
    w_c_length = jnp.where(degenerate, 0.0, w_c_length)
    collision_direction = jnp.stack([unit_w_c[:, 1], -unit_w_c[:, 0]], axis=-1)
    collision_u = _scale(unit_w_c, combined_radius * inv_time_step - w_c_length)

    apart = (dist_sq > combined_radius_sq)[:, None]
    on_cutoff = on_cutoff[:, None]
    direction = jnp.where(
        apart, jnp.where(on_cutoff, cutoff_direction, leg_direction), collision_direction
    )
    u = jnp.where(apart, jnp.where(on_cutoff, cutoff_u, leg_u), collision_u)
    point = velocity + 0.5 * u
    return point, direction


# --- the linear programs -----------------------------------------------------------------------


def linear_program_1(
    lines: Lines,
    line_index: jax.Array,
    radius: jax.Array,
    opt_velocity: jax.Array,
    direction_opt: bool,
) -> tuple[jax.Array, jax.Array]:
    """Optimum on line ``line_index`` within the disc and the active lines before it.

    The line ``q + t d`` meets the disc ``|v| <= radius`` for ``t`` in
    ``[-q.d - s, -q.d + s]``, ``s^2 = (q.d)^2 + radius^2 - |q|^2``; each earlier line ``k`` cuts
    it at ``t = det(d_k, q - q_k) / det(d, d_k)``, bounding ``t`` above when
    ``det(d, d_k) >= 0`` and below otherwise; a parallel earlier line (``|det| <= eps``) makes
    the program infeasible when ``q`` is on its forbidden side. With ``direction_opt`` the
    optimum is the end of the interval in the direction ``opt_velocity``, otherwise the
    projection of ``opt_velocity`` clipped to the interval. Returns ``(result (2,), ok ())``;
    the interval bounds are a min/max over all earlier lines at once, which gives RVO2's
    sequential answer exactly (the bounds only tighten).
    """
    point = lines.point[line_index]
    direction = lines.direction[line_index]
    earlier = lines.active & (jnp.arange(lines.active.shape[0]) < line_index)

    dot_product = _dot(point, direction)
    discriminant = dot_product * dot_product + radius * radius - _dot(point, point)
    sqrt_discriminant = _safe_sqrt(discriminant)
    t_left = -dot_product - sqrt_discriminant
    t_right = -dot_product + sqrt_discriminant

    denominator = _det(direction, lines.direction)
    numerator = _det(lines.direction, point - lines.point)
    parallel = jnp.abs(denominator) <= RVO_EPSILON
    t = numerator / jnp.where(parallel, 1.0, denominator)
    bounds_right = earlier & ~parallel & (denominator >= 0.0)
    bounds_left = earlier & ~parallel & (denominator < 0.0)
    t_right = jnp.minimum(t_right, jnp.min(jnp.where(bounds_right, t, jnp.inf)))
    t_left = jnp.maximum(t_left, jnp.max(jnp.where(bounds_left, t, -jnp.inf)))
    ok = (
        (discriminant >= 0.0)
        & ~jnp.any(earlier & parallel & (numerator < 0.0))
        & (t_left <= t_right)
    )

    if direction_opt:
        t_opt = jnp.where(_dot(opt_velocity, direction) > 0.0, t_right, t_left)
    else:
        t_proj = _dot(direction, opt_velocity - point)
        t_opt = jnp.where(t_proj < t_left, t_left, jnp.where(t_proj > t_right, t_right, t_proj))
    return point + t_opt * direction, ok


@jax.named_scope("linear_program_2")
def linear_program_2(
    lines: Lines,
    radius: jax.Array,
    opt_velocity: jax.Array,
    direction_opt: bool,
    num_visited: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Incremental 2-D program over the active lines and the disc ``|v| <= radius``.

    Starts from ``opt_velocity`` (scaled onto the circle when ``direction_opt`` or when it is
    outside the disc) and visits the lines in order; a line with ``det(d, q - v) > 0`` moves the
    optimum onto it (``linear_program_1``). Returns ``(result (2,), failed (), fail_index ())``:
    on failure at line ``k`` the result is the optimum before ``k`` (RVO2's ``lineFail``).
    ``num_visited`` (traced, optional): visit only the first lines, when no later one is active
    (a loop of that many steps instead of ``L``; the same result).
    """
    num_lines = lines.active.shape[0]
    if direction_opt:
        result = opt_velocity * radius
    else:
        opt_sq = _dot(opt_velocity, opt_velocity)
        scaled = _divide(opt_velocity, jnp.sqrt(opt_sq)) * radius
        result = jnp.where(opt_sq > radius * radius, scaled, opt_velocity)

    def visit(k, carry):
        result, failed, fail_index = carry
        violated = (
            lines.active[k] & ~failed & (_det(lines.direction[k], lines.point[k] - result) > 0.0)
        )
        candidate, ok = linear_program_1(lines, k, radius, opt_velocity, direction_opt)
        result = jnp.where(violated & ok, candidate, result)
        fail_now = violated & ~ok
        fail_index = jnp.where(fail_now, k, fail_index)
        return result, failed | fail_now, fail_index

    carry = (result, jnp.asarray(False), jnp.asarray(num_lines, jnp.int32))
    upper = num_lines if num_visited is None else num_visited
    return jax.lax.fori_loop(0, upper, visit, carry)


@jax.named_scope("linear_program_3")
def linear_program_3(
    lines: Lines,
    begin_line: jax.Array,
    radius: jax.Array,
    result: jax.Array,
    num_obstacle_lines: int | jax.Array = 0,
    num_visited: jax.Array | None = None,
) -> jax.Array:
    """3-D fallback: minimise the largest violation ``max_k det(d_k, q_k - v)`` in the disc.

    For each active line ``i >= begin_line`` violated by more than the current ``distance``,
    solve a 2-D program on the lines ``j < i`` projected onto line ``i``: their bisector with
    line ``i`` (point ``q_i + det(d_j, q_i - q_j) / det(d_i, d_j) d_i``, or ``(q_i + q_j) / 2``
    when anti-parallel; skipped when parallel), direction ``normalise(d_j - d_i)``, optimising in
    the direction ``(-d_i_y, d_i_x)``; keep the previous result if that program fails (rounding),
    then ``distance = det(d_i, q_i - v)``. The first ``num_obstacle_lines`` slots are obstacle
    lines: every active one enters each projected program unchanged, whatever ``i``.
    ``num_visited`` (traced, optional): no line past the first ``num_visited`` is active (shorter
    loops, the same result). Returns ``result (2,)``.
    """
    num_lines = lines.active.shape[0]

    def visit(i, carry):
        result, distance = carry
        point_i = lines.point[i]
        direction_i = lines.direction[i]
        violation = _det(direction_i, point_i - result)
        consider = lines.active[i] & (i >= begin_line) & (violation > distance)
        projected, optimise = _projected_lines(lines, i, num_obstacle_lines)
        inner = None if num_visited is None else jnp.maximum(i, num_obstacle_lines)
        candidate, failed, _ = linear_program_2(projected, radius, optimise, True, inner)
        result = jnp.where(consider & ~failed, candidate, result)
        distance = jnp.where(consider, _det(direction_i, point_i - result), distance)
        return result, distance

    # From ``begin_line`` on (no earlier line is considered): batched, the loop runs only as
    # many steps as the agents that failed need, none when no agent did (begin_line = L).
    upper = num_lines if num_visited is None else num_visited
    lower = jnp.minimum(jnp.asarray(begin_line, jnp.int32), upper)
    start = (result, jnp.asarray(0.0, result.dtype))
    result, _ = jax.lax.fori_loop(lower, upper, visit, start)
    return result


def _projected_lines(
    lines: Lines, i: jax.Array, num_obstacle_lines: int | jax.Array
) -> tuple[Lines, jax.Array]:
    """The 3-D program's 2-D program for line ``i``: its lines (the bisectors of line ``i``
    with every earlier active agent line, the obstacle lines unchanged) and the direction it
    optimises, ``(-d_i_y, d_i_x)``."""
    indices = jnp.arange(lines.active.shape[0])
    point_i = lines.point[i]
    direction_i = lines.direction[i]
    determinant = _det(direction_i, lines.direction)
    parallel = jnp.abs(determinant) <= RVO_EPSILON
    same_direction = parallel & (_dot(direction_i, lines.direction) > 0.0)
    crossing = point_i + _scale(
        direction_i,
        _det(lines.direction, point_i - lines.point) / jnp.where(parallel, 1.0, determinant),
    )
    midpoint = 0.5 * (point_i + lines.point)
    projected_point = jnp.where(parallel[:, None], midpoint, crossing)
    difference = lines.direction - direction_i
    projected_direction = _divide(difference, jnp.sqrt(_dot(difference, difference)))
    projected_active = lines.active & (indices < i) & ~same_direction
    if not (isinstance(num_obstacle_lines, int) and num_obstacle_lines == 0):
        obstacle = indices < num_obstacle_lines
        projected_point = jnp.where(obstacle[:, None], lines.point, projected_point)
        projected_direction = jnp.where(obstacle[:, None], lines.direction, projected_direction)
        projected_active = jnp.where(obstacle, lines.active, projected_active)
    projected = Lines(point=projected_point, direction=projected_direction, active=projected_active)
    return projected, jnp.stack([-direction_i[1], direction_i[0]])


# --- the rare fallback, computed only where it is needed --------------------------------------


def only_where(needed: jax.Array, function, default, *args, chunk: int = 16):
    """``function(*args)`` where ``needed`` (a bool), ``default`` elsewhere.

    Unbatched, a ``lax.cond``. Under ``jax.vmap`` (any number of nested levels, e.g. agents
    within trials within settings), the batch is flattened and only the rows that need it are
    computed: gathered ``chunk`` at a time into a vmapped ``function``, scattered back, in a
    loop that runs as many chunks as there are rows that need it (none when no row does). The
    rows' results are those of ``function`` alone (each row computed by itself), so the
    compaction changes nothing but the work: a rare, expensive branch (the 3-D fallback) costs
    what its rows cost, not what a batch-wide select of it would.
    """

    @jax.custom_batching.custom_vmap
    def one(needed, default, args):
        return jax.lax.cond(needed, lambda: function(*args), lambda: default)

    @jax.custom_batching.custom_vmap
    def rows(needed, default, args):
        return _needed_rows(needed, default, args, function, chunk)

    def broadcast(axis_size, in_batched, values):
        leaves, structure = jax.tree.flatten(values)
        flags = jax.tree.leaves(in_batched)
        return structure.unflatten(
            [
                value if batched else jnp.broadcast_to(value, (axis_size, *jnp.shape(value)))
                for value, batched in zip(leaves, flags, strict=True)
            ]
        )

    @one.def_vmap
    def _one_batched(axis_size, in_batched, needed, default, args):
        return _all_batched(rows(*broadcast(axis_size, in_batched, (needed, default, args))))

    @rows.def_vmap
    def _rows_batched(axis_size, in_batched, needed, default, args):
        values = broadcast(axis_size, in_batched, (needed, default, args))
        size = values[0].shape[1]
        flat = jax.tree.map(lambda x: x.reshape((axis_size * size, *x.shape[2:])), values)
        out = rows(*flat)
        return _all_batched(
            jax.tree.map(lambda x: x.reshape((axis_size, size, *x.shape[1:])), out)
        )

    return one(needed, default, args)


def _all_batched(out):
    """A ``custom_vmap`` rule's answer: ``out`` with every leaf marked batched."""
    return out, jax.tree.map(lambda _: True, out)


def _needed_rows(needed, default, args, function, chunk: int):
    """``default`` with the rows where ``needed (R,)`` replaced by ``function``'s, ``chunk``
    rows at a time (the rows that need it first, by index)."""
    num_rows = needed.shape[0]
    chunk = min(chunk, num_rows)
    count = jnp.sum(needed)
    position = jnp.where(needed, jnp.cumsum(needed) - 1, num_rows)
    listed = jnp.zeros((num_rows + chunk,), jnp.int32).at[position].set(
        jnp.arange(num_rows, dtype=jnp.int32), mode="drop"
    )

    def step(carry):
        begin, out = carry
        picked = jax.lax.dynamic_slice(listed, (begin,), (chunk,))
        taken = begin + jnp.arange(chunk) < count
        computed = jax.vmap(function)(*jax.tree.map(lambda x: x[picked], args))
        target = jnp.where(taken, picked, num_rows)
        out = jax.tree.map(lambda o, c: o.at[target].set(c, mode="drop"), out, computed)
        return begin + chunk, out

    _, out = jax.lax.while_loop(lambda carry: carry[0] < count, step, (0, default))
    return out


def batch_max_switch(index, branches, *operands):
    """``branches[index](*operands)``; under ``jax.vmap`` (any number of nested levels) the
    branch of the largest ``index`` in the batch runs, for every row.

    For branches that give every row the same answer from any index at least its own (one
    computation in more or less padding, say): a batch runs its cheapest sufficient branch,
    where a batched ``lax.switch`` would run and select between all of them.
    """

    @jax.custom_batching.custom_vmap
    def switch(index, operands):
        return jax.lax.switch(index, branches, *operands)

    @switch.def_vmap
    def _switch_batched(axis_size, in_batched, index, operands):
        index_batched, operands_batched = in_batched
        largest = jnp.max(index) if index_batched else index
        axes = tuple(
            jax.tree.map(lambda batched: 0 if batched else None, flags)
            for flags in operands_batched
        )
        mapped = [jax.vmap(branch, in_axes=axes) for branch in branches]
        return _all_batched(batch_max_switch(largest, mapped, *operands))

    return switch(index, operands)


# --- one agent, all agents -----------------------------------------------------------------------


def nearest_neighbors(
    index: jax.Array,
    positions: jax.Array,
    valid: jax.Array,
    neighbor_dist: jax.Array,
    max_neighbors: int,
) -> tuple[jax.Array, jax.Array]:
    """The ``max_neighbors`` nearest valid agents ``j != index`` with ``|p_i - p_j|^2 < range^2``.

    ``positions (M, 2)``, ``valid (M,)``; ``max_neighbors <= M - 1``. Returns ``order (K,)`` int,
    agent indices by increasing squared distance (ties by index), and ``active (K,)`` bool, false
    for the slots past the last neighbour found (they come last).
    """
    offset = positions[index] - positions
    dist_sq = _dot(offset, offset)
    others = jnp.arange(positions.shape[0])
    candidate = valid & (others != index) & (dist_sq < neighbor_dist * neighbor_dist)
    order = stable_order(jnp.where(candidate, dist_sq, jnp.inf))[:max_neighbors]
    return order, candidate[order]


def stable_order(keys: jax.Array) -> jax.Array:
    """``jnp.argsort(keys, stable=True)`` of a short ``(M,)`` vector (NaNs last), from the ranks
    of all ``M x M`` comparisons: for the handful of agents of a scene, elementwise work instead
    of XLA's sort (the largest single operation of a cv chunk's ORCA)."""
    index = jnp.arange(keys.shape[0])
    nan = jnp.isnan(keys)
    earlier_index = index[:, None] < index[None, :]  # [i, j]: i before j on a tie
    nan_i, nan_j, key_i, key_j = nan[:, None], nan[None, :], keys[:, None], keys[None, :]
    before = jnp.where(  # [i, j]: key i sorts before key j
        nan_i, nan_j & earlier_index, nan_j | (key_i < key_j) | ((key_i == key_j) & earlier_index)
    )
    rank = jnp.sum(before, axis=0)  # keys sorting before each key
    return jnp.sum(jnp.where(rank[None, :] == index[:, None], index[None, :], 0), axis=1)


def agent_velocity(
    index: jax.Array,
    positions: jax.Array,
    velocities: jax.Array,
    radii: jax.Array,
    valid: jax.Array,
    preferred_velocity: jax.Array,
    neighbor_dist: jax.Array,
    time_horizon: jax.Array,
    max_speed: jax.Array,
    time_step: jax.Array,
    max_neighbors: int,
    obstacles: Obstacles | None = None,
    time_horizon_obst: jax.Array | float = 5.0,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ORCA velocity of agent ``index`` among ``M`` agents (RVO2's ``computeNewVelocity``).

    ``positions, velocities (M, 2)``, ``radii (M,)``, ``valid (M,)``; the other arguments are the
    agent's own scalars, ``preferred_velocity (2,)``; ``obstacles`` a static map (its ``V``
    obstacle lines go first) or None. Returns ``(velocity (2,), num_lines (), infeasible ())``;
    ``num_lines`` counts the agent lines.
    """
    num_agents = positions.shape[0]
    num_lines = min(max_neighbors, num_agents - 1)
    position = positions[index]
    velocity = velocities[index]
    radius = radii[index]
    empty = Lines(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,), bool))
    if num_lines <= 0 and obstacles is None:
        result, _, _ = linear_program_2(empty, max_speed, preferred_velocity, False)
        return result, jnp.asarray(0, jnp.int32), jnp.asarray(False)

    if num_lines > 0:
        order, active = nearest_neighbors(index, positions, valid, neighbor_dist, num_lines)
        tie_sign = jnp.where(order > index, 1.0, -1.0)
        point, direction = orca_lines(
            position,
            velocity,
            radius,
            positions[order],
            velocities[order],
            radii[order],
            1.0 / time_horizon,
            1.0 / time_step,
            tie_sign,
        )
        lines = Lines(point, direction, active)
    else:
        lines = empty
    num_agent_lines = jnp.sum(lines.active).astype(jnp.int32)
    if obstacles is None:
        result, failed, fail_index = linear_program_2(lines, max_speed, preferred_velocity, False)
        result = jax.lax.cond(
            failed,
            lambda: linear_program_3(lines, fail_index, max_speed, result),
            lambda: result,
        )
        return _clip_speed(result, max_speed), num_agent_lines, failed

    range_sq = neighbor_range_sq(time_horizon_obst, max_speed, radius)
    order, neighbor = obstacle_neighbors(obstacles, position, range_sq)
    widths = _obstacle_widths(obstacles.num_vertices)
    count = jnp.sum(neighbor)
    branch = jnp.sum(count > jnp.asarray(widths[:-1], jnp.int32)).astype(jnp.int32)
    result, failed = batch_max_switch(
        branch,
        [partial(_among_obstacles, width) for width in widths],
        (obstacles, order, neighbor, position, velocity, radius, time_horizon_obst),
        lines,
        max_speed,
        preferred_velocity,
    )
    return _clip_speed(result, max_speed), num_agent_lines, failed


_OBSTACLE_WIDTHS = (8, 32)  # obstacle line slots tried before all V of the map


def _obstacle_widths(num_vertices: int) -> tuple[int, ...]:
    """The obstacle line slots of each branch of :func:`agent_velocity`, fewest first."""
    return tuple(width for width in _OBSTACLE_WIDTHS if width < num_vertices) + (num_vertices,)


def _among_obstacles(width, neighbors, lines, max_speed, preferred_velocity):
    """``(velocity (2,), infeasible ())`` of one agent among obstacles, its obstacle lines in
    ``width`` slots (enough for every neighbour edge: the programs loop over the lines there
    are, and ``width`` slots instead of the map's ``V`` make each visit cheaper).

    ``neighbors``: ``(obstacles, order, neighbor, position, velocity, radius,
    time_horizon_obst)``, :func:`obstacle_neighbors`' answer and what the lines need."""
    obstacles, order, neighbor, *agent = neighbors
    obstacle_lines = Lines(*neighbor_orca_lines(obstacles, order[:width], neighbor[:width], *agent))
    lines, num_obstacle_lines = _obstacle_lines_first(obstacle_lines, lines)
    num_visited = jnp.sum(lines.active).astype(jnp.int32)
    result, failed, fail_index = linear_program_2(
        lines, max_speed, preferred_velocity, False, num_visited
    )
    result = only_where(
        failed,
        linear_program_3,
        result,
        lines,
        fail_index,
        max_speed,
        result,
        num_obstacle_lines,
        num_visited,
    )
    return result, failed


def _obstacle_lines_first(obstacle_lines: Lines, lines: Lines) -> tuple[Lines, jax.Array]:
    """``(lines, num_obstacle_lines)``: the agent's obstacle lines (RVO2's order) before its
    agent ``lines``, the active lines of both kinds packed to the front in order, so that the
    programs loop over the lines there are, not over every slot."""
    num_obstacle_lines = jnp.sum(obstacle_lines.active).astype(jnp.int32)
    lines = jax.tree.map(lambda first, then: jnp.concatenate([first, then]), obstacle_lines, lines)
    packed = stable_order(jnp.where(lines.active, 0.0, 1.0))
    return jax.tree.map(lambda field: field[packed], lines), num_obstacle_lines


def _clip_speed(result: jax.Array, max_speed: jax.Array) -> jax.Array:
    """The programs land on the speed disc up to float32 rounding, which the 3-D program can
    accumulate to ~1e-4 relative (found by hypothesis); clip what exceeds v_max by more than
    1e-6 relative (smaller excesses are RVO2's own rounding, kept for bit parity)."""
    speed_sq = _dot(result, result)
    too_fast = speed_sq > jnp.square(max_speed * (1.0 + 1e-6))
    return jnp.where(
        too_fast, result * (max_speed / jnp.sqrt(jnp.where(too_fast, speed_sq, 1.0))), result
    )


def _per_agent(value, num_agents: int) -> jax.Array:
    return jnp.broadcast_to(jnp.asarray(value, jnp.float32), (num_agents,))


def orca_velocities(
    positions: jax.Array,
    velocities: jax.Array,
    preferred_velocities: jax.Array,
    valid: jax.Array,
    params: OrcaParams,
    dt: float | jax.Array,
    num_deciding: int | None = None,
    obstacles: Obstacles | None = None,
) -> tuple[jax.Array, OrcaInfo]:
    """New ORCA velocities of the first ``num_deciding`` agents (default: all ``M``).

    Every valid agent is seen as a neighbour with its current velocity; agents past
    ``num_deciding`` (a robot, say) are seen but do not run ORCA. ``params`` fields are scalars
    or ``(M,)``. ``obstacles``: the static map every deciding agent avoids
    (:func:`crowdjax.sim.obstacles.obstacles_from_polygons`, one map, ``V`` slots), or None (no
    obstacles; the result is then bit for bit that of the agent-only program). Returns
    ``(velocities (num_deciding, 2), info)``; padded agents keep their velocity.
    """
    num_agents = positions.shape[0]
    num_deciding = num_agents if num_deciding is None else num_deciding
    positions = jnp.asarray(positions, jnp.float32)
    velocities = jnp.asarray(velocities, jnp.float32)
    preferred_velocities = jnp.asarray(preferred_velocities, jnp.float32)
    valid = jnp.asarray(valid, bool)
    radii = _per_agent(params.radius, num_agents)
    neighbor_dist = _per_agent(params.neighbor_dist, num_agents)[:num_deciding]
    time_horizon = _per_agent(params.time_horizon, num_agents)[:num_deciding]
    max_speed = _per_agent(params.max_speed, num_agents)[:num_deciding]
    time_horizon_obst = _per_agent(params.time_horizon_obst, num_agents)[:num_deciding]
    time_step = jnp.asarray(dt, jnp.float32)

    def one(index, preferred, dist, horizon, speed, horizon_obst):
        return agent_velocity(
            index,
            positions,
            velocities,
            radii,
            valid,
            preferred,
            dist,
            horizon,
            speed,
            time_step,
            params.max_neighbors,
            obstacles,
            horizon_obst,
        )

    with jax.named_scope("orca_velocities"):
        new, count, infeasible = jax.vmap(one)(
            jnp.arange(num_deciding),
            preferred_velocities[:num_deciding],
            neighbor_dist,
            time_horizon,
            max_speed,
            time_horizon_obst,
        )
    deciding_valid = valid[:num_deciding]
    new = jnp.where(deciding_valid[:, None], new, velocities[:num_deciding])
    info = OrcaInfo(
        num_neighbors=jnp.where(deciding_valid, count, 0),
        infeasible=deciding_valid & infeasible,
    )
    return new, info


@jax.jit
def orca_step(
    positions: jax.Array,
    velocities: jax.Array,
    preferred_velocities: jax.Array,
    valid: jax.Array,
    params: OrcaParams,
    dt: float | jax.Array,
    obstacles: Obstacles | None = None,
) -> tuple[jax.Array, jax.Array]:
    """One RVO2 ``doStep``: every valid agent solves ORCA, then moves ``p <- p + v dt``.

    ``positions, velocities, preferred_velocities (N, 2)`` float32 (m, m/s), ``valid (N,)``
    bool, ``params`` an ``OrcaParams``, ``dt`` seconds, ``obstacles`` a static map or None.
    Returns ``(new_positions, new_velocities)``, both ``(N, 2)``; padded agents are returned
    unchanged.
    """
    new_velocities, _ = orca_velocities(
        positions, velocities, preferred_velocities, valid, params, dt, obstacles=obstacles
    )
    positions = jnp.asarray(positions, jnp.float32)
    moved = positions + new_velocities * jnp.asarray(dt, jnp.float32)
    new_positions = jnp.where(jnp.asarray(valid, bool)[:, None], moved, positions)
    return new_positions, new_velocities
