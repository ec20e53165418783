"""Host predictors (crowdjax.predict.host): one call per prediction tick for the whole batch, the
same trials as the JAX predictor they compute, chunks, resume and devices, one-line errors; the
PyTorch Social GAN against the Flax port and the PyTorch plugin example (slow)."""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.config import MpcWeights, StudyParams, WorldConfig
from crowdjax.evaluate import evaluate, scene_and_key, stack_weights
from crowdjax.predict.host import (
    HostPredictorError,
    host_errors,
    host_predictor,
    key_words,
    seeds,
)
from crowdjax.rollout import TrialConfig, run_trials
from crowdjax.sim.scenarios import CONDITIONS

REPOSITORY = Path(__file__).resolve().parents[1]
EXAMPLES = REPOSITORY / "examples" / "torch_predictor"
AUTHORS_PT = REPOSITORY.parent / "shared" / "models" / "pred2nav_sgan_eth" / "sgan.pt"

# The shapes of tests/test_rollout.py's cv_trials: CV's closed loop is the program it compiles.
CONFIG = TrialConfig(world=WorldConfig(num_steps=88))
CONDITION_NAMES = ["cooperative", "aggressive", "distracted"]
WEIGHTS = stack_weights(
    [MpcWeights(danger=64.0, personal_space=0.0, consistency=1.0), MpcWeights(danger=4.0)]
)
NUM_TRIALS, CHUNK = 3, 2  # two chunks: trials 0-1 and 2 (padded)


def load_module(path: Path):
    """A module of examples/ by its file (the name crowdjax.plugins gives a plugin file)."""
    name = f"crowdjax_plugin_{path.stem}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


class HostCV:
    """CV written in NumPy over a batch: ``x[-1] + t (x[-1] - x[-2])`` where both are observed.
    Records each call's batch size; ``poison = (call, trial)`` puts a NaN there."""

    def __init__(self, pred_len: int = 12):
        self.pred_len, self.batches, self.poison = pred_len, [], None

    def __call__(self, history, observed, key_data):
        self.batches.append(history.shape[0])
        both = observed[:, -1] & observed[:, -2]
        velocity = np.where(both[..., None], history[:, -1] - history[:, -2], 0.0)
        steps = np.arange(1, self.pred_len + 1, dtype=np.float32)[None, :, None, None]
        futures = (history[:, -1][:, None] + steps * velocity[:, None])[:, None]
        if self.poison is not None and len(self.batches) == self.poison[0]:
            futures[self.poison[1], 0, 3, 0] = np.nan  # the robot's future: always present
        return futures


@functools.lru_cache(maxsize=None)
def host_cv_predictor():
    """One host CV for the module (its compiled closed loop is shared by the tests)."""
    function = HostCV()
    return host_predictor("host-cv", function, 1, 12), function


class DictStore:
    """A :class:`crowdjax.evaluate.ChunkStore` in memory."""

    def __init__(self, chunks=None):
        self.chunks = dict(chunks or {})

    def load(self, begin, like):
        return self.chunks.get(begin)

    def save(self, begin, result):
        self.chunks[begin] = result


def host_cv_run(store=None):
    predictor, function = host_cv_predictor()
    start = len(function.batches)
    result = evaluate(
        predictor, {}, NUM_TRIALS, CONDITION_NAMES, WEIGHTS, CONFIG, store=store, chunk_trials=CHUNK
    )
    return jax.device_get(result), function.batches[start:]


@pytest.fixture(scope="module")
def host_cv_trials():
    store = DictStore()
    result, batches = host_cv_run(store)
    return result, batches, store


def assert_same_trials(left, right, atol: float):
    """Navigation outcomes equal; every float metric within ``atol`` (NaN where the other is)."""
    for field in ("success", "collision", "timeout", "finite"):
        np.testing.assert_array_equal(getattr(left, field), getattr(right, field), err_msg=field)
    for field in left._fields:
        for a, b in zip(
            jax.tree.leaves(getattr(left, field)), jax.tree.leaves(getattr(right, field))
        ):
            np.testing.assert_allclose(a, b, rtol=0, atol=atol, err_msg=field)


