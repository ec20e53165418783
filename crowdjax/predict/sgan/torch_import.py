"""Social-GAN PyTorch checkpoints (Gupta et al.'s ``sgan`` code) as crowdjax models.

A Social-GAN checkpoint is a ``torch.save`` of a dict holding ``args`` (the training arguments)
and ``g_state`` (the generator's ``state_dict``); the paper authors' ``sgan.pt`` is a legacy
(pre-1.6) pickle of one. :func:`convert_checkpoint` reads it, maps ``args`` to an
:class:`SGANConfig` and the tensors to the Flax generator's params, and :func:`import_sgan`
writes the result as a crowdjax checkpoint directory (``crowdjax import-sgan``).

Conversion, per PyTorch module of the original generator:

* ``nn.Linear(W (out, in), b)`` computes ``x W^T + b``: Flax kernel ``W^T``, bias ``b``.
* ``nn.LSTM`` (one layer) stacks the gates ``i, f, g, o`` in the 4 H rows of ``weight_ih``
  ``(4H, in)`` and ``weight_hh`` ``(4H, H)`` and adds both biases. Flax's
  ``OptimizedLSTMCell`` keeps one kernel per gate, ``i{gate}`` (input, no bias) and
  ``h{gate}`` (hidden, with bias): ``i{g} = weight_ih[rows g]^T``, ``h{g} = weight_hh[rows g]^T``,
  bias ``bias_ih[rows g] + bias_hh[rows g]``. The cell equations are the same
  (``c' = f c + i g``, ``h' = o tanh(c')``, sigmoid gates, tanh cell input).
* ``pool_net``: ``spatial_embedding`` -> ``spatial_kernel/bias``, ``mlp_pre_pool.0`` ->
  ``pre_pool_kernel/bias`` (the input order ``[embedded relative position, hidden]`` is the
  same), ``mlp_pre_pool.2`` -> ``post_pool``.
* ``mlp_decoder_context.{0,2}`` -> ``context_mlp/dense_{0,1}``; with ``pool_every_timestep``
  also ``decoder.pool_net`` -> ``decoder/pool`` and ``decoder.mlp.{0,2}`` ->
  ``decoder/pool_mlp/dense_{0,1}``.

Unsupported (a :class:`CheckpointError` naming the field): ``batch_norm``, ``num_layers > 1``,
``dropout > 0`` (the MLP layer indices shift), pooling types other than ``pool_net`` and none,
models without the context MLP (no noise, no pooling, equal encoder and decoder sizes).

PyTorch is imported here only, lazily; without it the error says how to install it.
Only load files you trust: a legacy pickle can run code when loaded.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from crowdjax.predict.sgan.checkpoint import (
    Checkpoint,
    CheckpointError,
    git_commit,
    restore_like,
    save_model,
)
from crowdjax.predict.sgan.model import SGANConfig

TORCH_HINT = 'reading a PyTorch checkpoint needs PyTorch: pip install "crowdjax[torch]"'

# The original training arguments worth keeping in provenance (no paths, no machine settings).
MODEL_ARGS = (
    "obs_len",
    "pred_len",
    "embedding_dim",
    "encoder_h_dim_g",
    "decoder_h_dim_g",
    "mlp_dim",
    "bottleneck_dim",
    "noise_dim",
    "noise_type",
    "noise_mix_type",
    "pooling_type",
    "pool_every_timestep",
    "batch_norm",
    "dropout",
    "num_layers",
    "neighborhood_size",
    "grid_size",
)
TRAINING_ARGS = (
    "dataset_name",
    "skip",
    "batch_size",
    "num_iterations",
    "num_epochs",
    "best_k",
    "l2_loss_weight",
    "g_learning_rate",
    "g_steps",
    "d_learning_rate",
    "d_steps",
    "d_type",
    "encoder_h_dim_d",
    "clipping_threshold_g",
    "clipping_threshold_d",
)
NOISE_MIXES = {"global": "global", "ped": "agent"}
GATES = ("i", "f", "g", "o")


def _import_torch():
    try:
        import torch
    except ImportError:
        raise CheckpointError(TORCH_HINT) from None
    return torch


def read_torch_checkpoint(path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(args, g_state)`` of a Social-GAN checkpoint file; tensors as float32 NumPy arrays."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such PyTorch checkpoint file")
    torch = _import_torch()
    try:
        content = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001  (pickle and zip readers raise many types)
        raise CheckpointError(
            f"{path}: not a readable PyTorch checkpoint ({type(error).__name__}: {error})"
        ) from None
    if not isinstance(content, dict) or "args" not in content or "g_state" not in content:
        keys = sorted(content) if isinstance(content, dict) else type(content).__name__
        raise CheckpointError(
            f"{path}: not a Social-GAN checkpoint (expected a dict with 'args' and 'g_state', "
            f"got {keys})"
        )
    args = content["args"]
    if not isinstance(args, dict):
        args = dict(vars(args)) if hasattr(args, "__dict__") else None
    if args is None:
        raise CheckpointError(f"{path}: 'args' is neither a dict nor a namespace")
    state = {}
    for name, tensor in content["g_state"].items():
        if not hasattr(tensor, "detach"):
            raise CheckpointError(f"{path}: g_state[{name!r}] is not a tensor")
        state[name] = tensor.detach().cpu().to(torch.float32).numpy()
    return args, state


def _arg(args: dict, name: str, path):
    if name not in args:
        raise CheckpointError(f"{path}: args has no {name!r}")
    return args[name]


def config_from_args(args: dict[str, Any], path="checkpoint") -> SGANConfig:
    """The :class:`SGANConfig` of Social-GAN training ``args``; unsupported settings raise
    :class:`CheckpointError` naming the field."""
    if args.get("batch_norm", False):
        raise CheckpointError(f"{path}: unsupported batch_norm={args['batch_norm']!r} (only False)")
    if args.get("num_layers", 1) != 1:
        raise CheckpointError(f"{path}: unsupported num_layers={args['num_layers']!r} (only 1)")
    if float(args.get("dropout", 0.0) or 0.0) != 0.0:
        raise CheckpointError(f"{path}: unsupported dropout={args['dropout']!r} (only 0)")
    pooling = args.get("pooling_type", "pool_net")
    if pooling in (None, "", "none", "None"):
        pooling = "none"
    elif pooling != "pool_net":
        raise CheckpointError(
            f"{path}: unsupported pooling_type={pooling!r} (only 'pool_net' or none)"
        )
    noise_dim = _arg(args, "noise_dim", path)
    if isinstance(noise_dim, (tuple, list)):
        if len(noise_dim) != 1:
            raise CheckpointError(f"{path}: unsupported noise_dim={noise_dim!r} (one number)")
        noise_dim = noise_dim[0]
    if not noise_dim:
        raise CheckpointError(
            f"{path}: unsupported noise_dim={noise_dim!r} (a model without noise)"
        )
    noise_type = args.get("noise_type", "gaussian")
    if noise_type not in ("gaussian", "uniform"):
        raise CheckpointError(f"{path}: unsupported noise_type={noise_type!r}")
    noise_mix = args.get("noise_mix_type", "global")
    if noise_mix not in NOISE_MIXES:
        raise CheckpointError(f"{path}: unsupported noise_mix_type={noise_mix!r}")
    d_type = args.get("d_type", "local")
    try:
        return SGANConfig(
            obs_len=int(_arg(args, "obs_len", path)),
            pred_len=int(_arg(args, "pred_len", path)),
            embedding_dim=int(_arg(args, "embedding_dim", path)),
            encoder_h_dim=int(_arg(args, "encoder_h_dim_g", path)),
            decoder_h_dim=int(_arg(args, "decoder_h_dim_g", path)),
            mlp_dim=int(_arg(args, "mlp_dim", path)),
            bottleneck_dim=int(_arg(args, "bottleneck_dim", path)),
            pool_hidden_dim=512,  # fixed in the original PoolHiddenNet
            noise_dim=int(noise_dim),
            noise_type=noise_type,
            noise_mix=NOISE_MIXES[noise_mix],
            pooling=pooling,
            pool_every_step=bool(args.get("pool_every_timestep", False)),
            discriminator_type=d_type if d_type in ("local", "global") else "local",
            discriminator_h_dim=int(args.get("encoder_h_dim_d", 48)),
            logit_relu=True,  # the original discriminator's ReLU after the logit
        )
    except ValueError as error:
        raise CheckpointError(f"{path}: unsupported args ({error})") from None


def _linear(state, prefix):
    return {"kernel": state[f"{prefix}.weight"].T, "bias": state[f"{prefix}.bias"]}


def _lstm(state, prefix, hidden_dim):
    w_ih, w_hh = state[f"{prefix}.weight_ih_l0"], state[f"{prefix}.weight_hh_l0"]
    bias = state[f"{prefix}.bias_ih_l0"] + state[f"{prefix}.bias_hh_l0"]
    cell = {}
    for index, gate in enumerate(GATES):
        rows = slice(index * hidden_dim, (index + 1) * hidden_dim)
        cell[f"i{gate}"] = {"kernel": w_ih[rows].T}
        cell[f"h{gate}"] = {"kernel": w_hh[rows].T, "bias": bias[rows]}
    return cell


def _pool(state, prefix):
    return {
        "spatial_kernel": state[f"{prefix}.spatial_embedding.weight"].T,
        "spatial_bias": state[f"{prefix}.spatial_embedding.bias"],
        "pre_pool_kernel": state[f"{prefix}.mlp_pre_pool.0.weight"].T,
        "pre_pool_bias": state[f"{prefix}.mlp_pre_pool.0.bias"],
        "post_pool": _linear(state, f"{prefix}.mlp_pre_pool.2"),
    }


def _mlp(state, prefix):
    return {"dense_0": _linear(state, f"{prefix}.0"), "dense_1": _linear(state, f"{prefix}.2")}


def expected_tensors(config: SGANConfig) -> list[str]:
    """The ``g_state`` names a Social-GAN generator of ``config`` has."""
    names = []
    for lstm in ("encoder.encoder", "decoder.decoder"):
        names += [f"{lstm}.{p}_l0" for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
    linears = [
        "encoder.spatial_embedding",
        "decoder.spatial_embedding",
        "decoder.hidden2pos",
        "mlp_decoder_context.0",
        "mlp_decoder_context.2",
    ]
    pools = ["pool_net"] if config.pooling == "pool_net" else []
    if config.pool_every_step:
        pools.append("decoder.pool_net")
        linears += ["decoder.mlp.0", "decoder.mlp.2"]
    for pool in pools:
        linears += [
            f"{pool}.spatial_embedding",
            f"{pool}.mlp_pre_pool.0",
            f"{pool}.mlp_pre_pool.2",
        ]
    for linear in linears:
        names += [f"{linear}.weight", f"{linear}.bias"]
    return names


def params_from_state(state: dict[str, np.ndarray], config: SGANConfig, path="checkpoint"):
    """The Flax generator params of a Social-GAN ``g_state`` (NumPy arrays), checked against
    ``config``: every tensor present, none left over, every shape right."""
    import jax

    from crowdjax.predict.sgan.model import init_generator

    expected = expected_tensors(config)
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise CheckpointError(
            f"{path}: g_state does not match its args (missing {missing[:5]}, "
            f"unexpected {extra[:5]})"
        )
    hidden = config.encoder_h_dim
    for name in ("encoder.encoder", "decoder.decoder"):
        rows = state[f"{name}.weight_ih_l0"].shape[0]
        dim = config.encoder_h_dim if name.startswith("encoder") else config.decoder_h_dim
        if rows != 4 * dim:
            raise CheckpointError(
                f"{path}: {name}.weight_ih_l0 has {rows} rows, args need {4 * dim}"
            )
    params = {
        "encoder": {
            "spatial_embedding": _linear(state, "encoder.spatial_embedding"),
            "OptimizedLSTMCell_0": _lstm(state, "encoder.encoder", hidden),
        },
        "context_mlp": _mlp(state, "mlp_decoder_context"),
        "decoder": {
            "spatial_embedding": _linear(state, "decoder.spatial_embedding"),
            "lstm": _lstm(state, "decoder.decoder", config.decoder_h_dim),
            "hidden_to_position": _linear(state, "decoder.hidden2pos"),
        },
    }
    if config.pooling == "pool_net":
        params["pool"] = _pool(state, "pool_net")
    if config.pool_every_step:
        params["decoder"]["pool"] = _pool(state, "decoder.pool_net")
        params["decoder"]["pool_mlp"] = _mlp(state, "decoder.mlp")
    params = jax.tree_util.tree_map(lambda a: np.ascontiguousarray(a, np.float32), params)
    template = jax.eval_shape(lambda: init_generator(jax.random.PRNGKey(0), config))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    restored = restore_like(template, params, Path(str(path)))
    return jax.tree_util.tree_map(jax.numpy.asarray, restored)


def _json_value(value):
    if isinstance(value, (tuple, list)):
        return [_json_value(v) for v in value]
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    return str(value)


def sha256(path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def convert_checkpoint(path) -> Checkpoint:
    """A Social-GAN PyTorch checkpoint file as ``Checkpoint(config, params, provenance)``.

    Provenance: the source file's name (not its path) and sha256, the model and training
    arguments that matter, the conversion time (UTC) and the crowdjax commit."""
    path = Path(path)
    args, state = read_torch_checkpoint(path)
    config = config_from_args(args, path)
    params = params_from_state(state, config, path)
    provenance = {
        "source": "torch-import",
        "source_file": path.name,
        "source_sha256": sha256(path),
        "scene": args.get("dataset_name"),
        "model_args": {k: _json_value(args[k]) for k in MODEL_ARGS if k in args},
        "training_args": {k: _json_value(args[k]) for k in TRAINING_ARGS if k in args},
        "converted_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "crowdjax_commit": git_commit(),
    }
    return Checkpoint(config, params, provenance)


def import_sgan(path, out_dir, overwrite: bool = False) -> Checkpoint:
    """Convert ``path`` (a Social-GAN ``.pt``) and write it as a crowdjax checkpoint
    directory ``out_dir`` (config.json, generator.msgpack, provenance.json).

    A folder that already holds files is refused before any work (it may be a model trained
    there, with its training state), unless it holds a conversion of this same file (the same
    sha256: converted again) or ``overwrite``, which replaces the folder once the conversion
    has succeeded."""
    out_dir = Path(out_dir)
    held = sorted(p.name for p in out_dir.iterdir()) if out_dir.is_dir() else []
    if held and not overwrite and not _holds_conversion_of(out_dir, path):
        shown = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
        raise ValueError(
            f"--out {out_dir} already holds {shown} (not a conversion of {Path(path).name}): "
            "choose another folder, or pass --overwrite to replace it"
        )
    checkpoint = convert_checkpoint(path)
    if held:
        shutil.rmtree(out_dir)
    save_model(out_dir, checkpoint.config, checkpoint.params, checkpoint.provenance)
    return checkpoint


def _holds_conversion_of(folder: Path, path) -> bool:
    """Whether ``folder`` holds only a checkpoint converted from a file with ``path``'s
    content."""
    try:
        provenance = json.loads((folder / "provenance.json").read_text())
    except (OSError, ValueError):
        return False
    checkpoint_files = {"config.json", "generator.msgpack", "provenance.json"}
    return (
        {p.name for p in folder.iterdir()} <= checkpoint_files
        and provenance.get("source") == "torch-import"
        and provenance.get("source_sha256") == sha256(path)
    )
