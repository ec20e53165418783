"""Static polygonal obstacles for ORCA, processed and used as the RVO2 library does, in pure JAX.

Reference: the RVO2 library 2.0 (https://gamma.cs.unc.edu/RVO2/): ``RVOSimulator::addObstacle``,
``processObstacles`` (the obstacle k-d tree, ``KdTree::buildObstacleTree``), the obstacle
neighbour query (``KdTree::queryObstacleTreeRecursive``, ``Agent::insertObstacleNeighbor``) and
the obstacle half of ``Agent::computeNewVelocity``; J. van den Berg, S. J. Guy, M. Lin,
D. Manocha, "Reciprocal n-body collision avoidance", ISRR 2009, section 5 (static obstacles).

Notation (one agent at ``p`` with velocity ``v`` and radius ``r``; float32 as in RVO2):

* A polygon is a list of vertices counter-clockwise (the free space is on the right of every
  edge as it is walked; a two-vertex polygon is a wall segment, walked both ways). Each vertex
  ``o`` starts the edge ``o -> next(o)``; ``d_o = normalise(next(o) - o)`` (RVO2's ``unitDir``);
  ``o`` is convex when ``leftOf(previous(o), o, next(o)) >= 0`` (always for a segment), with
  ``leftOf(a, b, c) = det(a - c, b - a)``, positive when ``c`` is left of ``a -> b``.
* The k-d tree (built once, on the host, by :func:`obstacles_from_polygons`): each node is an
  edge whose line splits the remaining edges into those left and right of it, the node chosen
  to minimise ``(max(#left, #right), min(#left, #right))`` (first such edge on a tie); an edge
  that crosses the line is split there into two (the new vertex is convex, keeps ``d``, and is
  appended after every polygon vertex, in the order RVO2 creates them). Splitting changes the
  edges every agent sees, so it is reproduced bit for bit.
* ``tau_o``: the obstacle time horizon (``time_horizon_obst``); ``range^2 = (tau_o v_max + r)^2``.

Neighbours (``obstacle_neighbors``). An edge ``a -> b`` is a neighbour when the agent is on its
right (``leftOf(a, b, p) < 0``: it sees the outside), its squared distance to the segment is
below ``range^2``, and the tree query reaches it: the query visits the subtree on the agent's
side of a node first, then the node, then the other subtree only when the node's line is nearer
than ``range`` (``leftOf^2 / |b - a|^2 < range^2``). Neighbours are processed in increasing
squared distance, ties in the query's visiting order (RVO2's stable insertion); the visiting
order is a lexicographic order over the nodes' paths from the root (near subtree, node, far
subtree), computed per agent without recursion.

ORCA lines of an edge (``obstacle_orca_lines``, in neighbour order, each before every agent
line). An edge whose two cut-off centres ``(a - p) / tau_o`` and ``(b - p) / tau_o`` are both at
least ``r / tau_o - eps`` inside an earlier obstacle line's forbidden side is skipped (already
covered). Otherwise, with ``s`` the projection of ``p`` on the edge's line:

* in collision with the first vertex (``s < 0``, ``|a - p| <= r``, convex), the second vertex
  (``s > 1``, ``|b - p| <= r``, convex, and the next edge will not handle it) or the segment:
  the line through the origin away from the contact;
* otherwise the velocity obstacle is bounded by two legs (tangents from ``p`` to the discs of
  radius ``r`` around the vertices, one vertex when the edge is seen obliquely; a non-convex
  vertex extends the cut-off line instead; a leg pointing into the neighbouring edge is replaced
  by that edge, "foreign") and the cut-off segment between the centres, rounded by circles of
  radius ``r / tau_o``; ``v`` is projected on the nearest of the cut-off circles, the cut-off line
  and the legs, and the line is tangent there (no line for a foreign leg). Obstacles take the
  whole responsibility (no factor 1/2 as between agents).

Padding. ``V`` vertex slots (edges) and a tree of depth at most ``D``: padded slots have
``valid`` false and are never neighbours, so maps of different sizes stack into one batch
(``stack_obstacles``) and ``vmap`` over scenes. ``V`` fixes the number of obstacle lines of
every agent (inactive lines are skipped by the programs).

Parity with RVO2 (``pyrvo`` 0.4.3, RVO2 2.0.3 in float, without FMA;
``tests/test_orca_obstacles.py`` on corridors of segments and of thick walls, square and
octagonal pillars, doorways of walls and of segments with a crossing segment, and a non-convex
corner, 5 to 8 agents, every scene using the 3-D program at some step): the processed map
(vertices, splits, links) and every agent's obstacle neighbours are RVO2's exactly; with XLA's
FMA contraction off (``--xla_cpu_max_isa=AVX``) one step gives RVO2's velocities bit for bit on
feasible agents and 100 free-running steps RVO2's positions bit for bit, except where the clip
of the 3-D program's over-speed rounding acts (``crowdjax.sim.orca``, deliberate departures; up
to 3e-5 m/s in one step, 3e-7 m over 100 steps seen); in a default process (FMA) the largest
gaps seen were 5e-7 m/s (one step, feasible), 3e-5 m/s (infeasible) and 2e-4 m (100 steps).

Departures from RVO2, where it returns NaN: a zero-length vector normalised (an agent's
velocity exactly on a cut-off centre) gives a zero direction here (a line that never binds).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from crowdjax.sim.vector import Vec, array, det, dot, normalize, perpendicular, take, vec, where

RVO_EPSILON = 1e-5  # RVO2's RVO_EPSILON (crowdjax.sim.orca uses this one)


@struct.dataclass
class Obstacles:
    """A processed static map: RVO2's obstacle vertices after ``processObstacles``, padded.

    Build with :func:`obstacles_from_polygons`; batch maps with :func:`stack_obstacles`.
    """

    point: jax.Array  # (V, 2) float32 metres: vertex o, the start of edge o -> next(o)
    unit_direction: jax.Array  # (V, 2) float32: normalise(next(o) - o), RVO2's unitDir
    is_convex: jax.Array  # (V,) bool: RVO2's isConvex
    next_vertex: jax.Array  # (V,) int32: next(o) (itself for padded slots)
    previous_vertex: jax.Array  # (V,) int32: previous(o) (itself for padded slots)
    valid: jax.Array  # (V,) bool: a real edge (false: padding)
    ancestor: jax.Array  # (V, D) int32: the k-d tree's nodes above o, root first (0 padded)
    in_left: jax.Array  # (V, D) bool: o lies in the left subtree of ancestor k
    depth: jax.Array  # (V,) int32: number of ancestors (0 for the root and padded slots)

    @property
    def num_vertices(self) -> int:
        return self.point.shape[-2]


# --- building the map (host side, numpy float32 with RVO2's operand order) ---------------------

_F = np.float32


def _det_np(a: np.ndarray, b: np.ndarray) -> np.float32:
    return _F(a[0] * b[1]) - _F(a[1] * b[0])


def _left_of_np(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.float32:
    return _det_np(a - c, b - a)


def check_polygon(index: int, polygon) -> np.ndarray:
    """``polygon`` as float32 ``(n, 2)`` vertices; ``ValueError`` naming ``polygon {index}``
    when it has fewer than two vertices, a vertex that is not finite, or runs clockwise."""
    return _check_polygon(index, polygon)


def _check_polygon(index: int, polygon) -> np.ndarray:
    vertices = np.asarray(polygon, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[-1] != 2:
        raise ValueError(f"polygon {index}: expected (n, 2) vertices, got shape {vertices.shape}")
    if len(vertices) < 2:
        raise ValueError(f"polygon {index}: fewer than two vertices ({len(vertices)})")
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"polygon {index}: a vertex is not finite")
    if len(vertices) >= 3:
        x, y = vertices[:, 0], vertices[:, 1]
        area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        if area < 0:
            raise ValueError(
                f"polygon {index}: vertices are clockwise (RVO2 takes them counter-"
                "clockwise; reverse them)"
            )
    return vertices.astype(np.float32)


class _Map:
    """RVO2's obstacle list while it is built: one record per vertex, splits appended."""

    def __init__(self):
        self.point: list[np.ndarray] = []
        self.unit_direction: list[np.ndarray] = []
        self.is_convex: list[bool] = []
        self.next_vertex: list[int] = []
        self.previous_vertex: list[int] = []
        self.left: dict[int, int] = {}
        self.right: dict[int, int] = {}

    def add_polygon(self, vertices: np.ndarray) -> None:
        """``RVOSimulator::addObstacle``."""
        first, count = len(self.point), len(vertices)
        for i in range(count):
            following = vertices[(i + 1) % count]
            offset = following - vertices[i]
            length = np.sqrt(_F(offset[0] * offset[0]) + _F(offset[1] * offset[1]))
            inverse = _F(1.0) / length
            self.point.append(vertices[i].copy())
            self.unit_direction.append(np.array([offset[0] * inverse, offset[1] * inverse], _F))
            if count == 2:
                self.is_convex.append(True)
            else:
                convex = _left_of_np(vertices[i - 1], vertices[i], following) >= 0
                self.is_convex.append(bool(convex))
            self.next_vertex.append(first + (i + 1) % count)
            self.previous_vertex.append(first + (i - 1) % count)

    def build_tree(self, edges: list[int]) -> int:
        """``KdTree::buildObstacleTreeRecursive``: returns the node (a vertex id), -1 if none."""
        if not edges:
            return -1
        best, best_key = 0, (len(edges), len(edges))
        for i, vertex_i in enumerate(edges):
            left_size = right_size = 0
            for j, vertex_j in enumerate(edges):
                if i == j:
                    continue
                side = self._side(vertex_i, vertex_j)
                left_size += side in ("left", "split")
                right_size += side in ("right", "split")
            key = (max(left_size, right_size), min(left_size, right_size))
            if key < best_key:
                best, best_key = i, key
        node = edges[best]
        left, right = [], []
        for j, vertex_j in enumerate(edges):
            if j == best:
                continue
            side = self._side(node, vertex_j)
            if side == "left":
                left.append(vertex_j)
            elif side == "right":
                right.append(vertex_j)
            else:
                new = self._split(node, vertex_j)
                start_left = _left_of_np(*self._edge(node), self.point[vertex_j]) > 0
                (left if start_left else right).append(vertex_j)
                (right if start_left else left).append(new)
        self.left[node] = self.build_tree(left)
        self.right[node] = self.build_tree(right)
        return node

    def _edge(self, vertex: int) -> tuple[np.ndarray, np.ndarray]:
        return self.point[vertex], self.point[self.next_vertex[vertex]]

    def _side(self, vertex_i: int, vertex_j: int) -> str:
        a, b = self._edge(vertex_i)
        c, d = self._edge(vertex_j)
        first, second = _left_of_np(a, b, c), _left_of_np(a, b, d)
        if first >= -RVO_EPSILON and second >= -RVO_EPSILON:
            return "left"
        if first <= RVO_EPSILON and second <= RVO_EPSILON:
            return "right"
        return "split"

    def _split(self, vertex_i: int, vertex_j: int) -> int:
        """Split edge ``j`` where the line of edge ``i`` crosses it; returns the new vertex."""
        a, b = self._edge(vertex_i)
        c, d = self._edge(vertex_j)
        t = _det_np(b - a, c - a) / _det_np(b - a, c - d)
        split_point = (c + t * (d - c)).astype(_F)
        new, following = len(self.point), self.next_vertex[vertex_j]
        self.point.append(split_point)
        self.unit_direction.append(self.unit_direction[vertex_j].copy())
        self.is_convex.append(True)
        self.previous_vertex.append(vertex_j)
        self.next_vertex.append(following)
        self.next_vertex[vertex_j] = new
        self.previous_vertex[following] = new
        return new


