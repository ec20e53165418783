"""Social-GAN PyTorch checkpoints in crowdjax: parity with the original code on the authors'
checkpoint, conversion round trip, clear errors; the predictor's pred_len, noise and growing
history; the offline benchmark on 16-frame windows."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.cli import main
from crowdjax.data import load_split
from crowdjax.predict import get_predictor, load_params
from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan import torch_import
from crowdjax.predict.sgan.predictor import load_model
from crowdjax.predict.sgan.model import (
    Encoder,
    SGANConfig,
    generate_with_noise,
    masked_relative,
    observed_suffix,
    sample_noise,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
AUTHORS_PT = SHARED / "models" / "pred2nav_sgan_eth" / "sgan.pt"
FIXTURES = sorted((SHARED / "fixtures" / "sgan_parity").glob("*.npz"))
# float32 round-off on positions of up to ~15 m (one ulp there is ~1e-6 m), accumulated over the
# LSTMs and the 8-step cumulative sum; measured max |error| 6.2e-6 m on eth_seed1.npz.
PARITY_ATOL = 2e-5

torch = pytest.importorskip("torch", reason='PyTorch not installed (pip install "crowdjax[torch]")')
# The model on given noise, jitted once for the module (one compilation per config and shape;
# op by op, every call dispatches and many compile hundreds of small programs).
GENERATE_WITH_NOISE = jax.jit(generate_with_noise, static_argnums=1)


@pytest.fixture(scope="module")
def authors():
    if not AUTHORS_PT.is_file():
        pytest.skip(f"the authors' checkpoint is not at {AUTHORS_PT} (see its README)")
    return torch_import.convert_checkpoint(AUTHORS_PT)


def windows_of(fixture: np.lib.npyio.NpzFile) -> list[int]:
    return sorted(int(m.group(1)) for k in fixture.files if (m := re.fullmatch(r"w(\d+)_obs", k)))


# --- parity with the original code ---------------------------------------------------------------


@pytest.mark.skipif(not FIXTURES, reason="no .npz in ../shared/fixtures/sgan_parity")
@pytest.mark.parametrize("path", FIXTURES, ids=[p.name for p in FIXTURES])
def test_authors_checkpoint_matches_original_code(authors, path):
    fixture = np.load(path)
    windows = windows_of(fixture)
    assert windows, f"{path.name} holds no w{{n}}_obs"
    worst = 0.0
    for n in windows:
        observed = fixture[f"w{n}_obs"]
        expected = fixture[f"w{n}_pred_abs"]
        noise = fixture[f"w{n}_noise"]
        futures = GENERATE_WITH_NOISE(
            authors.params, authors.config, observed, np.ones(observed.shape[1], bool), noise
        )
        assert futures.shape == expected.shape
        error = float(np.max(np.abs(np.asarray(futures) - expected)))
        worst = max(worst, error)
        assert error < PARITY_ATOL, f"window {n}: max error {error:.2e} m"
    print(f"{path.name}: {len(windows)} windows, max |error| {worst:.2e} m")


def test_authors_config_and_provenance(authors):
    config = authors.config
    assert (config.obs_len, config.pred_len, config.noise_dim) == (8, 8, 8)
    assert (config.encoder_h_dim, config.decoder_h_dim, config.mlp_dim) == (32, 32, 64)
    assert (config.pooling, config.noise_mix, config.pool_every_step) == (
        "pool_net",
        "global",
        False,
    )
    provenance = authors.provenance
    assert provenance["source_file"] == "sgan.pt"
    assert provenance["source_sha256"] == (
        "453fe890d3c2f7989f710077d367dd65b9708e2704361f1f8a9dc4c0f148c6b1"
    )
    assert provenance["scene"] == "eth"
    assert provenance["model_args"]["pred_len"] == 8
    assert provenance["training_args"]["d_type"] == "global"
    assert "converted_utc" in provenance


# --- an independent PyTorch forward of Social-GAN's generator, for the other variants -----------


def torch_modules(args: dict, seed: int = 0):
    """Random-weight modules named as the original ``TrajectoryGenerator``'s."""
    nn = torch.nn
    torch.manual_seed(seed)
    emb, enc, dec = args["embedding_dim"], args["encoder_h_dim_g"], args["decoder_h_dim_g"]
    mlp, bottleneck, noise = args["mlp_dim"], args["bottleneck_dim"], args["noise_dim"][0]

    def two_layers(a, b, c):
        return nn.Sequential(nn.Linear(a, b), nn.ReLU(), nn.Linear(b, c), nn.ReLU())

    def pool_net(h):
        return nn.ModuleDict(
            {
                "spatial_embedding": nn.Linear(2, emb),
                "mlp_pre_pool": two_layers(emb + h, 512, bottleneck),
            }
        )

    decoder = {
        "decoder": nn.LSTM(emb, dec, 1),
        "spatial_embedding": nn.Linear(2, emb),
        "hidden2pos": nn.Linear(dec, 2),
    }
    if args["pool_every_timestep"]:
        decoder["pool_net"] = pool_net(dec)
        decoder["mlp"] = two_layers(dec + bottleneck, mlp, dec)
    modules = {
        "encoder": nn.ModuleDict(
            {"encoder": nn.LSTM(emb, enc, 1), "spatial_embedding": nn.Linear(2, emb)}
        ),
        "decoder": nn.ModuleDict(decoder),
    }
    pooled = args["pooling_type"] == "pool_net"
    if pooled:
        modules["pool_net"] = pool_net(enc)
    modules["mlp_decoder_context"] = two_layers(
        enc + (bottleneck if pooled else 0), mlp, dec - noise
    )
    root = nn.ModuleDict(modules)
    for parameter in root.parameters():  # larger than PyTorch's default init: a sharper test
        torch.nn.init.uniform_(parameter, -0.5, 0.5)
    return root