# --- keys and seeds ------------------------------------------------------------------------------


def test_seeds_are_the_key_bits_and_reproducible():
    keys = jax.random.split(jax.random.key(7), 3)
    words = np.asarray(jax.vmap(key_words)(keys))
    assert words.dtype == np.uint32 and words.shape == (3, 2)
    expected = [(int(w0) << 32) | int(w1) for w0, w1 in words]
    assert seeds(words).tolist() == expected
    raw = jax.random.PRNGKey(7)  # a raw uint32 key is its own data
    np.testing.assert_array_equal(np.asarray(key_words(raw)), np.asarray(raw))
    wide = seeds(np.arange(8, dtype=np.uint32).reshape(2, 4))  # other widths: SeedSequence
    assert wide.dtype == np.uint64 and wide[0] != wide[1]
    assert seeds(np.arange(8, dtype=np.uint32).reshape(2, 4)).tolist() == wide.tolist()


# --- batching, shapes and errors (no closed loop) ------------------------------------------------


def tracks(batch: int, agents: int = 3, steps: int = 9):
    """Straight walkers ``(B, T, A, 2)`` float32: agent a of trial b moves (0.1 (a + 1), 0.01 b)."""
    t = np.arange(steps, dtype=np.float32)[None, :, None, None]
    velocity = np.stack(
        np.broadcast_arrays(
            np.float32(0.1) * (np.arange(agents, dtype=np.float32) + 1)[None, :],
            np.float32(0.01) * np.arange(batch, dtype=np.float32)[:, None],
        ),
        -1,
    )[:, None]
    return (t * velocity).astype(np.float32)


def test_vmap_calls_once_with_the_batch_and_one_trial_with_a_batch_of_one():
    function = HostCV()
    predictor = host_predictor("host-cv-small", function, 1, 12)
    history = tracks(4)
    valid = np.ones(history.shape[:3], bool)
    keys = jax.random.split(jax.random.key(0), 4)
    batched = jax.jit(jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0)))(
        {}, keys, history, valid
    )
    assert function.batches == [4]
    assert batched.shape == (4, 1, 12, 3, 2)
    expected = (
        history[:, -1][:, None, None]
        + np.arange(1, 13)[None, None, :, None, None]
        * (history[:, -1] - history[:, -2])[:, None, None]
    )
    np.testing.assert_allclose(batched, expected, atol=1e-5)
    single = predictor.predict({}, keys[1], history[1], valid[1, -1])  # (N,) mask, no vmap
    assert function.batches == [4, 1]
    np.testing.assert_allclose(single, batched[1], atol=1e-6)
    nested = jax.vmap(jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0)), in_axes=(None, 0, 0, 0))
    twice = nested(
        {}, keys.reshape(2, 2), history.reshape(2, 2, 9, 3, 2), valid.reshape(2, 2, 9, 3)
    )
    assert function.batches == [4, 1, 4]  # nested vmap axes flattened into one batch
    np.testing.assert_allclose(twice.reshape(batched.shape), batched, atol=1e-6)


@pytest.mark.parametrize(
    "output, shown",
    [
        (lambda h: np.zeros((h.shape[0], 2, 12, h.shape[2], 2)), r"shape \(3, 2, 12, 3, 2\)"),
        (lambda h: np.zeros((h.shape[0], 1, 12, h.shape[2], 2), np.int32), "dtype int32"),
        (lambda h: None, "dtype object"),
    ],
    ids=["samples", "integer", "none"],
)
def test_a_wrong_output_is_one_line_naming_the_predictor(output, shown):
    predictor = host_predictor("bad-shape", lambda h, o, k: output(h), 1, 12)
    history = tracks(3)
    predict = jax.jit(jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0)))
    keys = jax.random.split(jax.random.key(0), 3)
    with pytest.raises(HostPredictorError, match=shown) as caught:
        with host_errors():
            predict({}, keys, history, np.ones(history.shape[:3], bool)).block_until_ready()
    message = str(caught.value)
    assert "\n" not in message and message.startswith("host predictor 'bad-shape':")
    assert r"expected a floating array of shape (3, 1, 12, 3, 2)" in message


