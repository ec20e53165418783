"""Given episodes: a scene file (CSV) as a condition of the study (``--scenes FILE.csv``).

One row per agent per episode::

    episode,agent,start_x,start_y,goal_x,goal_y,preferred_speed[,radius][,behaviour]

* ``episode``: the episode's id (any text; episodes run in the order they first appear);
* ``agent``: 0 is the robot, 1..N the humans (ordered by this number); every episode has a
  robot, no agent twice;
* ``start_x, start_y, goal_x, goal_y``: metres; everyone starts at rest;
* ``preferred_speed``: m/s, > 0 (a human's walking speed; the robot's speed is its
  controller's, so the robot row's value is checked but not used);
* ``radius`` (optional): the humans' body radius in metres, one value for the whole file (the
  world has one human radius per run; it replaces the profile's); empty on the robot's row;
* ``behaviour`` (optional): ``orca`` (default: the profile's ORCA human, reacts to the robot) or
  ``straight`` (walks straight to its goal ignoring everyone); empty on the robot's row.

A bad file is a :class:`~crowdjax.data.DataError` naming the file and the line (a missing
column, an unknown behaviour, a NaN, an episode without a robot, two agents whose starts
overlap). The file becomes one condition, named after the file (``FILE.csv`` -> ``FILE``);
trial ``b`` runs episode ``b // repeats`` (``--repeats K``: K trials per episode, for
stochastic predictors; the trial keys are the study's, so every predictor sees the same noise).

Walls (optional): a second file beside it, ``FILE.walls.csv``, is the static map every episode
of ``FILE.csv`` shares (the ORCA humans avoid it, the robot touching it is a wall collision,
the MPC scores its rollouts against it), one row per polygon vertex::

    polygon,vertex,x,y

* ``polygon``: the polygon's id (any text; polygons in the order they first appear);
* ``vertex``: an integer, the vertices' order in the polygon (counter-clockwise, as RVO2 takes
  them; the free space is outside); ``x, y`` metres. Two vertices make a wall segment.

A bad polygon is a :class:`~crowdjax.data.DataError` naming the walls file and the line of its
first vertex (fewer than two vertices, clockwise) or of the bad row (a NaN, a vertex twice).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from crowdjax.data import DataError
from crowdjax.sim import behaviours
from crowdjax.sim.obstacles import check_polygon, obstacles_from_polygons
from crowdjax.sim.scenarios import (
    CONDITION_REGISTRY,
    EpisodeData,
    add_condition,
    get_condition,
)

REQUIRED = ("episode", "agent", "start_x", "start_y", "goal_x", "goal_y", "preferred_speed")
WALL_COLUMNS = ("polygon", "vertex", "x", "y")
OPTIONAL = ("radius", "behaviour")
BEHAVIOURS = {"orca": behaviours.GOAL_SEEKER, "straight": behaviours.STRAIGHT_WALKER}


@dataclasses.dataclass(frozen=True)
class Episodes:
    """A scene file's episodes (NumPy, host side): ``E`` episodes, ``N`` human slots."""

    name: str  # the condition's name (the file's stem)
    source: str  # the file's name, for messages and reports
    ids: tuple[str, ...]  # (E,) episode ids, in file order
    robot_start: np.ndarray  # (E, 2) metres
    robot_goal: np.ndarray  # (E, 2) metres
    human_valid: np.ndarray  # (E, N) bool
    human_start: np.ndarray  # (E, N, 2) metres
    human_goal: np.ndarray  # (E, N, 2) metres
    human_speed: np.ndarray  # (E, N) m/s
    human_kind: np.ndarray  # (E, N) int32 behaviour ids
    start_lines: np.ndarray  # (E, 1 + N) the file line of each agent (robot first; 0: none)
    human_radius: float | None  # metres, the file's radius column, if given
    # The walls file's polygons (``(n, 2)`` metres each, counter-clockwise), or None
    walls: tuple | None = None

    @property
    def max_humans(self) -> int:
        return self.human_valid.shape[1]

    @property
    def reactive(self) -> bool:
        return bool(np.any(self.human_valid & (self.human_kind == behaviours.GOAL_SEEKER)))

    def data(self, condition: int, repeats: int) -> EpisodeData:
        """The episodes as the scenario's pytree (:func:`crowdjax.sim.scenarios.episode_scene`)."""
        return EpisodeData(
            condition=jnp.asarray(condition, jnp.int32),
            repeats=jnp.asarray(repeats, jnp.int32),
            robot_start=jnp.asarray(self.robot_start, jnp.float32),
            robot_goal=jnp.asarray(self.robot_goal, jnp.float32),
            human_valid=jnp.asarray(self.human_valid),
            human_start=jnp.asarray(self.human_start, jnp.float32),
            human_goal=jnp.asarray(self.human_goal, jnp.float32),
            human_speed=jnp.asarray(self.human_speed, jnp.float32),
            human_kind=jnp.asarray(self.human_kind, jnp.int32),
            obstacles=None if self.walls is None else obstacles_from_polygons(self.walls),
        )

    def check_overlaps(self, robot_radius: float, human_radius: float) -> None:
        """No two agents of an episode start inside each other (centres closer than the sum of
        their radii; the file's human radius where it gives one)."""
        human_radius = self.human_radius if self.human_radius is not None else human_radius
        for e, episode in enumerate(self.ids):
            valid = np.concatenate([[True], self.human_valid[e]])
            points = np.concatenate([self.robot_start[e][None], self.human_start[e]])
            radii = np.concatenate([[robot_radius], np.full(self.max_humans, human_radius)])
            for i in range(len(points)):
                for j in range(i + 1, len(points)):
                    if not (valid[i] and valid[j]):
                        continue
                    gap = float(np.linalg.norm(points[i] - points[j]))
                    if gap < radii[i] + radii[j]:
                        line, other = self.start_lines[e, j], self.start_lines[e, i]
                        raise DataError(
                            f"{self.source}:{line}: episode {episode!r}: this agent starts "
                            f"{gap:.3f} m from the agent of line {other}, inside each other "
                            f"(radii {radii[i]:g} + {radii[j]:g} m)"
                        )