def torch_pool(pool, hidden, positions):
    """Pairwise pooling written naively: row i pools ``MLP([emb(x_j - x_i), h_j])`` over j."""
    n = hidden.shape[0]
    relative = positions[None, :, :] - positions[:, None, :]
    features = torch.cat([pool["spatial_embedding"](relative), hidden[None].expand(n, n, -1)], -1)
    return pool["mlp_pre_pool"](features).max(dim=1).values


def torch_generate(root, args, observed, noise):
    """``observed (T, N, 2)``, ``noise (N, noise_dim)`` -> absolute futures ``(P, N, 2)``."""
    with torch.no_grad():
        obs = torch.as_tensor(observed)
        rel = torch.cat([torch.zeros_like(obs[:1]), obs[1:] - obs[:-1]])
        encoder, decoder = root["encoder"], root["decoder"]
        _, (h, _) = encoder["encoder"](encoder["spatial_embedding"](rel))
        h = h[0]
        if args["pooling_type"] == "pool_net":
            h = torch.cat([h, torch_pool(root["pool_net"], h, obs[-1])], -1)
        state = torch.cat([root["mlp_decoder_context"](h), torch.as_tensor(noise)], -1)[None]
        state = (state, torch.zeros_like(state))
        position, step, out = obs[-1], rel[-1], []
        for _ in range(args["pred_len"]):
            output, state = decoder["decoder"](decoder["spatial_embedding"](step)[None], state)
            step = decoder["hidden2pos"](output[0])
            position = position + step
            if args["pool_every_timestep"]:
                hidden = state[0][0]
                pooled = torch_pool(decoder["pool_net"], hidden, position)
                state = (decoder["mlp"](torch.cat([hidden, pooled], -1))[None], state[1])
            out.append(position)
        return torch.stack(out).numpy()


SMALL_ARGS = dict(
    obs_len=8,
    pred_len=6,
    embedding_dim=4,
    encoder_h_dim_g=8,
    decoder_h_dim_g=10,
    mlp_dim=12,
    bottleneck_dim=4,
    noise_dim=(3,),
    noise_type="gaussian",
    noise_mix_type="global",
    pooling_type="pool_net",
    pool_every_timestep=False,
    batch_norm=False,
    dropout=0.0,
    num_layers=1,
    d_type="local",
    encoder_h_dim_d=16,
    dataset_name="toy",
)


