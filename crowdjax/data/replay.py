"""Replay windows of the ETH/UCY test recordings: recorded pedestrians as a trial's crowd (NumPy).

Host side only. A *replay trial* is a time window of one recorded test scene in which the
pedestrians move exactly as recorded (non-reactive) while the robot crosses the busiest place of
the window. This module turns a scene's test recordings into one table of fixed-shape arrays;
the JAX side turns a table row into a trial.

Notation. ``W`` windows, ``N`` pedestrian slots, ``F = past_frames + future_frames`` window
frames, 0.4 s apart (:data:`~crowdjax.data.eth_ucy.FRAME_SECONDS`). Positions in metres, in the
recording's world frame.

Windows. Window frame ``f`` (``0 .. F-1``) is recorded frame ``start + f`` of one file: the
``F`` frames are consecutive on the file's 10-frame grid, so a window never spans two files nor
a jump in frame ids (an empty stretch of the recording, see :mod:`crowdjax.data.eth_ucy`).
Windows start every ``window_stride`` frames from the start of each stretch of consecutive
frames. Trial time 0 is window frame ``past_frames``; the frames before it are the recorded past
that predictors see from the first tick. The defaults (8 + 76 frames) give 3.2 s of past and
30.4 s of future: a 30 s trial at 0.1 s control steps takes 301 control steps, i.e. frames
``t = 0 .. 30 s``, 76 frames including ``t = 0``.

A window holds a pedestrian for exactly the frames the pedestrian is recorded in (appearing and
leaving as in the data). At absent frames ``present`` is False and ``positions`` holds the slot's
nearest earlier present position (its first present position before its first occupant; zero
for a slot never used), so every value is finite.

Route centre and flow (per window, deterministic; from *all* pedestrians of the window, before
the crop). The *centre period* is the first ``center_seconds`` (10 s, 25 frames) from ``t = 0``.
Each pedestrian-frame of the period falls into a 1 m x 1 m cell ``[i, i+1) x [j, j+1)`` of the
world grid; a cell's score is the number of pedestrian-frames in the 3 x 3 block of cells around
it (a smoothed density); the centre is the middle ``(i + 0.5, j + 0.5)`` of the best cell (ties:
more pedestrian-frames in the cell itself, then smaller ``i``, then smaller ``j``). The flow is
the dominant walking direction there: the unit displacements ``u`` over one frame (frame ``f`` to
``f + 1``, both in the period) of pedestrians within ``flow_radius`` (3 m) of the centre at frame
``f`` and walking at least ``min_walking_speed`` (0.2 m/s); ``m`` = the mean of the ``u``. If
``|m| >= min_flow_strength`` (0.3) the flow is ``m / |m|``; otherwise (two opposed streams) it is
the principal axis of the ``u`` (top eigenvector of ``sum u u^T``), signed so that
``flow . m > 0`` (``flow_x > 0``, or ``flow_y > 0`` if ``flow_x = 0``, when ``m . axis = 0``). If
nobody walks near the centre the flow is ``(1, 0)``. ``flow_strength`` keeps ``|m|``.

Crop. A window keeps only the pedestrians who come within ``crop_radius`` of its centre at
some present frame from ``t = 0`` to the window's end (all their frames, the past included); the
others are absent (``crop_radius=None`` keeps everyone). The default, 7 m, keeps everyone who
can reach the robot's costs: the robot walks a route about 6 m long through the centre (within
3 m of it, plus detours of up to about 1 m), and a pedestrian enters its MPC cost within about
3 m (1 s rollouts at 0.8 m/s, 0.8 m, plus the personal-space Gaussian's tail, 2-3 sigma_front of
1 m; the danger term is negligible beyond 1.2 m): 3 + 1 + 3 = 7 m. The scenes are about 15 m
across, so only univ gets smaller: its N is 49, 55, 62, 68, 69, 74, 75 at crop radii 4, 5, 6, 7,
8, 10 m and none.

Dropped windows: a window is kept only if at every frame of its first ``min_people_seconds``
(4 s, frames ``t = 0 .. 4 s``) at least ``min_pedestrians`` (2) kept pedestrians are present, so
that every trial starts among people.

Slots. Each window's kept pedestrians are packed into as few slots as possible such that two
pedestrians sharing a slot are separated by **at least one absent frame**: so the JAX side never
interpolates between two people, and a predictor's observed-suffix mask sees the newcomer as a
fresh track. Pedestrians are taken in order of first frame (then id), each into the lowest free
slot (a slot whose occupant's last frame is at most ``first - 2``), else a new slot: interval
partitioning, optimal (the number of slots is the largest number of the extended intervals
``[first, last + 1]`` covering one frame). ``N`` of a table is the most slots of its windows;
every window is padded to it with empty slots.

Sizes of the test scenes with the defaults (:func:`describe`; 3.2 s past + 30.4 s future, stride
4 s, crop 7 m; "no crop": ``crop_radius=None``, the same other rules). Present: slots holding a
pedestrian at ``t = 0``, mean (max) over windows; "axis": share of windows whose flow is a
principal axis (two opposed streams).

=====  =======  ==  ================  ================  ==========  ================  ====
scene  windows   N  present at t = 0  no crop: windows  no crop: N  no crop: present  axis
=====  =======  ==  ================  ================  ==========  ================  ====
eth         13  28  5.2 (14)          15                28          6.5               0.38
hotel       23  18  7.1 (15)          25                19          7.8               0.26
univ        83  68  31.6 (54)         83                75          42.3              0.54
zara1       59  21  5.7 (20)          60                21          6.5               0.47
zara2       94  21  8.7 (17)          94                21          9.6               0.34
=====  =======  ==  ================  ================  ==========  ================  ====

All five padded to one N (:func:`pad_tables`): 272 windows of 68 slots. One zara2 window has
nobody walking near its centre (flow ``(1, 0)``, strength 0).

eth and hotel have few windows: their recordings have many empty stretches (nobody annotated;
eth 16 stretches, 2 of them 84+ frames long; hotel 27, 4) and no window spans one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from crowdjax.data.eth_ucy import FRAME_SECONDS, FRAME_STEP, DataError, read_file, split_files

PAST_FRAMES = 8
FUTURE_FRAMES = 76
WINDOW_STRIDE = 10
CROP_RADIUS = 7.0  # metres, see the module docstring
CENTER_SECONDS = 10.0
FLOW_RADIUS = 3.0  # metres
MIN_WALKING_SPEED = 0.2  # m/s
MIN_FLOW_STRENGTH = 0.3
MIN_PEOPLE_SECONDS = 4.0
MIN_PEDESTRIANS = 2


@dataclass(frozen=True)
class ReplayTable:
    """All replay windows of one scene (NumPy arrays, see the module docstring)."""

    scene: str
    positions: np.ndarray  # (W, N, F, 2) float32 metres: slot n's position at window frame f
    present: np.ndarray  # (W, N, F) bool: slot n holds a recorded pedestrian at frame f
    pedestrians: np.ndarray  # (W, N, F) int64: the recorded pedestrian id there, -1 if absent
    center: np.ndarray  # (W, 2) float32 metres: the robot's route centre
    flow: np.ndarray  # (W, 2) float32 unit vector: the dominant walking direction there
    flow_strength: np.ndarray  # (W,) float32 in [0, 1]: |mean unit walking direction|
    sources: tuple[str, ...]  # (W,) recording file name of each window
    start_frames: np.ndarray  # (W,) int64 frame id of window frame 0
    past_frames: int  # window frames before trial time 0
    frame_seconds: float  # seconds between window frames (0.4)
    crop_radius: float | None  # metres; None: not cropped

    @property
    def num_windows(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_slots(self) -> int:
        return int(self.positions.shape[1])

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[2])

    @property
    def future_frames(self) -> int:
        return self.num_frames - self.past_frames


@dataclass(frozen=True)
class _Recording:
    """One file on its full frame grid: ``positions (G, P, 2)``, ``present (G, P)``."""

    name: str
    frame_ids: np.ndarray  # (G,) int64, consecutive on the 10-frame grid
    pedestrian_ids: np.ndarray  # (P,) int64
    positions: np.ndarray  # (G, P, 2) float64 metres
    present: np.ndarray  # (G, P) bool
    recorded: np.ndarray  # (G,) bool: somebody is recorded in this frame


def _load_recording(path: Path) -> _Recording:
    rows = read_file(path)
    first = rows[:, 0].min()
    grid_index = np.round((rows[:, 0] - first) / FRAME_STEP).astype(np.int64)
    pedestrian_ids, pedestrian_index = np.unique(np.round(rows[:, 1]), return_inverse=True)
    num_frames = int(grid_index.max()) + 1
    positions = np.zeros((num_frames, len(pedestrian_ids), 2))
    present = np.zeros((num_frames, len(pedestrian_ids)), dtype=bool)
    positions[grid_index, pedestrian_index] = rows[:, 2:4]
    present[grid_index, pedestrian_index] = True
    frame_ids = np.round(first).astype(np.int64) + FRAME_STEP * np.arange(num_frames)
    return _Recording(
        path.name, frame_ids, pedestrian_ids.astype(np.int64), positions, present, present.any(1)
    )


def _window_starts(recorded: np.ndarray, num_frames: int, stride: int) -> list[int]:
    """Grid indices where a window of ``num_frames`` recorded frames starts, every ``stride``
    frames from the start of each stretch of consecutive recorded frames."""
    edges = np.diff(np.concatenate([[0], recorded.astype(np.int8), [0]]))
    stretch_starts, stretch_ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    starts = []
    for begin, end in zip(stretch_starts, stretch_ends):
        starts += range(begin, end - num_frames + 1, stride)
    return starts


def _longest_stretch(recorded: np.ndarray) -> int:
    edges = np.diff(np.concatenate([[0], recorded.astype(np.int8), [0]]))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max(initial=0))


def route_center(positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """The middle of the busiest 1 m cell (3 x 3-smoothed) of ``positions (P, T, 2)`` where
    ``present (P, T)``; ``(2,)`` metres (see the module docstring). Nobody present: ``(0, 0)``."""
    points = positions[present]
    if len(points) == 0:
        return np.zeros(2)
    cells, counts = np.unique(np.floor(points).astype(np.int64), axis=0, return_counts=True)
    neighbours = np.abs(cells[:, None, :] - cells[None, :, :]).max(-1) <= 1
    scores = neighbours.astype(np.int64) @ counts
    best = np.lexsort((cells[:, 1], cells[:, 0], -counts, -scores))[0]
    return cells[best] + 0.5


def walking_flow(
    positions: np.ndarray,
    present: np.ndarray,
    center: np.ndarray,
    flow_radius: float = FLOW_RADIUS,
    min_walking_speed: float = MIN_WALKING_SPEED,
    min_flow_strength: float = MIN_FLOW_STRENGTH,
    frame_seconds: float = FRAME_SECONDS,
) -> tuple[np.ndarray, float]:
    """``(flow (2,), strength)``: the dominant walking direction near ``center`` of
    ``positions (P, T, 2)`` where ``present (P, T)`` (see the module docstring)."""
    displacements = positions[:, 1:] - positions[:, :-1]
    distances = np.linalg.norm(displacements, axis=-1)
    near = np.linalg.norm(positions[:, :-1] - center, axis=-1) <= flow_radius
    used = (
        present[:, 1:] & present[:, :-1] & near & (distances >= min_walking_speed * frame_seconds)
    )
    if not used.any():
        return np.array([1.0, 0.0]), 0.0
    directions = displacements[used] / distances[used][:, None]
    mean = directions.mean(0)
    strength = float(np.linalg.norm(mean))
    if strength >= min_flow_strength:
        return mean / strength, strength
    _, vectors = np.linalg.eigh(directions.T @ directions)
    axis = vectors[:, -1]
    alignment = float(axis @ mean)
    if abs(alignment) > 1e-9:
        sign = np.sign(alignment)
    else:
        sign = np.sign(axis[0]) if abs(axis[0]) > 1e-9 else np.sign(axis[1])
    return sign * axis, strength


def pack_slots(first_frames: np.ndarray, last_frames: np.ndarray) -> np.ndarray:
    """Slot of each pedestrian ``(P,)`` given its first and last frames ``(P,)``: as few slots
    as possible, at least one absent frame between two occupants of a slot (module docstring)."""
    slots = np.zeros(len(first_frames), dtype=np.int64)
    slot_last_frames: list[int] = []
    for pedestrian in np.lexsort((np.arange(len(first_frames)), first_frames)):
        first = first_frames[pedestrian]
        free = [slot for slot, last in enumerate(slot_last_frames) if last <= first - 2]
        slot = free[0] if free else len(slot_last_frames)
        if not free:
            slot_last_frames.append(0)
        slot_last_frames[slot] = int(last_frames[pedestrian])
        slots[pedestrian] = slot
    return slots


def _fill_absent(positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``positions (N, F, 2)`` with each absent frame set to the slot's nearest earlier present
    position (the first present one before the first occupant; zero for an empty slot)."""
    frames = np.arange(present.shape[1])
    latest = np.maximum.accumulate(np.where(present, frames, -1), axis=1)
    first = np.where(present.any(1), present.argmax(1), 0)
    source = np.where(latest >= 0, latest, first[:, None])
    filled = np.take_along_axis(positions, source[:, :, None], axis=1)
    return np.where(present.any(1)[:, None, None], filled, 0.0)


