"""A constant-velocity Kalman filter as a crowdjax predictor (``kf``).

Per agent, the state ``s = [p, v]`` (metres, metres per grid step) follows the constant-velocity
model ``s' = F s + w`` with ``F = [[I, I], [0, I]]`` (one grid step) and white-noise acceleration
``w ~ N(0, q Q)``, ``Q = [[I/3, I/2], [I/2, I]]``; the observed position is ``z = p + e``,
``e ~ N(0, r I)``. The filter starts at the agent's first observed position with zero velocity
and covariance ``diag(r, r, 1, 1)``, runs over the observed history (steps an agent was not
seen are predictions only), then extrapolates ``pred_len`` steps. With one sample the future is
the mean (CV with a smoothed velocity); with ``K`` samples each is a straight line from a state
drawn from the filter's posterior ``N(s, P)`` (``s_k + chol(P) eps``, ``eps ~ N(0, I)``), so the
spread grows with the velocity's uncertainty.

``params = {"process_noise": q, "measurement_noise": r}`` (m² per step³, m²): parameters, not
options, so a sweep of them is one compiled program
(``crowdjax sweep --grid predictor.process_noise=0.001,0.01,0.1``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from crowdjax.predict import Predictor, register
from crowdjax.predict.base import step_mask


def _matrices(q: jax.Array, r: jax.Array):
    eye = jnp.eye(2)
    transition = jnp.block([[eye, eye], [jnp.zeros((2, 2)), eye]])
    noise = q * jnp.block([[eye / 3, eye / 2], [eye / 2, eye]])
    observe = jnp.block([eye, jnp.zeros((2, 2))])
    return transition, noise, observe, r * eye


def filter_agent(positions: jax.Array, seen: jax.Array, q: jax.Array, r: jax.Array):
    """The posterior ``(s (4,), P (4, 4))`` after the observed ``positions (T, 2)`` where
    ``seen (T,)``; an agent never seen keeps a zero state."""
    transition, noise, observe, measurement = _matrices(q, r)
    first = jnp.argmax(seen)
    state = jnp.concatenate([positions[first], jnp.zeros(2)])
    covariance = jnp.diag(jnp.stack([r, r, 1.0, 1.0]))

    def step(carry, inputs):
        state, covariance = carry
        z, observed, index = inputs
        predicted = transition @ state
        predicted_cov = transition @ covariance @ transition.T + noise
        innovation = z - observe @ predicted
        gain_cov = observe @ predicted_cov @ observe.T + measurement
        gain = predicted_cov @ observe.T @ jnp.linalg.inv(gain_cov)
        updated = predicted + gain @ innovation
        updated_cov = (jnp.eye(4) - gain @ observe) @ predicted_cov
        after = index > first  # the first observation is the initial state
        new_state = jnp.where(after & observed, updated, jnp.where(after, predicted, state))
        new_cov = jnp.where(
            after & observed, updated_cov, jnp.where(after, predicted_cov, covariance)
        )
        return (new_state, new_cov), None

    steps = jnp.arange(positions.shape[0])
    (state, covariance), _ = jax.lax.scan(step, (state, covariance), (positions, seen, steps))
    return state, covariance


@register("kf")
@functools.lru_cache(maxsize=None)
def kalman(pred_len: int = 12, num_samples: int = 20) -> Predictor:
    """The Kalman-filter predictor (module docstring): ``num_samples`` futures of ``pred_len``
    grid steps."""

    def init(key):
        del key
        return {"process_noise": jnp.asarray(0.01), "measurement_noise": jnp.asarray(0.0025)}

    def predict(params, key, history, valid):
        seen = step_mask(valid, history.shape[0])  # (T, N)
        q, r = params["process_noise"], params["measurement_noise"]
        states, covariances = jax.vmap(filter_agent, in_axes=(1, 1, None, None))(
            history, seen, q, r
        )  # (N, 4), (N, 4, 4)
        if num_samples == 1:
            draws = states[None]
        else:
            root = jnp.linalg.cholesky(covariances + 1e-9 * jnp.eye(4))  # (N, 4, 4)
            eps = jax.random.normal(key, (num_samples, *states.shape))
            draws = states[None] + jnp.einsum("nij,knj->kni", root, eps)
        steps = jnp.arange(1, pred_len + 1, dtype=history.dtype)
        futures = draws[:, None, :, :2] + steps[None, :, None, None] * draws[:, None, :, 2:]
        return futures.astype(history.dtype)  # (K, pred_len, N, 2)

    return Predictor("kf", num_samples, pred_len, init, predict)
