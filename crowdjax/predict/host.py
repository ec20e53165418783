"""Host predictors: a Python function over NumPy arrays (a PyTorch model, plain NumPy) as a
:class:`~crowdjax.predict.base.Predictor` of the batched closed loop.

The function sees a whole batch of trials at once::

    futures = function(history, observed, key_data)

* ``history``: ``(B, T, N, 2)`` float32 metres, the positions the predictor is given (the
  closed loop gives ``T = history_length`` positions on the 0.4 s grid, oldest first; the robot is
  agent 0);
* ``observed``: ``(B, T, N)`` bool, the per-step observed mask (a ``(N,)`` mask is broadcast to
  every step). An agent's observed steps that count are the run ending at the last step
  (:func:`crowdjax.predict.sgan.model.observed_suffix`); ``observed[:, -1]`` false: absent;
* ``key_data``: ``(B, K)`` uint32, the words of each trial's key for this prediction
  (``jax.random.key_data``; ``K = 2`` for JAX's default threefry keys);
* ``futures``: ``(B, num_samples, pred_len, N, 2)`` absolute metres, any floating dtype (cast to
  float32), or anything ``numpy.asarray`` turns into that (a CPU tensor without grad).

:func:`host_predictor` makes it a ``Predictor`` whose ``predict`` is one ``jax.pure_callback``
with ``vmap_method="broadcast_all"``: under the closed loop's ``vmap`` over trials
(:func:`crowdjax.rollout.run_trials`) the function is called once per prediction tick with the
whole batch (every weight setting's trials of one condition and chunk, ``B = W · chunk``), so a
PyTorch model runs batched on its own device. Under :func:`crowdjax.evaluate.evaluate`'s
``shard_map`` each device's chunk calls it on its own (``B`` = that chunk), from the device's
thread (the function may be called from two threads at once); under ``jax.distributed`` each
process calls it for its own chunks. Outside ``vmap`` (one trial) ``B = 1``; nested ``vmap``
axes are flattened into ``B``.

Reproducibility. Nothing random may come from global state: each trial's randomness comes from
its ``key_data`` row, which crowdjax derives from the seed and the trial index alone (at tick
``τ`` it is ``fold_in(trial_key, τ)``, the same key every JAX predictor gets), so the same seed
gives the same tables and the trials stay paired with the JAX predictors'. :func:`seeds` turns a
row into one 64-bit integer (threefry's two words ``(w0, w1)`` -> ``w0 · 2^32 + w1``, the key's
bits as they are), :func:`torch_generators` seeds one ``torch.Generator`` per trial with it
(``torch.Generator(device).manual_seed(seed)``): draw trial ``b``'s noise from generator ``b``.

Errors. The function's output is checked on the host at every call (its first call checks what
later calls repeat): a wrong shape or a non-floating dtype is a :class:`HostPredictorError` of one
line naming the predictor; a NaN or infinity in the futures of an agent observed at the last step
is one naming the predictor and the trial (its row ``b`` of the batch, the call's number and the
trial's key data; in :func:`crowdjax.evaluate.evaluate`'s batches row ``b`` is weight setting
``b // chunk`` and the condition's trial ``chunk_begin + b % chunk``). Non-finite futures of
absent agents (meaningless by the interface) are replaced by the agent's last position so that
they cannot reach a plan. The error is raised in the
callback: the compiled program stops at that tick, in ``jit``, ``lax.scan``/``while_loop`` and
``shard_map`` alike (a device flag would need the Predictor's output to grow; ``checkify`` would
need every entry point wrapped in ``checkify.checkify``). JAX reports a failed callback as a
``JaxRuntimeError`` (or a ``ValueError``) whose text holds the error's line; :func:`host_errors`
(around :func:`crowdjax.evaluate.evaluate`'s chunks already) re-raises it as the one-line
``HostPredictorError``, and JAX's log of the callback's traceback is left out for these errors.

A host predictor has no JAX parameters (``init`` returns ``{}``): its weights live in the
function's own objects (a torch module), outside the compiled program. Build each one once (the
compiled closed loop is cached per ``Predictor``: :func:`register_host` registers a cached
factory). Compiled programs holding a host callback are not written to JAX's persistent
compilation cache (JAX refuses them), so a new process compiles them again.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.predict.base import Predictor, register, step_mask

HostFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]


class HostPredictorError(ValueError):
    """A host predictor's function returned something the closed loop cannot use."""


