"""``trajectories.npz``: every trial of a run, step by step (``crowdjax run --save-trajectories``).

One NumPy ``.npz`` file (``numpy.load(path)``), for each predictor ``P`` and condition ``C`` of
the run (``B`` trials, ``T`` control steps of ``dt`` seconds, ``N`` human slots; a trial that
ended before ``T`` keeps its last state and its steps are not ``active``):

* ``P/C/robot_position (B, T, 2)`` metres after each step; ``P/C/human_position (B, T, N, 2)``;
* ``P/C/command (B, T, 2)`` m/s, the robot's velocity during each step;
* ``P/C/human_present (B, T, N)`` bool, the human is in the scene after the step (padded slots
  never are); ``P/C/active (B, T)`` bool, the trial was running during the step;
* ``P/C/robot_start (B, 2)`` metres, ``P/C/human_start (B, N, 2)``: the positions at t = 0;

and ``predictors``, ``conditions`` (the names), ``trial (B,)`` (the trial index of each row, as
in ``trials.csv``), ``dt`` (s) and, for a scene file, ``episode (B,)`` (the episode ids).

The file is written chunk by chunk: during the run each chunk's trajectories go to the chunk
folder beside the results (:class:`TrajectoryFolder`, kept for resuming like the chunks), and
the file is streamed from them one chunk at a time, so its size, not memory, bounds a run.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from crowdjax.io import atomic_write

FIELDS = (
    "robot_start",
    "human_start",
    "robot_position",
    "human_position",
    "command",
    "human_present",
    "active",
)


class TrajectoryFolder:
    """Where a run keeps every chunk's trajectories until it writes ``trajectories.npz``:
    ``FOLDER/PREDICTOR/CONDITION/BEGIN.npz``."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def sink(self, predictor: str, conditions: Sequence[str]) -> Callable[[int, object], None]:
        """``save(begin, trajectory)`` for :func:`crowdjax.evaluate.evaluate`: a chunk's
        :class:`~crowdjax.metrics.Trajectory` with axes ``(C, W = 1, trials, T, ...)``."""

        def save(begin: int, trajectory) -> None:  # host arrays (crowdjax.evaluate)
            if trajectory.active.shape[1] != 1:
                raise ValueError("trajectories are kept for one weight setting per predictor")
            for index, condition in enumerate(conditions):
                folder = self.folder / predictor / condition
                folder.mkdir(parents=True, exist_ok=True)
                buffer = io.BytesIO()
                arrays = {f: np.asarray(getattr(trajectory, f)[index, 0]) for f in FIELDS}
                np.savez(buffer, **arrays)
                atomic_write(folder / f"{begin:012d}.npz", buffer.getvalue())

        return save

    def chunks(self, predictor: str, condition: str) -> list[Path]:
        return sorted((self.folder / predictor / condition).glob("*.npz"))


def write_trajectories(
    path: Path,
    folder: TrajectoryFolder,
    predictors: Sequence[str],
    conditions: Sequence[str],
    trials: np.ndarray,
    dt: float,
    episodes: Sequence[str] | None = None,
) -> None:
    """Write ``trajectories.npz`` (module docstring) from ``folder``'s chunks."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        for predictor in predictors:
            for condition in conditions:
                chunks = folder.chunks(predictor, condition)
                if not chunks:
                    raise FileNotFoundError(f"no trajectories of {predictor} on {condition}")
                for field in FIELDS:

                    def pieces(field=field, chunks=chunks):
                        for chunk in chunks:
                            with np.load(chunk) as stored:
                                yield stored[field]

                    _stream_lazy(archive, f"{predictor}/{condition}/{field}", pieces)
        meta = {
            "predictors": np.asarray(list(predictors)),
            "conditions": np.asarray(list(conditions)),
            "trial": np.asarray(trials, np.int64),
            "dt": np.asarray(dt, np.float64),
        }
        if episodes is not None:
            meta["episode"] = np.asarray(list(episodes))
        for name, value in meta.items():
            with archive.open(f"{name}.npy", "w") as member:
                np.lib.format.write_array(member, value, allow_pickle=False)


def _stream_lazy(archive: zipfile.ZipFile, name: str, pieces: Callable) -> None:
    """One ``.npy`` member: the arrays ``pieces()`` yields, stacked along their first axis and
    written one at a time (a first pass reads only their shapes): the whole array is never in
    memory."""
    shapes, dtype = [], None
    for piece in pieces():
        shapes.append(piece.shape)
        dtype = piece.dtype
    shape = (sum(s[0] for s in shapes), *shapes[0][1:])
    header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": shape}
    with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
        np.lib.format.write_array_header_2_0(member, header)
        for piece in pieces():
            member.write(np.ascontiguousarray(piece).tobytes())