def obstacles_from_polygons(
    polygons: Sequence,
    max_vertices: int | None = None,
    max_depth: int | None = None,
) -> Obstacles:
    """:func:`host_obstacles` as a pytree of device arrays."""
    return jax.tree.map(jnp.asarray, host_obstacles(polygons, max_vertices, max_depth))


def host_obstacles(
    polygons: Sequence,
    max_vertices: int | None = None,
    max_depth: int | None = None,
) -> Obstacles:
    """The processed map of ``polygons`` (each ``(n, 2)`` metres, counter-clockwise, ``n >= 2``;
    two vertices: a wall segment), as RVO2's ``addObstacle`` for each then ``processObstacles``.

    ``max_vertices`` / ``max_depth`` pad the vertex slots ``V`` (polygon vertices plus the tree's
    splits) and the tree depth ``D`` (default: what this map needs, at least 1); a map that needs
    more raises ``ValueError``. Raises ``ValueError`` on a bad polygon (fewer than two vertices,
    clockwise, not finite). Host side: the leaves are NumPy arrays and nothing starts JAX
    (a condition's map is checked when it is registered, at import).
    """
    world = _Map()
    for index, polygon in enumerate(polygons):
        world.add_polygon(_check_polygon(index, polygon))
    root = world.build_tree(list(range(len(world.point))))

    count = len(world.point)
    ancestors: list[list[tuple[int, bool]]] = [[] for _ in range(count)]
    stack = [(root, [])] if root >= 0 else []
    while stack:
        node, path = stack.pop()
        ancestors[node] = path
        for child, is_left in ((world.left[node], True), (world.right[node], False)):
            if child >= 0:
                stack.append((child, path + [(node, is_left)]))
    depth_needed = max([len(path) for path in ancestors], default=0)

    num_vertices = max(count, 1) if max_vertices is None else max_vertices
    num_levels = max(depth_needed, 1) if max_depth is None else max_depth
    if count > num_vertices:
        raise ValueError(
            f"the map needs {count} vertex slots (with splits), max_vertices is {num_vertices}"
        )
    if depth_needed > num_levels:
        raise ValueError(f"the map's tree is {depth_needed} deep, max_depth is {num_levels}")

    point = np.zeros((num_vertices, 2), np.float32)
    unit_direction = np.zeros((num_vertices, 2), np.float32)
    is_convex = np.zeros(num_vertices, bool)
    next_vertex = np.arange(num_vertices, dtype=np.int32)
    previous_vertex = np.arange(num_vertices, dtype=np.int32)
    ancestor = np.zeros((num_vertices, num_levels), np.int32)
    in_left = np.zeros((num_vertices, num_levels), bool)
    depth = np.zeros(num_vertices, np.int32)
    for vertex in range(count):
        point[vertex] = world.point[vertex]
        unit_direction[vertex] = world.unit_direction[vertex]
        is_convex[vertex] = world.is_convex[vertex]
        next_vertex[vertex] = world.next_vertex[vertex]
        previous_vertex[vertex] = world.previous_vertex[vertex]
        depth[vertex] = len(ancestors[vertex])
        for level, (node, is_left) in enumerate(ancestors[vertex]):
            ancestor[vertex, level] = node
            in_left[vertex, level] = is_left
    return Obstacles(
        point=point,
        unit_direction=unit_direction,
        is_convex=is_convex,
        next_vertex=next_vertex,
        previous_vertex=previous_vertex,
        valid=np.arange(num_vertices) < count,
        ancestor=ancestor,
        in_left=in_left,
        depth=depth,
    )


