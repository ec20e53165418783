"""Padding windows to fixed shapes, bucketed by pedestrian count.

Windows hold different numbers of pedestrians. Each is padded to the smallest bucket size that
fits it (powers of two from 2 by default), and every batch of a bucket has the same number of
windows (the last batch is filled with empty windows), so a whole split compiles once per
bucket, not once per window.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    """Padded windows. ``positions (B, T, N, 2)`` float32 metres, ``valid (B, N)`` bool,
    ``index (B,)`` int32 window index in its WindowSet (-1 for filler windows)."""

    positions: np.ndarray
    valid: np.ndarray
    index: np.ndarray


def bucket_size(num_agents: int, minimum: int = 2) -> int:
    """The smallest power of two >= ``num_agents`` (and >= ``minimum``)."""
    size = minimum
    while size < num_agents:
        size *= 2
    return size


def pad_window(window: np.ndarray, max_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T, n, 2) -> (T, max_agents, 2)`` float32 and ``(max_agents,)`` valid mask."""
    steps, count, _ = window.shape
    if count > max_agents:
        raise ValueError(f"window has {count} agents, more than max_agents={max_agents}")
    padded = np.zeros((steps, max_agents, 2), np.float32)
    padded[:, :count] = window
    valid = np.zeros(max_agents, bool)
    valid[:count] = True
    return padded, valid


def bucketed_batches(
    windows: Sequence[np.ndarray],
    batch_size: int,
    order: Sequence[int] | None = None,
    minimum_bucket: int = 2,
) -> Iterator[Batch]:
    """Yield batches of ``batch_size`` windows padded to their bucket's agent count.

    ``order`` (default: as given) decides which windows come first within each bucket; pass a
    permutation to shuffle for training.
    """
    order = range(len(windows)) if order is None else order
    buckets: dict[int, list[int]] = {}
    for i in order:
        buckets.setdefault(bucket_size(windows[i].shape[1], minimum_bucket), []).append(int(i))
    for size in sorted(buckets):
        members = buckets[size]
        steps = windows[members[0]].shape[0]
        for begin in range(0, len(members), batch_size):
            chunk = members[begin : begin + batch_size]
            positions = np.zeros((batch_size, steps, size, 2), np.float32)
            valid = np.zeros((batch_size, size), bool)
            index = np.full(batch_size, -1, np.int32)
            for row, window_index in enumerate(chunk):
                positions[row], valid[row] = pad_window(windows[window_index], size)
                index[row] = window_index
            yield Batch(positions, valid, index)
