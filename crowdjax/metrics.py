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

from typing import Any, NamedTuple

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


# --- closed-loop trials ---------------------------------------------------------------------------


class TrialMetrics(NamedTuple):
    """Metrics of one closed-loop trial (scalars unless noted; NaN where undefined).

    Navigation: ``safety`` = min over the trial's steps of (robot-human distance - r_robot -
    r_human), metres, every trial; ``time_to_goal`` seconds (NaN unless success); ``path_length``
    metres; ``mean_speed`` m/s, ``mean_acceleration`` m/s², ``mean_jerk`` m/s³ (means of the
    norms of the finite differences of the commanded velocity over the active steps).

    Online prediction error, against what each human did next in the same trial. A prediction
    made at control step ``s`` gives samples ``x̂[k, j, i]`` on the history grid (``j = 1..J``,
    ``stride`` control steps apart); its truth at step ``j`` is the human's position at control
    step ``s + j · stride``, available when that step is inside the trial. A prediction counts
    only if its history held at least two observed positions (no invented history, a velocity
    to go on). Scored at two horizons over the same predictions for ADE and FDE:

    * the predictor's full horizon ``J``: ``ade``/``fde`` (min over samples), ``ade_mean``/
      ``fde_mean`` (mean over samples);
    * the MPC's horizon ``J_mpc = ceil(longest rollout time / grid)``: ``ade_mpc``/``fde_mpc``;
    * the full horizon over the predictions of humans observed for the whole history
      (``history_length`` positions, the offline protocol's 8 observed steps): ``ade_full``/
      ``fde_full`` (min over samples; NaN without ``history_length``). People who have just
      appeared (replayed pedestrians entering the scene) are in ``ade`` but not here.

    Per-trial values average the predictions made at times ``t`` with ``t + horizon <=
    score_window`` (``TrialConfig.score_window``, no later than the fastest possible trial ends),
    so they average the same prediction times in every trial that lasts that long, whatever its
    length; a trial that ended before ``score_window`` (a collision that ends it) has them NaN.
    ``steps_min``/``steps_mean`` ``(J,)``: per-step error summed over every available
    prediction of the trial (window or not), with ``steps_count (J,)`` so trials pool exactly.
    ``ego_*``: the same for the robot's own predicted future. ``distance (P, N)``,
    ``prediction_ade (P, N)`` and ``prediction_valid (P, N)``: per recorded prediction, the
    robot-human distance at prediction time and its min-over-samples ADE at the MPC horizon (the
    paper's Fig. 4), every available prediction.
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
    ade_mpc: jax.Array
    fde_mpc: jax.Array
    ade_full: jax.Array
    fde_full: jax.Array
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
    snapshot: Any = None  # a :class:`Snapshot` (set by the batch, for the scene figure)


class Snapshot(NamedTuple):
    """One recorded prediction of a trial, for the paper's Fig. 6 (agent 0 the robot)."""

    history: jax.Array  # (L, 1 + N, 2) metres: recorded positions up to the prediction
    history_valid: jax.Array  # (L,) bool: entries that exist (the history grows from t = 0)
    samples: jax.Array  # (K, J, 1 + N, 2) metres: the predictor's samples
    rollouts: jax.Array  # (C, H, 2) metres: the controller's candidates at that step
    choice: jax.Array  # () int32: the chosen candidate
    step: jax.Array  # () int32: control step of the prediction
    agent_valid: jax.Array  # (1 + N,) bool: the robot and the humans in the scene then


def snapshot(record, scene, rollouts: jax.Array, index: int, length: int) -> Snapshot:
    """The :class:`Snapshot` of recorded prediction ``index`` with ``length`` history entries."""
    ticks = record.ticks
    begin = index - length + 1
    entries = jnp.arange(begin, index + 1)
    step = ticks.step[index]
    return Snapshot(
        history=ticks.positions[jnp.maximum(entries, 0)],
        history_valid=entries >= 0,
        samples=ticks.samples[index],
        rollouts=rollouts,
        choice=record.control.choice[step],
        step=step,
        agent_valid=(ticks.observed[index] > 0).at[0].set(True),
    )


def _safe_divide(total, count):
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


MIN_OBSERVED = 2  # observed history positions a scored prediction needs (one displacement)


def online_prediction_errors(
    truth_positions, truth_present, ticks, stride: int, end_step, agent_valid
):
    """Errors of every recorded prediction of a trial against the trial's own future.

    Args:
      truth_positions: ``(T + 1, A, 2)`` positions of every agent after ``0..T`` control steps.
      truth_present: ``(T + 1, A)`` bool, the agent is in the scene then.
      ticks: the :class:`~crowdjax.rollout.TickRecord` (``P`` recorded predictions).
      stride: control steps per step of the prediction grid.
      end_step: number of active control steps of the trial.
      agent_valid: ``(A,)`` agents to score.

    A prediction of agent ``a`` counts if its history held at least ``MIN_OBSERVED`` observed
    positions ending at the prediction; its step ``j`` is available if that step is inside the
    trial and the agent was present at every grid step from the prediction to it (a replayed
    person who left, or whose slot another person took, is not scored after leaving).

    Returns ``errors (P, K, J, A)`` and ``available (P, J, A)``.
    """
    horizon = ticks.samples.shape[2]
    last = truth_positions.shape[0] - 1
    grid = ticks.step[:, None] + stride * jnp.arange(horizon + 1)[None, :]  # (P, J + 1)
    target = grid[:, 1:]
    truth = truth_positions[jnp.minimum(target, last)]  # (P, J, A, 2)
    stayed = jnp.cumprod(truth_present[jnp.minimum(grid, last)].astype(jnp.int32), axis=1)
    made = (ticks.step < end_step)[:, None] & (ticks.observed >= MIN_OBSERVED)  # (P, A)
    available = (target <= end_step)[:, :, None] & made[:, None, :] & (stayed[:, 1:] > 0)
    available = available & agent_valid[None, None, :]
    errors = safe_norm(ticks.samples - truth[:, None])
    return jnp.where(available[:, None], errors, 0.0), available


