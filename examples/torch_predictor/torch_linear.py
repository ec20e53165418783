"""A crowdjax plugin: a linear PyTorch predictor over the observed displacements, registered as
the host predictor ``torch-linear``.

``crowdjax run --plugin PLUGIN --predictors torch-linear,cv,sgan-20``, with ``PLUGIN`` this
file (``examples/torch_predictor/torch_linear.py``), imports it before the arguments are checked
(or ``--plugin examples.torch_predictor.torch_linear`` with the repository root on
``PYTHONPATH``); from Python, import it and call ``crowdjax.predict.get_predictor("torch-linear")``.

Model (metres per 0.4 s step; ``k = 4`` displacements, oldest first)::

    Δx̂[t+1] = W [Δx[t-k+1], ..., Δx[t]] + b         one nn.Linear(2 k, 2), shared by agents
    x̂[t+s]  = x[t] + Δx̂[t+1] + ... + Δx̂[t+s]       rolled out on its own predictions

An agent's displacements before its observed run (:func:`crowdjax.predict.sgan.model.
observed_suffix`) are zero, so an agent seen at one position stands still. With ``num_samples
> 1`` each sample adds Gaussian noise of the fit's residual standard deviation to every predicted
displacement, drawn from one ``torch.Generator`` per trial seeded from the trial's key
(:func:`crowdjax.predict.host.torch_generators`): the same seed gives the same samples.

``W, b`` are a least-squares fit on the ETH/UCY training windows, committed in
``linear_weights.json`` with their provenance (``python examples/torch_predictor/torch_linear.py
--data DIR`` fits them again).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import subprocess
from pathlib import Path

import numpy as np
import torch
from torch import nn

from crowdjax.predict import Predictor, register
from crowdjax.predict.host import host_predictor, torch_generators

WEIGHTS = Path(__file__).with_name("linear_weights.json")
HISTORY = 4  # displacements the model reads


class LinearDisplacement(nn.Module):
    """``Δx̂[t+1] = W [Δx[t-k+1..t]] + b``: ``(..., k, 2) -> (..., 2)``."""

    def __init__(self, history: int = HISTORY):
        super().__init__()
        self.history = history
        self.linear = nn.Linear(2 * history, 2)

    def forward(self, displacements: torch.Tensor) -> torch.Tensor:
        return self.linear(displacements.flatten(-2))


def load_model(path: Path = WEIGHTS) -> tuple[LinearDisplacement, float]:
    """The fitted model (eval mode) and its residual standard deviation (metres per step)."""
    fitted = json.loads(Path(path).read_text())
    model = LinearDisplacement(fitted["history"])
    with torch.no_grad():
        model.linear.weight.copy_(torch.tensor(fitted["weight"], dtype=torch.float32))
        model.linear.bias.copy_(torch.tensor(fitted["bias"], dtype=torch.float32))
    return model.eval(), float(fitted["residual_std"])


def observed_displacements(history: np.ndarray, observed: np.ndarray, k: int) -> np.ndarray:
    """The last ``k`` displacements ``(B, N, k, 2)`` of each agent's observed run ending now;
    zero where a step or the one before it is not in the run."""
    run = np.flip(np.cumprod(np.flip(observed, 1), axis=1), 1).astype(bool)  # (B, T, N)
    both = run[:, 1:] & run[:, :-1]
    steps = np.where(both[..., None], np.diff(history, axis=1), 0.0)[:, -k:]  # (B, k', N, 2)
    if steps.shape[1] < k:  # a history shorter than k + 1 positions
        pad = np.zeros((steps.shape[0], k - steps.shape[1], *steps.shape[2:]), steps.dtype)
        steps = np.concatenate([pad, steps], axis=1)
    return np.ascontiguousarray(steps.transpose(0, 2, 1, 3), np.float32)


def host_function(model: LinearDisplacement, residual_std: float, num_samples: int, pred_len: int):
    """``function(history, observed, key_data) -> (B, num_samples, pred_len, N, 2)``."""

    @torch.no_grad()
    def predict(history, observed, key_data):
        window = torch.from_numpy(observed_displacements(history, observed, model.history))
        batch, agents = window.shape[:2]
        if num_samples > 1:
            noise = (
                torch.stack(
                    [
                        torch.randn((num_samples, pred_len, agents, 2), generator=g)
                        for g in torch_generators(key_data)
                    ]
                )
                * residual_std
            )  # (B, S, P, N, 2), trial b's from its own generator
        else:
            noise = torch.zeros((batch, 1, pred_len, agents, 2))
        window = window[:, None].expand(-1, num_samples, -1, -1, -1)  # (B, S, N, k, 2)
        steps = []
        for step in range(pred_len):
            displacement = model(window) + noise[:, :, step]
            steps.append(displacement)
            window = torch.cat([window[..., 1:, :], displacement[..., None, :]], dim=-2)
        predicted = torch.stack(steps, dim=2)  # (B, S, P, N, 2)
        return history[:, -1][:, None, None] + np.cumsum(predicted.numpy(), axis=2)

    return predict


NAME = "torch-linear"


@register(NAME)
@functools.lru_cache(maxsize=None)  # one Predictor per options: its compiled programs are shared
def torch_linear(pred_len: int = 12, num_samples: int = 1) -> Predictor:
    """The fitted linear model as a host predictor (``num_samples > 1``: with residual noise)."""
    model, residual_std = load_model(WEIGHTS)
    function = host_function(model, residual_std, num_samples, pred_len)
    return host_predictor(NAME, function, num_samples, pred_len)


def fit(data_dir: str, scene: str = "eth", history: int = HISTORY) -> dict:
    """Least squares of the next displacement on the last ``history`` ones, over every agent
    and step of the ``scene`` leave-one-out training windows (8 + 12 frames, 0.4 s apart)."""
    from crowdjax.data import load_split

    windows = load_split(data_dir, scene, "train").windows
    inputs, targets = [], []
    for window in windows:
        steps = np.diff(window, axis=0)  # (19, N, 2)
        for t in range(history, len(steps)):
            inputs.append(steps[t - history : t].transpose(1, 0, 2).reshape(-1, 2 * history))
            targets.append(steps[t])
    x, y = np.concatenate(inputs), np.concatenate(targets)
    design = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    solution, *_ = np.linalg.lstsq(design, y, rcond=None)  # (2 k + 1, 2)
    residual = y - design @ solution
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {
        "history": history,
        "weight": solution[:-1].T.tolist(),  # (2, 2 k): nn.Linear's (out, in)
        "bias": solution[-1].tolist(),
        "residual_std": float(residual.std()),
        "provenance": {
            "data": f"ETH/UCY {scene} leave-one-out train split, {len(windows)} windows",
            "samples": int(len(x)),
            "fitted_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "crowdjax_commit": commit,
        },
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="the ETH/UCY folder")
    parser.add_argument("--scene", default="eth")
    parser.add_argument("--out", default=str(WEIGHTS))
    options = parser.parse_args()
    fitted = fit(options.data, options.scene)
    temporary = Path(options.out + ".tmp")
    temporary.write_text(json.dumps(fitted, indent=1) + "\n")
    temporary.replace(options.out)
    print(f"wrote {options.out}: residual std {fitted['residual_std']:.4f} m per step")
