"""Social GAN: shapes and masks, losses and steps, determinism, resume, checkpoints, predictors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.predict import get_predictor, load_params
from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan.losses import variety_loss
from crowdjax.predict.sgan.model import (
    Generator,
    SGANConfig,
    discriminate,
    folded_decode,
    generate,
    init_discriminator,
    init_generator,
    relative,
    sample_noise,
)
from crowdjax.predict.sgan.train import (
    TrainConfig,
    batch_context,
    batch_decode,
    init_state,
    make_steps,
    split_window,
    train_and_evaluate,
)

REPO = Path(__file__).resolve().parents[1]
TINY = SGANConfig(
    embedding_dim=4,
    encoder_h_dim=8,
    decoder_h_dim=8,
    mlp_dim=8,
    bottleneck_dim=4,
    pool_hidden_dim=16,
    noise_dim=2,
    discriminator_h_dim=8,
)
VARIANTS = [
    TINY,
    dataclasses.replace(
        TINY,
        noise_mix="agent",
        noise_type="uniform",
        pool_every_step=True,
        discriminator_type="global",
        logit_relu=True,
    ),
]


def walk(key, steps, agents):
    """Random-walk trajectories ``(steps, agents, 2)`` metres."""
    start_key, step_key = jax.random.split(key)
    start = 3.0 * jax.random.normal(start_key, (1, agents, 2))
    return start + jnp.cumsum(0.3 + 0.05 * jax.random.normal(step_key, (steps, agents, 2)), 0)


def tiny_batch(key, batch=3, agents=4, real=3):
    """``batch`` windows of ``agents`` slots, of which real, 2, agents, real, 2, ... are real."""
    positions = jax.vmap(lambda k: walk(k, 20, agents))(jax.random.split(key, batch))
    valid = jnp.arange(agents)[None, :] < jnp.resize(jnp.array([real, 2, agents]), batch)[:, None]
    return np.asarray(positions, np.float32), np.asarray(valid)


# One compilation per config and shape for the module (the tests share 20 samples of 4 agents).
GENERATE = jax.jit(generate, static_argnums=(2, 5))
DISCRIMINATE = jax.jit(discriminate, static_argnums=1)


# Per-agent noise is drawn with shape (N, noise), so padding changes the draws themselves; that
# variant's masks are checked with fixed noise in test_permuting_agents_permutes_outputs.
@pytest.mark.parametrize("config", [v for v in VARIANTS if v.noise_mix != "agent"])
def test_shapes_padding_and_permutation(config):
    params = init_generator(jax.random.PRNGKey(0), config)
    d_params = init_discriminator(jax.random.PRNGKey(1), config)
    real = walk(jax.random.PRNGKey(2), 20, 4)
    key = jax.random.PRNGKey(3)
    out = GENERATE(params, key, config, real[:8], jnp.ones(4, bool), 20)
    assert out.shape == (20, 12, 4, 2) and bool(jnp.all(jnp.isfinite(out)))
    # Padding with far-away junk agents changes nothing for the real ones.
    junk = 50.0 + walk(jax.random.PRNGKey(4), 20, 2)
    padded = jnp.concatenate([real, junk], axis=1)
    valid = jnp.array([True, True, True, True, False, False])
    out_padded = GENERATE(params, key, config, padded[:8], valid, 20)
    np.testing.assert_allclose(out_padded[:, :, :4], out, atol=1e-5)
    logits = DISCRIMINATE(d_params, config, real, relative(real), jnp.ones(4, bool))
    logits_padded = DISCRIMINATE(d_params, config, padded, relative(padded), valid)
    np.testing.assert_allclose(logits_padded[:4], logits, atol=1e-5)


@pytest.mark.parametrize("config", VARIANTS)
def test_permuting_agents_permutes_outputs(config):
    from crowdjax.predict.sgan.model import Generator

    params = init_generator(jax.random.PRNGKey(0), config)
    traj = walk(jax.random.PRNGKey(2), 20, 4)
    valid = jnp.array([True, True, False, True])
    noise = sample_noise(jax.random.PRNGKey(5), config, 4)
    order = jnp.array([2, 0, 3, 1])

    @jax.jit
    def run(t, v, z):
        return Generator(config).apply({"params": params}, relative(t[:8]), t[7], v, z)

    out = run(traj, valid, noise)
    out_permuted = run(traj[:, order], valid[order], noise[order])
    real = np.asarray(valid[order])
    np.testing.assert_allclose(out_permuted[:, real], out[:, order][:, real], atol=1e-5)
    d_params = init_discriminator(jax.random.PRNGKey(1), config)
    logits = DISCRIMINATE(d_params, config, traj, relative(traj), valid)
    permuted = DISCRIMINATE(
        d_params, config, traj[:, order], relative(traj[:, order]), valid[order]
    )
    np.testing.assert_allclose(permuted[real], logits[order][real], atol=1e-5)


def test_variety_loss_formula():
    truth = jnp.zeros((1, 2, 3, 2))
    predicted = jnp.stack([jnp.ones((2, 3, 2)), 0.5 * jnp.ones((2, 3, 2))])[None]  # (1, 2, ...)
    valid = jnp.array([[True, True, False]])
    # best sample: 0.5 per coordinate -> per agent per step 0.5; 2 agents x 2 steps / (2 x 2)
    assert float(variety_loss(predicted, truth, valid)) == pytest.approx(0.5)


@pytest.mark.slow  # the training step's gradient, two programs of its own
def test_fast_generator_gradient_equals_naive():
    """The best-sample re-decode gives the gradient of differentiating through all samples."""
    config = TrainConfig(model=TINY, best_k=4)
    state = init_state(jax.random.PRNGKey(0), config)
    positions, valid = tiny_batch(jax.random.PRNGKey(1))
    observed, observed_disp, future = split_window(TINY, positions)
    noise = jax.random.normal(jax.random.PRNGKey(2), (3, 4, 4, TINY.noise_dim))

    def naive(params):
        context = batch_context(params, TINY, observed, observed_disp, valid)
        return variety_loss(
            batch_decode(params, context, TINY, noise, observed, observed_disp, valid),
            future,
            valid,
        )

    def fast(params):
        context = batch_context(params, TINY, observed, observed_disp, valid)
        all_samples = batch_decode(
            *jax.lax.stop_gradient((params, context)), TINY, noise, observed, observed_disp, valid
        )
        errors = jnp.sum(jnp.sum((all_samples - future[:, None]) ** 2, (2, 4)) * valid[:, None], -1)
        best = jnp.argmin(errors, 1)
        chosen = jnp.take_along_axis(noise, best[:, None, None, None], 1)
        return variety_loss(
            batch_decode(params, context, TINY, chosen, observed, observed_disp, valid),
            future,
            valid,
        )

    value, grad = jax.jit(jax.value_and_grad(naive))(state.generator)
    value_fast, grad_fast = jax.jit(jax.value_and_grad(fast))(state.generator)
    assert float(value) == pytest.approx(float(value_fast), rel=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(grad_fast)):
        np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.slow  # compiles the training steps (shared with the tiny training)
def test_generator_step_lowers_variety_loss_and_traces_once(tiny_train_config):
    """The steps of the shared tiny training (make_steps is cached per config) on batches of
    its shape (8 windows of 4 slots): the training has compiled them already."""
    config = tiny_train_config
    assert config.model == TINY
    d_step, g_step, _ = make_steps(config)
    state = init_state(jax.random.PRNGKey(0), config)
    positions, valid = tiny_batch(jax.random.PRNGKey(1), batch=config.batch_size)
    key = jax.random.PRNGKey(7)
    after, first = g_step(state, key, positions, valid)
    _, second = g_step(after, key, positions, valid)
    assert float(second["g_l2"]) < float(first["g_l2"])
    # New values of the same shapes reuse the compiled steps.
    other_positions, other_valid = tiny_batch(jax.random.PRNGKey(9), batch=config.batch_size)
    state, _ = d_step(state, key, positions, valid)
    state, _ = d_step(state, jax.random.PRNGKey(8), other_positions, other_valid)
    g_step(state, jax.random.PRNGKey(8), other_positions, other_valid)
    assert d_step._cache_size() == 1
    assert g_step._cache_size() == 1


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


@pytest.mark.slow  # two trainings (the shared one and another)
def test_training_is_deterministic_and_round_trips(tiny_train_config, tiny_training, tmp_path):
    """A second training of the same config gives the same state, bit for bit, as the shared
    one (conftest). Stopped and resumed runs: test_train_resume."""
    config, one = tiny_train_config, tiny_training
    assert config.model == TINY
    result = train_and_evaluate(config, tmp_path / "two", progress=False)
    assert result["status"] == "finished" and result["batches_done"] == result["total_batches"]
    state_one = ckpt.read_msgpack(one / ckpt.TRAIN_STATE_FILE)
    state_two = ckpt.read_msgpack(tmp_path / "two" / ckpt.TRAIN_STATE_FILE)
    for a, b in zip(leaves(state_one), leaves(state_two), strict=True):
        np.testing.assert_array_equal(a, b)
    # Checkpoint round trip is exact.
    loaded = ckpt.load_checkpoint(one)
    assert loaded.config == TINY
    assert loaded.provenance["scene"] == "eth" and "val_ade" in loaded.provenance["validation"]
    ckpt.save_model(tmp_path / "copy", loaded.config, loaded.params, loaded.provenance)
    again = ckpt.load_checkpoint(tmp_path / "copy")
    for a, b in zip(leaves(loaded.params), leaves(again.params)):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "copy" / ckpt.GENERATOR_FILE).read_bytes() == (
        one / ckpt.GENERATOR_FILE
    ).read_bytes()
    # A changed training config is refused rather than silently mixed.
    with pytest.raises(ckpt.CheckpointError, match="different config"):
        train_and_evaluate(dataclasses.replace(config, best_k=3), tmp_path / "two", progress=False)


def saved(tmp_path) -> Path:
    directory = tmp_path / "model"
    ckpt.save_model(directory, TINY, init_generator(jax.random.PRNGKey(0), TINY), {"scene": "x"})
    return directory


def test_loading_errors_are_clear(tmp_path):
    with pytest.raises(ckpt.CheckpointError, match="no such checkpoint directory"):
        ckpt.load_checkpoint(tmp_path / "absent")
    directory = saved(tmp_path)
    weights = directory / ckpt.GENERATOR_FILE
    content = weights.read_bytes()
    weights.write_bytes(content[: len(content) // 2])
    with pytest.raises(ckpt.CheckpointError, match="truncated or corrupt weights"):
        ckpt.load_checkpoint(directory)
    weights.unlink()
    with pytest.raises(ckpt.CheckpointError, match="missing checkpoint file"):
        ckpt.load_checkpoint(directory)
    weights.write_bytes(content)
    ckpt.load_checkpoint(directory)  # restored: loads again
    config_path = directory / ckpt.CONFIG_FILE
    config = json.loads(config_path.read_text())
    config["model"]["encoder_h_dim"] = 16
    config_path.write_text(json.dumps(config))
    with pytest.raises(ckpt.CheckpointError, match="weights do not match the config|shape"):
        ckpt.load_checkpoint(directory)
    config["model"]["encoder_h_dim"] = TINY.encoder_h_dim
    config["model"]["attention"] = True
    config_path.write_text(json.dumps(config))
    with pytest.raises(ckpt.CheckpointError, match="incompatible model config"):
        ckpt.load_checkpoint(directory)
    config_path.write_text(json.dumps({"format": "other/9", "model": {}}))
    with pytest.raises(ckpt.CheckpointError, match="format"):
        ckpt.load_checkpoint(directory)
    config_path.write_text('{"format": "crowdjax-sg')
    with pytest.raises(ckpt.CheckpointError, match="truncated or corrupt JSON"):
        ckpt.load_checkpoint(directory)


def test_predictor_histories_and_registry(tmp_path):
    directory = saved(tmp_path)
    predictor = get_predictor("sgan-20", checkpoint=str(directory))
    params = load_params(predictor, str(directory), None)
    history = walk(jax.random.PRNGKey(1), 9, 4)
    valid = jnp.array([True, True, True, False])
    predict = jax.jit(predictor.predict)
    nine = predict(params, jax.random.PRNGKey(2), history, valid)
    eight = predict(params, jax.random.PRNGKey(2), history[1:], valid)
    assert nine.shape == eight.shape == (20, 12, 4, 2)
    # Both continue from the last observed position; 9 positions use the first true displacement.
    assert not np.allclose(nine, eight)
    expected = GENERATE(params, jax.random.PRNGKey(2), TINY, history[1:], valid, 20)
    np.testing.assert_allclose(eight[:, :, :3], expected[:, :, :3], atol=1e-5)
    with pytest.raises(ValueError, match="history of 8 or 9"):
        predictor.predict(params, jax.random.PRNGKey(2), history[:5], valid)
    one = get_predictor("sgan-1", checkpoint=str(directory))
    weights = load_params(one, str(directory), None)
    assert jax.jit(one.predict)(weights, jax.random.PRNGKey(2), history, valid).shape == (
        1,
        12,
        4,
        2,
    )
    # Without a checkpoint: random weights of the default config, shaped like the committed
    # models' (traced, not run: initialising and compiling the default model would double this
    # test's time; test_committed_checkpoints_load_and_predict runs that model).
    fresh = get_predictor("sgan-1")
    weights = jax.eval_shape(fresh.init, jax.random.PRNGKey(0))
    committed = ckpt.load_checkpoint(REPO / "checkpoints" / "sgan_eth").params
    assert jax.tree.map(lambda x: (x.shape, x.dtype), weights) == jax.tree.map(
        lambda x: (x.shape, x.dtype), committed
    )
    futures = jax.eval_shape(fresh.predict, weights, jax.random.PRNGKey(2), history, valid)
    assert futures.shape == (1, 12, 4, 2)


COMMITTED = sorted((REPO / "checkpoints").glob("sgan_*/config.json"))


@pytest.mark.parametrize("config_path", COMMITTED, ids=[p.parent.name for p in COMMITTED])
def test_committed_checkpoints_load_and_predict(config_path):
    directory = config_path.parent
    loaded = ckpt.load_checkpoint(directory)
    assert loaded.provenance["scene"] == directory.name.removeprefix("sgan_")
    assert loaded.provenance["iterations"] > 0
    predictor = get_predictor("sgan-20", checkpoint=str(directory))
    history = walk(jax.random.PRNGKey(1), 9, 4)
    futures = jax.jit(predictor.predict)(
        load_params(predictor, str(directory), None),
        jax.random.PRNGKey(2),
        history,
        jnp.ones(4, bool),
    )
    assert futures.shape == (20, 12, 4, 2) and bool(jnp.all(jnp.isfinite(futures)))
    # Trained weights: the best of the 20 samples continues each steady walk (1 m/s) like a
    # constant velocity would, within 1 m on average over the agents (measured: 0.45 m for
    # eth to 0.73 m for zara1; random weights of this config: 1.7 m or more).
    steady = history[-1] + jnp.arange(1, 13)[:, None, None] * (history[-1] - history[-2])
    best = jnp.linalg.norm(futures - steady, axis=-1).mean(axis=1).min(axis=0)  # (4,) m
    assert float(best.mean()) < 1.0, best


@pytest.mark.parametrize("config", [TINY, SGANConfig()], ids=["tiny", "released-shape"])
@pytest.mark.parametrize("pred_len", [1, 4, 12])
def test_folded_decoder_is_the_flax_decoder(config, pred_len):
    """The predictors' decoder (embedding and output layer folded into the recurrence) gives
    the flax Generator.decode's displacements for every sample, agent and step."""
    params = init_generator(jax.random.key(3), config, num_agents=5)
    keys = jax.random.split(jax.random.key(4), 4)
    displacements = 0.3 * jax.random.normal(keys[0], (config.obs_len, 5, 2))
    last = jax.random.normal(keys[1], (5, 2))
    valid = jnp.asarray([True, True, False, True, True])
    noise = jax.random.normal(keys[2], (7, 5, config.noise_dim))
    model = Generator(dataclasses.replace(config, pred_len=pred_len))

    @jax.jit  # both sides compiled, not run op by op (the comparison is of the algebra)
    def decoders(params, displacements, last, noise):
        variables = {"params": params}
        context = model.apply(variables, displacements, last, valid, method=Generator.context)
        expected = jax.vmap(
            lambda z: model.apply(
                variables, context, z, displacements[-1], last, valid, method=Generator.decode
            )
        )(noise)
        folded = folded_decode(params["decoder"], context, noise, displacements[-1], pred_len)
        return folded, expected

    folded, expected = decoders(params, displacements, last, noise)
    assert folded.shape == expected.shape == (7, pred_len, 5, 2)
    np.testing.assert_allclose(folded, expected, atol=1e-6, rtol=1e-5)
