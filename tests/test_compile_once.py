"""One compilation per predictor kind and trial shape, whatever the seed, checkpoint or weights."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import crowdjax.rollout
from crowdjax.cli import StudyProgress, compilation_cache_folder
from crowdjax.evaluate import _batch, condition_ids, evaluate, make_device_batch, stack_weights
from crowdjax.predict import get_predictor, load_params
from crowdjax.profiles import get_profile
from crowdjax.rates import RateBook
from crowdjax.request import study_params

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"


@pytest.mark.slow  # compiles the study's S-GAN closed loop (no other default test does)
def test_a_second_checkpoint_seed_and_weights_reuse_the_compiled_study():
    profile = get_profile("crowdjax")
    config = profile.trial_config("sgan-1", True)
    base = profile.wiring("sgan-1").weights
    checkpoints = {name: str(CHECKPOINTS / f"sgan_{name}") for name in ("eth", "hotel")}
    eth = get_predictor("sgan-1", checkpoint=checkpoints["eth"])
    hotel = get_predictor("sgan-1", checkpoint=checkpoints["hotel"])
    assert eth == hotel and hash(eth) == hash(hotel)  # one key: the weights are params
    batch = make_device_batch(eth, config, tuple(jax.devices()))
    assert make_device_batch(hotel, config, tuple(jax.devices())) is batch

    def run(scene, seed, weights):
        predictor = {"eth": eth, "hotel": hotel}[scene]
        params = load_params(predictor, checkpoints[scene], None)
        return jax.device_get(
            evaluate(
                predictor, params, 2, ["cooperative"], stack_weights([weights]),
                config, study_params(profile), seed=seed,
            )
        )  # fmt: skip

    first = run("eth", 0, base)
    compiled = batch._cache_size()
    other_model = run("hotel", 0, base)
    other_seed = run("eth", 7, base)
    other_weights = run("eth", 0, base.replace(goal=0.1 * base.goal))
    assert batch._cache_size() == compiled  # no new compilation
    # ... and each of them was used: the online errors (or the paths) change.
    assert not np.array_equal(first.ade, other_model.ade)
    assert not np.array_equal(first.safety, other_seed.safety)
    assert not np.array_equal(first.path_length, other_weights.path_length)


def _counting_ticks(monkeypatch) -> list:
    """Replace the closed loop's tick with one that counts how often it is traced."""
    traced, tick = [], crowdjax.rollout._tick

    def counted(*args, **kwargs):
        traced.append(1)
        return tick(*args, **kwargs)

    monkeypatch.setattr(crowdjax.rollout, "_tick", counted)
    return traced


def test_a_closed_loop_traces_its_tick_once(monkeypatch):
    """The records' shapes and the tick loop's body come from one trace of the tick (the
    tick is most of a program's tracing time)."""
    traced = _counting_ticks(monkeypatch)
    profile = get_profile("crowdjax")
    predictor = get_predictor("cvn")
    batch = _batch(predictor, profile.trial_config("cvn", True))  # the unjitted, uncached batch
    weights = stack_weights([profile.wiring("cvn").weights])
    arguments = (np.arange(2), condition_ids(["cooperative"]), weights, study_params(profile))
    jax.eval_shape(batch, {}, jax.random.key(0), *arguments)
    assert len(traced) == 1


@pytest.mark.slow  # a process of its own with two CPU devices
def test_a_one_chunk_request_on_two_devices_traces_one_program():
    """A request of one chunk runs on one of two devices; the check that its results fit in
    memory uses that program too: the tick is traced once in all."""
    script = textwrap.dedent(
        """
        import jax, crowdjax.rollout
        from crowdjax.evaluate import evaluate, stack_weights
        from crowdjax.predict import get_predictor, load_params
        from crowdjax.profiles import get_profile
        from crowdjax.request import study_params
        traced, tick = [], crowdjax.rollout._tick
        crowdjax.rollout._tick = lambda *a, **k: traced.append(1) or tick(*a, **k)
        profile = get_profile("crowdjax")
        weights = stack_weights([profile.wiring("cv").weights])
        evaluate(get_predictor("cv"), {}, 2, ["cooperative"], weights,
                 profile.trial_config("cv", True), study_params(profile))
        print(len(jax.devices()), len(traced))
        """
    )
    environment = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run(
        [sys.executable, "-c", script], env=environment, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["2", "1"]


def test_evaluate_reports_when_its_compilation_ends():
    """``progress(0)`` once the program is compiled, before the first chunk's trials (3 trials
    in chunks of 2); a request whose chunks are all stored compiles nothing and reports no 0."""
    profile = get_profile("crowdjax")
    predictor, config = get_predictor("cv"), profile.trial_config("cv", True)
    weights = stack_weights([profile.wiring("cv").weights])

    class Store(dict):
        def load(self, begin, like):
            return self.get(begin)

        def save(self, begin, result):
            self[begin] = result

    def run(store):
        reports = []
        evaluate(
            predictor, {}, 3, ["cooperative"], weights, config, study_params(profile),
            progress=reports.append, store=store, chunk_trials=2,
        )  # fmt: skip
        return reports

    store = Store()
    assert run(store) == [0, 2, 1]
    assert run(store) == [2, 1]


def test_the_study_progress_counts_the_running_apart_from_compilation(capsys):
    """The line a label ends with: its computed trials, their rate, and its compile time; a label
    whose chunks were all read back says so."""
    progress = StudyProgress(RateBook(None, "this machine"))
    for done in (0, 0, 2, 4):  # begins, compiled, two chunks
        progress("cv", done, 4)
    for done in (0, 2, 2, 4):  # begins, one chunk read back, compiled, one chunk
        progress("cvn", done, 4)
    for done in (0, 2, 4):  # every chunk read back
        progress("sgan-1", done, 4)
    lines = [line for line in capsys.readouterr().err.splitlines() if ": " in line]
    ended = [line for line in lines if "trials in" in line or "read back" in line]
    assert ended[0].startswith("cv: 4 trials in ") and ended[0].endswith(" s of compilation")
    assert ended[1].startswith("cvn: 2 trials in ")
    assert ended[2] == "sgan-1: 4 trials, read back from earlier chunks"


def test_the_compilation_cache_folder_comes_from_the_environment():
    assert compilation_cache_folder({}) == os.path.expanduser("~/.cache/crowdjax/jax")
    assert compilation_cache_folder({"CROWDJAX_JAX_CACHE": "~/elsewhere"}) == os.path.expanduser(
        "~/elsewhere"
    )
    for off in ("off", "OFF", "", " "):
        assert compilation_cache_folder({"CROWDJAX_JAX_CACHE": off}) is None


@pytest.mark.slow  # two `crowdjax run` processes
def test_a_second_command_with_another_seed_reads_its_programs_from_the_cache(tmp_path):
    """The second run (another seed) adds nothing to the compilation cache: every program it
    compiled the first time (those that take a second or more) is read back, not compiled."""
    cache = tmp_path / "cache"
    environment = dict(os.environ, CROWDJAX_JAX_CACHE=str(cache))

    def run(seed: int) -> set[str]:
        argv = [
            sys.executable, "-m", "crowdjax.cli", "run", "--smoke", "--trials", "2",
            "--predictors", "cv", "--conditions", "cooperative", "--seed", str(seed),
            "--out", str(tmp_path / f"seed_{seed}"),
        ]  # fmt: skip
        done = subprocess.run(argv, env=environment, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        return {path.name for path in cache.iterdir()}

    first = run(1)
    assert any(name.startswith("jit_") for name in first), first
    assert run(2) == first
