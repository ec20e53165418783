"""Constant-velocity predictors (Schöller et al., "What the constant velocity model can teach us
about pedestrian motion prediction", RA-L 2020).

* ``cv``: v = x[-1] - x[-2] (the last observed displacement, metres per step);
  x̂[t] = x[-1] + t v for t = 1..pred_len. Deterministic: one sample.
* ``cvn``: the same, with each sample's velocity rotated by θ ~ N(0, σ²), σ = 25 degrees, drawn
  independently per sample and per agent (``angle_per="agent"``, the CVM paper's variant) or one
  angle per sample for every agent (``angle_per="sample"``, the authors' released CVN);
  ``num_samples`` samples (default 20).

Two options reproduce the authors' released CV and CVN (Pred2Nav's CrowdNav_DSRNN branch
``2d_env``, ``crowd_nav/policy/vecMPC/predictors/cv.py`` and ``cv_noise.py``):

* ``velocity``: ``"displacement"`` (default) takes v from the history as above;
  ``"current"`` takes each agent's current velocity as the simulator holds it (the released
  ``trajectory[-1, :, 2:4]``), handed to ``predict`` by the closed loop in metres per grid
  step (``Predictor.needs_velocity``). The two differ whenever a human's velocity changed
  during the last grid step, and at the start (the release extrapolates the velocity of a
  human who has moved once; the history has no displacement yet).
* ``rotate_about`` (``cvn``): ``"agent"`` (default) rotates each sample's displacements about
  the agent's current position, x̂[t] = x[-1] + R(θ) t v; ``"origin"`` rotates the predicted
  positions about the world origin, x̂[t] = R(θ) (x[-1] + t v), as released (there
  ``rotation @ (init_pos + steps)``); the two differ by ``R(θ) x[-1] - x[-1]``, about
  ``θ |x[-1]|`` (under 1 cm at 0.1 degrees within 5 m of the origin).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from crowdjax.geometry import rotate
from crowdjax.predict.base import Predictor, register, step_mask


def _no_params(key: jax.Array):
    del key
    return {}


def extrapolate(history: jax.Array, velocity: jax.Array, pred_len: int) -> jax.Array:
    """``x[-1] + t v`` for ``t = 1..pred_len``. ``velocity (..., N, 2) -> (..., pred_len, N, 2)``."""
    steps = jnp.arange(1, pred_len + 1, dtype=history.dtype)[:, None, None]
    return history[-1] + steps * velocity[..., None, :, :]


VELOCITIES = ("displacement", "current")


def last_velocity(history: jax.Array, valid: jax.Array) -> jax.Array:
    """Last observed displacement per agent ``(T, N, 2) -> (N, 2)``; zero for padded agents and
    for agents observed only once (``valid`` ``(N,)`` or per step ``(T, N)``)."""
    mask = step_mask(valid, history.shape[0])
    return jnp.where((mask[-1] & mask[-2])[:, None], history[-1] - history[-2], 0.0)


def _velocity_of(source: str, history, valid, velocity) -> jax.Array:
    """Per-agent velocity ``(N, 2)`` in metres per grid step from ``source`` (module doc);
    zero for agents absent now."""
    if source == "displacement":
        return last_velocity(history, valid)
    present = step_mask(valid, history.shape[0])[-1]
    return jnp.where(present[:, None], velocity, 0.0)


def _check_velocity(name: str, velocity: str) -> None:
    if velocity not in VELOCITIES:
        raise ValueError(f"{name}: velocity must be one of {VELOCITIES}, got {velocity!r}")


@register("cv")
@functools.lru_cache(maxsize=None)  # one Predictor per options: its compiled programs are shared
def constant_velocity(
    pred_len: int = 12, num_samples: int = 1, velocity: str = "displacement"
) -> Predictor:
    """The deterministic constant-velocity model (``num_samples`` copies of one future);
    ``velocity``: ``"displacement"`` or ``"current"`` (module docstring)."""
    _check_velocity("cv", velocity)
    source = velocity

    def predict(params, key, history, valid, velocity=None):
        del params, key
        rate = _velocity_of(source, history, valid, velocity)
        future = extrapolate(history, rate, pred_len)
        return jnp.broadcast_to(future, (num_samples, *future.shape))

    needs = velocity == "current"
    return Predictor("cv", num_samples, pred_len, _no_params, predict, needs_velocity=needs)


@register("cvn")
@functools.lru_cache(maxsize=None)
def constant_velocity_noisy(
    pred_len: int = 12,
    num_samples: int = 20,
    angle_std_degrees: float = 25.0,
    angle_per: str = "agent",
    velocity: str = "displacement",
    rotate_about: str = "agent",
) -> Predictor:
    """Constant velocity with a Gaussian heading perturbation per sample (and per agent);
    ``velocity`` and ``rotate_about`` (``"agent"`` or ``"origin"``): module docstring."""
    if angle_per not in ("agent", "sample"):
        raise ValueError(f"cvn: angle_per must be 'agent' or 'sample', got {angle_per!r}")
    if rotate_about not in ("agent", "origin"):
        raise ValueError(f"cvn: rotate_about must be 'agent' or 'origin', got {rotate_about!r}")
    _check_velocity("cvn", velocity)
    angle_std = math.radians(angle_std_degrees)
    source = velocity

    def predict(params, key, history, valid, velocity=None):
        del params
        rate = _velocity_of(source, history, valid, velocity)
        agents = rate.shape[0] if angle_per == "agent" else 1
        angles = angle_std * jax.random.normal(key, (num_samples, agents))
        angles = jnp.broadcast_to(angles, (num_samples, rate.shape[0]))
        if rotate_about == "origin":
            future = extrapolate(history, jnp.broadcast_to(rate, angles.shape + (2,)), pred_len)
            return rotate(future, angles[:, None])  # (S, T, N, 2) about (0, 0)
        return extrapolate(history, rotate(rate, angles), pred_len)

    needs = velocity == "current"
    return Predictor("cvn", num_samples, pred_len, _no_params, predict, needs_velocity=needs)
