"""Suite-wide fixtures: the data folder, one compilation cache per session, shared predictors,
one tiny Social-GAN training.

Compiled programs are shared between tests in two ways:

* a persistent JAX compilation cache in a folder made fresh for each session (removed at the end;
  one for all of the session's pytest-xdist workers), so that a program compiled by one test (or one
  ``crowdjax`` command run in-process, or a subprocess of the suite) is read back, not recompiled,
  by every later one with the same program. Fresh per session: timings and results never depend on
  what an earlier run left behind, and nothing is written under ``~/.cache``.
  ``CROWDJAX_TEST_JAX_CACHE=DIR`` keeps the cache in ``DIR`` instead (reused across runs, for quick
  local iterations).
* the session-scoped predictors below: ``crowdjax.evaluate`` caches its jitted batch per
  predictor, config and devices (``make_device_batch``), and a CV or CVN predictor built twice
  is two different keys; calls with the same shapes (trials per chunk, conditions, weight
  settings) then run one compilation (test_rollout's ``cv_trials``).

Tests that are long (end-to-end command runs, trainings, second processes, whole algorithms op
by op, programs no default test shares) are marked ``slow``: the default run leaves them out,
``-m slow`` runs them (pyproject.toml).
"""

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "eth_ucy"
# The authors' S-GAN checkpoint (not part of crowdjax): the released profile finds it through
# $CROWDJAX_RELEASED_CHECKPOINT (crowdjax.profiles.released_checkpoint).
AUTHORS_CHECKPOINT = (
    Path(__file__).resolve().parents[1].parent / "shared/models/pred2nav_sgan_eth/sgan.pt"
)
if AUTHORS_CHECKPOINT.is_file():
    os.environ.setdefault("CROWDJAX_RELEASED_CHECKPOINT", str(AUTHORS_CHECKPOINT))
_SESSION_CACHE: list[str] = []  # the cache folder this session made (and removes)


def pytest_configure(config):
    cache = os.environ.get("CROWDJAX_TEST_JAX_CACHE")
    if not cache:
        cache = tempfile.mkdtemp(prefix="crowdjax-test-jax-cache-")
        _SESSION_CACHE.append(cache)
        # pytest-xdist's workers start after this and inherit the environment: one cache for
        # all of them (a worker reading an entry another is still writing warns and compiles).
        os.environ["CROWDJAX_TEST_JAX_CACHE"] = cache
    # One JAX CPU device for the suite and its subprocesses (`crowdjax run` would otherwise
    # make one per core, compiling each program for a second device count: minutes of CI);
    # tests/test_devices.py runs several devices explicitly.
    from crowdjax.cli import use_compilation_cache, use_cpu_devices

    use_cpu_devices(1)
    # Every crowdjax command, in-process or a subprocess, reads CROWDJAX_JAX_CACHE
    # (crowdjax.cli.use_compilation_cache): the same folder for all of them.
    os.environ["CROWDJAX_JAX_CACHE"] = cache
    use_compilation_cache()
    # The rates the commands keep for their time estimates (crowdjax.rates): beside that
    # cache, not in the user's.
    os.environ["CROWDJAX_RATES"] = os.path.join(cache, "rates.json")


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject.toml): one worker per core, at most 4 (each worker imports JAX and
    compiles the programs its tests need; its memory is the suite's again)."""
    from crowdjax.cli import cpu_cores

    return min(cpu_cores(), 4)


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
    session, so that the batches compiled for it (``make_device_batch``) are shared between
    tests."""
    from crowdjax.predict import get_predictor

    built = {}

    def get(name: str, **options):
        key = (name, tuple(sorted(options.items())))
        if key not in built:
            built[key] = get_predictor(name, **options)
        return built[key]

    return get


# --- a tiny Social-GAN training, shared by test_sgan and test_train_resume ----------------------


def write_tiny_scene(root: Path) -> Path:
    """A tiny synthetic eth split in the Social-GAN text format (3 people walking straight)."""
    rng = np.random.default_rng(0)
    for split, frames in (("train", 60), ("val", 26), ("test", 26)):
        rows = []
        for person in range(3):
            start, velocity = rng.normal(0, 2, 2), rng.normal(0, 0.3, 2)
            for frame in range(frames):
                x, y = start + frame * velocity
                rows.append(f"{frame * 10}\t{person + 1}.0\t{x:.3f}\t{y:.3f}")
        folder = root / "eth" / split
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "synthetic.txt").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    """The ETH/UCY folder of :func:`write_tiny_scene` (read-only to tests)."""
    return write_tiny_scene(tmp_path_factory.mktemp("tiny_eth_ucy"))


@pytest.fixture(scope="session")
def tiny_train_config(tiny_scene):
    """A ``TrainConfig`` of a tiny model on ``tiny_scene``: 3 epochs of 4 batches of 8."""
    from crowdjax.predict.sgan.model import SGANConfig
    from crowdjax.predict.sgan.train import TrainConfig

    model = SGANConfig(
        embedding_dim=4,
        encoder_h_dim=8,
        decoder_h_dim=8,
        mlp_dim=8,
        bottleneck_dim=4,
        pool_hidden_dim=16,
        noise_dim=2,
        discriminator_h_dim=8,
    )
    return TrainConfig(
        scene="eth",
        data_dir=str(tiny_scene),
        model=model,
        batch_size=8,
        best_k=2,
        num_epochs=3,
        seed=5,
        log_every=1,
        g_learning_rate=1e-3,
        max_train_windows=32,
        max_val_windows=16,
    )


@pytest.fixture(scope="session")
def tiny_training(tiny_train_config, tmp_path_factory) -> Path:
    """The folder of one uninterrupted in-process training of ``tiny_train_config`` (12
    batches). Read-only to tests: copy it to change it."""
    from crowdjax.predict.sgan.train import train_and_evaluate

    workdir = tmp_path_factory.mktemp("tiny_training")
    result = train_and_evaluate(tiny_train_config, workdir, progress=False)
    assert result["status"] == "finished" and result["batches_done"] == 12
    return workdir