def pad_obstacles(obstacles: Obstacles, max_vertices: int, max_depth: int) -> Obstacles:
    """``obstacles`` with ``max_vertices`` slots and tree depth ``max_depth`` (padding only)."""
    num_vertices, num_levels = obstacles.ancestor.shape
    if max_vertices < num_vertices or max_depth < num_levels:
        raise ValueError(
            f"cannot pad a ({num_vertices}, {num_levels}) map to ({max_vertices}, {max_depth})"
        )
    extra, deeper = max_vertices - num_vertices, max_depth - num_levels
    own = jnp.arange(num_vertices, max_vertices, dtype=jnp.int32)

    def rows(value, fill=0):
        return jnp.pad(value, [(0, extra)] + [(0, 0)] * (value.ndim - 1), constant_values=fill)

    return Obstacles(
        point=rows(obstacles.point),
        unit_direction=rows(obstacles.unit_direction),
        is_convex=rows(obstacles.is_convex, False),
        next_vertex=jnp.concatenate([obstacles.next_vertex, own]),
        previous_vertex=jnp.concatenate([obstacles.previous_vertex, own]),
        valid=rows(obstacles.valid, False),
        ancestor=jnp.pad(obstacles.ancestor, [(0, extra), (0, deeper)]),
        in_left=jnp.pad(obstacles.in_left, [(0, extra), (0, deeper)], constant_values=False),
        depth=rows(obstacles.depth),
    )


