"""The Predictor interface: a pair of pure functions, found by name in a registry.

A predictor maps an observed history of every agent in one scene to ``num_samples`` sampled
futures of every agent::

    params = load_params(predictor, checkpoint, key)  # predictor.init(key) without a checkpoint
    futures = predictor.predict(params, key, history, valid)

Shapes (time-first, one scene; add batch axes with ``vmap``):

* ``history``: ``(obs_len, N, 2)`` metres, absolute positions on the predictor's time grid
  (0.4 s for ETH/UCY and the predictors of the study), oldest first.
* ``valid``: ``(N,)`` bool, or ``(obs_len, N)`` bool per history step (a growing history: an
  agent's observed steps are a suffix ending now; the unobserved ones are ignored). Padded
  agents (``valid[-1]`` false) are ignored and never change real agents' results.
* ``futures``: ``(num_samples, pred_len, N, 2)`` metres, absolute positions at the
  ``pred_len`` steps after the last observation.

``num_samples`` and ``pred_len`` are static and fixed when the predictor is built, so every
predictor is jit- and vmap-able. ``params`` is a pytree (empty for constant-velocity models,
network weights for S-GAN); it is passed, never closed over. A predictor holds only static
structure and pure functions (no arrays), so it is hashable and one compiled batch serves
every checkpoint of a shape (:func:`crowdjax.evaluate.make_device_batch` keys on it).

Where the parameters come from, in one place (:func:`load_params`):

* ``init(key) -> params``: fresh parameters of the predictor's structure (none for CV, an
  oracle's default level, random weights of an S-GAN's config);
* ``load(checkpoint) -> params``, where set (``needs_checkpoint``): the trained weights of a
  checkpoint (a folder, a file or a loaded object). The factory that builds such a predictor
  reads only the checkpoint's model config (its structure); the caller loads the weights with
  the same checkpoint.

Two static flags (``NamedTuple`` defaults, so a predictor built without them has neither):

* ``needs_future``: the predictor is also given what is known of the future (an oracle,
  :mod:`crowdjax.predict.oracle`)::

      futures = predictor.predict(params, key, history, valid, future, known)

  with ``future (pred_len, N, 2)`` metres, each agent's true position at the ``pred_len`` grid
  steps, and ``known (pred_len, N)`` bool, where it is determined without the robot (the
  closed loop computes them, :func:`crowdjax.sim.future.known_future`; the robot, agent 0, is
  never known). Positions where ``known`` is false are meaningless.
* ``per_setting_params``: ``params`` has a leading axis ``(W,)`` aligned with the MPC weight
  settings of a batch (:func:`crowdjax.evaluate.evaluate`): setting ``w`` runs with
  ``params[w]``, so a sweep over a predictor's parameters (an oracle's error dial) is one
  batched call like a weight sweep, and a new value never recompiles. Set it on a built
  predictor with ``predictor._replace(per_setting_params=True)``.
* ``needs_velocity``: the predictor is also given every agent's current velocity, as the
  simulator holds it (not a displacement of the history; the authors' released CV and CVN
  extrapolate it, :mod:`crowdjax.predict.constant_velocity`)::

      futures = predictor.predict(params, key, history, valid, velocity=velocity)

  with ``velocity (N, 2)`` in metres per step of the predictor's grid (the velocity in m/s
  times the grid's step, so that it adds to positions like a history displacement); after
  ``future, known`` where ``needs_future`` too.
* ``needs_map``: the predictor is also given the scene's static map (walls, pillars)::

      futures = predictor.predict(params, key, history, valid, obstacles=obstacles)

  with ``obstacles`` a :class:`crowdjax.sim.obstacles.Obstacles` (``V`` padded edges; its
  ``valid`` marks the real ones, :func:`crowdjax.sim.obstacles.clearance` measures distances)
  or None on an open floor; keyword, beside ``velocity=`` where ``needs_velocity`` too. CV,
  CVN and S-GAN do not ask for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from crowdjax.registry import Registry


def step_mask(valid: jax.Array, obs_len: int) -> jax.Array:
    """``valid`` as a per-step mask ``(obs_len, N)`` (a ``(N,)`` mask: every step observed)."""
    if valid.ndim == 1:
        return jnp.broadcast_to(valid[None], (obs_len, valid.shape[0]))
    return valid


class Predictor(NamedTuple):
    """A motion predictor: ``init(key) -> params``; ``load(checkpoint) -> params`` where it has
    trained weights; ``predict(params, key, history, valid)`` (``..., future, known)`` where
    ``needs_future``; module docstring). Static structure and pure functions only: hashable."""

    name: str
    num_samples: int
    pred_len: int
    init: Callable[[jax.Array], Any]
    predict: Callable[..., jax.Array]
    per_setting_params: bool = False  # params carry a leading (W,) axis, one per setting
    needs_future: bool = False  # predict also takes (future, known)
    needs_velocity: bool = False  # predict also takes velocity= (N, 2), metres per grid step
    needs_map: bool = False  # predict also takes obstacles= (the static map, or None)
    load: Callable[[Any], Any] | None = None  # checkpoint -> params; None: params are init(key)

    @property
    def needs_checkpoint(self) -> bool:
        """Its parameters are a checkpoint's weights (``load``), not ``init(key)``'s."""
        return self.load is not None


def load_params(predictor: Predictor, checkpoint: Any, key: jax.Array | None) -> Any:
    """The parameters ``predictor`` runs with: ``predictor.load(checkpoint)`` where it loads
    a checkpoint and one is given, else ``predictor.init(key)`` (a predictor without trained
    weights ignores ``checkpoint``; an S-GAN without one gets random weights)."""
    if predictor.load is not None and checkpoint is not None:
        return predictor.load(checkpoint)
    return predictor.init(key)


PREDICTORS = Registry("predictor")  # name -> factory(**options) -> Predictor


def register(name: str):
    """Decorator: register a factory ``factory(**options) -> Predictor`` under ``name`` (a name
    registered twice is a :class:`~crowdjax.registry.RegistryError` naming both modules)."""
    return PREDICTORS.decorator(name)


def available() -> list[str]:
    """Names of the registered predictors."""
    return sorted(PREDICTORS.names())


def get_predictor(name: str, **options) -> Predictor:
    """Build the predictor registered as ``name`` (e.g. ``cv``, ``cvn``, ``sgan-20``)."""
    return PREDICTORS.get(name)(**options)