_PENDING: list[HostPredictorError] = []  # the errors raised inside callbacks, newest last
_PENDING_LOCK = threading.Lock()


class _QuietHostErrors(logging.Filter):
    """Drops JAX's log record of a failed callback (a traceback on stderr) where the failure
    is a :class:`HostPredictorError`: the error itself is raised, in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], HostPredictorError))


logging.getLogger("jax._src.callback").addFilter(_QuietHostErrors())


def key_words(key: jax.Array) -> jax.Array:
    """The uint32 words ``(..., K)`` of a typed key (``jax.random.key``) or a raw uint32 key
    (``jax.random.PRNGKey``, returned as it is)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return jnp.asarray(key, jnp.uint32)


def seeds(key_data: np.ndarray) -> np.ndarray:
    """One 64-bit seed per trial ``(B,)`` uint64 of key data ``(B, K)`` uint32: with ``K = 2``
    (threefry) ``w0 · 2^32 + w1``; other widths through ``numpy.random.SeedSequence(words)``."""
    words = np.asarray(key_data, np.uint32)
    if words.ndim != 2:
        raise ValueError(f"key_data must be (B, K) uint32, got shape {words.shape}")
    if words.shape[1] == 2:
        return (words[:, 0].astype(np.uint64) << np.uint64(32)) | words[:, 1].astype(np.uint64)
    return np.asarray(
        [np.random.SeedSequence(row.tolist()).generate_state(1, np.uint64)[0] for row in words],
        np.uint64,
    )


def torch_generators(key_data: np.ndarray, device: Any = "cpu") -> list:
    """One ``torch.Generator`` per trial on ``device``, seeded with :func:`seeds`."""
    import torch

    return [torch.Generator(device=device).manual_seed(int(seed)) for seed in seeds(key_data)]


def _one_line(text: str) -> str:
    return " ".join(text.split())


class _HostCall:
    """The callback: flattens the batch axes, calls the function, checks what it returned."""

    def __init__(self, name: str, function: HostFunction, num_samples: int, pred_len: int):
        self.name, self.function = name, function
        self.num_samples, self.pred_len = num_samples, pred_len
        self.calls = 0
        self._lock = threading.Lock()

    def __call__(self, history: np.ndarray, observed: np.ndarray, key_data: np.ndarray):
        with self._lock:
            self.calls += 1
            call = self.calls
        batch_axes = history.shape[:-3]
        size = math.prod(batch_axes)
        steps, agents = history.shape[-3:-1]
        history = np.ascontiguousarray(history.reshape(size, steps, agents, 2), np.float32)
        observed = np.ascontiguousarray(observed.reshape(size, steps, agents), bool)
        key_data = np.ascontiguousarray(key_data.reshape(size, -1), np.uint32)
        futures = self._checked(self.function(history, observed, key_data), size, agents)
        self._check_finite(futures, history, observed, key_data, call)
        return futures.reshape(*batch_axes, *futures.shape[1:])

    def _fail(self, message: str):
        error = HostPredictorError(_one_line(f"host predictor {self.name!r}: {message}"))
        with _PENDING_LOCK:
            _PENDING.append(error)
        raise error

    def _checked(self, output, size: int, agents: int) -> np.ndarray:
        expected = (size, self.num_samples, self.pred_len, agents, 2)
        try:
            futures = np.asarray(output)
        except Exception as error:  # noqa: BLE001  (whatever the function returned)
            futures = None
            reason = f"{type(output).__name__} ({type(error).__name__}: {error})"
        else:
            reason = f"shape {futures.shape} dtype {futures.dtype}"
        if (
            futures is None
            or futures.shape != expected
            or not np.issubdtype(futures.dtype, np.floating)
        ):
            self._fail(
                f"its function returned {reason}; expected a floating array of shape {expected} "
                f"(batch, num_samples={self.num_samples}, pred_len={self.pred_len}, "
                f"agents={agents}, 2)"
            )
        return np.array(futures, np.float32)  # a copy: the absent agents' values may change

    def _check_finite(self, futures, history, observed, key_data, call: int) -> None:
        bad = ~np.isfinite(futures).all(axis=(1, 2, 4))  # (B, N)
        if not bad.any():
            return
        present = observed[:, -1]
        broken = bad & present
        if broken.any():
            trial, agent = map(int, np.argwhere(broken)[0])
            self._fail(
                f"NaN or infinity in its output for trial {trial} of the batch of "
                f"{len(futures)} (agent {agent}; {int(broken.any(axis=1).sum())} trials "
                f"affected) at call {call}; that trial's key data "
                f"{key_data[trial].tolist()}"
            )
        absent = bad & ~present  # meaningless futures: made finite, never planned on
        last = np.broadcast_to(history[:, None, None, -1], futures.shape)
        mask = absent[:, None, None, :, None] & ~np.isfinite(futures)
        futures[mask] = last[mask]