def stack_obstacles(maps: Sequence[Obstacles]) -> Obstacles:
    """Maps padded to the largest ``V`` and ``D`` among them, stacked on a leading axis."""
    max_vertices = max(m.ancestor.shape[0] for m in maps)
    max_depth = max(m.ancestor.shape[1] for m in maps)
    padded = [pad_obstacles(m, max_vertices, max_depth) for m in maps]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *padded)


# --- distances ----------------------------------------------------------------------------------


def segment_distance_sq(start: jax.Array, end: jax.Array, point: jax.Array) -> jax.Array:
    """Squared distance from ``point (2,)`` to the segments ``start -> end (..., 2)``, as RVO2's
    ``distSqPointLineSegment`` (``r`` the projection parameter, clipped to the end points)."""
    return _segment_distance_sq(vec(start), vec(end), vec(point))


def _segment_distance_sq(start: Vec, end: Vec, point: Vec) -> jax.Array:
    edge = end - start
    r = dot(point - start, edge) / dot(edge, edge)
    closest = start + r * edge
    return jnp.where(
        r < 0.0,
        dot(point - start, point - start),
        jnp.where(r > 1.0, dot(point - end, point - end), dot(point - closest, point - closest)),
    )


def _left_of(a: Vec, b: Vec, c: Vec) -> jax.Array:
    return det(a - c, b - a)


