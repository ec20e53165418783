"""ETH/UCY in the Social-GAN text format: parsing, windows, leave-one-out splits.

Host side only (NumPy). A file holds one observation per line, ``frame ped_id x y`` separated by
any whitespace, metres, 0.4 s between consecutive frames, frame ids on a grid of ``FRAME_STEP``
(10) from the file's first frame.

Frame spacing is checked when a file is read (:func:`read_file`): a frame id off the file's
10-frame grid is an error, and so is a *missing stretch of frames inside a track*: frame ids
jumping by more than 10 while some pedestrian is observed both before and after the jump (that
pedestrian's positions would otherwise be glued across the hole as if 0.4 s apart, the silent
wrong result of reading such a file like Social-GAN does). A jump that no pedestrian spans is an
empty stretch of the recording (the real ETH/UCY files have many, e.g. 26 in ``biwi_hotel``;
nobody is observed across any of them) and is allowed: the file then holds independent
sequences, and no window ever spans the jump, because a window needs its pedestrians in all of
its frames. So the windows below are Social-GAN's (the reference counts hold) and no window
mixes frames 0.4 s apart with frames further apart.

Windows follow Social-GAN's loader: per file, over the sorted unique frame ids, every start
index ``s`` gives the ``obs_len + pred_len`` consecutive unique frames ``s .. s + 19`` (stride 1);
a pedestrian belongs to the window only if it has a row in every one of those frames; the window
is kept only if at least ``min_pedestrians`` (2) pedestrians belong to it. One addition: the 20
frames must be consecutive on the 10-frame grid (for a file :func:`read_file` accepts this drops
nothing, see above; ``windows_from_array(..., frame_step=None)`` drops the check). A window is an
array ``(20, n, 2)``: time first, pedestrians in increasing id order.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
SPLITS = ("train", "val", "test")
OBS_LEN = 8
PRED_LEN = 12
FRAME_SECONDS = 0.4
FRAME_STEP = 10  # frame-id difference between consecutive frames (0.4 s)


class DataError(ValueError):
    """Bad or missing trajectory data; the message names the file (and line)."""


@dataclass(frozen=True)
class WindowSet:
    """The windows of one split.

    ``windows[i]``: ``(obs_len + pred_len, n_i, 2)`` float64 metres; ``sources[i]``: the file it
    came from; ``start_frames[i]``: the frame id of its first frame.
    """

    windows: list[np.ndarray]
    sources: list[str]
    start_frames: list[float]

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def num_trajectories(self) -> int:
        return int(sum(w.shape[1] for w in self.windows))


def resolve_data_dir(data_dir: str | os.PathLike | None = None) -> Path:
    """The ETH/UCY root: ``data_dir`` if given, else ``$CROWDJAX_DATA``; checked to exist."""
    chosen = data_dir if data_dir is not None else os.environ.get("CROWDJAX_DATA")
    if not chosen:
        raise DataError(
            "no ETH/UCY directory given: pass --data DIR or set CROWDJAX_DATA "
            "(the folder holding eth/ hotel/ univ/ zara1/ zara2/)"
        )
    path = Path(chosen).expanduser()
    if not path.is_dir():
        raise DataError(f"ETH/UCY directory not found: {path}")
    return path


def _decode(path: Path) -> str:
    """The file's text; a file that is not UTF-8 text (a binary file) is a DataError."""
    try:
        content = path.read_bytes()
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, expected a text file") from None
    try:
        return content.decode("utf-8")
    except UnicodeDecodeError as error:
        line = content.count(b"\n", 0, error.start) + 1
        raise DataError(
            f"{path}:{line}: not a text file (byte {content[error.start]:#04x} at offset "
            f"{error.start} is not UTF-8); expected lines 'frame ped x y'"
        ) from None


def _parse_rows(path: Path, text: str) -> tuple[np.ndarray, np.ndarray]:
    """``(L, 4)`` rows and their ``(L,)`` line numbers; DataError naming file and line."""
    rows, lines = [], []
    for line_number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 4:
            raise DataError(
                f"{path}:{line_number}: expected 4 numbers 'frame ped x y', got {len(fields)}"
            )
        try:
            values = [float(field) for field in fields]
        except ValueError:
            raise DataError(f"{path}:{line_number}: not a number in {line.strip()!r}") from None
        if not all(math.isfinite(value) for value in values):
            raise DataError(f"{path}:{line_number}: non-finite value in {line.strip()!r}")
        rows.append(values)
        lines.append(line_number)
    if not rows:
        raise DataError(f"{path}: no observations")
    return np.asarray(rows, dtype=np.float64), np.asarray(lines)


def _check_repeats(path: Path, data: np.ndarray, lines: np.ndarray) -> None:
    keys = data[:, :2]
    unique, counts = np.unique(keys, axis=0, return_counts=True)
    if len(unique) != len(keys):
        repeated = unique[counts > 1][0]
        line = lines[np.flatnonzero((keys == repeated).all(axis=1))[1]]
        raise DataError(
            f"{path}:{line}: repeated observation of pedestrian {repeated[1]:g} "
            f"in frame {repeated[0]:g}"
        )