def _number(text: str, column: str, where: str, positive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{where}: {column} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise DataError(f"{where}: {column} is {text!r}, not a finite number")
    if positive and value <= 0:
        raise DataError(f"{where}: {column} must be > 0, got {text!r}")
    return value


def _rows(path: Path, required=REQUIRED, optional=OPTIONAL, kind="scene file"):
    try:
        handle = path.open(newline="")
    except OSError as error:
        raise DataError(f"{path}: cannot read the {kind}: {error.strerror}") from None
    with handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise DataError(f"{path}:1: empty {kind}; expected the columns {','.join(required)}")
        header = [name.strip() for name in header]
        missing = [name for name in required if name not in header]
        if missing:
            columns = ",".join(required) + (f"[,{','.join(optional)}]" if optional else "")
            raise DataError(
                f"{path}:1: missing column {missing[0]!r}; a {kind} has the columns {columns}"
            )
        unknown = [name for name in header if name not in required + optional]
        if unknown:
            raise DataError(f"{path}:1: unknown column {unknown[0]!r}")
        for number, row in enumerate(reader, start=2):
            if not any(cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise DataError(f"{path}:{number}: {len(row)} fields, the header has {len(header)}")
            yield number, {name: cell.strip() for name, cell in zip(header, row)}


def read_episodes(path: str | Path) -> Episodes:
    """Read and check a scene file (module docstring)."""
    path = Path(path)
    episodes: dict[str, dict[int, tuple]] = {}
    radius_seen: tuple[float, int] | None = None
    for line, row in _rows(path):
        where = f"{path}:{line}"
        episode = row["episode"]
        if not episode:
            raise DataError(f"{where}: empty episode id")
        try:
            agent = int(row["agent"])
        except ValueError:
            raise DataError(f"{where}: agent {row['agent']!r} is not an integer") from None
        if agent < 0:
            raise DataError(f"{where}: agent must be >= 0 (0 is the robot), got {agent}")
        start = [_number(row[c], c, where) for c in ("start_x", "start_y")]
        goal = [_number(row[c], c, where) for c in ("goal_x", "goal_y")]
        speed = _number(row["preferred_speed"], "preferred_speed", where, positive=True)
        radius, behaviour = row.get("radius", ""), row.get("behaviour", "")
        if agent == 0 and (radius or behaviour):
            raise DataError(
                f"{where}: the robot (agent 0) takes its radius and controller from the profile; "
                "leave its radius and behaviour empty"
            )
        if radius:
            value = _number(radius, "radius", where, positive=True)
            if radius_seen is None:
                radius_seen = (value, line)
            elif value != radius_seen[0]:
                raise DataError(
                    f"{where}: radius {value:g} differs from {radius_seen[0]:g} "
                    f"(line {radius_seen[1]}): a run has one human radius"
                )
        if behaviour and behaviour not in BEHAVIOURS:
            raise DataError(
                f"{where}: unknown behaviour {behaviour!r}; choose from {', '.join(BEHAVIOURS)}"
            )
        kind = BEHAVIOURS[behaviour or "orca"]
        agents = episodes.setdefault(episode, {})
        if agent in agents:
            raise DataError(
                f"{where}: episode {episode!r} has agent {agent} twice (also line {agents[agent][0]})"
            )
        agents[agent] = (line, start, goal, speed, kind)
    if not episodes:
        raise DataError(f"{path}: the scene file holds no episode")
    packed = _pack(path, episodes, None if radius_seen is None else radius_seen[0])
    walls = walls_path(path)
    if walls.exists():
        packed = dataclasses.replace(packed, walls=read_walls(walls))
    return packed


def walls_path(path: str | Path) -> Path:
    """The walls file of scene file ``path``: ``FILE.walls.csv`` beside ``FILE.csv``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.walls.csv")


def read_walls(path: str | Path) -> tuple:
    """Read and check a walls file (module docstring): its polygons, ``(n, 2)`` float32."""
    path = Path(path)
    polygons: dict[str, dict[int, tuple]] = {}
    for line, row in _rows(path, WALL_COLUMNS, (), "walls file"):
        where = f"{path}:{line}"
        if not row["polygon"]:
            raise DataError(f"{where}: empty polygon id")
        try:
            vertex = int(row["vertex"])
        except ValueError:
            raise DataError(f"{where}: vertex {row['vertex']!r} is not an integer") from None
        point = [_number(row[c], c, where) for c in ("x", "y")]
        vertices = polygons.setdefault(row["polygon"], {})
        if vertex in vertices:
            raise DataError(
                f"{where}: polygon {row['polygon']!r} has vertex {vertex} twice "
                f"(also line {vertices[vertex][0]})"
            )
        vertices[vertex] = (line, point)
    if not polygons:
        raise DataError(f"{path}: the walls file holds no polygon")
    checked = []
    for index, (name, vertices) in enumerate(polygons.items()):
        first = min(line for line, _ in vertices.values())
        points = [vertices[v][1] for v in sorted(vertices)]
        try:
            checked.append(check_polygon(index, points))
        except ValueError as error:
            reason = str(error).split(": ", 1)[1]
            raise DataError(f"{path}:{first}: polygon {name!r}: {reason}") from None
    return tuple(checked)


def _pack(path: Path, episodes: dict, radius: float | None) -> Episodes:
    count = len(episodes)
    slots = max(len(agents) - 1 for agents in episodes.values())
    slots = max(slots, 1)  # a world has at least one (padded) human slot
    robot_start, robot_goal = np.zeros((count, 2)), np.zeros((count, 2))
    valid = np.zeros((count, slots), bool)
    start, goal = np.zeros((count, slots, 2)), np.zeros((count, slots, 2))
    speed, kind = np.zeros((count, slots)), np.zeros((count, slots), np.int32)
    lines = np.zeros((count, 1 + slots), np.int64)
    for e, (episode, agents) in enumerate(episodes.items()):
        if 0 not in agents:
            first = min(line for line, *_ in agents.values())
            raise DataError(f"{path}:{first}: episode {episode!r} has no robot (agent 0)")
        line, robot_start[e], robot_goal[e], _, _ = agents[0]
        lines[e, 0] = line
        for slot, agent in enumerate(sorted(a for a in agents if a != 0)):
            line, start[e, slot], goal[e, slot], speed[e, slot], kind[e, slot] = agents[agent]
            valid[e, slot] = True
            lines[e, 1 + slot] = line
    return Episodes(
        name=path.stem,
        source=path.name,
        ids=tuple(episodes),
        robot_start=robot_start,
        robot_goal=robot_goal,
        human_valid=valid,
        human_start=start,
        human_goal=goal,
        human_speed=speed,
        human_kind=kind,
        start_lines=lines,
        human_radius=radius,
    )


def scene_condition(episodes: Episodes) -> int:
    """Register the file's condition (named after the file) and return its id; the same file
    read again gets the same condition. A file named like another condition is refused."""
    summary = f"the episodes of {episodes.source}"
    if episodes.name in CONDITION_REGISTRY:
        known = get_condition(episodes.name)
        if known.summary != summary or known.generator is not None:
            raise DataError(
                f"{episodes.source}: a scene file is a condition named after the file, and "
                f"{episodes.name!r} is already a condition: rename the file"
            )
        if known.max_humans >= episodes.max_humans and known.reactive == episodes.reactive:
            return known.id
        raise DataError(f"{episodes.source}: another scene file of this name was read before")
    entry = add_condition(
        episodes.name,
        max_humans=episodes.max_humans,
        reactive=episodes.reactive,
        summary=summary,
        module=__name__,
    )
    return entry.id