def clearance(obstacles: Obstacles, position: jax.Array) -> jax.Array:
    """Distance from ``position (2,)`` to the nearest edge of the map, ``inf`` if none. () m."""
    start = vec(obstacles.point)
    end = take(start, obstacles.next_vertex)
    degenerate = ~obstacles.valid
    end = where(degenerate, Vec(start.x + 1.0, start.y + 1.0), end)  # finite for padded slots
    distance_sq = _segment_distance_sq(start, end, vec(position))
    return jnp.sqrt(jnp.min(jnp.where(obstacles.valid, distance_sq, jnp.inf)))


# --- neighbours ----------------------------------------------------------------------------------


@jax.named_scope("obstacle_neighbors")
def obstacle_neighbors(
    obstacles: Obstacles, position: jax.Array, range_sq: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """RVO2's obstacle neighbours of an agent at ``position (2,)`` within ``range_sq`` (m^2).

    Returns ``order (V,)`` int32, the vertices (edges) by increasing squared distance, ties in
    the tree query's visiting order (module docstring), and ``active (V,)`` bool, false past the
    last neighbour (those slots come last).
    """
    num_vertices = obstacles.num_vertices
    index = jnp.arange(num_vertices)
    position = vec(position)
    start = vec(obstacles.point)
    end = take(start, obstacles.next_vertex)
    edge = end - start
    edge_sq = dot(edge, edge)
    safe_edge_sq = jnp.where(obstacles.valid, edge_sq, 1.0)
    agent_left_of = _left_of(start, end, position)  # (V,) this node's line
    line_sq = agent_left_of * agent_left_of / safe_edge_sq
    near_left = agent_left_of >= 0.0  # the query goes left first

    # The path of each node from the root: near (0) or far (2) at each ancestor, 1 below.
    levels = jnp.arange(obstacles.ancestor.shape[1])
    above = levels[None, :] < obstacles.depth[:, None]  # (V, D)
    far = above & (obstacles.in_left != near_left[obstacles.ancestor])
    reachable = ~jnp.any(far & ~(line_sq[obstacles.ancestor] < range_sq), axis=1)
    digits = jnp.where(above, jnp.where(far, 2, 0), 1)

    safe_end = where(obstacles.valid, end, Vec(start.x + 1.0, start.y + 1.0))
    distance_sq = _segment_distance_sq(start, safe_end, position)
    inserted = (
        obstacles.valid
        & reachable
        & (line_sq < range_sq)
        & (agent_left_of < 0.0)
        & (distance_sq < range_sq)
    )

    # Visiting order: lexicographic on the digits, compared as base-3 integers of at most 19
    # levels each (3^19 < 2^31); then the stable order by distance.
    visited_before = _lexicographic_before(digits)  # [i, j]
    distance_sq, inserted = _materialized(distance_sq), _materialized(inserted)
    before = inserted[:, None] & (
        (distance_sq[:, None] < distance_sq[None, :])
        | ((distance_sq[:, None] == distance_sq[None, :]) & visited_before)
    )
    count = jnp.sum(inserted)
    rest = count + jnp.cumsum(~inserted) - 1  # the others after, by index
    rank = jnp.where(inserted, jnp.sum(before, axis=0), rest)
    order = jnp.sum(jnp.where(rank[None, :] == index[:, None], index[None, :], 0), axis=1)
    return order.astype(jnp.int32), index < count


def _materialized(values: jax.Array) -> jax.Array:
    """``values (V,)`` unchanged, written to memory before the ``V x V`` comparisons use them:
    XLA CPU fuses an elementwise producer into each consumer and so computes each edge's
    distance ``2 V`` times inside the comparison; a scatter is never fused into its consumers
    (about a third of the neighbour query's time, measured on the 8-segment corridor)."""
    return jnp.zeros_like(values).at[jnp.arange(values.shape[0])].set(values)


_LEVELS_PER_KEY = 19  # 3^19 < 2^31: one int32 key per 19 levels of base-3 digits


def _lexicographic_before(digits: jax.Array) -> jax.Array:
    """``[i, j]``: row ``i`` of ``digits (V, D)`` (each 0, 1 or 2) sorts strictly before row
    ``j`` lexicographically; from base-3 integer keys, ``V x V`` comparisons per key."""
    before = jnp.zeros((digits.shape[0], digits.shape[0]), bool)
    equal = jnp.ones_like(before)
    for begin in range(0, digits.shape[1], _LEVELS_PER_KEY):
        chunk = digits[:, begin : begin + _LEVELS_PER_KEY]
        powers = 3 ** np.arange(chunk.shape[1] - 1, -1, -1)
        key = jnp.sum(chunk * jnp.asarray(powers, jnp.int32), axis=1)
        before = before | equal & (key[:, None] < key[None, :])
        equal = equal & (key[:, None] == key[None, :])
    return before


# --- the obstacle ORCA lines --------------------------------------------------------------------


class _Edges(NamedTuple):
    """Each neighbour slot's edge ``o1 -> o2`` (``o2 = next(o1)``), gathered in one go."""

    point_1: Vec  # (V,) o1
    point_2: Vec  # (V,) o2
    unit_1: Vec  # (V,) unitDir of o1
    unit_2: Vec  # (V,) unitDir of o2
    unit_before: Vec  # (V,) unitDir of previous(o1)
    convex_1: jax.Array  # (V,) bool
    convex_2: jax.Array  # (V,) bool


def _neighbor_edges(obstacles: Obstacles, order: jax.Array) -> _Edges:
    """The edges of ``order (V,)``: one row gather from a per-vertex table (the vertices'
    neighbours looked up once per map, not once per agent and field)."""
    following, before = obstacles.next_vertex, obstacles.previous_vertex
    unit, convex = obstacles.unit_direction, obstacles.is_convex.astype(jnp.float32)
    table = jnp.concatenate(
        [
            obstacles.point,
            obstacles.point[following],
            unit,
            unit[following],
            unit[before],
            convex[:, None],
            convex[following][:, None],
        ],
        axis=1,
    )[order]
    columns = [Vec(table[:, k], table[:, k + 1]) for k in range(0, 10, 2)]
    return _Edges(*columns, table[:, 10] > 0.5, table[:, 11] > 0.5)


def neighbor_range_sq(time_horizon_obst, max_speed, radius) -> jax.Array:
    """``range^2 = (tau_o v_max + r)^2`` (m^2): the squared distance within which an agent's
    obstacle neighbours lie, as RVO2 queries them."""
    range_value = time_horizon_obst * max_speed + radius
    return range_value * range_value


def obstacle_orca_lines(
    obstacles: Obstacles,
    position: jax.Array,
    velocity: jax.Array,
    radius: jax.Array,
    time_horizon_obst: jax.Array,
    max_speed: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The obstacle ORCA lines of one agent, in RVO2's order (module docstring).

    ``position, velocity (2,)`` m, m/s; ``radius, time_horizon_obst, max_speed ()``. Returns
    ``point (V, 2)``, ``direction (V, 2)``, ``active (V,)``: slot ``k`` is the line of the
    ``k``-th neighbour edge, inactive when that edge has none (skipped, covered, or no neighbour).
    """
    range_sq = neighbor_range_sq(time_horizon_obst, max_speed, radius)
    order, neighbor = obstacle_neighbors(obstacles, position, range_sq)
    return neighbor_orca_lines(
        obstacles, order, neighbor, position, velocity, radius, time_horizon_obst
    )


@jax.named_scope("neighbor_orca_lines")
def neighbor_orca_lines(
    obstacles: Obstacles,
    order: jax.Array,
    neighbor: jax.Array,
    position: jax.Array,
    velocity: jax.Array,
    radius: jax.Array,
    time_horizon_obst: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`obstacle_orca_lines` of the neighbours :func:`obstacle_neighbors` found: its
    ``order`` and ``active`` (as ``neighbor``), or their first ``W`` slots when these hold
    every neighbour (the same lines in ``W`` slots, less work). Returns ``(W, 2)``, ``(W, 2)``,
    ``(W,)``."""
    edges = _neighbor_edges(obstacles, order)
    position, velocity = vec(position), vec(velocity)
    inv_time_horizon = 1.0 / time_horizon_obst
    relative_1 = edges.point_1 - position
    relative_2 = edges.point_2 - position
    obstacle_vector = edges.point_2 - edges.point_1
    obstacle_sq = dot(obstacle_vector, obstacle_vector)
    s = dot(-relative_1, obstacle_vector) / jnp.where(neighbor, obstacle_sq, 1.0)
    from_line = -relative_1 - s * obstacle_vector
    geometry = (relative_1, relative_2, s, dot(from_line, from_line))

    collision, collision_line, collision_direction = _collision_lines(edges, geometry, radius)
    free_line, free_point, free_direction = _leg_lines(
        edges, geometry, position, velocity, radius, inv_time_horizon
    )
    direction = where(collision, collision_direction, free_direction)
    point = where(collision, Vec(jnp.zeros_like(s), jnp.zeros_like(s)), free_point)
    has_line = neighbor & jnp.where(collision, collision_line, free_line)
    covered = (point, direction, relative_1, relative_2, radius, inv_time_horizon)
    active = _not_covered(has_line, jnp.sum(neighbor), *covered)
    return array(point), array(direction), active


def _collision_lines(edges: _Edges, geometry, radius):
    """Slots whose edge the agent touches: ``(collision, has_line, direction)``, the line
    through the origin away from the contact."""
    relative_1, relative_2, s, dist_sq_line = geometry
    radius_sq = radius * radius
    hit_first = (s < 0.0) & (dot(relative_1, relative_1) <= radius_sq)
    hit_second = ~hit_first & (s > 1.0) & (dot(relative_2, relative_2) <= radius_sq)
    hit_segment = ~hit_first & ~hit_second & (s >= 0.0) & (s <= 1.0) & (dist_sq_line <= radius_sq)
    collision = hit_first | hit_second | hit_segment
    has_line = (
        hit_first & edges.convex_1
        | hit_second & edges.convex_2 & (det(relative_2, edges.unit_2) >= 0.0)
        | hit_segment
    )
    direction = where(
        hit_first,
        normalize(perpendicular(relative_1)),
        where(hit_second, normalize(perpendicular(relative_2)), -edges.unit_1),
    )
    return collision, has_line, direction


def _legs(relative: Vec, dist_sq: jax.Array, radius) -> tuple[Vec, Vec]:
    """The left and right legs (tangents) from the agent to the disc of ``radius`` around
    each vertex at ``relative (V,)``."""
    leg = jnp.sqrt(jnp.maximum(dist_sq - radius * radius, 0.0))
    x, y = relative.x, relative.y
    left = Vec(x * leg - y * radius, x * radius + y * leg)
    right = Vec(x * leg + y * radius, -x * radius + y * leg)
    return left / dist_sq, right / dist_sq


def _leg_lines(edges: _Edges, geometry, position, velocity, radius, inv_time_horizon):
    """Slots whose edge the agent does not touch: ``(has_line, point, direction)`` of the line
    tangent to the velocity obstacle (legs, cut-off segment and circles) nearest ``velocity``."""
    relative_1, relative_2, s, dist_sq_line = geometry
    radius_sq = radius * radius
    first = (s < 0.0) & (dist_sq_line <= radius_sq)  # seen obliquely past o1
    second = ~first & (s > 1.0) & (dist_sq_line <= radius_sq)  # past o2
    ignored = first & ~edges.convex_1 | second & ~edges.convex_2
    # obstacle_1 = o2 when seen obliquely past o2, obstacle_2 = o1 when past o1.
    point_1 = where(second, edges.point_2, edges.point_1)
    point_2 = where(first, edges.point_1, edges.point_2)
    convex_1 = jnp.where(second, edges.convex_2, edges.convex_1)
    convex_2 = jnp.where(first, edges.convex_1, edges.convex_2)
    unit_1 = where(second, edges.unit_2, edges.unit_1)
    unit_2 = where(first, edges.unit_1, edges.unit_2)
    unit_left_neighbor = where(second, edges.unit_1, edges.unit_before)  # previous(obstacle_1)

    left_1, right_1 = _legs(relative_1, dot(relative_1, relative_1), radius)
    left_2, right_2 = _legs(relative_2, dot(relative_2, relative_2), radius)
    usual_left = where(edges.convex_1, left_1, -edges.unit_1)
    usual_right = where(edges.convex_2, right_2, edges.unit_1)
    left_leg = where(first, left_1, where(second, left_2, usual_left))
    right_leg = where(first, right_1, where(second, right_2, usual_right))
    left_foreign = convex_1 & (det(left_leg, -unit_left_neighbor) >= 0.0)
    left_leg = where(left_foreign, -unit_left_neighbor, left_leg)
    right_foreign = convex_2 & (det(right_leg, unit_2) <= 0.0)
    right_leg = where(right_foreign, unit_2, right_leg)

    left_cutoff = inv_time_horizon * (point_1 - position)
    right_cutoff = inv_time_horizon * (point_2 - position)
    return _nearest_boundary(
        velocity,
        (left_cutoff, right_cutoff, left_leg, right_leg, unit_1),
        (first | second, ignored, left_foreign, right_foreign),
        radius * inv_time_horizon,
    )


def _nearest_boundary(velocity, lines, flags, cutoff_radius):
    """``(has_line, point, direction)``: the ORCA line where ``velocity`` projects on the
    nearest of the cut-off circles, the cut-off segment and the legs (RVO2's order of tests)."""
    left_cutoff, right_cutoff, left_leg, right_leg, unit_1 = lines
    same, ignored, left_foreign, right_foreign = flags
    cutoff_vector = right_cutoff - left_cutoff
    cutoff_sq = dot(cutoff_vector, cutoff_vector)
    from_left = velocity - left_cutoff
    from_right = velocity - right_cutoff
    t = jnp.where(same, 0.5, dot(from_left, cutoff_vector) / jnp.where(same, 1.0, cutoff_sq))
    t_left = dot(from_left, left_leg)
    t_right = dot(from_right, right_leg)

    on_left_circle = (t < 0.0) & (t_left < 0.0) | same & (t_left < 0.0) & (t_right < 0.0)
    on_right_circle = ~on_left_circle & (t > 1.0) & (t_right < 0.0)
    unit_w = normalize(where(on_left_circle, from_left, from_right))
    circle_direction = Vec(unit_w.y, -unit_w.x)
    circle_point = where(on_left_circle, left_cutoff, right_cutoff) + cutoff_radius * unit_w

    def squared(vector):
        return dot(vector, vector)

    inf = jnp.inf
    dist_sq_cutoff = jnp.where(
        (t < 0.0) | (t > 1.0) | same, inf, squared(velocity - (left_cutoff + t * cutoff_vector))
    )
    dist_sq_left = jnp.where(
        t_left < 0.0, inf, squared(velocity - (left_cutoff + t_left * left_leg))
    )
    dist_sq_right = jnp.where(
        t_right < 0.0, inf, squared(velocity - (right_cutoff + t_right * right_leg))
    )
    on_cutoff = (dist_sq_cutoff <= dist_sq_left) & (dist_sq_cutoff <= dist_sq_right)
    on_left = ~on_cutoff & (dist_sq_left <= dist_sq_right)
    on_right = ~on_cutoff & ~on_left
    leg_direction = where(on_cutoff, -unit_1, where(on_left, left_leg, -right_leg))
    leg_point = where(on_right, right_cutoff, left_cutoff) + cutoff_radius * perpendicular(
        leg_direction
    )
    leg_line = ~(on_left & left_foreign) & ~(on_right & right_foreign)
    on_circle = on_left_circle | on_right_circle
    direction = where(on_circle, circle_direction, leg_direction)
    point = where(on_circle, circle_point, leg_point)
    has_line = ~ignored & (on_circle | leg_line)
    return has_line, point, direction


def _not_covered(
    has_line, count, point, direction, relative_1, relative_2, radius, inv_time_horizon
):
    """``active (V,)``: slots with a line whose edge no earlier active line already covers
    (both cut-off centres beyond that line by ``r / tau_o``, less eps), in slot order; only
    the first ``count`` slots (the neighbours) can have a line.

    Slot ``k``'s margins are computed in the loop's step ``k``: the lines enter the loop
    materialised (a ``V x V`` comparison outside it would have XLA fuse, and so recompute, every
    slot's line ``V`` times)."""
    centre_1 = inv_time_horizon * relative_1  # (V,), slot k
    centre_2 = inv_time_horizon * relative_2
    slots = jnp.arange(point.x.shape[0])

    def visit(k, pushed):
        margin_1 = det(take(centre_1, k) - point, direction)  # (V,): against every line j
        margin_2 = det(take(centre_2, k) - point, direction)
        covered_by = (margin_1 - inv_time_horizon * radius >= -RVO_EPSILON) & (
            margin_2 - inv_time_horizon * radius >= -RVO_EPSILON
        )
        covered = jnp.any(covered_by & pushed & (slots < k))
        return pushed.at[k].set(has_line[k] & ~covered)

    return jax.lax.fori_loop(0, count, visit, jnp.zeros_like(has_line))