@dataclass(frozen=True)
class _Window:
    positions: np.ndarray  # (n, F, 2)
    present: np.ndarray  # (n, F)
    pedestrians: np.ndarray  # (n, F)
    center: np.ndarray
    flow: np.ndarray
    flow_strength: float
    source: str
    start_frame: int


def _build_window(
    recording: _Recording, start: int, num_frames: int, past_frames: int, options: dict
) -> _Window | None:
    """One window starting at grid index ``start``, or None if it has too few people."""
    present = recording.present[start : start + num_frames].T  # (P, F)
    members = np.flatnonzero(present.any(1))
    present = present[members]
    positions = recording.positions[start : start + num_frames, members].transpose(1, 0, 2)
    center_frames = slice(
        past_frames, past_frames + round(options["center_seconds"] / FRAME_SECONDS)
    )
    center = route_center(positions[:, center_frames], present[:, center_frames])
    flow, strength = walking_flow(
        positions[:, center_frames],
        present[:, center_frames],
        center,
        options["flow_radius"],
        options["min_walking_speed"],
        options["min_flow_strength"],
    )
    if options["crop_radius"] is not None:
        near = np.linalg.norm(positions[:, past_frames:] - center, axis=-1)
        near = (near <= options["crop_radius"]) & present[:, past_frames:]
        kept = near.any(1)
        members, positions, present = members[kept], positions[kept], present[kept]
    start_period = slice(
        past_frames, past_frames + round(options["min_people_seconds"] / FRAME_SECONDS) + 1
    )
    if present[:, start_period].sum(0).min() < options["min_pedestrians"]:
        return None
    frames = np.arange(num_frames)
    first_frames = np.where(present, frames, num_frames).min(1)
    last_frames = np.where(present, frames, -1).max(1)
    slots = pack_slots(first_frames, last_frames)
    num_slots = int(slots.max()) + 1
    slot_positions = np.zeros((num_slots, num_frames, 2))
    slot_present = np.zeros((num_slots, num_frames), dtype=bool)
    slot_pedestrians = np.full((num_slots, num_frames), -1, dtype=np.int64)
    for member, slot in enumerate(slots):
        here = present[member]
        slot_positions[slot, here] = positions[member, here]
        slot_present[slot, here] = True
        slot_pedestrians[slot, here] = recording.pedestrian_ids[members[member]]
    return _Window(
        _fill_absent(slot_positions, slot_present),
        slot_present,
        slot_pedestrians,
        center,
        flow,
        strength,
        recording.name,
        int(recording.frame_ids[start]),
    )