def _horizon_errors(errors, available, horizon: int, in_window):
    """Per-prediction ADE/FDE over the first ``horizon`` steps, where all of them exist.

    Returns ``(scored (P, A), ade (P, K, A), fde (P, K, A))``; ``in_window (P,)`` restricts
    ``scored``."""
    scored = available[:, horizon - 1] & in_window[:, None]
    ade = errors[:, :, :horizon].mean(axis=2)
    fde = errors[:, :, horizon - 1]
    return scored, ade, fde


def _mean_over(values, mask):
    return _safe_divide(jnp.sum(jnp.where(mask, values, 0.0)), mask.sum())


def _error_summary(errors, available, steps, grid_steps: int, mpc_horizon: int, window_steps):
    """Per-trial errors (module docstring of :class:`TrialMetrics`) of ``errors (P, K, J, A)``."""
    horizon = errors.shape[2]
    full_window = steps + grid_steps * horizon <= window_steps
    mpc_window = steps + grid_steps * mpc_horizon <= window_steps
    scored, ade, fde = _horizon_errors(errors, available, horizon, full_window)
    scored_mpc, ade_mpc, fde_mpc = _horizon_errors(errors, available, mpc_horizon, mpc_window)
    all_mpc, ade_all_mpc, _ = _horizon_errors(errors, available, mpc_horizon, steps >= 0)
    steps_min = errors.min(axis=1)  # (P, J, A)
    return dict(
        ade=_mean_over(ade.min(axis=1), scored),
        fde=_mean_over(fde.min(axis=1), scored),
        ade_mean=_mean_over(ade.mean(axis=1), scored),
        fde_mean=_mean_over(fde.mean(axis=1), scored),
        ade_mpc=_mean_over(ade_mpc.min(axis=1), scored_mpc),
        fde_mpc=_mean_over(fde_mpc.min(axis=1), scored_mpc),
        steps_min=jnp.sum(jnp.where(available, steps_min, 0.0), axis=(0, 2)),
        steps_mean=jnp.sum(jnp.where(available, errors.mean(axis=1), 0.0), axis=(0, 2)),
        steps_count=available.sum(axis=(0, 2)),
        prediction_ade=jnp.where(all_mpc, ade_all_mpc.min(axis=1), jnp.nan),
        prediction_valid=all_mpc,
    )


def trial_metrics(
    record,
    scene,
    robot_radius,
    human_radius,
    dt: float,
    stride: int,
    mpc_horizon: int,
    score_window: float,
    history_length: int | None = None,
):
    """:class:`TrialMetrics` of one :class:`crowdjax.rollout.TrialRecord` and its scene.

    ``stride`` control steps per prediction-grid step; ``mpc_horizon`` grid steps of the MPC's
    horizon; ``score_window`` seconds; ``history_length`` positions of a full history (see
    :class:`TrialMetrics`)."""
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
    truth = jnp.concatenate(
        [
            jnp.concatenate([scene.robot_position[None], scene.human_position])[None],
            jnp.concatenate([world.robot_position[:, None], world.human_positions], axis=1),
        ]
    )
    present = jnp.concatenate([ticks.observed[:1, 1:] > 0, world.human_present])  # (T + 1, N)
    present = jnp.concatenate([jnp.ones((present.shape[0], 1), bool), present], axis=1)
    errors, available = online_prediction_errors(
        truth, present, ticks, stride, end_step, humans | ego
    )
    window_steps = round(score_window / dt)
    summary = dict(
        steps=ticks.step, grid_steps=stride, mpc_horizon=mpc_horizon, window_steps=window_steps
    )
    human_summary = _error_summary(errors, available & humans, **summary)
    ego_summary = _error_summary(errors, available & ego, **summary)
    if history_length is None:
        full_summary = dict(ade=jnp.asarray(jnp.nan), fde=jnp.asarray(jnp.nan))
    else:
        full = (ticks.observed >= history_length)[:, None, :]  # (P, 1, A)
        full_summary = _error_summary(errors, available & humans & full, **summary)
    # A trial that ended inside the scoring window (a collision that ends it) has an incomplete
    # set of predictions: its per-trial errors are undefined rather than biased.
    complete = end_step >= window_steps
    for name in ("ade", "fde", "ade_mean", "fde_mean", "ade_mpc", "fde_mpc"):
        for part in (human_summary, ego_summary):
            part[name] = jnp.where(complete, part[name], jnp.nan)
    for name in ("ade", "fde"):
        full_summary[name] = jnp.where(complete, full_summary[name], jnp.nan)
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
        ade_mpc=human_summary["ade_mpc"],
        fde_mpc=human_summary["fde_mpc"],
        ade_full=full_summary["ade"],
        fde_full=full_summary["fde"],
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