def save_torch(path, args, root=None, state=None):
    state = root.state_dict() if state is None else state
    torch.save({"args": args, "g_state": state}, path)
    return path


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"pool_every_timestep": True, "noise_mix_type": "ped", "noise_type": "uniform"},
        {"pooling_type": None},
    ],
    ids=["pool_net", "pool_every_timestep_ped", "no_pooling"],
)
def test_conversion_matches_an_independent_torch_forward(tmp_path, changes):
    args = {**SMALL_ARGS, **changes}
    root = torch_modules(args)
    loaded = load_model(save_torch(tmp_path / "g.pt", args, root))
    observed = np.cumsum(np.random.default_rng(0).normal(0.3, 0.2, (8, 4, 2)), 0).astype(np.float32)
    noise = np.random.default_rng(1).normal(size=(2, 4, 3)).astype(np.float32)
    if args["noise_mix_type"] == "global":
        noise[:] = noise[:, :1]
    ours = GENERATE_WITH_NOISE(loaded.params, loaded.config, observed, np.ones(4, bool), noise)
    for s in range(2):
        expected = torch_generate(root, args, observed, noise[s])
        np.testing.assert_allclose(ours[s], expected, atol=1e-5, rtol=1e-5)


# --- round trip, the command, loading a .pt directly ---------------------------------------------


def test_import_save_load_round_trip_and_command(authors, tmp_path, capsys):
    out = tmp_path / "imported"
    assert main(["import-sgan", str(AUTHORS_PT), "--out", str(out)]) == 0
    assert "sgan.pt" in capsys.readouterr().out
    loaded = load_model(out)
    assert loaded.config == authors.config
    flat, tree = jax.tree_util.tree_flatten(loaded.params)
    expected, expected_tree = jax.tree_util.tree_flatten(authors.params)
    assert tree == expected_tree
    for a, b in zip(flat, expected):
        np.testing.assert_array_equal(a, b)
    assert loaded.provenance["source_file"] == "sgan.pt"
    assert str(AUTHORS_PT.parent) not in (out / "provenance.json").read_text()
    # A .pt works wherever a checkpoint does; the predictor uses the model's own pred_len.
    predictor = get_predictor("sgan-20", checkpoint=str(AUTHORS_PT))
    assert predictor.pred_len == 8
    params = load_params(predictor, str(AUTHORS_PT), None)
    for a, b in zip(jax.tree.leaves(params), expected, strict=True):
        np.testing.assert_array_equal(a, b)  # the authors' weights, converted on the way
    history = np.cumsum(np.full((9, 3, 2), 0.3, np.float32), 0)
    futures = jax.jit(predictor.predict)(params, jax.random.key(0), history, np.ones(3, bool))
    assert futures.shape == (20, 8, 3, 2) and bool(jnp.all(jnp.isfinite(futures)))


def test_import_never_writes_over_another_model(authors, tmp_path, capsys):
    """A folder holding something else (a model trained there, its training state) is refused
    and left as it was; a conversion of the same file is converted again; --overwrite replaces
    the folder, training state included."""
    out = tmp_path / "imported"
    assert main(["import-sgan", str(AUTHORS_PT), "--out", str(out)]) == 0
    assert main(["import-sgan", str(AUTHORS_PT), "--out", str(out)]) == 0  # the same file
    trained = tmp_path / "trained"
    trained.mkdir()
    for name in ("generator.msgpack", "train_state.msgpack"):
        (trained / name).write_bytes(b"a model of its own")
    assert main(["import-sgan", str(AUTHORS_PT), "--out", str(trained)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (trained / "generator.msgpack").read_bytes() == b"a model of its own"
    assert main(["import-sgan", str(AUTHORS_PT), "--out", str(trained), "--overwrite"]) == 0
    assert sorted(p.name for p in trained.iterdir()) == sorted(p.name for p in out.iterdir())
    assert (trained / "generator.msgpack").read_bytes() == (out / "generator.msgpack").read_bytes()


# --- clear errors ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"batch_norm": True}, "batch_norm"),
        ({"num_layers": 2}, "num_layers"),
        ({"dropout": 0.1}, "dropout"),
        ({"pooling_type": "spool"}, "pooling_type"),
        ({"noise_dim": (0,)}, "noise_dim"),
        ({"noise_mix_type": "scene"}, "noise_mix_type"),
    ],
)
def test_unsupported_args_name_the_field(tmp_path, changes, field):
    path = save_torch(tmp_path / "g.pt", {**SMALL_ARGS, **changes}, torch_modules(SMALL_ARGS))
    with pytest.raises(ckpt.CheckpointError, match=field):
        torch_import.convert_checkpoint(path)


