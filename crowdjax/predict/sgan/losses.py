"""Social-GAN losses for a padded batch of windows.

Notation: ``B`` windows, ``K`` samples (best_k), ``P`` predicted steps, ``N`` padded agents,
``m[b, i]`` the valid mask, ``n_b = Σ_i m[b, i]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def bce_with_logits(logits: jax.Array, target: jax.Array | float, valid: jax.Array) -> jax.Array:
    """Mean over valid agents of ``max(s, 0) - s y + log(1 + exp(-|s|))`` (the numerically
    stable binary cross-entropy of ``sigmoid(s)`` against target ``y``). ``(B, N) -> ()``."""
    per_agent = jnp.maximum(logits, 0.0) - logits * target + jnp.log1p(jnp.exp(-jnp.abs(logits)))
    return jnp.sum(per_agent * valid) / jnp.maximum(jnp.sum(valid), 1)


def discriminator_loss(
    real_logits: jax.Array, fake_logits: jax.Array, valid: jax.Array, real_target: jax.Array
) -> jax.Array:
    """``BCE(D(real), y_real) + BCE(D(fake), 0)``, ``y_real ~ U(0.7, 1.2)`` one scalar per step
    (label smoothing as in the original; its fake target ``0 * U(0, 0.3)`` is 0)."""
    return bce_with_logits(real_logits, real_target, valid) + bce_with_logits(
        fake_logits, 0.0, valid
    )


def generator_adversarial_loss(
    fake_logits: jax.Array, valid: jax.Array, target: jax.Array
) -> jax.Array:
    """``BCE(D(fake), y)``, ``y ~ U(0.7, 1.2)`` one scalar per step (as the original)."""
    return bce_with_logits(fake_logits, target, valid)


def variety_loss(predicted: jax.Array, truth: jax.Array, valid: jax.Array) -> jax.Array:
    """Best-of-K L2 loss of Social GAN, summed over windows::

        L = Σ_b  min_k  [ Σ_i m[b,i] Σ_t ||Δx̂[b,k,t,i] - Δx[b,t,i]||² ]  /  (n_b P)

    on relative displacements (metres per step). Filler windows (``n_b = 0``) add 0.
    ``predicted (B, K, P, N, 2)``, ``truth (B, P, N, 2)``, ``valid (B, N)`` -> ``()``.
    """
    squared = jnp.sum((predicted - truth[:, None]) ** 2, axis=(2, 4))  # (B, K, N)
    per_sample = jnp.sum(squared * valid[:, None, :], axis=-1)  # (B, K)
    steps = predicted.shape[2]
    count = jnp.maximum(jnp.sum(valid, axis=-1), 1) * steps  # (B,)
    return jnp.sum(jnp.min(per_sample, axis=1) / count)


def displacement_errors(futures: jax.Array, truth: jax.Array, valid: jax.Array):
    """Best-of-K ADE/FDE sums of a batch, both protocols.

    ``futures (B, K, P, N, 2)``, ``truth (B, P, N, 2)`` absolute metres, ``valid (B, N)``.
    ``joint``: per window the sample with the smallest sum over its agents (separately for ADE
    and FDE); ``agent``: min over samples per agent. Returns sums over agents (divide by the
    number of agent-trajectories): ``(ade_joint, fde_joint, ade_agent, fde_agent, count)``.
    """
    distance = jnp.linalg.norm(futures - truth[:, None], axis=-1)  # (B, K, P, N)
    ade = jnp.mean(distance, axis=2) * valid[:, None]  # (B, K, N)
    fde = distance[:, :, -1] * valid[:, None]
    ade_joint = jnp.sum(jnp.min(jnp.sum(ade, axis=-1), axis=1))
    fde_joint = jnp.sum(jnp.min(jnp.sum(fde, axis=-1), axis=1))
    ade_agent = jnp.sum(jnp.min(ade, axis=1))
    fde_agent = jnp.sum(jnp.min(fde, axis=1))
    return ade_joint, fde_joint, ade_agent, fde_agent, jnp.sum(valid)
