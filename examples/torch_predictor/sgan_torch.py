"""Social GAN's generator (Gupta et al., CVPR 2018) in PyTorch, as a crowdjax host predictor.

The modules and their parameter names are the original ``sgan`` code's ``TrajectoryGenerator``
for the configuration of the paper authors' ``sgan.pt`` (``pool_net`` pooling, one LSTM layer, no
batch norm, no dropout, global noise, no re-pooling in the decoder), so that
``load_state_dict(checkpoint["g_state"])`` fills every tensor, strictly. What differs is the
batch layout only: the original concatenates the people of all scenes and pools within
``seq_start_end`` ranges; here scenes are padded to ``A`` agents, ``(B, A)``, and pooling skips the
padded ones, which is the same function on each scene.

Per scene (``T`` observed displacements, ``P`` predicted steps; metres, metres per 0.4 s step)::

    h_enc   = LSTM(Linear_{2->16}(Δx[0..T-1]))              encoder.*
    p_i     = max_j MLP_{48->512->8}([Linear_{2->16}(x_j - x_i), h_enc_j])   pool_net.*
    h_dec   = [MLP_{40->64->24}([h_enc, p]), z]             mlp_decoder_context.*, z: 8 noise
    Δx̂[s]  = Linear_{32->2}(LSTM(Linear_{2->16}(Δx̂[s-1])))   decoder.*, Δx̂[-1] = Δx[T-1]

Every MLP layer is followed by a ReLU, the last one included, as in the original.

:func:`host_function` adds crowdjax's history convention around it (the one of
:mod:`crowdjax.predict.sgan.predictor`, its ``first_step`` options included:
:func:`encoder_inputs`): an agent's observed steps are the run ending now, its first observed
position gets a zero displacement (``"zero"``) and the encoder keeps its zero state over the
steps before it; a history of ``obs_len + 1`` positions gives ``obs_len`` true displacements;
pooling uses the agents present at the last step. Noise ``"ones"`` is the
all-ones vector (the released S-GAN-1's mode: both sides draw nothing); ``"random"`` draws each
trial's ``num_samples`` vectors from a ``torch.Generator`` seeded from its key
(:func:`crowdjax.predict.host.torch_generators`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from crowdjax.predict.host import host_predictor, torch_generators


def mlp(sizes: list[int]) -> nn.Sequential:
    """``Linear, ReLU`` for each layer (the original ``make_mlp`` without batch norm and
    dropout: layer ``k``'s Linear is item ``2k``)."""
    layers = []
    for width_in, width_out in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(width_in, width_out), nn.ReLU()]
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    def __init__(self, embedding_dim: int, h_dim: int):
        super().__init__()
        self.h_dim = h_dim
        self.spatial_embedding = nn.Linear(2, embedding_dim)
        self.encoder = nn.LSTM(embedding_dim, h_dim, 1)

    def forward(self, displacements: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(T, M, 2), (T, M) bool -> (M, h)``: the final hidden state, the state kept where
        ``mask`` is false (one step at a time; with every step observed this is the original's
        one call over the sequence)."""
        embedded = self.spatial_embedding(displacements)
        state = (
            displacements.new_zeros(1, displacements.shape[1], self.h_dim),
            displacements.new_zeros(1, displacements.shape[1], self.h_dim),
        )
        for step in range(displacements.shape[0]):
            _, updated = self.encoder(embedded[step : step + 1], state)
            keep = mask[step][None, :, None]
            state = tuple(torch.where(keep, new, old) for new, old in zip(updated, state))
        return state[0][0]


class PoolHiddenNet(nn.Module):
    def __init__(self, embedding_dim: int, h_dim: int, bottleneck_dim: int):
        super().__init__()
        self.spatial_embedding = nn.Linear(2, embedding_dim)
        self.mlp_pre_pool = mlp([embedding_dim + h_dim, 512, bottleneck_dim])

    def forward(self, hidden, positions, present):
        """``(B, A, h), (B, A, 2), (B, A) -> (B, A, bottleneck)``; row ``i`` pools over the
        present agents ``j`` (itself included), zero for absent ``i``."""
        relative = positions[:, None, :, :] - positions[:, :, None, :]  # [b, i, j] = x_j - x_i
        agents = hidden.shape[1]
        others = hidden[:, None, :, :].expand(-1, agents, -1, -1)
        pair = self.mlp_pre_pool(torch.cat([self.spatial_embedding(relative), others], dim=-1))
        pair = pair.masked_fill(~present[:, None, :, None], float("-inf"))
        pooled = pair.max(dim=2).values
        return torch.where(present[..., None], pooled, torch.zeros_like(pooled))


class Decoder(nn.Module):
    def __init__(self, embedding_dim: int, h_dim: int):
        super().__init__()
        self.spatial_embedding = nn.Linear(2, embedding_dim)
        self.decoder = nn.LSTM(embedding_dim, h_dim, 1)
        self.hidden2pos = nn.Linear(h_dim, 2)

    def forward(self, hidden, last_displacement, pred_len: int) -> torch.Tensor:
        """``(M, h), (M, 2) -> (P, M, 2)`` predicted displacements."""
        state = (hidden[None], torch.zeros_like(hidden[None]))
        displacement, out = last_displacement, []
        for _ in range(pred_len):
            output, state = self.decoder(self.spatial_embedding(displacement)[None], state)
            displacement = self.hidden2pos(output[0])
            out.append(displacement)
        return torch.stack(out)


class TrajectoryGenerator(nn.Module):
    """The generator, over padded scenes: ``forward(displacements (T, B, A, 2), mask (T, B, A),
    last_positions (B, A, 2), present (B, A), noise (S, B, noise_dim), pred_len)`` ->
    predicted displacements ``(S, P, B, A, 2)``."""

    def __init__(self, args: dict):
        super().__init__()
        noise_dim = (
            args["noise_dim"][0]
            if isinstance(args["noise_dim"], (list, tuple))
            else args["noise_dim"]
        )
        self.noise_dim = int(noise_dim)
        embedding, encoder_h, decoder_h = (
            args["embedding_dim"],
            args["encoder_h_dim_g"],
            args["decoder_h_dim_g"],
        )
        self.encoder = Encoder(embedding, encoder_h)
        self.pool_net = PoolHiddenNet(embedding, encoder_h, args["bottleneck_dim"])
        self.mlp_decoder_context = mlp(
            [encoder_h + args["bottleneck_dim"], args["mlp_dim"], decoder_h - self.noise_dim]
        )
        self.decoder = Decoder(embedding, decoder_h)

    def forward(self, displacements, mask, last_positions, present, noise, pred_len: int):
        steps, batch, agents, _ = displacements.shape
        hidden = self.encoder(displacements.reshape(steps, -1, 2), mask.reshape(steps, -1))
        hidden = hidden.reshape(batch, agents, -1)
        pooled = self.pool_net(hidden, last_positions, present)
        context = self.mlp_decoder_context(torch.cat([hidden, pooled], dim=-1))  # (B, A, C)
        samples = noise.shape[0]
        z = noise[:, :, None, :].expand(-1, -1, agents, -1)  # one z per scene (global)
        start = torch.cat([context[None].expand(samples, -1, -1, -1), z], dim=-1)
        last = displacements[-1][None].expand(samples, -1, -1, -1)
        predicted = self.decoder(start.reshape(-1, start.shape[-1]), last.reshape(-1, 2), pred_len)
        return predicted.reshape(pred_len, samples, batch, agents, 2).transpose(0, 1)


def load_generator(path: str | Path) -> tuple[TrajectoryGenerator, dict]:
    """The generator of a Social-GAN checkpoint file (``{"args", "g_state"}``), its state dict
    loaded strictly, in eval mode; and its ``args``."""
    checkpoint = torch.load(Path(path), map_location="cpu", weights_only=True)
    args = dict(checkpoint["args"])
    generator = TrajectoryGenerator(args)
    generator.load_state_dict(checkpoint["g_state"], strict=True)
    return generator.eval(), args


FIRST_STEPS = ("zero", "skip", "origin")


def encoder_inputs(history: np.ndarray, observed: np.ndarray, obs_len: int, first_step="zero"):
    """crowdjax's S-GAN history convention (module docstring) over a batch: displacements
    ``(T', B, A, 2)``, the encoder's mask ``(T', B, A)`` and the agents present now ``(B, A)``.

    ``first_step`` as :func:`crowdjax.predict.sgan.predictor.history_inputs`: an agent's first
    observed position enters as a zero displacement (``"zero"``), not at all (``"skip"``), or
    as ``"skip"`` but with an agent seen at one position only given that position itself as
    its one displacement (``"origin"``)."""
    if first_step not in FIRST_STEPS:
        raise ValueError(f"first_step must be one of {FIRST_STEPS}, got {first_step!r}")
    mask = np.flip(np.cumprod(np.flip(observed, 1), axis=1), 1).astype(bool)  # the run ending now
    present = mask[:, -1]
    previous = np.concatenate([np.zeros_like(mask[:, :1]), mask[:, :-1]], axis=1)
    shifted = np.concatenate([history[:, :1], history[:, :-1]], axis=1)
    displacements = np.where((mask & previous)[..., None], history - shifted, 0.0)
    if first_step in ("skip", "origin"):
        true = mask & previous
        if first_step == "origin":
            single = present & (mask.sum(axis=1) == 1)  # (B, A): seen now only
            displacements[:, -1] = np.where(single[..., None], history[:, -1], displacements[:, -1])
            true[:, -1] |= single
        mask = true
    if history.shape[1] == obs_len + 1:
        displacements, mask = displacements[:, 1:], mask[:, 1:]
    elif history.shape[1] > obs_len + 1:
        raise ValueError(f"S-GAN takes at most {obs_len + 1} positions, got {history.shape[1]}")
    return (
        np.ascontiguousarray(displacements.transpose(1, 0, 2, 3), np.float32),
        np.ascontiguousarray(mask.transpose(1, 0, 2)),
        present,
    )


def host_function(
    generator: TrajectoryGenerator,
    obs_len: int,
    num_samples: int,
    pred_len: int,
    noise: str = "ones",
    first_step: str = "zero",
):
    """``function(history, observed, key_data) -> (B, S, P, A, 2)`` of
    :mod:`crowdjax.predict.host` running ``generator``."""
    if noise not in ("ones", "random"):
        raise ValueError(f"noise must be 'ones' or 'random', got {noise!r}")

    @torch.no_grad()
    def predict(history, observed, key_data):
        displacements, mask, present = encoder_inputs(history, observed, obs_len, first_step)
        batch = history.shape[0]
        shape = (num_samples, generator.noise_dim)
        if noise == "ones":
            z = torch.ones((num_samples, batch, generator.noise_dim))
        else:  # trial b's samples from its own generator
            z = torch.stack(
                [torch.randn(shape, generator=g) for g in torch_generators(key_data)], 1
            )
        predicted = generator(
            torch.from_numpy(displacements),
            torch.from_numpy(mask),
            torch.from_numpy(np.ascontiguousarray(history[:, -1])),
            torch.from_numpy(np.ascontiguousarray(present)),
            z,
            pred_len,
        )  # (S, P, B, A, 2)
        futures = history[:, -1][:, None, None] + np.cumsum(
            predicted.numpy().transpose(2, 0, 1, 3, 4), axis=2
        )
        return futures

    return predict


def torch_sgan_predictor(
    path: str | Path,
    name: str = "torch-sgan",
    num_samples: int = 1,
    pred_len: int | None = None,
    noise: str = "ones",
    first_step: str = "zero",
):
    """The PyTorch S-GAN of checkpoint ``path`` as a host predictor (``pred_len``: decoder steps,
    None: the model's own; ``noise``, ``first_step``: module docstring, :func:`encoder_inputs`)."""
    generator, args = load_generator(path)
    pred_len = int(args["pred_len"]) if pred_len is None else pred_len
    function = host_function(
        generator, int(args["obs_len"]), num_samples, pred_len, noise, first_step
    )
    return host_predictor(name, function, num_samples, pred_len)
