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
from crowdjax.sim.behaviours import MODEL_WALKER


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

    Social navigation (:func:`social_metrics`, this module's last section, where each is
    defined with its formula, unit and source): ``spl``, ``path_irregularity``,
    ``intimate_space_fraction``, ``personal_space_fraction``, ``min_ttc``,
    ``freeze_fraction``, ``robot_at_fault`` and, against the robot-free counterfactual of the
    same scene, ``human_delay`` and ``human_detour``; set by the batch
    (:mod:`crowdjax.evaluate`), None where :func:`trial_metrics` is called alone.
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
    # Social navigation (:func:`social_metrics`, set by the batch; None from trial_metrics alone)
    spl: Any = None
    path_irregularity: Any = None
    intimate_space_fraction: Any = None
    personal_space_fraction: Any = None
    min_ttc: Any = None
    freeze_fraction: Any = None
    robot_at_fault: Any = None
    human_delay: Any = None
    human_detour: Any = None
    # A :class:`Trajectory` (set by the batch where ``TrialConfig.keep_trajectories``)
    trajectory: Any = None
    # With a static map (``Scene.obstacles``), else None (an open floor: no such columns):
    # ``wall_collision`` () bool, the robot came closer than its radius to a wall (its own
    # flag: ``collision`` stays the robot-human contact that Safety and the paired tests are
    # about; under ``end_on_collision`` a wall collision ends the trial too, neither success
    # nor timeout); ``wall_clearance`` () metres, ``min_t c(r(t)) - ρ_r`` over the active steps
    # with ``c`` the distance from the robot's centre to the nearest wall edge (negative: inside
    # a wall's reach; ``inf`` for a scene whose map is empty, as Safety is without humans).
    wall_collision: Any = None
    wall_clearance: Any = None


class Trajectory(NamedTuple):
    """One trial step by step (``T`` control steps, time-first; after the trial ends the
    positions stay where they were and ``active`` is false): what ``trajectories.npz`` holds."""

    robot_start: jax.Array  # (2,) metres at t = 0
    human_start: jax.Array  # (N, 2) metres at t = 0
    robot_position: jax.Array  # (T, 2) metres after each step
    human_position: jax.Array  # (T, N, 2) metres after each step
    command: jax.Array  # (T, 2) m/s the robot's velocity command applied during the step
    human_present: jax.Array  # (T, N) bool: the human is in the scene after the step
    active: jax.Array  # (T,) bool: the trial was running during the step


