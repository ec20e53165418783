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


# --- closed-loop trials (SPEC section 6) ----------------------------------------------------------


class TrialMetrics(NamedTuple):
    """Metrics of one closed-loop trial (scalars unless noted; NaN where undefined).

    Navigation: ``safety`` = min over the trial's steps of (robot-human distance - r_robot -
    r_human), metres, every trial; ``time_to_goal`` seconds (NaN unless success); ``path_length``
    metres; ``mean_speed`` m/s, ``mean_acceleration`` m/s², ``mean_jerk`` m/s³ (means of the
    norms of the finite differences of the commanded velocity over the active steps).

    Online prediction error, against what each human did next in the same trial: at tick ``τ``
    the predictor's samples ``x̂[k, j, i]`` for ``j = 1..12`` (0.4 s grid) are compared with the
    human's position at tick ``τ + j``, counted only if that tick lies inside the trial (at or
    before its last active step). ``ade`` = mean over predictions (``τ``, ``i``) of
    ``min_k`` (mean over available ``j`` of ``e``); ``ade_mean`` the same with the mean over
    samples; ``fde``/``fde_mean`` over predictions whose whole 12-step future is available, at
    ``j = 12``. ``steps_min``/``steps_mean`` ``(12,)``: per-step error summed over predictions,
    with ``steps_count (12,)`` so trials pool exactly. ``ego_*``: the same for the robot's own
    predicted future. ``distance (ticks, N)``, ``prediction_ade (ticks, N)`` and
    ``prediction_valid (ticks, N)``: per prediction, the robot-human distance at prediction
    time and its min-over-samples ADE (the paper's Fig. 4).
    """

    success: jax.Array
    collision: jax.Array
    timeout: jax.Array
    safety: jax.Array
    time_to_goal: jax.Array
    path_length: jax.Array
    mean_speed: jax.Array
    mean_acceleration: jax.Array
    mean_jerk: jax.Array
    ade: jax.Array
    fde: jax.Array
    ade_mean: jax.Array
    fde_mean: jax.Array
    ego_ade: jax.Array
    ego_fde: jax.Array
    steps_min: jax.Array
    steps_mean: jax.Array
    steps_count: jax.Array
    ego_steps_min: jax.Array
    ego_steps_count: jax.Array
    distance: jax.Array
    prediction_ade: jax.Array
    prediction_valid: jax.Array
    finite: jax.Array


def _safe_divide(total, count):
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


def online_prediction_errors(tick_positions, samples, tick_steps, end_step, agent_valid):
    """Errors of every prediction of a trial against the trial's own future.

    Args:
      tick_positions: ``(S, A, 2)`` positions of every agent at each tick.
      samples: ``(S, K, J, A, 2)`` predicted positions on the tick grid.
      tick_steps: ``(S,)`` control step of each tick.
      end_step: number of active control steps of the trial.
      agent_valid: ``(A,)`` agents to score.

    Returns ``errors (S, K, J, A)`` and ``available (S, J, A)``.
    """
    num_ticks, _, horizon = samples.shape[:3]
    target = jnp.arange(num_ticks)[:, None] + jnp.arange(1, horizon + 1)[None, :]  # (S, J)
    inside = target < num_ticks
    truth = tick_positions[jnp.minimum(target, num_ticks - 1)]  # (S, J, A, 2)
    target_step = jnp.where(inside, tick_steps[jnp.minimum(target, num_ticks - 1)], 10**9)
    available = inside & (target_step <= end_step) & (tick_steps[:, None] < end_step)
    available = available[:, :, None] & agent_valid[None, None, :]
    errors = safe_norm(samples - truth[:, None])
    return jnp.where(available[:, None], errors, 0.0), available


