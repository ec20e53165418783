"""Test-split ADE/FDE of the committed S-GAN checkpoints, both best-of-k protocols.

``crowdjax evaluate-sgan --checkpoints checkpoints --data DIR`` (:mod:`crowdjax.cli.evaluate_sgan`)
evaluates ``sgan-1`` and ``sgan-20`` on each scene's test split with the model that did not see
it (``checkpoints/sgan_<scene>``) and prints a Markdown table (metres; scene figure = mean over
the scene's pedestrian-trajectories, AVG = mean of the scene figures). Keys: ``fold_in(key(seed),
batch number)``. The project-wide table is ``crowdjax offline``; this is the check of the models.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from crowdjax.data import OBS_LEN, SCENES, bucketed_batches, load_split, resolve_data_dir
from crowdjax.predict.base import get_predictor, load_params
from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan.losses import displacement_errors


def evaluate_predictor(predictor, params, windows, seed: int = 0, batch_size: int = 64):
    """``{ade_joint, fde_joint, ade_agent, fde_agent, trajectories}`` over ``windows``."""

    @jax.jit
    def errors(key, positions, valid):
        keys = jax.random.split(key, positions.shape[0])
        futures = jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0))(
            params, keys, positions[:, :OBS_LEN], valid
        )
        return displacement_errors(futures, positions[:, OBS_LEN:], valid)

    totals = np.zeros(5)
    base = jax.random.PRNGKey(seed)
    for number, batch in enumerate(bucketed_batches(windows, batch_size, None, 4)):
        sums = errors(jax.random.fold_in(base, number), batch.positions, batch.valid)
        totals += np.array([float(s) for s in sums])
    count = totals[4]
    return {
        "ade_joint": totals[0] / count,
        "fde_joint": totals[1] / count,
        "ade_agent": totals[2] / count,
        "fde_agent": totals[3] / count,
        "trajectories": int(count),
    }


def evaluate_all(
    checkpoint_root: str,
    data_dir=None,
    split: str = "test",
    names=("sgan-1", "sgan-20"),
    scenes=SCENES,
    seed: int = 0,
) -> dict:
    data_dir = resolve_data_dir(data_dir)
    results: dict = {}
    for scene in scenes:
        windows = load_split(data_dir, scene, split).windows
        for name in names:
            checkpoint = f"{checkpoint_root}/sgan_{scene}"
            predictor = get_predictor(name, checkpoint=checkpoint)
            params = load_params(predictor, checkpoint, jax.random.PRNGKey(seed))
            results.setdefault(name, {})[scene] = evaluate_predictor(
                predictor, params, windows, seed
            )
    for per_scene in results.values():
        per_scene["AVG"] = {
            k: float(np.mean([per_scene[s][k] for s in scenes]))
            for k in ("ade_joint", "fde_joint", "ade_agent", "fde_agent")
        }
    return results


def markdown(results: dict) -> str:
    lines = [
        "| predictor | scene | ADE joint | FDE joint | ADE per-agent | FDE per-agent |",
        "|---|---|---|---|---|---|",
    ]
    for name, per_scene in results.items():
        for scene, m in per_scene.items():
            lines.append(
                f"| {name} | {scene} | {m['ade_joint']:.3f} | {m['fde_joint']:.3f} | "
                f"{m['ade_agent']:.3f} | {m['fde_agent']:.3f} |"
            )
    return "\n".join(lines)


def _training_row(directory: Path) -> tuple[str, str]:
    """One model's table row and validation curve; a CheckpointError names a bad file."""
    meta = ckpt.read_json(directory / ckpt.TRAIN_META_FILE)
    best = ckpt.read_json(directory / ckpt.PROVENANCE_FILE)
    log = directory / "log.jsonl"
    try:
        rows = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
        config = meta["train_config"]
        cycle = config["d_steps"] + config["g_steps"]
        epochs = meta["batches"] / (best["batches"] / best["epochs"]) if best["epochs"] else 0
        v = best["validation"]
        row = (
            f"| {directory.name} | {meta['runs']} | {meta['wall_minutes']:.1f} | "
            f"{meta['batches'] // cycle} | {epochs:.1f} | {best['iterations']} | "
            f"{v['val_ade']:.3f} | {v['val_fde']:.3f} | {v['val_ade_agent']:.3f} | "
            f"{v['val_fde_agent']:.3f} |"
        )
        points = [
            f"{r['iteration']}: {r['val_ade']:.3f}/{r['val_fde']:.3f}"
            for r in rows
            if r["kind"] == "val"
        ]
    except FileNotFoundError:
        raise ckpt.CheckpointError(f"{log}: missing training log") from None
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as error:
        raise ckpt.CheckpointError(
            f"{directory}: training files without the expected fields ({error!r})"
        ) from None
    return row, f"- {directory.name} (iteration: val ADE/FDE joint): " + ", ".join(points)


def training_summary(checkpoint_root: str, scenes=SCENES) -> str:
    """Markdown: per model, training done (from ``train_state.json``), the best validation
    metrics (``provenance.json``) and the validation curve (``log.jsonl``)."""
    lines = [
        (
            "| model | runs | wall min | iterations | epochs | best at iter | val ADE | val FDE "
            "| val ADE per-agent | val FDE per-agent |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = []
    for scene in scenes:
        directory = Path(checkpoint_root) / f"sgan_{scene}"
        if (directory / ckpt.TRAIN_META_FILE).exists():
            row, curve = _training_row(directory)
            lines.append(row)
            curves.append(curve)
    return "\n".join(lines) + "\n\n" + "\n".join(curves)
