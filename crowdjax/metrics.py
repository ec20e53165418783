"""Metrics: displacement errors of sampled predictions (offline and online).

Notation: ``x̂[k, t, i]`` is sample ``k``'s predicted position of pedestrian ``i`` at future step
``t`` (``t = 1..T``), ``x[t, i]`` the truth, ``e[k, t, i] = ||x̂[k, t, i] - x[t, i]||`` metres.

* ADE of sample k for pedestrian i: ``(1/T) Σ_t e[k, t, i]``; FDE: ``e[k, T, i]``.
* ``per-agent`` best-of-k (CVM paper): ``min_k ADE[k, i]`` and, separately, ``min_k FDE[k, i]``.
* ``joint`` best-of-k (Social-GAN): per window, ``k* = argmin_k Σ_i ADE[k, i]`` over the window's
  real pedestrians and the pedestrians' errors of sample ``k*`` (separately for FDE).
* multistep error: ``min_k e[k, t, i]`` per step (the paper's Fig. 2 line) and the mean over
  samples ``mean_k e[k, t, i]``.

Scene figures are means over pedestrian-trajectories; this module returns per-pedestrian values
and masks, and the tables take the means.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.geometry import safe_norm


class DisplacementErrors(NamedTuple):
    """Per-pedestrian errors of one window, metres. Every field ``(N,)`` except ``steps_min``
    and ``steps_mean``: ``(T, N)``. Padded pedestrians hold zeros; use ``valid``."""

    ade_joint: jax.Array
    fde_joint: jax.Array
    ade_per_agent: jax.Array
    fde_per_agent: jax.Array
    ade_mean: jax.Array
    fde_mean: jax.Array
    steps_min: jax.Array
    steps_mean: jax.Array
    valid: jax.Array


def displacement_errors(
    samples: jax.Array, truth: jax.Array, valid: jax.Array
) -> DisplacementErrors:
    """All best-of-k protocols for one window.

    Args:
      samples: ``(K, T, N, 2)`` predicted positions, metres.
      truth: ``(T, N, 2)`` true positions, metres.
      valid: ``(N,)`` bool, real pedestrians.
    """
    errors = safe_norm(samples - truth[None])  # (K, T, N)
    errors = jnp.where(valid[None, None, :], errors, 0.0)
    ade = errors.mean(axis=1)  # (K, N)
    fde = errors[:, -1]  # (K, N)
    best_ade_sample = jnp.argmin(ade.sum(axis=1))
    best_fde_sample = jnp.argmin(fde.sum(axis=1))
    return DisplacementErrors(
        ade_joint=ade[best_ade_sample],
        fde_joint=fde[best_fde_sample],
        ade_per_agent=ade.min(axis=0),
        fde_per_agent=fde.min(axis=0),
        ade_mean=ade.mean(axis=0),
        fde_mean=fde.mean(axis=0),
        steps_min=errors.min(axis=0),
        steps_mean=errors.mean(axis=0),
        valid=valid,
    )