def _error_summary(errors, available):
    """ADE/FDE (min and mean over samples) and per-step sums of ``errors (S, K, J, A)``."""
    count = available.sum(axis=1)  # (S, A) available steps per prediction
    per_sample_ade = errors.sum(axis=2) / jnp.maximum(count, 1)[:, None]  # (S, K, A)
    scored = count > 0
    full = available[:, -1]  # (S, A) whole horizon available
    ade_min = per_sample_ade.min(axis=1)
    fde_min = errors[:, :, -1].min(axis=1)
    steps_min = errors.min(axis=1)  # (S, J, A)
    return dict(
        ade=_safe_divide(jnp.sum(jnp.where(scored, ade_min, 0.0)), scored.sum()),
        ade_mean=_safe_divide(
            jnp.sum(jnp.where(scored, per_sample_ade.mean(1), 0.0)), scored.sum()
        ),
        fde=_safe_divide(jnp.sum(jnp.where(full, fde_min, 0.0)), full.sum()),
        fde_mean=_safe_divide(jnp.sum(jnp.where(full, errors[:, :, -1].mean(1), 0.0)), full.sum()),
        steps_min=jnp.sum(jnp.where(available, steps_min, 0.0), axis=(0, 2)),
        steps_mean=jnp.sum(jnp.where(available, errors.mean(axis=1), 0.0), axis=(0, 2)),
        steps_count=available.sum(axis=(0, 2)),
        prediction_ade=jnp.where(scored, ade_min, jnp.nan),
        prediction_valid=scored,
    )


def trial_metrics(record, scene, robot_radius: float, human_radius: float, dt: float):
    """:class:`TrialMetrics` of one :class:`crowdjax.rollout.TrialRecord` and its scene."""
    world = record.control.world
    active = world.active  # (T,)
    end_step = active.sum()
    safety = jnp.min(jnp.where(active, world.min_distance, jnp.inf)) - robot_radius - human_radius
    positions = jnp.concatenate([scene.robot_position[None], world.robot_position])
    step_length = safe_norm(jnp.diff(positions, axis=0))
    velocity = jnp.concatenate([jnp.zeros((1, 2)), record.control.velocity])  # starts at rest
    acceleration = jnp.diff(velocity, axis=0) / dt  # (T, 2)
    jerk = jnp.diff(acceleration, axis=0) / dt  # (T - 1, 2)
    speed = safe_norm(record.control.velocity)

    humans = jnp.concatenate([jnp.zeros((1,), bool), scene.human_valid])
    ego = jnp.zeros_like(humans).at[0].set(True)
    ticks = record.ticks
    errors, available = online_prediction_errors(
        ticks.positions, ticks.samples, ticks.step, end_step, humans | ego
    )
    human_summary = _error_summary(errors, available & humans)
    ego_summary = _error_summary(errors, available & ego)
    distance = safe_norm(ticks.positions[:, 1:] - ticks.positions[:, :1])  # (S, N)
    return TrialMetrics(
        success=record.success,
        collision=record.collided,
        timeout=record.timeout,
        safety=safety,
        time_to_goal=jnp.where(record.success, end_step * dt, jnp.nan),
        path_length=jnp.sum(jnp.where(active, step_length, 0.0)),
        mean_speed=_safe_divide(jnp.sum(jnp.where(active, speed, 0.0)), end_step),
        mean_acceleration=_safe_divide(
            jnp.sum(jnp.where(active, safe_norm(acceleration), 0.0)), end_step
        ),
        mean_jerk=_safe_divide(jnp.sum(jnp.where(active[1:], safe_norm(jerk), 0.0)), end_step - 1),
        ade=human_summary["ade"],
        fde=human_summary["fde"],
        ade_mean=human_summary["ade_mean"],
        fde_mean=human_summary["fde_mean"],
        ego_ade=ego_summary["ade"],
        ego_fde=ego_summary["fde"],
        steps_min=human_summary["steps_min"],
        steps_mean=human_summary["steps_mean"],
        steps_count=human_summary["steps_count"],
        ego_steps_min=ego_summary["steps_min"],
        ego_steps_count=ego_summary["steps_count"],
        distance=distance,
        prediction_ade=human_summary["prediction_ade"][:, 1:],
        prediction_valid=human_summary["prediction_valid"][:, 1:],
        finite=jnp.all(world.finite),
    )