def replay_table(
    scene: str,
    data_dir: str | os.PathLike | None = None,
    *,
    past_frames: int = PAST_FRAMES,
    future_frames: int = FUTURE_FRAMES,
    window_stride: int = WINDOW_STRIDE,
    crop_radius: float | None = CROP_RADIUS,
    center_seconds: float = CENTER_SECONDS,
    flow_radius: float = FLOW_RADIUS,
    min_walking_speed: float = MIN_WALKING_SPEED,
    min_flow_strength: float = MIN_FLOW_STRENGTH,
    min_people_seconds: float = MIN_PEOPLE_SECONDS,
    min_pedestrians: int = MIN_PEDESTRIANS,
) -> ReplayTable:
    """All replay windows of ``scene``'s test recordings (``data_dir/scene/test/*.txt``).

    Raises :class:`DataError` for an unknown scene, a missing folder, a recording with no
    stretch of ``past_frames + future_frames`` consecutive frames, or a scene with no window
    that keeps ``min_pedestrians`` people (all naming the scene or file).
    """
    if past_frames < 1 or future_frames < 1 or window_stride < 1:
        raise ValueError(
            f"{scene}: past_frames, future_frames and window_stride must be >= 1, got "
            f"{past_frames}, {future_frames}, {window_stride}"
        )
    options = dict(
        crop_radius=crop_radius,
        center_seconds=center_seconds,
        flow_radius=flow_radius,
        min_walking_speed=min_walking_speed,
        min_flow_strength=min_flow_strength,
        min_people_seconds=min_people_seconds,
        min_pedestrians=min_pedestrians,
    )
    num_frames = past_frames + future_frames
    windows: list[_Window] = []
    for path in split_files(data_dir, scene, "test"):
        recording = _load_recording(path)
        longest = _longest_stretch(recording.recorded)
        if longest < num_frames:
            raise DataError(
                f"{path}: too short for one replay window: its longest stretch of consecutive "
                f"frames has {longest} frames, a window needs {num_frames} "
                f"({past_frames} past + {future_frames} future)"
            )
        for start in _window_starts(recording.recorded, num_frames, window_stride):
            window = _build_window(recording, start, num_frames, past_frames, options)
            if window is not None:
                windows.append(window)
    if not windows:
        raise DataError(
            f"{scene}/test: no replay window with {min_pedestrians}+ people present in its first "
            f"{min_people_seconds:g} s (crop radius {crop_radius} m)"
        )
    return _stack(scene, windows, past_frames, crop_radius)