def _check_frame_spacing(path: Path, data: np.ndarray, lines: np.ndarray, step: float) -> None:
    """Frames on the file's ``step`` grid; no missing frames inside a pedestrian's track."""
    frames = data[:, 0]
    first = frames.min()
    off_grid = np.flatnonzero(np.abs(np.remainder(frames - first, step)) > 1e-9)
    if len(off_grid):
        row = off_grid[0]
        raise DataError(
            f"{path}:{lines[row]}: frame {frames[row]:g} is off the file's {step:g}-frame grid "
            f"(first frame {first:g}; consecutive frames are {step:g} apart, 0.4 s)"
        )
    unique = np.unique(frames)
    for gap in np.flatnonzero(np.diff(unique) > step * 1.5):
        before, after = unique[gap], unique[gap + 1]
        seen_before = set(data[frames <= before, 1])
        spanning = sorted(p for p in set(data[frames >= after, 1]) if p in seen_before)
        if spanning:
            row = np.flatnonzero(frames == after)[0]
            missing = int(round((after - before) / step)) - 1
            raise DataError(
                f"{path}:{lines[row]}: {missing} missing frame(s) between frames {before:g} and "
                f"{after:g} inside the track of pedestrian {spanning[0]:g} (frames must be "
                f"{step:g} apart; fill or split the file)"
            )


def read_file(path: str | os.PathLike, frame_step: float = FRAME_STEP) -> np.ndarray:
    """Parse one file into an ``(L, 4)`` float64 array of ``frame, ped, x, y`` rows.

    Raises :class:`DataError` naming the file (and line) for a file that is not UTF-8 text, a
    line without exactly four numbers, a non-finite value, a repeated (frame, ped) pair, a file
    with no rows, a frame off the file's ``frame_step`` grid, or missing frames inside a track
    (see the module docstring).
    """
    path = Path(path)
    try:
        text = _decode(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    data, lines = _parse_rows(path, text)
    _check_repeats(path, data, lines)
    _check_frame_spacing(path, data, lines, frame_step)
    return data


def windows_from_array(
    data: np.ndarray,
    obs_len: int = OBS_LEN,
    pred_len: int = PRED_LEN,
    min_pedestrians: int = 2,
    frame_step: float | None = FRAME_STEP,
) -> tuple[list[np.ndarray], list[float]]:
    """Social-GAN windows of one file's ``(L, 4)`` rows; returns ``(windows, start_frames)``.

    A window's frames are consecutive on the ``frame_step`` grid (no window spans a jump in
    frame ids); ``frame_step=None`` gives Social-GAN's windows over consecutive *unique* frames,
    which glue the two sides of such a jump together.
    """
    seq_len = obs_len + pred_len
    frames, frame_index = np.unique(data[:, 0], return_inverse=True)
    peds, ped_index = np.unique(data[:, 1], return_inverse=True)
    positions = np.zeros((len(frames), len(peds), 2))
    present = np.zeros((len(frames), len(peds)), dtype=bool)
    positions[frame_index, ped_index] = data[:, 2:4]
    present[frame_index, ped_index] = True
    windows, starts = [], []
    if len(frames) < seq_len:
        return windows, starts
    # count[s, p] = number of frames s..s+seq_len-1 in which p is present.
    cumulative = np.concatenate([np.zeros((1, len(peds)), int), np.cumsum(present, axis=0)])
    count = cumulative[seq_len:] - cumulative[:-seq_len]
    spans = frames[seq_len - 1 :] - frames[: len(frames) - seq_len + 1]
    for start in range(len(frames) - seq_len + 1):
        if frame_step is not None and spans[start] > (seq_len - 1) * frame_step * (1 + 1e-9):
            continue
        members = np.flatnonzero(count[start] == seq_len)
        if len(members) >= min_pedestrians:
            windows.append(positions[start : start + seq_len, members])
            starts.append(float(frames[start]))
    return windows, starts


def split_files(data_dir: str | os.PathLike | None, scene: str, split: str) -> list[Path]:
    """The files of ``scene/split`` (leave-one-scene-out layout), sorted."""
    if scene not in SCENES:
        raise DataError(f"unknown scene {scene!r}; expected one of {', '.join(SCENES)}")
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    folder = resolve_data_dir(data_dir) / scene / split
    if not folder.is_dir():
        raise DataError(f"split folder not found: {folder}")
    files = sorted(p for p in folder.iterdir() if p.suffix == ".txt")
    if not files:
        raise DataError(f"no .txt files in {folder}")
    return files


def load_split(
    data_dir: str | os.PathLike | None,
    scene: str,
    split: str,
    obs_len: int = OBS_LEN,
    pred_len: int = PRED_LEN,
) -> WindowSet:
    """All windows of one leave-one-out split; an error if the split yields no window."""
    windows, sources, starts = [], [], []
    for path in split_files(data_dir, scene, split):
        file_windows, file_starts = windows_from_array(read_file(path), obs_len, pred_len)
        windows += file_windows
        starts += file_starts
        sources += [path.name] * len(file_windows)
    if not windows:
        raise DataError(f"{scene}/{split}: no window of {obs_len + pred_len} frames with 2+ people")
    return WindowSet(windows, sources, starts)
