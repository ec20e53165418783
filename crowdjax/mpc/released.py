"""The authors' released MPC (Pred2Nav, ``crowd_nav/policy/vecMPC``): candidates and cost, in JAX.

A second named profile next to crowdjax's own MPC (:mod:`crowdjax.mpc.plan`): the candidate set
and the four cost terms of the released code (the ``CV`` predictor's goal, obstacle and discrete
costs and the ``SGAN`` predictor's deviation cost), rewritten from their formulas. Parity with
the released NumPy code is tested against fixtures of its outputs on random scenes.

Notation (one candidate ``a``, one prediction sample ``s``):

* ``p`` the robot's position now, ``g`` its goal, ``d_0 = ||g - p||`` (m); ``v`` the robot
  speed ``vpref`` (m/s); ``Δt`` the rollout step (s); ``τ`` the prediction horizon (s);
  ``T = ceil(τ / Δt)`` rollout steps.
* ``r_t``, ``t = 1..T``: the candidate's robot positions (``(T, 2)`` m).
* ``q_i`` human ``i``'s position now and ``u_i`` its velocity now (``(H, 2)`` m, m/s);
  ``ŝ_it`` and ``û_it`` its predicted position and velocity at step ``t`` in sample ``s``
  (``(T, H, 2)``); ``ê_t`` the predictor's ego-prediction of the robot (``(T, 2)`` m).
* ``R_i = r_robot + r_i`` the radius sum (m); ``valid (H,)`` masks padded humans: every mean
  over humans is over valid ones (0 with none), so a padded human changes nothing.
* ``wrap(x)`` maps an angle to ``[-π, π)``.

Cost of candidate ``a`` under sample ``s`` (un-normalised weights ``q_*`` of the released
params files, normalised as the released code does)::

    c[a, s] = c_goal[a] + c_obs[a, s] + c_discrete[a, s] (+ c_dev[a, s])

and the executed candidate is ``argmin_a mean_s c[a, s]``; the robot applies its velocity for
one control step (receding horizon). The formulas are in each term's docstring.

Released behaviours kept on purpose (the fixtures pin them): the obstacle cost subtracts ``R``
from both components of the offset (``obstacle_form="released"``; a corrected form is offered);
the winding angles are not unwrapped, so a relative bearing that crosses ``±π`` counts as a
``2π`` jump; the winding cost looks at the humans the robot is in front of *now*; the entropy
cost is one number per candidate, shared by its samples.

Prediction velocities: the released code predicts ``T + 1`` positions and sets the velocity
at step ``t`` to the forward difference ``û_t = (ŝ_{t+1} - ŝ_t) / Δt``, ``t = 1..T``
(:func:`prediction_velocities`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from crowdjax.config import ReleasedMpcConfig
from crowdjax.geometry import masked_mean, safe_norm
from crowdjax.mpc.costs import wall_cost

# Normalisations of the released weights (its ``set_params``; "empirically found").
OBSTACLE_NORM = 0.5**2  # Q_obs = q_obs / 0.5^2
WINDING_NORM = float(np.square(0.1 * np.deg2rad(350.0)))  # Q_wind = q_wind / (0.1 * 350 deg)^2
ENTROPY_EPS = 1e-8  # inside the logarithms of the entropy cost (released)
ZERO_SPEED = 1e-6  # m/s: below it the robot is at rest (``ReleasedMpcConfig.heading_at_rest``)


@struct.dataclass
class ReleasedWeights:
    """Swept parameters of the released cost (defaults: its params files).

    Un-normalised weights (dimensionless; normalised inside the terms) and the personal-space
    Gaussian's standard deviations (m). Scalars, or arrays with a leading sweep axis once vmapped.
    """

    q_obs: jnp.ndarray | float = 1.0  # obstacle cost, Q_obs = q_obs / 0.5^2
    q_goal: jnp.ndarray | float = 5.0  # goal cost, Q_goal = q_goal / (2 / horizon)^2
    q_wind: jnp.ndarray | float = 5.0  # discrete cost, Q_wind = q_wind / (0.1 * 350 deg)^2
    q_dev: jnp.ndarray | float = 1.0  # deviation cost (S-GAN), Q_dev = q_dev
    sigma_ahead: jnp.ndarray | float = 1.0  # m, in front of a moving human (sigma_h)
    sigma_side: jnp.ndarray | float = 0.66  # m, beside it (sigma_s)
    sigma_behind: jnp.ndarray | float = 0.33  # m, behind it (sigma_r)
    static_speed: jnp.ndarray | float = 0.01  # m/s, a human slower than this is static
    static_sigma: jnp.ndarray | float = 1.0  # m, isotropic sigma around a static human


class ReleasedCostTerms(NamedTuple):
    """Per-candidate, per-sample terms: ``goal (A,)``; ``obstacle``, ``discrete``,
    ``deviation`` ``(A, S)`` (deviation zero unless ``use_deviation``)."""

    goal: jax.Array
    obstacle: jax.Array
    discrete: jax.Array
    deviation: jax.Array


class ReleasedPlan(NamedTuple):
    """One decision: ``velocity (2,)`` m/s to apply now, ``choice ()`` the candidate index,
    ``total (A,)`` the sample-mean cost, the terms' sample means ``goal``, ``obstacle``,
    ``discrete``, ``deviation`` ``(A,)``, and ``candidates (A, T, 4)``."""

    velocity: jax.Array
    choice: jax.Array
    total: jax.Array
    goal: jax.Array
    obstacle: jax.Array
    discrete: jax.Array
    deviation: jax.Array
    candidates: jax.Array


def wrap_angle(angle: jax.Array) -> jax.Array:
    """``angle - 2π k`` in ``[-π, π)`` (the released ``_wrap``; one shift of ``2π`` for the
    arguments the costs produce, the same arithmetic as its loop)."""
    two_pi = 2.0 * jnp.pi
    return angle - two_pi * jnp.floor((angle + jnp.pi) / two_pi)


def heading_of(vector: jax.Array) -> jax.Array:
    """``atan2(y, x)`` of ``(..., 2)`` vectors, radians."""
    return jnp.arctan2(vector[..., 1], vector[..., 0])


def current_heading(
    position: jax.Array, velocity: jax.Array, goal: jax.Array, config: ReleasedMpcConfig
) -> jax.Array:
    """The robot's heading ``()`` radians: that of its ``velocity (2,)`` (the released
    ``sim_heading``, the last executed candidate's), or at rest (below ``ZERO_SPEED`` m/s) 0
    or the goal heading (``config.heading_at_rest``)."""
    moving = safe_norm(velocity) > ZERO_SPEED
    rest = 0.0 if config.heading_at_rest == "zero" else heading_of(goal - position)
    return jnp.where(moving, heading_of(velocity), rest)


# ----------------------------------------------------------------------------------------------
# Candidates


def released_candidates(
    position: jax.Array, heading: jax.Array, goal: jax.Array, config: ReleasedMpcConfig
) -> jax.Array:
    """The released candidate rollouts from ``position (2,)``: ``(A, T, 4)``, per step
    ``x, y`` (m) at ``t Δt``, ``t = 1..T``, then the velocity ``vx, vy`` (m/s).

    Headings ``θ_i = θ_c - span/2 + i span / (n - 1)``, ``i = 0..n-1``, ``span = 2π - 2π/n``
    (no straight-ahead candidate for even ``n``), centred on ``θ_c = heading`` (radians; the
    robot's current heading) or on the goal heading when ``headings_around == "goal"``. Each
    drives at constant velocity ``v_i = vpref (cos φ_i, sin φ_i)``, ``φ_i`` the bearing of its
    subgoal ``p + vpref τ · subgoal_factor · (cos θ_i, sin θ_i)``, so ``r_t = p + t Δt v_i``.
    (With one heading the released code falls back to the goal heading.)
    """
    dtype = position.dtype
    offset = goal - position
    goal_heading = heading_of(offset)
    centre = goal_heading if config.headings_around == "goal" else jnp.asarray(heading, dtype)
    n = config.num_headings
    if n > 1:
        # The offsets in float64 on the host, symmetric about 0 (offset i = -(offset n-1-i)):
        # a robot zig-zagging between two of them keeps its heading on the lattice instead of
        # drifting by their float32 rounding every step (1e-7 rad a step, 1e-5 m in 7 s).
        offsets = (np.arange(n) - (n - 1) / 2.0) * (config.span / (n - 1))
        headings = centre + jnp.asarray(offsets, dtype)
    else:
        headings = goal_heading[None]
    distance = config.speed * config.horizon * config.subgoal_factor
    subgoals = position + distance * jnp.stack([jnp.cos(headings), jnp.sin(headings)], -1)
    bearing = heading_of(subgoals - position)
    velocities = config.speed * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)], -1)  # (A, 2)
    times = config.dt * jnp.arange(1, config.steps + 1, dtype=dtype)  # (T,)
    positions = position + times[None, :, None] * velocities[:, None, :]  # (A, T, 2)
    velocity_steps = jnp.broadcast_to(velocities[:, None, :], positions.shape)
    return jnp.concatenate([positions, velocity_steps], axis=-1)


def prediction_velocities(
    human_positions: jax.Array, human_samples: jax.Array, dt: float
) -> jax.Array:
    """Predicted velocities ``(S, T', H, 2)`` m/s of ``human_samples (S, T', H, 2)`` (steps
    ``1..T'``), the released way: forward differences ``û_t = (ŝ_{t+1} - ŝ_t) / Δt``.

    The last step has no successor: it repeats the previous difference (a backward
    difference, ``(ŝ_T' - ŝ_{T'-1}) / Δt`` with ``ŝ_0 = human_positions (H, 2)`` the current
    positions). That is the released value for constant-velocity predictions; for others pass
    ``T + 1`` predicted steps and keep the first ``T`` velocities, which is exact.
    """
    current = jnp.broadcast_to(human_positions, human_samples[:, :1].shape)
    path = jnp.concatenate([current, human_samples], axis=1)  # (S, T' + 1, H, 2), steps 0..T'
    forward = (path[:, 2:] - path[:, 1:-1]) / dt  # steps 1..T'-1
    last = (path[:, -1:] - path[:, -2:-1]) / dt  # backward difference at step T'
    return jnp.concatenate([forward, last], axis=1)


# ----------------------------------------------------------------------------------------------
# Cost terms: one candidate, one sample (the entropy form: one candidate, every sample)


def goal_cost(
    rollout: jax.Array,
    position: jax.Array,
    goal: jax.Array,
    weights: ReleasedWeights,
    config: ReleasedMpcConfig,
) -> jax.Array:
    """Released goal cost: extra distance to travel, relative to a straight run at ``vpref``.

    ``c_goal = Q_goal (Σ_t (d_t - (d_0 - s_t)) / (2 s_t))²``, ``d_t = ||g - r_t||``,
    ``s_t = clip(vpref Δt t, 0, d_0)`` (m), ``Q_goal = q_goal / (2 / τ)²``. Each summand is 0
    when the step closes the distance by ``s_t`` and 1 when it moves straight away (no unit).
    ``rollout (T, 2)`` m. At the goal (``s_t = 0``) the released code divides by zero; here
    those summands are 0.
    """
    initial = safe_norm(goal - position)
    distance = safe_norm(goal - rollout)  # (T,)
    times = jnp.arange(1, rollout.shape[0] + 1, dtype=rollout.dtype)
    straight = jnp.clip(config.speed * config.dt * times, 0.0, initial)
    excess = (distance - (initial - straight)) / (2.0 * jnp.where(straight > 0, straight, 1.0))
    ratio = jnp.sum(jnp.where(straight > 0, excess, 0.0))
    q_goal = weights.q_goal / (2.0 / config.horizon) ** 2
    return q_goal * ratio**2


def obstacle_cost(
    rollout: jax.Array,
    humans: jax.Array,
    human_velocities: jax.Array,
    radius_sum: jax.Array,
    valid: jax.Array,
    weights: ReleasedWeights,
    config: ReleasedMpcConfig,
) -> jax.Array:
    """Released obstacle cost: an asymmetric Gaussian around each predicted human.

    ``rollout (T, 2)`` m; ``humans``, ``human_velocities (T, H, 2)`` m, m/s (one sample);
    ``radius_sum (H,)`` m. With the offset ``(δx, δy)`` of the robot from human ``i`` at step
    ``t``, ``θ = atan2(û_y, û_x)`` the human's predicted heading, ``along = cos θ δx + sin θ δy``
    and ``across = -sin θ δx + cos θ δy``::

        G_it = exp(-(along² / 2σ_a² + across² / 2σ_s²))
        c_obs = Q_obs (Σ_t mean_i G_it)²,   Q_obs = q_obs / 0.5²

    (the released ``a δx² + 2 b δx δy + c δy²``, written in the human's frame). ``σ_a`` is
    ``sigma_behind`` when the robot is behind the human, ``wrap(atan2(δy, δx) - θ + π/2) <= 0``,
    else ``sigma_ahead``; a human slower than ``static_speed`` gets ``static_sigma`` both ways.
    ``Σ_t mean_i G`` counts steps (0..T); ``c_obs`` is dimensionless.

    The offset: ``"released"`` takes ``(δx, δy) = r_t - ŝ_it - (R_i, R_i)``, the radius sum
    subtracted from both components (so the Gaussian peaks ``R_i`` m up and right of the human,
    not on it); ``"corrected"`` takes the offset ``o = r_t - ŝ_it`` shortened by ``R_i`` along
    itself, ``(δx, δy) = o max(||o|| - R_i, 0) / ||o||``: the Gaussian of the clearance
    between the two discs, 1 at contact and beyond.
    """
    offset = rollout[:, None, :] - humans  # (T, H, 2)
    if config.obstacle_form == "released":
        delta = offset - radius_sum[None, :, None]
    else:
        distance = safe_norm(offset)
        clearance = jnp.maximum(distance - radius_sum[None, :], 0.0)
        scale = jnp.where(distance > 0, clearance / jnp.where(distance > 0, distance, 1.0), 0.0)
        delta = offset * scale[..., None]
    dx, dy = delta[..., 0], delta[..., 1]
    theta = heading_of(human_velocities)  # (T, H)
    static = safe_norm(human_velocities) < weights.static_speed
    behind = wrap_angle(jnp.arctan2(dy, dx) - theta + jnp.pi / 2.0) <= 0
    sigma_along = jnp.where(behind, weights.sigma_behind, weights.sigma_ahead)
    sigma_along = jnp.where(static, weights.static_sigma, sigma_along)
    sigma_across = jnp.where(static, weights.static_sigma, weights.sigma_side)
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    along = cos * dx + sin * dy
    across = -sin * dx + cos * dy
    gaussian = jnp.exp(
        -(along**2 / (2.0 * sigma_along**2) + across**2 / (2.0 * sigma_across**2))
    )  # (T, H)
    per_step = masked_mean(gaussian, valid[None, :], axis=1)  # (T,)
    q_obs = weights.q_obs / OBSTACLE_NORM
    return q_obs * jnp.sum(per_step) ** 2


def in_front(position: jax.Array, human_positions: jax.Array, human_velocities: jax.Array):
    """``(H,)`` bool: the robot at ``position (2,)`` is in front of each human now, i.e.
    ``wrap(atan2(p - q_i) - atan2(u_i) + π/2) >= 0`` (released; a human at rest faces +x)."""
    bearing = heading_of(position - human_positions)
    return wrap_angle(bearing - heading_of(human_velocities) + jnp.pi / 2.0) >= 0


def winding_steps(
    rollout: jax.Array, position: jax.Array, human_positions: jax.Array, humans: jax.Array
) -> jax.Array:
    """Mean winding-angle step ``(H,)`` radians of the robot about each human, one sample.

    ``φ_it = atan2(r_t - ŝ_it)``, ``t = 0..T`` (``r_0 = p``, ``ŝ_i0 = q_i`` now):
    ``w_i = mean_t (φ_it - φ_i,t-1) = (φ_iT - φ_i0) / T``, not unwrapped (released): a bearing
    that crosses ``±π`` adds ``∓2π``. ``rollout (T, 2)``, ``humans (T, H, 2)`` m.
    """
    start = heading_of(position - human_positions)  # (H,)
    end = heading_of(rollout[-1] - humans[-1])  # (H,)
    return (end - start) / rollout.shape[0]


def winding_cost(
    steps: jax.Array, front: jax.Array, valid: jax.Array, weights: ReleasedWeights
) -> jax.Array:
    """Released winding cost, one sample: ``-Q_wind (mean_i [front_i] |w_i|)²`` (no unit).

    ``steps (H,)`` the mean winding steps :func:`winding_steps` (rad), ``front (H,)``
    :func:`in_front`; the mean is over every valid human, those behind counting 0.
    ``Q_wind = q_wind / (0.1 · 350°)²`` (angles in radians). Negative: it rewards passing
    the humans ahead decisively (large net winding) over staying in their way.
    """
    mean = masked_mean(jnp.where(front, jnp.abs(steps), 0.0), valid)
    return -(weights.q_wind / WINDING_NORM) * mean**2


def entropy_cost(steps: jax.Array, valid: jax.Array, weights: ReleasedWeights) -> jax.Array:
    """Released entropy cost, one candidate: ``Q_wind (mean_i h_i)²`` (nats²).

    ``steps (S, H)`` the mean winding steps of every sample; ``p_i = mean_s [w_si < 0]`` the
    share of samples in which the robot passes human ``i`` clockwise;
    ``h_i = -(p_i log(p_i + ε) + (1 - p_i) log(1 - p_i + ε))``, ``ε = 1e-8``; the mean is over
    valid humans. One number for every sample of the candidate (disagreement between samples).
    """
    clockwise = (steps < 0).astype(steps.dtype)
    share = jnp.mean(clockwise, axis=0)  # (H,)
    entropy = -(_plogp(share) + _plogp(1 - share))
    return (weights.q_wind / WINDING_NORM) * masked_mean(entropy, valid) ** 2


def _plogp(share: jax.Array) -> jax.Array:
    """``p log(p + ε)``, 0 at ``p = 0`` (as released). The ``where`` keeps the 0: under ``jit``
    XLA may rewrite ``log(1 - p + ε)`` as ``log1p(-p + ε)``, which is ``-inf`` at ``p = 1`` in
    float32, and ``0 · -inf`` would be NaN."""
    return jnp.where(share > 0, share * jnp.log(share + ENTROPY_EPS), 0.0)


def discrete_cost(
    rollout: jax.Array,
    position: jax.Array,
    human_positions: jax.Array,
    human_velocities: jax.Array,
    human_samples: jax.Array,
    valid: jax.Array,
    weights: ReleasedWeights,
    config: ReleasedMpcConfig,
) -> jax.Array:
    """Released discrete cost of one candidate under every sample: ``(S,)``.

    ``rollout (T, 2)``; ``human_positions``, ``human_velocities (H, 2)`` now;
    ``human_samples (S, T, H, 2)``. ``"winding"``: :func:`winding_cost` per sample;
    ``"entropy"``: :func:`entropy_cost`, the same for every sample.
    """
    steps = jax.vmap(winding_steps, in_axes=(None, None, None, 0))(
        rollout, position, human_positions, human_samples
    )  # (S, H)
    if config.discrete_cost == "entropy":
        return jnp.broadcast_to(entropy_cost(steps, valid, weights), steps.shape[:1])
    front = in_front(position, human_positions, human_velocities)
    return jax.vmap(winding_cost, in_axes=(0, None, None, None))(steps, front, valid, weights)


def deviation_cost(rollout: jax.Array, ego: jax.Array, weights: ReleasedWeights) -> jax.Array:
    """Released S-GAN deviation cost: ``q_dev (mean_t ||r_t - ê_t||)²`` (m², ``q_dev`` in
    1/m²), ``rollout``, ``ego (T, 2)`` m: the distance from the predictor's guess of the robot."""
    return weights.q_dev * jnp.mean(safe_norm(rollout - ego)) ** 2


# ----------------------------------------------------------------------------------------------
# The decision


def released_cost_terms(
    candidates: jax.Array,
    position: jax.Array,
    goal: jax.Array,
    human_samples: jax.Array,
    sample_velocities: jax.Array,
    human_positions: jax.Array,
    human_velocities: jax.Array,
    radius_sum: jax.Array,
    ego_samples: jax.Array | None,
    valid: jax.Array,
    weights: ReleasedWeights,
    config: ReleasedMpcConfig,
) -> ReleasedCostTerms:
    """Every term for ``candidates (A, T, 4)`` under ``human_samples``, ``sample_velocities
    (S, T, H, 2)``; ``radius_sum (H,)`` m; ``ego_samples (S, T, 2)`` (read only when
    ``config.use_deviation``). One ``vmap`` over candidates, one over samples."""
    rollouts = candidates[..., :2]  # (A, T, 2)

    def per_candidate(rollout):
        obstacle = jax.vmap(obstacle_cost, in_axes=(None, 0, 0, None, None, None, None))(
            rollout, human_samples, sample_velocities, radius_sum, valid, weights, config
        )
        discrete = discrete_cost(
            rollout,
            position,
            human_positions,
            human_velocities,
            human_samples,
            valid,
            weights,
            config,
        )
        if config.use_deviation:
            deviation = jax.vmap(deviation_cost, in_axes=(None, 0, None))(
                rollout, ego_samples, weights
            )
        else:
            deviation = jnp.zeros_like(obstacle)
        goal_term = goal_cost(rollout, position, goal, weights, config)
        return ReleasedCostTerms(goal_term, obstacle, discrete, deviation)

    return jax.vmap(per_candidate)(rollouts)


@jax.named_scope("released_mpc_plan")
def released_plan(
    position: jax.Array,
    velocity: jax.Array,
    goal: jax.Array,
    human_samples: jax.Array,
    human_positions: jax.Array,
    human_velocities: jax.Array,
    robot_radius: jax.Array | float,
    human_radius: jax.Array | float,
    ego_samples: jax.Array | None,
    valid: jax.Array,
    weights: ReleasedWeights,
    config: ReleasedMpcConfig,
    sample_velocities: jax.Array | None = None,
    obstacles=None,
) -> ReleasedPlan:
    """Choose the robot's velocity for the next control step with the released MPC.

    ``position``, ``velocity``, ``goal (2,)`` the robot (m, m/s): its heading is that of its
    velocity (the released ``sim_heading``, the last executed candidate), at rest (below
    ``1e-6`` m/s) 0 or the goal heading (:func:`current_heading`). ``human_samples (S, T, H, 2)`` or ``(S, T + 1, H, 2)`` m: predicted
    positions at steps ``1..T`` (or ``1..T+1``) of ``config.dt``; ``human_positions``,
    ``human_velocities (H, 2)`` now; ``robot_radius`` () and ``human_radius`` () or ``(H,)`` m;
    ``ego_samples (S, T, 2)`` the ego-prediction (may be ``None`` without ``use_deviation``);
    ``valid (H,)`` bool. ``sample_velocities (S, T, H, 2)``: the predicted velocities; by
    default :func:`prediction_velocities` of ``human_samples`` (exact when ``T + 1`` steps are
    given). ``obstacles``: the scene's static map, scored only where ``config.wall_weight > 0``
    (:class:`ReleasedMpcConfig`). Returns the velocity of ``argmin_a mean_s c[a, s]``.
    """
    steps = config.steps
    if sample_velocities is None:
        sample_velocities = prediction_velocities(human_positions, human_samples, config.dt)
    human_samples = human_samples[:, :steps]
    sample_velocities = sample_velocities[:, :steps]
    if ego_samples is not None:
        ego_samples = ego_samples[:, :steps]
    radius_sum = robot_radius + jnp.broadcast_to(human_radius, valid.shape)
    heading = current_heading(position, velocity, goal, config)
    candidates = released_candidates(position, heading, goal, config)
    terms = released_cost_terms(
        candidates,
        position,
        goal,
        human_samples,
        sample_velocities,
        human_positions,
        human_velocities,
        radius_sum,
        ego_samples,
        valid,
        weights,
        config,
    )
    per_sample = terms.goal[:, None] + terms.obstacle + terms.discrete
    if config.use_deviation:
        per_sample = per_sample + terms.deviation
    total = jnp.mean(per_sample, axis=1)
    if obstacles is not None and config.wall_weight > 0:
        wall = wall_cost(candidates[..., :2], obstacles, robot_radius, config.wall_scale)
        total = total + config.wall_weight * wall
    choice = jnp.argmin(total)
    return ReleasedPlan(
        velocity=candidates[choice, 0, 2:],
        choice=choice,
        total=total,
        goal=terms.goal,
        obstacle=terms.obstacle.mean(axis=1),
        discrete=terms.discrete.mean(axis=1),
        deviation=terms.deviation.mean(axis=1),
        candidates=candidates,
    )
