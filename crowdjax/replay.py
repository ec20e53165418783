"""Replay conditions in a study: the recorded ETH/UCY windows as the batch's data.

Host side. ``replay-<scene>`` (:data:`crowdjax.sim.scenarios.CONDITIONS`) replays windows of
``scene``'s test recordings (:mod:`crowdjax.data.replay`: windows, slots, crop, route centre
and flow) with the robot crossing where people walk (:func:`crowdjax.sim.scenarios.replay`).
This module builds what a batch needs for them:

* :func:`load` reads the tables of the requested scenes, with frames covering the trial's time
  limit, pads them to one number of slots and returns :class:`ReplayData` (device arrays);
* :func:`trial_config` widens a trial's world to the table: ``max_humans`` = the slots (every
  condition of the batch is padded to it, masked), the frame grid (0.4 s = ``replay_stride``
  control steps) and the recorded past (``past_frames``);
* the ``sgan-crowd`` condition's crowd model rides on the same widening (a past of
  ``PAST_FRAMES`` frames, :func:`crowdjax.sim.scenarios.model_crowd`);
* :func:`leave_one_out` says which S-GAN checkpoint a replayed scene is fair for: the model
  trained without that scene (``checkpoints/sgan_<scene>``, the leave-one-out splits of
  :mod:`crowdjax.data.eth_ucy`).

The people are non-reactive: they walk as recorded whatever the robot does.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from crowdjax.data import replay as tables
from crowdjax.data.eth_ucy import FRAME_SECONDS
from crowdjax.predict import Predictor
from crowdjax.rollout import TrialConfig
from crowdjax.sim.scenarios import REPLAY_SCENES, ReplayData, is_replay
from crowdjax.sim.world import WorldConfig


def scenes(conditions: Sequence[str]) -> list[str]:
    """The replayed scenes of ``conditions``, in order."""
    return [condition.removeprefix("replay-") for condition in conditions if is_replay(condition)]


def frame_stride(world: WorldConfig) -> int:
    """Control steps per recorded frame (0.4 s); the control step must divide it."""
    stride = round(FRAME_SECONDS / world.dt)
    if not math.isclose(stride * world.dt, FRAME_SECONDS, rel_tol=1e-9):
        raise ValueError(
            f"replay conditions need a control step dividing {FRAME_SECONDS} s, got dt={world.dt}"
        )
    return stride


def load(
    conditions: Sequence[str], world: WorldConfig, data_dir: str | None = None
) -> tuple[ReplayData | None, list[tables.ReplayTable]]:
    """The replay data of ``conditions`` for trials of ``world`` (None if none replays), and the
    host tables (for their sizes and provenance)."""
    names = scenes(conditions)
    if not names:
        return None, []
    future = math.ceil(world.num_steps / frame_stride(world)) + 1
    loaded = tables.pad_tables(
        [tables.replay_table(scene, data_dir, future_frames=future) for scene in names]
    )
    first = np.zeros(len(REPLAY_SCENES), np.int32)
    count, start = np.zeros_like(first), 0
    for table in loaded:
        index = REPLAY_SCENES.index(table.scene)
        first[index], count[index] = start, table.num_windows
        start += table.num_windows

    def joined(field):
        return jnp.asarray(np.concatenate([getattr(table, field) for table in loaded]))

    data = ReplayData(
        positions=joined("positions"),
        present=joined("present"),
        center=joined("center"),
        flow=joined("flow"),
        first=jnp.asarray(first),
        count=jnp.asarray(count),
    )
    return data, loaded


def trial_config(
    config: TrialConfig, data: ReplayData | None, crowd: Predictor | None = None
) -> TrialConfig:
    """``config`` with its world widened to the replay ``data`` and the crowd model ``crowd``
    of the sgan-crowd condition (which needs a past of ``PAST_FRAMES``); unchanged if both are
    None."""
    if crowd is not None:
        config = dataclasses.replace(config, crowd=crowd)
    if data is None and crowd is None:
        return config
    stride = frame_stride(config.world)
    future = math.ceil(config.world.num_steps / stride) + 1
    slots, frames = 0, tables.PAST_FRAMES + 1
    if data is not None:
        _, slots, frames, _ = data.positions.shape
    world = dataclasses.replace(
        config.world,
        max_humans=max(config.world.max_humans, slots),
        replay_length=frames,
        replay_stride=stride,
        past_frames=frames - future if data is not None else tables.PAST_FRAMES,
    )
    return dataclasses.replace(config, world=world)


def leave_one_out(condition: str, default_checkpoint: str) -> str | None:
    """The checkpoint fair for ``condition``: for ``replay-<scene>``, ``sgan_<scene>`` beside
    the default checkpoint (trained without that scene); None for the other conditions (they
    use the default)."""
    if not is_replay(condition):
        return None
    scene = condition.removeprefix("replay-")
    path = Path(default_checkpoint).parent / f"sgan_{scene}"
    if not path.is_dir():
        raise FileNotFoundError(
            f"{condition}: its leave-one-out S-GAN model sgan_{scene} is not in "
            f"{Path(default_checkpoint).parent} (a clone's checkpoints/ has all five); pass "
            "--checkpoint DIR to use one model for every condition"
        )
    return str(path)