def trajectory(record, scene) -> Trajectory:
    """The :class:`Trajectory` of one trial's record (padded humans never present)."""
    world = record.control.world
    return Trajectory(
        robot_start=scene.robot_position,
        human_start=scene.human_position,
        robot_position=world.robot_position,
        human_position=world.human_positions,
        command=record.control.velocity,
        human_present=world.human_present & scene.human_valid[None],
        active=world.active,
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


def _navigation_metrics(record, scene, robot_radius, human_radius, dt: float) -> dict:
    """The navigation fields of :class:`TrialMetrics` (``success`` to ``mean_jerk``): outcomes,
    the closest edge-to-edge approach (m), time to goal (s), path length (m) and the means of
    speed (m/s), acceleration (m/s²) and jerk (m/s³) over the active steps; the robot starts at
    rest."""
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
    return dict(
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
    )


def _trial_truth(record, scene) -> tuple[jax.Array, jax.Array]:
    """Every agent's true positions ``(T + 1, A, 2)`` metres after ``0..T`` control steps
    (agent 0 the robot) and ``present (T + 1, A)`` bool (the robot always)."""
    world = record.control.world
    truth = jnp.concatenate(
        [
            jnp.concatenate([scene.robot_position[None], scene.human_position])[None],
            jnp.concatenate([world.robot_position[:, None], world.human_positions], axis=1),
        ]
    )
    present = jnp.concatenate([record.ticks.observed[:1, 1:] > 0, world.human_present])
    present = jnp.concatenate([jnp.ones((present.shape[0], 1), bool), present], axis=1)
    return truth, present


def _online_summaries(
    record,
    scene,
    dt: float,
    stride: int,
    mpc_horizon: int,
    score_window: float,
    history_length: int | None,
) -> tuple[dict, dict, dict]:
    """The online prediction errors of the trial (:func:`_error_summary`) of the humans, of the
    robot's ego-prediction and of the humans with a full history (``ade``, ``fde`` only; NaN
    where ``history_length`` is None), each with its displacement errors NaN where the trial
    ended inside the scoring window. Returns ``(humans, ego, full)``."""
    end_step = record.control.world.active.sum()
    humans = jnp.concatenate([jnp.zeros((1,), bool), scene.human_valid])
    ego = jnp.zeros_like(humans).at[0].set(True)
    ticks = record.ticks
    truth, present = _trial_truth(record, scene)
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
    return human_summary, ego_summary, full_summary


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
    human_summary, ego_summary, full_summary = _online_summaries(
        record, scene, dt, stride, mpc_horizon, score_window, history_length
    )
    ticks = record.ticks
    distance = safe_norm(ticks.positions[:, 1:] - ticks.positions[:, :1])  # (S, N)
    return TrialMetrics(
        **_navigation_metrics(record, scene, robot_radius, human_radius, dt),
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
        finite=jnp.all(record.control.world.finite),
        **wall_metrics(record, robot_radius),
    )


def wall_metrics(record, robot_radius) -> dict:
    """``wall_collision`` and ``wall_clearance`` of :class:`TrialMetrics` (an empty dict for a
    record without a map)."""
    world = record.control.world
    if world.wall_collided is None:
        return {}
    clearance = jnp.min(jnp.where(world.active, world.wall_clearance, jnp.inf))
    return dict(
        wall_collision=jnp.any(world.wall_collided & world.active),
        wall_clearance=clearance - robot_radius,
    )


# --- social navigation ----------------------------------------------------------------------------
#
# Notation of this section (one trial, ``T`` control steps of ``dt`` seconds, ``N`` human slots):
# ``r(t)`` the robot's position after ``t`` steps (``r(0)`` its start), ``v(t)`` its velocity
# applied during step ``t`` (``t = 0..T-1``), ``h_i(t)`` human ``i``'s position, ``u_i(t) =
# (h_i(t+1) - h_i(t)) / dt`` its velocity during step ``t``; ``ρ_r``, ``ρ_i`` body radii (m);
# the edge-to-edge distance ``d_i(t) = |h_i(t) - r(t)| - ρ_r - ρ_i``; the trial's active steps
# are its first ``E`` (``E`` = ``end_step``, to its goal, collision end or time limit).

INTIMATE_DISTANCE = 0.45  # metres, edge to edge: Hall's intimate zone (Hall 1966)
PERSONAL_DISTANCE = 1.2  # metres, edge to edge: Hall's personal zone
FREEZE_SPEED = 0.05  # m/s: below it the robot counts as frozen
MOVING_SPEED = 1e-3  # m/s: above it the robot counts as moving (its heading is defined)
HUMAN_ARRIVAL_DISTANCE = 0.1  # metres: a human within it of its goal has arrived


def spl(success: jax.Array, start: jax.Array, goal: jax.Array, path_length: jax.Array):
    """Success weighted by path length (Anderson et al. 2018, "On Evaluation of Embodied
    Navigation Agents"): ``S · ℓ / max(ℓ, p)`` with ``S`` the success flag, ``ℓ = |goal -
    start|`` the straight start-to-goal distance (m) and ``p`` the path driven (m); in
    ``[0, 1]``, 0 without success. ``start, goal (2,)``; the rest scalars."""
    shortest = safe_norm(goal - start)
    longest = jnp.maximum(jnp.maximum(shortest, path_length), 1e-12)
    return jnp.where(success, shortest / longest, 0.0)


def path_irregularity(positions: jax.Array, velocity: jax.Array, goal: jax.Array, active):
    """Mean absolute angle (radians, ``[0, π]``) between the robot's velocity ``v(t)`` and the
    direction to its goal from where it is, ``goal - r(t)``, over the active steps in which it
    moves (``|v(t)| > MOVING_SPEED``); NaN if it never moves (SocNavBench's path
    irregularity; Biswas et al. 2022). ``positions (T, 2)`` = ``r(0..T-1)``, ``velocity (T, 2)``
    m/s, ``goal (2,)``, ``active (T,)`` bool."""
    to_goal = goal - positions
    cross = velocity[:, 0] * to_goal[:, 1] - velocity[:, 1] * to_goal[:, 0]
    angle = jnp.arctan2(jnp.abs(cross), jnp.sum(velocity * to_goal, axis=-1))
    moving = active & (safe_norm(velocity) > MOVING_SPEED)
    return _mean_over(angle, moving)


def space_fraction(edge_distance: jax.Array, present: jax.Array, active, threshold: float):
    """Fraction of the active steps in which some present human is closer than ``threshold``
    (m, edge to edge) to the robot: ``#{t < E : min_i d_i(t+1) < threshold} / E`` (Hall's
    proxemic zones; Francis et al. 2023). ``edge_distance, present (T, N)`` after each step,
    ``active (T,)``."""
    near = jnp.any(present & (edge_distance < threshold), axis=1)
    return _safe_divide(jnp.sum(near & active), jnp.sum(active))


def time_to_collision(offset: jax.Array, relative_velocity: jax.Array, contact: jax.Array):
    """Time (s) until two discs collide at constant velocities: the smallest ``τ >= 0`` with
    ``|Δp + Δv τ| = R`` (``Δp = offset``, m; ``Δv = relative_velocity``, m/s; ``R = contact``,
    the sum of radii, m): ``τ = (-b - sqrt(b² - 4ac)) / 2a`` with ``a = |Δv|²``, ``b = 2 Δp·Δv``,
    ``c = |Δp|² - R²``; 0 when already in contact (``c <= 0``); ``inf`` when not on a collision
    course (parting, parallel or passing wide: ``b >= 0`` or ``b² < 4ac``). ``offset,
    relative_velocity (..., 2)``, ``contact (...)`` -> ``(...)``."""
    a = jnp.sum(relative_velocity * relative_velocity, axis=-1)
    b = 2.0 * jnp.sum(offset * relative_velocity, axis=-1)
    c = jnp.sum(offset * offset, axis=-1) - contact * contact
    discriminant = b * b - 4.0 * a * c
    course = (b < 0) & (discriminant >= 0) & (a > 0)
    root = (-b - jnp.sqrt(jnp.where(course, discriminant, 0.0))) / jnp.where(course, 2.0 * a, 1.0)
    return jnp.where(c <= 0, 0.0, jnp.where(course, jnp.maximum(root, 0.0), jnp.inf))


def min_time_to_collision(
    robot, robot_velocity, humans, human_velocity, present, contact, active, limit: float
):
    """Smallest :func:`time_to_collision` over the active steps and present humans, each step
    extrapolating the velocities of that step from its start (``r(t), v(t), h_i(t),
    u_i(t)``), capped at ``limit`` (s, the trial's time limit), also its value without a
    collision course. ``robot, robot_velocity (T, 2)``, ``humans, human_velocity (T, N, 2)``,
    ``present (T, N)`` (present during the step), ``contact (N,)`` m, ``active (T,)``."""
    ttc = time_to_collision(
        humans - robot[:, None], human_velocity - robot_velocity[:, None], contact
    )
    ttc = jnp.where(present & active[:, None], ttc, jnp.inf)
    return jnp.minimum(jnp.min(ttc), limit)


def freeze_fraction(speed: jax.Array, active: jax.Array):
    """Fraction of the active steps (before the goal) with the robot slower than
    ``FREEZE_SPEED``: ``#{t < E : |v(t)| < 0.05 m/s} / E`` (the freezing robot problem; Trautman
    and Krause 2010). ``speed, active (T,)``."""
    return _safe_divide(jnp.sum(active & (speed < FREEZE_SPEED)), jnp.sum(active))


def robot_at_fault(robot, robot_velocity, humans, human_velocity, touching, collided: jax.Array):
    """Whether the robot moved into the human at first contact: at the first step ``t*`` that
    ends in contact, with the human ``i`` of smallest edge distance then and ``e`` the unit
    vector from ``r(t*)`` to ``h_i(t*)`` (the step's start), ``v(t*)·e > -u_i(t*)·e`` (the
    robot's speed toward the human exceeds the human's toward the robot). False without
    collision. ``robot, robot_velocity (T, 2)`` at the steps' start, ``humans, human_velocity
    (T, N, 2)``, ``touching (T, N)`` edge distance after the step (negative: contact, present
    humans and active steps only, else ``inf``), ``collided ()``."""
    contact = jnp.any(touching < 0, axis=1)
    first = jnp.argmax(contact)
    human = jnp.argmin(touching[first])
    offset = humans[first, human] - robot[first]
    direction = offset / jnp.maximum(safe_norm(offset), 1e-9)
    robot_toward = jnp.sum(robot_velocity[first] * direction)
    human_toward = -jnp.sum(human_velocity[first, human] * direction)
    return collided & jnp.any(contact) & (robot_toward > human_toward)


def _arrival(positions, start, goal, present, end_step):
    """Step of first arrival (``|h_i(t) - g_i| < HUMAN_ARRIVAL_DISTANCE``, present, ``t <= E``)
    or ``E`` without one, and the path walked by then plus the straight distance still to the
    goal there (m). ``positions (T, N, 2)`` after steps ``1..T``, ``start, goal (N, 2)``,
    ``present (T, N)``. Returns ``(N,)`` int32 and ``(N,)`` metres."""
    num_steps = positions.shape[0]
    steps = jnp.arange(1, num_steps + 1)
    inside = steps[:, None] <= end_step
    arrived = present & inside & (safe_norm(positions - goal[None]) < HUMAN_ARRIVAL_DISTANCE)
    arrival = jnp.where(jnp.any(arrived, axis=0), jnp.argmax(arrived, axis=0) + 1, end_step)
    previous = jnp.concatenate([start[None], positions[:-1]])
    moved_present = present & jnp.concatenate([jnp.ones_like(present[:1]), present[:-1]])
    step_length = jnp.where(moved_present, safe_norm(positions - previous), 0.0)
    walked = jnp.sum(jnp.where(steps[:, None] <= arrival[None], step_length, 0.0), axis=0)
    there = jnp.take_along_axis(positions, (arrival - 1)[None, :, None], axis=0)[0]
    return arrival, walked + safe_norm(goal - there)


def human_delay_and_detour(
    with_robot, present, without_robot, present_alone, start, goal, counted, end_step, dt
):
    """The robot's effect on the people, against the same scene without it (the robot-free
    counterfactual, :func:`crowdjax.sim.world.humans_without_robot`); Francis et al. 2023,
    SocNavBench. For each counted human, its arrival step ``a`` (first ``t <= E`` within
    ``HUMAN_ARRIVAL_DISTANCE`` of its goal, else ``E``) and its way ``w`` (path walked up to
    ``a`` plus the straight distance from there to its goal), with and without the robot:

    * ``human_delay = mean_i (a_i - a'_i) · dt`` seconds (positive: later because of the
      robot);
    * ``human_detour = mean_i (w_i - w'_i)`` metres (positive: a longer way).

    People who do not react to the robot move the same with and without it: exactly 0.
    ``with_robot, without_robot (T, N, 2)`` positions after steps ``1..T``, ``present,
    present_alone (T, N)``, ``start, goal (N, 2)``, ``counted (N,)`` the humans to average
    (NaN if none), ``end_step ()`` int, ``dt`` s."""
    arrival, way = _arrival(with_robot, start, goal, present, end_step)
    arrival_alone, way_alone = _arrival(without_robot, start, goal, present_alone, end_step)
    delay = _mean_over((arrival - arrival_alone) * dt, counted)
    return delay, _mean_over(way - way_alone, counted)


def social_metrics(
    record, scene, robot_radius, human_radius, dt: float, path_length, alone=None
) -> dict:
    """The social-navigation fields of :class:`TrialMetrics` of one trial (this section's
    functions; their docstrings give formulas, units and sources), as a dict.

    ``alone``: ``(positions (T, N, 2), present (T, N))`` of the robot-free counterfactual
    (:func:`crowdjax.sim.world.humans_without_robot`), or None (``human_delay`` and
    ``human_detour`` NaN). Model walkers (the crowd model) are left out of both: the
    counterfactual runs no crowd model."""
    world = record.control.world
    active = world.active  # (T,)
    end_step = active.sum()
    num_steps = active.shape[0]
    robot_after = world.robot_position  # r(1..T)
    robot = jnp.concatenate([scene.robot_position[None], robot_after[:-1]])  # r(0..T-1)
    humans_after = world.human_positions  # (T, N, 2): h(1..T)
    humans = jnp.concatenate([scene.human_position[None], humans_after[:-1]])  # h(0..T-1)
    present_after = world.human_present  # (T, N)
    present_before = jnp.concatenate([record.ticks.observed[:1, 1:] > 0, present_after[:-1]])
    human_velocity = (humans_after - humans) / dt
    radius = jnp.broadcast_to(jnp.asarray(human_radius, jnp.float32), present_after.shape[1:])
    contact = robot_radius + radius  # (N,)
    edge = safe_norm(humans_after - robot_after[:, None]) - contact  # (T, N) after each step
    speed = safe_norm(world.robot_velocity)
    touching = jnp.where(present_after & active[:, None], edge, jnp.inf)
    kind = scene.behaviour.kind
    counted = (
        scene.human_valid & (kind != MODEL_WALKER) & jnp.any(present_after & active[:, None], 0)
    )
    if alone is None:
        delay = detour = jnp.asarray(jnp.nan)
    else:
        delay, detour = human_delay_and_detour(
            humans_after,
            present_after,
            alone[0],
            alone[1],
            scene.human_position,
            scene.behaviour.goal,
            counted,
            end_step,
            dt,
        )
    return dict(
        spl=spl(record.success, scene.robot_position, scene.robot_goal, path_length),
        path_irregularity=path_irregularity(robot, world.robot_velocity, scene.robot_goal, active),
        intimate_space_fraction=space_fraction(edge, present_after, active, INTIMATE_DISTANCE),
        personal_space_fraction=space_fraction(edge, present_after, active, PERSONAL_DISTANCE),
        min_ttc=min_time_to_collision(
            robot,
            world.robot_velocity,
            humans,
            human_velocity,
            present_before & present_after,
            contact,
            active,
            num_steps * dt,
        ),
        freeze_fraction=freeze_fraction(speed, active),
        robot_at_fault=robot_at_fault(
            robot, world.robot_velocity, humans, human_velocity, touching, record.collided
        ),
        human_delay=delay,
        human_detour=detour,
    )