def test_nan_for_a_present_agent_names_the_trial_and_absent_agents_are_made_finite():
    def function(history, observed, key_data):
        futures = np.repeat(history[:, -1][:, None, None], 12, axis=2)
        futures[:, :, :, 2] = np.nan  # agent 2 everywhere
        return futures

    predictor = host_predictor("nan-model", function, 1, 12)
    history = tracks(4)
    valid = np.ones(history.shape[:3], bool)
    valid[:, :, 2] = False  # agent 2 absent: its NaN futures are no error
    valid[3, -1, 2] = True  # ... except in trial 3, where it is present now
    keys = jax.random.split(jax.random.key(0), 4)
    predict = jax.jit(jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0)))
    with pytest.raises(HostPredictorError) as caught:
        with host_errors():
            predict({}, keys, history, valid).block_until_ready()
    message = str(caught.value)
    words = np.asarray(key_words(keys[3])).tolist()
    assert message.startswith("host predictor 'nan-model': NaN or infinity in its output for ")
    assert "trial 3 of the batch of 4 (agent 2; 1 trials affected)" in message
    assert f"key data {words}" in message and "\n" not in message
    valid[3, -1, 2] = False
    futures = np.asarray(predict({}, keys, history, valid))
    assert np.isfinite(futures).all()
    np.testing.assert_array_equal(futures[:, 0, :, 2], np.repeat(history[:, -1, None, 2], 12, 1))


def test_register_host_registers_a_cached_factory_without_options():
    from crowdjax.predict import available, get_predictor
    from crowdjax.predict.host import register_host

    @register_host("host-test-zero", num_samples=2, pred_len=3)
    def zero(history, observed, key_data):
        return np.zeros((history.shape[0], 2, 3, history.shape[2], 2), np.float32)

    assert "host-test-zero" in available()
    built = get_predictor("host-test-zero")
    assert built is get_predictor("host-test-zero")  # one Predictor: one compiled loop
    assert (built.name, built.num_samples, built.pred_len) == ("host-test-zero", 2, 3)
    with pytest.raises(ValueError, match="takes no options, got pred_len"):
        get_predictor("host-test-zero", pred_len=4)


# --- the closed loop -----------------------------------------------------------------------------


def test_the_closed_loop_calls_once_per_tick_for_the_whole_batch():
    """8 control steps, 4 per tick: no trial can end before the time limit, so the loop runs
    both ticks; a call per trial would be 6 calls of 1."""
    config = TrialConfig(world=WorldConfig(num_steps=8))
    function = HostCV()
    predictor = host_predictor("host-cv-ticks", function, 1, 12)

    study = StudyParams()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(3))
    setup = functools.partial(scene_and_key, study=study, config=config)
    scenes, predictor_keys = jax.vmap(setup, in_axes=(0, None))(keys, jnp.int32(0))
    weights = jax.tree.map(lambda x: jnp.broadcast_to(jnp.float32(x), (3,)), MpcWeights())
    run = jax.jit(functools.partial(run_trials, predictor=predictor, config=config))
    record = run(predictor_keys, scenes, study.sim, weights, study.cost, {})
    jax.block_until_ready(record)
    done = np.asarray(record.control.world.done)  # (P, steps): over at the time limit only
    assert config.num_ticks == 2 and not done[:, :-1].any() and done[:, -1].all()
    assert function.batches == [3, 3]


def test_host_cv_gives_the_cv_trials(host_cv_trials, shared_predictor):
    """The closed loop of a NumPy CV through the host adapter, in chunks of 2 trials, is the
    trials of the built-in cv (navigation equal; float metrics to float32 rounding)."""
    result, batches, _ = host_cv_trials
    cv = shared_predictor("cv")
    reference = jax.device_get(evaluate(cv, {}, NUM_TRIALS, CONDITION_NAMES, WEIGHTS, CONFIG))
    assert_same_trials(result, reference, atol=1e-5)
    # Two chunks, each condition's 2 settings x 2 trials in one call per tick.
    assert set(batches) == {len(WEIGHTS.danger) * CHUNK}
    chunk_conditions = 2 * len(CONDITION_NAMES)  # each runs its own loop, at least one tick
    assert chunk_conditions <= len(batches) <= chunk_conditions * CONFIG.num_ticks