def _pad_slots(array: np.ndarray, num_slots: int, value) -> np.ndarray:
    padding = [(0, 0)] * array.ndim
    padding[0] = (0, num_slots - array.shape[0])
    return np.pad(array, padding, constant_values=value)


def _stack(
    scene: str, windows: list[_Window], past_frames: int, crop_radius: float | None
) -> ReplayTable:
    num_slots = max(len(window.present) for window in windows)
    return ReplayTable(
        scene=scene,
        positions=np.stack([_pad_slots(w.positions, num_slots, 0.0) for w in windows]).astype(
            np.float32
        ),
        present=np.stack([_pad_slots(w.present, num_slots, False) for w in windows]),
        pedestrians=np.stack([_pad_slots(w.pedestrians, num_slots, -1) for w in windows]),
        center=np.stack([w.center for w in windows]).astype(np.float32),
        flow=np.stack([w.flow for w in windows]).astype(np.float32),
        flow_strength=np.array([w.flow_strength for w in windows], dtype=np.float32),
        sources=tuple(w.source for w in windows),
        start_frames=np.array([w.start_frame for w in windows], dtype=np.int64),
        past_frames=past_frames,
        frame_seconds=FRAME_SECONDS,
        crop_radius=crop_radius,
    )


def pad_tables(tables, num_slots: int | None = None) -> list[ReplayTable]:
    """The ``tables`` with empty slots (``present=False``, position zero, id -1) appended up to
    ``num_slots`` (default: the largest ``N`` among them), so that several scenes share ``N``.
    The tables must have the same frames (``past_frames``, ``F``)."""
    tables = list(tables)
    if not tables:
        return []
    if num_slots is None:
        num_slots = max(table.num_slots for table in tables)
    for table in tables:
        if table.num_slots > num_slots:
            raise ValueError(
                f"{table.scene}: has {table.num_slots} slots, more than num_slots={num_slots}"
            )
        if (table.past_frames, table.num_frames) != (tables[0].past_frames, tables[0].num_frames):
            raise ValueError(
                f"{table.scene}: {table.past_frames} past of {table.num_frames} frames, "
                f"{tables[0].scene} has {tables[0].past_frames} of {tables[0].num_frames}"
            )

    def pad(array: np.ndarray, value) -> np.ndarray:
        padding = [(0, 0)] * array.ndim
        padding[1] = (0, num_slots - array.shape[1])
        return np.pad(array, padding, constant_values=value)

    return [
        replace(
            table,
            positions=pad(table.positions, 0.0),
            present=pad(table.present, False),
            pedestrians=pad(table.pedestrians, -1),
        )
        for table in tables
    ]


def describe(table: ReplayTable) -> dict:
    """Sizes of a table: windows, slots, frames, people present (at ``t = 0``, over the trial,
    per window), the share of windows whose flow is an axis (two opposed streams)."""
    at_start = table.present[:, :, table.past_frames].sum(1)
    during = table.present[:, :, table.past_frames :].sum(1)
    people = np.array([len(set(ids[ids >= 0].tolist())) for ids in table.pedestrians])
    return {
        "scene": table.scene,
        "windows": table.num_windows,
        "slots": table.num_slots,
        "frames": table.num_frames,
        "past_frames": table.past_frames,
        "crop_radius": table.crop_radius,
        "files": len(set(table.sources)),
        "mean_present_at_start": float(at_start.mean()),
        "max_present_at_start": int(at_start.max()),
        "mean_present_in_trial": float(during.mean()),
        "max_present_in_trial": int(during.max()),
        "mean_people_per_window": float(people.mean()),
        "axis_flow_share": float((table.flow_strength < MIN_FLOW_STRENGTH).mean()),
    }
