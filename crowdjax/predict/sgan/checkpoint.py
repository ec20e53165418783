"""S-GAN checkpoints: weights + the config that rebuilds the model + provenance. No pickle.

A checkpoint is a directory::

    config.json         {"format": FORMAT, "model": SGANConfig fields}
    generator.msgpack   generator params at the best validation ADE (flax msgpack)
    provenance.json     scene, data, iterations, validation metrics, commit, ...
    train_state.msgpack the last training state (G and D params, optimiser states) for resume
    train_state.json    counters and the training config of that state

:func:`load_checkpoint` also takes a Social-GAN PyTorch file (the original code's ``.pt``) and
converts it in memory; ``crowdjax import-sgan`` writes such a file as a directory.

Every file is written atomically (a temporary file in the same directory, then ``os.replace``).
Loading checks the format, the config fields and every weight's path and shape against a model
built from the config, and raises ``CheckpointError`` naming the file on any mismatch.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from flax import serialization, traverse_util

from crowdjax.io import atomic_write, write_json  # noqa: F401  (used as ckpt.*)
from crowdjax.predict.sgan.model import SGANConfig, init_generator

FORMAT = "crowdjax-sgan/1"
CONFIG_FILE = "config.json"
GENERATOR_FILE = "generator.msgpack"
PROVENANCE_FILE = "provenance.json"
TRAIN_STATE_FILE = "train_state.msgpack"
TRAIN_META_FILE = "train_state.json"


class CheckpointError(ValueError):
    """A missing, truncated or incompatible checkpoint; the message names the file."""


class Checkpoint(NamedTuple):
    config: SGANConfig
    params: Any  # generator params pytree
    provenance: dict


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: missing checkpoint file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path}: truncated or corrupt JSON ({error})") from None


def to_bytes(tree) -> bytes:
    return serialization.msgpack_serialize(
        jax.tree_util.tree_map(np.asarray, serialization.to_state_dict(tree))
    )


def read_msgpack(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: missing checkpoint file")
    try:
        return serialization.msgpack_restore(path.read_bytes())
    except Exception as error:  # noqa: BLE001  (msgpack raises unrelated types on bad input)
        raise CheckpointError(f"{path}: truncated or corrupt weights ({error!r})") from None


def restore_like(template, state: dict, path: Path):
    """``state`` (a nested dict of arrays) into the structure of ``template``, checking every
    path and shape."""
    expected = traverse_util.flatten_dict(serialization.to_state_dict(template), sep="/")
    found = traverse_util.flatten_dict(state, sep="/") if isinstance(state, dict) else {}
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    if missing or extra:
        raise CheckpointError(
            f"{path}: weights do not match the config (missing {missing[:5]}, "
            f"unexpected {extra[:5]})"
        )
    for name, value in expected.items():
        if np.shape(found[name]) != np.shape(value):
            raise CheckpointError(
                f"{path}: weight {name} has shape {np.shape(found[name])}, the config "
                f"needs {np.shape(value)}"
            )
    return serialization.from_state_dict(template, state)


def git_commit() -> str:
    """The current commit of the source tree (with ``-dirty``), or ``unknown``."""
    root = Path(__file__).resolve().parents[3]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", "crowdjax/predict/sgan"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        ).stdout.strip()
        return commit + ("-dirty" if status else "")
    except Exception:  # noqa: BLE001  (no git, not a checkout: provenance says unknown)
        return "unknown"


def save_model(directory, config: SGANConfig, params, provenance: dict) -> None:
    """Write config, generator weights and provenance (each atomically)."""
    directory = Path(directory)
    write_json(directory / CONFIG_FILE, {"format": FORMAT, "model": config.to_dict()})
    atomic_write(directory / GENERATOR_FILE, to_bytes(params))
    write_json(directory / PROVENANCE_FILE, provenance)


def load_config(directory) -> SGANConfig:
    path = Path(directory) / CONFIG_FILE
    if not Path(directory).is_dir():
        raise CheckpointError(f"{directory}: no such checkpoint directory")
    content = read_json(path)
    if content.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {content.get('format')!r}, expected {FORMAT!r}")
    try:
        return SGANConfig.from_dict(content["model"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: incompatible model config ({error})") from None


def load_checkpoint(directory) -> Checkpoint:
    """Load ``(config, generator params, provenance)`` from a checkpoint directory (a
    Social-GAN PyTorch file: :func:`crowdjax.predict.sgan.predictor.load_model`)."""
    directory = Path(directory)
    if directory.is_file():
        raise CheckpointError(f"{directory} is a file, not a crowdjax checkpoint folder")
    config = load_config(directory)
    template = jax.eval_shape(lambda: init_generator(jax.random.PRNGKey(0), config))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    path = directory / GENERATOR_FILE
    params = restore_like(template, read_msgpack(path), path)
    params = jax.tree_util.tree_map(jax.numpy.asarray, params)
    provenance = read_json(directory / PROVENANCE_FILE)
    return Checkpoint(config, params, provenance)