def test_resume_computes_only_the_missing_chunk_and_gives_the_same_trials(host_cv_trials):
    result, batches, store = host_cv_trials
    assert sorted(store.chunks) == [0, CHUNK]
    resumed, resumed_batches = host_cv_run(DictStore({0: store.chunks[0]}))
    assert 0 < len(resumed_batches) < len(batches)
    for a, b in zip(jax.tree.leaves(resumed), jax.tree.leaves(result)):
        np.testing.assert_array_equal(a, b)


def test_nan_in_the_closed_loop_is_an_error_naming_predictor_and_trial(host_cv_trials):
    predictor, function = host_cv_predictor()
    function.poison = (len(function.batches) + 5, 1)  # the 5th call of the next run, trial 1
    try:
        with pytest.raises(HostPredictorError, match=r"'host-cv': NaN or infinity .* trial 1 of"):
            host_cv_run()
    finally:
        function.poison = None


def _device_results(out: Path) -> None:
    """The host CV run of :func:`host_cv_run` in this process, saved to ``out`` (npz)."""
    result, batches = host_cv_run()
    leaves = {f"leaf{i}": x for i, x in enumerate(jax.tree.leaves(result))}
    np.savez(out, devices=jax.device_count(), batches=np.asarray(batches), **leaves)


@pytest.mark.slow  # a second process
def test_two_devices_give_the_trials_of_one(tmp_path, host_cv_trials):
    """The two chunks side by side on two CPU devices (each device's callback gets its own
    chunk's batch), the same trials as one after the other on one."""
    out = tmp_path / "two.npz"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env["PYTHONPATH"] = os.pathsep.join([str(REPOSITORY), env.get("PYTHONPATH", "")])
    done = subprocess.run(
        [sys.executable, __file__, str(out)], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    two = np.load(out)
    assert int(two["devices"]) == 2
    result, batches, _ = host_cv_trials
    assert set(two["batches"].tolist()) == {len(WEIGHTS.danger) * CHUNK}
    assert len(two["batches"]) == len(batches)  # the same ticks, run per device's chunk
    for i, leaf in enumerate(jax.tree.leaves(result)):
        np.testing.assert_array_equal(two[f"leaf{i}"], leaf)


# --- PyTorch: Social GAN against the Flax port; the plugin example ------------------------------


@pytest.fixture(scope="module")
def torch_examples():
    pytest.importorskip("torch", reason='PyTorch not installed (pip install "crowdjax[torch]")')
    return load_module(EXAMPLES / "sgan_torch.py")


def released_records(predictor, params, num_trials: int, condition: str):
    """``num_trials`` closed-loop records of the released profile (smoke length) with
    ``predictor``, as evaluate builds its trials."""
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params

    profile = get_profile("released")
    config = profile.trial_config("sgan-1", smoke=True)
    study = study_params(profile)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(num_trials))
    setup = functools.partial(scene_and_key, study=study, config=config)
    scenes, predictor_keys = jax.vmap(setup, in_axes=(0, None))(
        keys, jnp.int32(CONDITIONS.index(condition))
    )
    weights = jax.tree.map(
        lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (num_trials,)),
        profile.wiring("sgan-1").weights,
    )
    run = jax.jit(functools.partial(run_trials, predictor=predictor, config=config))
    return jax.device_get(run(predictor_keys, scenes, study.sim, weights, study.cost, params))


