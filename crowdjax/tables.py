"""Tables: the only place device arrays become pandas frames (one ``jax.device_get`` each)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import jax
import numpy as np
import pandas as pd

from crowdjax.stats import mean_confidence_interval

OFFLINE_COLUMNS = ["scene", "predictor", "protocol", "ade", "fde", "n_trajectories"]


def offline_table(results: Sequence) -> pd.DataFrame:
    """ADE/FDE per scene, predictor and protocol, plus ``scene=avg`` rows (mean of scenes).

    Single-sample predictors get one ``deterministic`` row; sampling predictors get ``joint``
    and ``per-agent`` rows (see :mod:`crowdjax.metrics`).
    """
    rows = []
    for result in results:
        errors = jax.device_get(result.errors)
        protocols = (
            [("deterministic", "joint")]
            if result.num_samples == 1
            else [("joint", "joint"), ("per-agent", "per_agent")]
        )
        for label, field in protocols:
            rows.append(
                dict(
                    scene=result.scene,
                    predictor=result.predictor,
                    protocol=label,
                    ade=float(np.mean(getattr(errors, f"ade_{field}"))),
                    fde=float(np.mean(getattr(errors, f"fde_{field}"))),
                    n_trajectories=int(errors.valid.shape[0]),
                )
            )
    table = pd.DataFrame(rows, columns=OFFLINE_COLUMNS)
    averages = (
        table.groupby(["predictor", "protocol"], sort=False)
        .agg(ade=("ade", "mean"), fde=("fde", "mean"), n_trajectories=("n_trajectories", "sum"))
        .reset_index()
    )
    averages.insert(0, "scene", "avg")
    return pd.concat([table, averages[OFFLINE_COLUMNS]], ignore_index=True)


def offline_multistep_table(results: Sequence, confidence: float = 0.95) -> pd.DataFrame:
    """Per future step: mean over trajectories of the min-over-samples error, with its CI."""
    rows = []
    for result in results:
        steps = np.asarray(jax.device_get(result.errors.steps_min))  # (n, T)
        mean, low, high = mean_confidence_interval(steps, confidence, axis=0)
        for step in range(steps.shape[1]):
            rows.append(dict(scene=result.scene, predictor=result.predictor, step=step + 1,
                             mean=mean[step], low=low[step], high=high[step]))
    return pd.DataFrame(rows)


def to_markdown(frame: pd.DataFrame, float_format: str = "{:.3f}") -> str:
    """A GitHub Markdown table (no extra dependency)."""
    def cell(value):
        if isinstance(value, (float, np.floating)):
            return float_format.format(value)
        return str(value)

    header = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *body]) + "\n"


def offline_wide(table: pd.DataFrame) -> pd.DataFrame:
    """The offline table as scene rows x (predictor, protocol) columns of ``ADE/FDE``."""
    table = table.assign(
        value=[f"{a:.2f}/{f:.2f}" for a, f in zip(table["ade"], table["fde"])],
        column=[f"{p} ({q})" for p, q in zip(table["predictor"], table["protocol"])],
    )
    wide = table.pivot(index="scene", columns="column", values="value")
    wide = wide.reindex(index=list(dict.fromkeys(table["scene"])),
                        columns=list(dict.fromkeys(table["column"])))
    return wide.reset_index()


def write_csv_and_markdown(frame: pd.DataFrame, path_without_suffix: Path, title: str,
                           markdown_frame: pd.DataFrame | None = None) -> None:
    """``path.csv`` (full precision) and ``path.md`` (readable)."""
    path_without_suffix = Path(path_without_suffix)
    frame.to_csv(path_without_suffix.with_suffix(".csv"), index=False)
    shown = frame if markdown_frame is None else markdown_frame
    path_without_suffix.with_suffix(".md").write_text(f"# {title}\n\n{to_markdown(shown)}")