def host_predictor(name: str, function: HostFunction, num_samples: int, pred_len: int) -> Predictor:
    """A Predictor that calls ``function(history, observed, key_data)`` on the host, once per
    call for a whole batch (module docstring). ``num_samples`` and ``pred_len`` fix its
    output's shape ``(B, num_samples, pred_len, N, 2)``."""
    for field, value in (("num_samples", num_samples), ("pred_len", pred_len)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"host predictor {name!r}: {field} must be a positive integer")
    host_call = _HostCall(name, function, num_samples, pred_len)

    def predict(params, key, history, valid):
        del params
        if history.ndim != 3 or history.shape[-1] != 2:
            raise ValueError(f"{name}: history must be (T, N, 2), got shape {history.shape}")
        steps, agents = history.shape[:2]
        observed = step_mask(jnp.asarray(valid, bool), steps)
        result = jax.ShapeDtypeStruct((num_samples, pred_len, agents, 2), jnp.float32)
        with jax.named_scope(f"host_{name}"):
            return jax.pure_callback(
                host_call,
                result,
                jnp.asarray(history, jnp.float32),
                observed,
                key_words(key),
                vmap_method="broadcast_all",
            )

    return Predictor(name, num_samples, pred_len, _no_params, predict)


def _no_params(key: jax.Array):
    del key
    return {}


def register_host(name: str, num_samples: int, pred_len: int):
    """Decorator: register ``function`` (module docstring) as the host predictor ``name``
    (``crowdjax.predict.get_predictor(name)``, ``--predictors name``), built once; returns the
    function unchanged. A predictor with options (a ``pred_len`` of the profile's wiring)
    registers its own factory with :func:`crowdjax.predict.register` calling
    :func:`host_predictor`."""

    def decorator(function: HostFunction) -> HostFunction:
        @register(name)
        @functools.lru_cache(maxsize=None)
        def factory(**options) -> Predictor:
            if options:
                raise ValueError(
                    f"host predictor {name!r} takes no options, got {', '.join(sorted(options))}"
                )
            return host_predictor(name, function, num_samples, pred_len)

        return function

    return decorator


@contextlib.contextmanager
def host_errors():
    """Re-raise a host predictor's error that stopped a compiled program (a ``JaxRuntimeError``
    whose text holds it) as the one-line :class:`HostPredictorError` it was."""
    with _PENDING_LOCK:
        _PENDING.clear()
    try:
        yield
    except HostPredictorError:
        raise
    except Exception as error:  # JAX's report: a JaxRuntimeError, or a ValueError of its text
        text = str(error)
        with _PENDING_LOCK:
            found = [e for e in _PENDING if str(e) in text]
            _PENDING.clear()
        if found:
            raise found[-1] from None
        raise
