"""Training curves of an S-GAN run (losses and validation ADE/FDE) from its ``log.jsonl``.

Kept apart from the JAX modules so they never import matplotlib (move into ``crowdjax.plots``
once that module exists).
"""

from __future__ import annotations

import json
from pathlib import Path


def read_log(path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def plot_curves(log_path, out_path, title: str = "S-GAN") -> None:
    """Two panels: training losses and validation ADE/FDE (both protocols) by iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_log(log_path)
    train = [r for r in records if r["kind"] == "train"]
    val = [r for r in records if r["kind"] == "val"]
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name in ("d_loss", "g_adv", "g_l2"):
        left.plot([r["iteration"] for r in train], [r.get(name) for r in train], label=name)
    left.set_xlabel("iteration")
    left.set_ylabel("loss")
    left.set_yscale("log")
    left.legend()
    for name, style in (
        ("val_ade", "-"),
        ("val_fde", "-"),
        ("val_ade_agent", "--"),
        ("val_fde_agent", "--"),
    ):
        right.plot(
            [r["iteration"] for r in val],
            [r[name] for r in val],
            style,
            marker=".",
            label=name.replace("val_", "").replace("_agent", " per-agent")
            + ("" if "agent" in name else " joint"),
        )
    right.set_xlabel("iteration")
    right.set_ylabel("validation best-of-20 (m)")
    right.legend()
    figure.suptitle(title)
    figure.tight_layout()
    out_path = Path(out_path)
    temporary = out_path.with_name(f".{out_path.stem}.tmp.png")
    figure.savefig(temporary, dpi=90)
    plt.close(figure)
    temporary.replace(out_path)
