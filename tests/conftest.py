"""Suite-wide fixtures: the data folder, one compilation cache per session, shared predictors.

Compiled programs are shared between tests in two ways:

* a persistent JAX compilation cache in a folder made fresh for each session (removed at the
  end), so that a program compiled by one test (or one ``crowdjax`` command run in-process, or
  a subprocess of the suite) is read back, not recompiled, by every later one with the same
  program. Fresh per session: timings and results never depend on what an earlier run left
  behind, and nothing is written under ``~/.cache``. ``CROWDJAX_TEST_JAX_CACHE=DIR`` keeps the
  cache in ``DIR`` instead (reused across runs, for quick local iterations).
* the session-scoped predictors below: ``crowdjax.evaluate.make_batch`` caches its jitted batch
  per (predictor, config), and a predictor built twice is two different keys.
"""

import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "eth_ucy"
_SESSION_CACHE: list[str] = []  # the cache folder this session made (and removes)


def pytest_configure(config):
    cache = os.environ.get("CROWDJAX_TEST_JAX_CACHE")
    if not cache:
        cache = tempfile.mkdtemp(prefix="crowdjax-test-jax-cache-")
        _SESSION_CACHE.append(cache)
    # The `train` command (crowdjax.predict.sgan.train.configure_jax) and the suite's
    # subprocesses read CROWDJAX_JAX_CACHE: the same folder for all of them.
    os.environ["CROWDJAX_JAX_CACHE"] = cache
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)  # configure_jax's


def pytest_unconfigure(config):
    for cache in _SESSION_CACHE:
        shutil.rmtree(cache, ignore_errors=True)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The real ETH/UCY folder: $CROWDJAX_DATA, else ../shared/datasets/eth_ucy."""
    path = Path(os.environ.get("CROWDJAX_DATA", DEFAULT_DATA))
    if not (path / "eth").is_dir():
        pytest.skip(f"ETH/UCY data not found at {path} (set CROWDJAX_DATA)")
    return path


@pytest.fixture(scope="session")
def shared_predictor():
    """``shared_predictor(name, **options)``: one predictor per name and options for the whole
    session, so that the batches compiled for it (``make_batch``) are shared between tests."""
    from crowdjax.predict import get_predictor

    built = {}

    def get(name: str, **options):
        key = (name, tuple(sorted(options.items())))
        if key not in built:
            built[key] = get_predictor(name, **options)
        return built[key]

    return get
