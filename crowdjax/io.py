"""Files, written so that nothing half-done is ever taken for a result.

* :func:`atomic_write`, :func:`write_json`: a file appears whole or not at all (a temporary
  file in the same folder, then a rename);
* :class:`ChunkFolder`: the finished chunks of a batched request (what an interrupted run
  resumes from), in :func:`chunks_folder` beside the output;
* :func:`results_folder`: a results folder that appears complete or not at all;
  :func:`check_output_folder` refuses, before any work, an output that holds results, cannot
  be written, or is being written by another command (:func:`lock_output`).

Host side; imports nothing else of crowdjax.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np


def atomic_write(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and a rename.

    The temporary name is unique per writer (``.NAME.PID.RANDOM``, created exclusively), so
    parallel writers of one file never share one: the last rename wins, whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(temporary, 0o644)  # mkstemp creates 0600
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def write_json(path, value) -> None:
    atomic_write(path, (json.dumps(value, indent=2, sort_keys=True) + "\n").encode())


class ChunkFolder:
    """Finished chunks of one batched request as ``.npz`` files (``BEGIN.npz``, the flattened
    leaves of the chunk's :class:`~crowdjax.metrics.TrialMetrics`), written atomically."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def load(self, begin: int, like):
        path = self.folder / f"{begin}.npz"
        if not path.exists():
            return None
        leaves, structure = jax.tree.flatten(like)
        with np.load(path) as stored:
            if len(stored.files) != len(leaves):
                return None  # written by another version of the metrics: recompute
            values = [stored[f"leaf{i}"] for i in range(len(leaves))]
        if any(v.shape != leaf.shape or v.dtype != leaf.dtype for v, leaf in zip(values, leaves)):
            return None  # another request's file: recompute
        return jax.tree.unflatten(structure, values)  # host arrays, as computed ones come

    def save(self, begin: int, result) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        leaves = jax.tree.leaves(result)  # host arrays (crowdjax.evaluate)
        buffer = io.BytesIO()
        np.savez(buffer, **{f"leaf{i}": np.asarray(v) for i, v in enumerate(leaves)})
        atomic_write(self.folder / f"{begin}.npz", buffer.getvalue())


def chunks_folder(out: Path) -> Path:
    """Where a study writing into ``out`` keeps its finished chunks until it completes."""
    return out.parent / f".{out.name}.chunks"


RESULT_MARKERS = ("report.md", "trials.csv", "sweep.csv", "chosen_weights.json")


_LOCKS: dict[Path, Any] = {}  # output folders this process has locked (open lock files)


def lock_output(out: Path) -> None:
    """Hold an exclusive lock on ``out`` (a ``.<out>.lock`` file beside it) until this process
    ends: a second command writing into the same folder at the same time is refused before
    any work. Under ``jax.distributed`` only process 0 (the one that writes) locks."""
    import fcntl

    key = Path(os.path.abspath(out))
    if key in _LOCKS or jax.process_index() != 0:
        return
    key.parent.mkdir(parents=True, exist_ok=True)
    handle = open(key.parent / f".{key.name}.lock", "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise ValueError(
            f"--out {out} is being written by another crowdjax command right now; wait for it "
            "or choose another --out"
        ) from None
    _LOCKS[key] = handle
    atexit.register(_unlock, key)


def _unlock(key: Path) -> None:
    """Remove the lock file while still holding it (at exit), so that no ``.<out>.lock`` stays
    beside the results; a command that opened it meanwhile still finds it locked."""
    handle = _LOCKS.pop(key, None)
    if handle is None:
        return
    with contextlib.suppress(OSError):
        os.unlink(handle.name)
    handle.close()


def _writable_place(out: Path) -> None:
    """``out``'s folder can be made and written (checked before any work)."""
    parent = Path(os.path.abspath(out)).parent
    existing = next(p for p in [parent, *parent.parents] if p.exists())
    try:  # a probe, not os.access: it also sees read-only file systems
        os.rmdir(tempfile.mkdtemp(prefix=".crowdjax-probe-", dir=existing))
    except OSError as error:
        raise ValueError(
            f"--out {out}: cannot write in {existing} ({error.strerror}), so the results could "
            "not be written"
        ) from None


def check_output_folder(out: Path, overwrite: bool) -> None:
    """Refuse, before any work, a folder that already holds results (unless ``overwrite``), a
    file in the way, a place that cannot be written, or a folder another command is writing."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    found = [name for name in RESULT_MARKERS if (out / name).exists()]
    if found and not overwrite:
        raise ValueError(
            f"--out {out} already holds results ({found[0]}); pass --overwrite or another --out"
        )
    _writable_place(out)
    lock_output(out)


@contextlib.contextmanager
def results_folder(out: Path, overwrite: bool):
    """Write into a fresh hidden folder beside ``out`` and put it in place only when every
    file is written: a complete folder appears, or nothing (an interrupted or failed run leaves
    the old results as they were). Under ``jax.distributed`` only process 0 writes; the others
    write into a temporary folder that is then removed."""
    if jax.process_index() != 0:
        with tempfile.TemporaryDirectory() as scratch:
            yield Path(scratch)
        return
    check_output_folder(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    mask = os.umask(0)  # mkdtemp makes 0700: the results follow the umask like any folder
    os.umask(mask)
    os.chmod(partial, 0o777 & ~mask)
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        out.replace(old / "results")
        partial.replace(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        partial.replace(out)
    _unlock(Path(os.path.abspath(out)))  # the folder is complete: the next command may write