@pytest.mark.slow  # two closed loops of the released profile
def test_torch_sgan_gives_the_flax_sgan_trials(torch_examples):
    """The authors' checkpoint in the PyTorch generator (a host predictor) and in the Flax port,
    both with the released S-GAN-1's noise of ones: the same MPC choices at every step and
    predictions within the Flax parity tolerance, in every condition."""
    if not AUTHORS_PT.is_file():
        pytest.skip(f"the authors' checkpoint is not at {AUTHORS_PT} (see its README)")
    from test_sgan_import import PARITY_ATOL

    from crowdjax.predict import get_predictor, load_params
    from crowdjax.profiles import get_profile

    options = dict(get_profile("released").wiring("sgan-1").options)
    assert options["noise"] == "ones"
    flax = get_predictor("sgan-1", checkpoint=str(AUTHORS_PT), **options)
    host = torch_examples.torch_sgan_predictor(
        AUTHORS_PT,
        pred_len=options["pred_len"],
        noise="ones",
        first_step=options.get("first_step", "zero"),
    )
    for condition in CONDITION_NAMES:
        ours = released_records(flax, load_params(flax, str(AUTHORS_PT), None), 4, condition)
        theirs = released_records(host, {}, 4, condition)
        np.testing.assert_array_equal(ours.control.choice, theirs.control.choice, err_msg=condition)
        for a, b in [
            (ours.control.world.robot_position, theirs.control.world.robot_position),
            (ours.control.world.human_positions, theirs.control.world.human_positions),
            (ours.ticks.samples, theirs.ticks.samples),
        ]:
            np.testing.assert_allclose(a, b, rtol=0, atol=PARITY_ATOL, err_msg=condition)
        np.testing.assert_array_equal(ours.success, theirs.success)


@pytest.mark.slow  # PyTorch and a closed loop of its own
def test_torch_linear_example_runs_beside_cv_and_is_reproducible():
    pytest.importorskip("torch", reason='PyTorch not installed (pip install "crowdjax[torch]")')
    example = load_module(EXAMPLES / "torch_linear.py")
    from crowdjax.predict import get_predictor

    predictor = get_predictor(example.NAME, num_samples=3)
    assert predictor is example.torch_linear(num_samples=3)
    config = TrialConfig(world=WorldConfig(num_steps=88))
    run = functools.partial(evaluate, predictor, {}, 2, ["cooperative"], MpcWeights(), config)
    first, again = jax.device_get(run(seed=3)), jax.device_get(run(seed=3))
    other = jax.device_get(run(seed=4))
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first.ade, other.ade)  # another seed: other samples
    assert np.asarray(first.finite).all()
    # The one-sample model's first step is the committed fit applied by hand, W [Δx] + b.
    fitted = json.loads((EXAMPLES / "linear_weights.json").read_text())
    history = np.cumsum(np.random.default_rng(0).normal(0, 0.2, (9, 3, 2)), 0).astype(np.float32)
    mean = get_predictor(example.NAME)
    future = np.asarray(mean.predict({}, jax.random.key(0), history, np.ones(3, bool)))
    window = np.diff(history, axis=0)[-fitted["history"] :].transpose(1, 0, 2).reshape(3, -1)
    step = window @ np.asarray(fitted["weight"]).T + np.asarray(fitted["bias"])
    np.testing.assert_allclose(future[0, 0], history[-1] + step, atol=1e-5)


@pytest.mark.slow  # an end-to-end command run
def test_torch_linear_plugin_runs_beside_cv_and_sgan_20(tmp_path):
    pytest.importorskip("torch", reason='PyTorch not installed (pip install "crowdjax[torch]")')
    out = tmp_path / "study"
    argv = [
        sys.executable, "-m", "crowdjax.cli", "run", "--smoke", "--trials", "2",
        "--conditions", "cooperative", "--plugin", str(EXAMPLES / "torch_linear.py"),
        "--predictors", "torch-linear,cv,sgan-20", "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    import pandas as pd

    trials = pd.read_csv(out / "trials.csv")
    assert trials["predictor"].value_counts().to_dict() == {
        "torch-linear": 2,
        "cv": 2,
        "sgan-20": 2,
    }
    assert (trials["condition"] == "cooperative").all()


if __name__ == "__main__":  # the second process of test_two_devices_give_the_trials_of_one
    _device_results(Path(sys.argv[1]))