def test_bad_files_give_clear_errors(tmp_path, capsys):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(ckpt.CheckpointError, match="not a readable PyTorch checkpoint"):
        load_model(garbage)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(ckpt.CheckpointError, match="not a Social-GAN checkpoint"):
        load_model(other)
    state = torch_modules(SMALL_ARGS).state_dict()
    del state["decoder.hidden2pos.bias"]
    with pytest.raises(ckpt.CheckpointError, match="missing.*hidden2pos.bias"):
        load_model(save_torch(tmp_path / "missing.pt", SMALL_ARGS, state=state))
    wrong = torch_modules({**SMALL_ARGS, "mlp_dim": 7}).state_dict()
    with pytest.raises(ckpt.CheckpointError, match="shape"):
        load_model(save_torch(tmp_path / "wrong.pt", SMALL_ARGS, state=wrong))
    with pytest.raises(ckpt.CheckpointError, match="no such"):
        torch_import.convert_checkpoint(tmp_path / "absent.pt")
    # The command: one line on stderr, exit code 2.
    assert main(["import-sgan", str(garbage), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "not a readable PyTorch checkpoint" in error[0]
    assert not (tmp_path / "out").exists()


def test_missing_torch_says_how_to_install(tmp_path, monkeypatch):
    path = save_torch(tmp_path / "g.pt", SMALL_ARGS, torch_modules(SMALL_ARGS))
    monkeypatch.setitem(__import__("sys").modules, "torch", None)
    with pytest.raises(ckpt.CheckpointError, match=re.escape('pip install "crowdjax[torch]"')):
        load_model(path)


# --- the predictor: pred_len, noise, growing history ---------------------------------------------


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """A small random-weight Social-GAN checkpoint (pred_len 6) and a 5-agent history."""
    path = save_torch(
        tmp_path_factory.mktemp("toy") / "toy.pt", SMALL_ARGS, torch_modules(SMALL_ARGS)
    )
    history = np.cumsum(np.random.default_rng(3).normal(0.3, 0.3, (9, 5, 2)), 0).astype(np.float32)
    return load_model(path), history


@pytest.fixture(scope="module")
def toy_predict(toy):
    """``toy_predict(name, **options)``: the jitted ``predict`` of the toy checkpoint's
    predictor, one per name and options for the module, so tests that feed it the same shapes
    share one compilation."""
    loaded, _ = toy
    made = {}

    def get(name, **options):
        key = (name, tuple(sorted(options.items())))
        if key not in made:
            made[key] = jax.jit(get_predictor(name, checkpoint=loaded, **options).predict)
        return made[key]

    return get


def test_pred_len_runs_the_decoder_that_many_steps(toy, toy_predict):
    loaded, history = toy
    valid = np.ones(5, bool)
    futures = {}
    for steps in (None, 1, 4, 12):
        predictor = get_predictor("sgan-20", checkpoint=loaded, pred_len=steps)
        assert predictor.pred_len == (steps or 6)
        predict = toy_predict("sgan-20", **({} if steps is None else {"pred_len": steps}))
        futures[steps] = predict(loaded.params, jax.random.key(1), history, valid)
        assert futures[steps].shape == (20, steps or 6, 5, 2)
    # The decoder is autoregressive: a shorter horizon is a prefix of a longer one.
    for steps in (1, 4):
        np.testing.assert_allclose(futures[steps], futures[None][:, :steps], atol=1e-6)
    np.testing.assert_allclose(futures[12][:, :6], futures[None], atol=1e-6)
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="pred_len"):
            get_predictor("sgan-1", checkpoint=loaded, pred_len=bad)


def test_noise_ones_is_the_mode_and_random_noise_is_sample_noise(toy, toy_predict):
    loaded, history = toy
    config, valid = loaded.config, np.ones(5, bool)
    out = toy_predict("sgan-1", noise="ones")(loaded.params, jax.random.key(1), history[1:], valid)
    expected = GENERATE_WITH_NOISE(loaded.params, config, history[1:], valid, np.ones((1, 3)))
    np.testing.assert_allclose(out, expected, atol=1e-6)
    many = toy_predict("sgan-20", noise="ones")
    same = many(loaded.params, jax.random.key(2), history[1:], valid)
    np.testing.assert_allclose(same, jnp.broadcast_to(expected, same.shape), atol=1e-6)
    key = jax.random.key(5)
    noise = jax.vmap(lambda k: sample_noise(k, config, 5))(jax.random.split(key, 20))
    np.testing.assert_allclose(
        toy_predict("sgan-20")(loaded.params, key, history[1:], valid),
        GENERATE_WITH_NOISE(loaded.params, config, history[1:], valid, noise),
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="noise"):
        get_predictor("sgan-20", checkpoint=loaded, noise="zeros")


@pytest.mark.parametrize("steps, unobserved", [(9, 1), (9, 4), (8, 7)])
def test_unobserved_leading_steps_equal_the_shorter_history(toy, toy_predict, steps, unobserved):
    loaded, history = toy
    history = history[-steps:]
    mask = np.ones((steps, 5), bool)
    mask[:unobserved] = False
    junk = history.copy()
    junk[:unobserved] = 1e3  # never read
    for name, noise in (("sgan-20", "random"), ("sgan-1", "ones")):
        predictor = get_predictor(name, checkpoint=loaded, noise=noise)
        options = {} if noise == "random" else {"noise": noise}
        grown = toy_predict(name, **options)(loaded.params, jax.random.key(4), junk, mask)
        # The model alone on the observed suffix (Social-GAN input, zero first displacement).
        keys = jax.random.split(jax.random.key(4), predictor.num_samples)
        z = jax.vmap(lambda k: sample_noise(k, loaded.config, 5))(keys)
        z = z if noise == "random" else jnp.ones_like(z)
        alone = GENERATE_WITH_NOISE(
            loaded.params, loaded.config, history[unobserved:], np.ones(5, bool), z
        )
        np.testing.assert_allclose(grown, alone, atol=1e-5)


def test_per_agent_suffixes_encode_each_agent_on_its_own_steps(toy, toy_predict):
    loaded, history = toy
    starts = np.array([0, 2, 5, 8, 9])  # agent 4: absent (not observed at the last step)
    mask = np.arange(9)[:, None] >= starts[None, :]
    displacements = masked_relative(jnp.asarray(history), jnp.asarray(mask))
    encoder = Encoder(loaded.config.embedding_dim, loaded.config.encoder_h_dim)
    variables = {"params": loaded.params["encoder"]}
    hidden = encoder.apply(variables, displacements, jnp.asarray(mask))
    for agent in range(4):
        own = history[starts[agent] :, agent : agent + 1]
        rel = np.concatenate([np.zeros_like(own[:1]), np.diff(own, axis=0)])
        np.testing.assert_allclose(hidden[agent], encoder.apply(variables, rel)[0], atol=1e-6)
    # An absent agent changes nobody's future; a gap before the last run of steps is ignored.
    predict = toy_predict("sgan-20")
    with_absent = predict(loaded.params, jax.random.key(0), history, mask)
    without = predict(loaded.params, jax.random.key(0), history[:, :4], mask[:, :4])
    np.testing.assert_allclose(with_absent[:, :, :4], without, atol=1e-5)
    gappy = mask.copy()
    gappy[0, 2] = True  # observed once, then unobserved, then observed from step 5
    np.testing.assert_array_equal(observed_suffix(jnp.asarray(gappy), 9), mask)


def test_full_mask_keeps_the_fixed_history_conventions(toy, toy_predict):
    loaded, history = toy
    predictor = get_predictor("sgan-20", checkpoint=loaded)
    predict = toy_predict("sgan-20")
    valid = np.array([True, True, True, True, False])
    for steps in (8, 9):
        h = history[-steps:]
        per_step = np.broadcast_to(valid, (steps, 5))
        np.testing.assert_allclose(
            predict(loaded.params, jax.random.key(1), h, per_step)[:, :, :4],
            predict(loaded.params, jax.random.key(1), h, valid)[:, :, :4],
            atol=1e-6,
        )
    # 9 positions: 8 true displacements (not the 8-position zero-first convention).
    nine = predict(loaded.params, jax.random.key(1), history, valid)
    eight = predict(loaded.params, jax.random.key(1), history[1:], valid)
    assert not np.allclose(nine, eight)
    with pytest.raises(ValueError, match="1 to 9 positions"):
        predictor.predict(
            loaded.params, jax.random.key(1), np.zeros((10, 5, 2)), np.ones((10, 5), bool)
        )
    with pytest.raises(ValueError, match="history of 8 or 9"):
        predictor.predict(loaded.params, jax.random.key(1), history[:5], valid)


def test_encoder_mask_changes_nothing_for_training_configs():
    config = dataclasses.replace(SGANConfig(), pred_len=4)
    encoder = Encoder(config.embedding_dim, config.encoder_h_dim)
    d = jax.random.normal(jax.random.key(1), (8, 3, 2))
    variables = encoder.init(jax.random.key(0), d)  # the encoder alone: a generator's is one
    np.testing.assert_array_equal(
        encoder.apply(variables, d), encoder.apply(variables, d, jnp.ones((8, 3), bool))
    )


# --- the offline benchmark with the authors' checkpoint ------------------------------------------


def test_eth_16_frame_windows_match_the_reference_count(data_dir):
    windows = load_split(data_dir, "eth", "test", obs_len=8, pred_len=8)
    assert (len(windows), windows.num_trajectories) == (195, 614)
    assert windows.windows[0].shape[0] == 16


@pytest.mark.slow  # two runs of the offline command, one with S-GAN
def test_offline_with_the_authors_checkpoint_uses_its_pred_len(authors, data_dir, tmp_path):
    import pandas as pd

    def offline(out, *extra):
        argv = ["offline", "--data", str(data_dir), "--scenes", "eth", "--out", str(out)]
        assert main(argv + ["--checkpoint", str(AUTHORS_PT), *extra]) == 0
        table = pd.read_csv(out / "offline.csv")
        steps = pd.read_csv(out / "offline_multistep.csv").step.max()
        return set(table.n_trajectories[table.scene == "eth"]), steps

    # The checkpoint's pred_len (8): 16-frame windows for every predictor.
    assert offline(tmp_path / "a", "--predictors", "cv,sgan-1") == ({614}, 8)
    # --pred-len overrides it: 20-frame windows, the reference count.
    assert offline(tmp_path / "b", "--predictors", "cv", "--pred-len", "12") == ({181}, 12)


def test_skip_first_step_encodes_only_true_displacements(toy, toy_predict):
    """``first_step="skip"`` (the authors' growing history): an agent observed for L positions
    is encoded on its L - 1 true displacements; with every step observed it is the default."""
    from crowdjax.predict.sgan.predictor import history_inputs

    loaded, history = toy
    starts = np.array([0, 2, 5, 7, 9])
    mask = np.arange(9)[:, None] >= starts[None, :]
    displacements, steps, present = history_inputs(
        loaded.config, jnp.asarray(history), jnp.asarray(mask), "skip"
    )
    np.testing.assert_array_equal(present, mask[-1])
    encoder = Encoder(loaded.config.embedding_dim, loaded.config.encoder_h_dim)
    variables = {"params": loaded.params["encoder"]}
    hidden = encoder.apply(variables, displacements, steps)
    for agent in range(4):
        own = np.diff(history[starts[agent] :, agent : agent + 1], axis=0)
        np.testing.assert_allclose(hidden[agent], encoder.apply(variables, own)[0], atol=1e-6)
    full = np.ones((9, 5), bool)
    zero, skip = toy_predict("sgan-20"), toy_predict("sgan-20", first_step="skip")
    key = jax.random.key(2)
    np.testing.assert_allclose(
        skip(loaded.params, key, history, full), zero(loaded.params, key, history, full), atol=1e-6
    )
    assert not np.allclose(
        skip(loaded.params, key, history, mask)[:, :, 1:4],
        zero(loaded.params, key, history, mask)[:, :, 1:4],
    )
    with pytest.raises(ValueError, match="first_step"):
        get_predictor("sgan-1", checkpoint=loaded, first_step="drop")
