"""Social GAN (Gupta et al., CVPR 2018) in Flax linen, written for one scene.

Notation (one scene, time first): ``T = obs_len`` observed steps, ``P = pred_len`` predicted
steps, ``N`` agents (padded; ``valid (N,)`` marks the real ones; an optional ``(T, N)`` step mask
lets agents enter the history late, see :func:`generate_with_noise`). Positions ``x`` are metres;
displacements ``Δx[t] = x[t] - x[t-1]`` (``Δx[0] = 0`` for a window's first step, the
Social-GAN convention) are metres per 0.4 s step. Add batch and sample axes with ``vmap``.

Generator::

    e[t]  = Linear_{2->emb}(Δx[t])                   encoder input, t = 0..T-1
    h_enc = LSTM_{emb->enc_h}(e[0..T-1])             final hidden state, (N, enc_h)
    p_i   = max_{j valid} MLP_pool([Linear_{2->emb}(x_j - x_i), h_enc_j])     (N, bottleneck)
    c     = MLP_ctx([h_enc, p])                      (N, dec_h - noise)
    h_dec[0] = [c, z],  cell[0] = 0                  z: noise, global per scene or per agent
    Δx̂[s] = Linear_{dec_h->2}(LSTM_dec(Linear_{2->emb}(Δx̂[s-1]), h_dec[s-1])),
            Δx̂[-1] = Δx[T-1];  optional re-pooling of h_dec after every step.

``MLP_pool = [emb + enc_h -> 512 -> bottleneck]``, ``MLP_ctx = [enc_h + bottleneck -> mlp ->
dec_h - noise]``; as in the original code every MLP layer is followed by a ReLU, the last one
included (the pooled features and the context are therefore >= 0). The max includes the agent
itself (relative position 0), as in the original.

Pooling is computed in factored form: the first pooling layer is linear in the concatenation
``[W_s (x_j - x_i) + b_s, h_j]``, so its pre-activation is ``u_j - v_i + c0`` with
``u_j = x_j W_s W_a + h_j W_h``, ``v_i = x_i W_s W_a`` and ``c0 = b_s W_a + b_1``: the same
function as the original, with the ``N^2 (emb + h) 512`` matrix product replaced by ``N (2 + h)
512`` and a broadcast add. Only the ``512 -> bottleneck`` layer runs per pair.

Discriminator: ``LSTM_{emb->d_h}`` over the embedded displacements of the whole ``T + P``
trajectory; ``local`` classifies each agent's final hidden state with ``MLP [d_h -> mlp -> 1]``;
``global`` first pools the final hidden states (positions at the first step, bottleneck = d_h).
The original's ReLU after the logit (logit >= 0, so the discriminator can never put a fake below
probability 1/2) is *fixed* by default (``logit_relu=False``); set ``logit_relu=True`` to
reproduce it. Hidden layers keep their ReLU.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

NOISE_TYPES = ("gaussian", "uniform")
NOISE_MIXES = ("global", "agent")
POOLINGS = ("pool_net", "none")
DISCRIMINATOR_TYPES = ("local", "global")


@dataclass(frozen=True)
class SGANConfig:
    """Everything that fixes the model's shapes. Default: the released S-GAN small model."""

    obs_len: int = 8
    pred_len: int = 12
    embedding_dim: int = 16
    encoder_h_dim: int = 32
    decoder_h_dim: int = 32
    mlp_dim: int = 64
    bottleneck_dim: int = 8
    pool_hidden_dim: int = 512
    noise_dim: int = 8
    noise_type: str = "gaussian"  # "gaussian" | "uniform" (U(-1, 1))
    noise_mix: str = "global"  # "global" (one z per scene) | "agent" (one z per agent)
    pooling: str = "pool_net"  # "pool_net" | "none"
    pool_every_step: bool = False
    discriminator_type: str = "local"  # "local" | "global"
    discriminator_h_dim: int = 48
    logit_relu: bool = False  # True reproduces the original ReLU after the logit

    def __post_init__(self):
        for name, allowed in (
            ("noise_type", NOISE_TYPES),
            ("noise_mix", NOISE_MIXES),
            ("pooling", POOLINGS),
            ("discriminator_type", DISCRIMINATOR_TYPES),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}; expected one of {allowed}")
        if self.noise_dim >= self.decoder_h_dim:
            raise ValueError("noise_dim must be smaller than decoder_h_dim")
        if self.pool_every_step and self.pooling == "none":
            raise ValueError("pool_every_step needs pooling='pool_net'")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SGANConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown S-GAN config fields {unknown}")
        return cls(**values)


class MLP(nn.Module):
    """Dense layers, each followed by a ReLU (``relu_last`` decides the last one)."""

    features: tuple[int, ...]
    relu_last: bool = True

    @nn.compact
    def __call__(self, inputs: jax.Array) -> jax.Array:
        x = inputs
        for layer, width in enumerate(self.features):
            x = nn.Dense(width, name=f"dense_{layer}")(x)
            if layer < len(self.features) - 1 or self.relu_last:
                x = nn.relu(x)
        return x


class PoolNet(nn.Module):
    """Social-GAN's pool_net: max over agents of ``MLP([emb(x_j - x_i), h_j])``.

    ``hidden (N, H)``, ``positions (N, 2)`` metres, ``valid (N,)`` -> ``(N, bottleneck)``, zero
    for padded agents. Factored first layer, see the module docstring.
    """

    embedding_dim: int
    hidden_dim: int
    bottleneck_dim: int

    @nn.compact
    def __call__(self, hidden: jax.Array, positions: jax.Array, valid: jax.Array) -> jax.Array:
        init = nn.initializers.lecun_normal()
        zeros = nn.initializers.zeros
        input_dim = hidden.shape[-1]
        w_s = self.param("spatial_kernel", init, (2, self.embedding_dim))
        b_s = self.param("spatial_bias", zeros, (self.embedding_dim,))
        w_1 = self.param("pre_pool_kernel", init, (self.embedding_dim + input_dim, self.hidden_dim))
        b_1 = self.param("pre_pool_bias", zeros, (self.hidden_dim,))
        w_a, w_h = w_1[: self.embedding_dim], w_1[self.embedding_dim :]
        position_kernel = w_s @ w_a  # (2, hidden_dim)
        v = positions @ position_kernel  # (N, D)
        u = v + hidden @ w_h  # (N, D)
        offset = b_s @ w_a + b_1
        # pre[i, j] = u_j - v_i + offset  (row i pools over columns j)
        pre = nn.relu(u[None, :, :] - v[:, None, :] + offset)  # (N, N, D)
        pair = nn.relu(nn.Dense(self.bottleneck_dim, name="post_pool")(pre))  # (N, N, bottleneck)
        pair = jnp.where(valid[None, :, None], pair, -jnp.inf)
        pooled = jnp.max(pair, axis=1)
        return jnp.where(valid[:, None], pooled, 0.0)


def relative(positions: jax.Array) -> jax.Array:
    """Displacements with a zero first entry. ``(T, N, 2) -> (T, N, 2)``."""
    return jnp.concatenate([jnp.zeros_like(positions[:1]), jnp.diff(positions, axis=0)], axis=0)


def observed_suffix(valid: jax.Array, steps: int) -> jax.Array:
    """The per-step observation mask ``(T, N)`` of a history of ``steps`` positions.

    ``valid (N,)``: every step of a valid agent is observed. ``valid (T, N)``: only the
    contiguous run of observed steps that ends at the last step counts (an agent with
    ``valid[-1] = False`` is absent; an observed step before a gap is ignored).
    """
    valid = jnp.asarray(valid, bool)
    if valid.ndim == 1:
        return jnp.broadcast_to(valid, (steps,) + valid.shape)
    if valid.ndim != 2 or valid.shape[0] != steps:
        raise ValueError(f"valid must be (N,) or ({steps}, N), got shape {valid.shape}")
    return jnp.flip(jnp.cumprod(jnp.flip(valid, 0), axis=0), 0).astype(bool)


def masked_relative(positions: jax.Array, observed: jax.Array) -> jax.Array:
    """Displacements ``x[t] - x[t-1]`` where both steps are observed, else zero: an agent's
    first observed step gets a zero displacement (Social-GAN's ``obs_rel[0] = 0``).
    ``(T, N, 2), (T, N) -> (T, N, 2)``; with every step observed this is :func:`relative`."""
    previous = jnp.concatenate([jnp.zeros_like(observed[:1]), observed[:-1]], axis=0)
    shifted = jnp.concatenate([positions[:1], positions[:-1]], axis=0)
    both = (observed & previous)[..., None]
    return jnp.where(both, positions - shifted, 0.0)


class Encoder(nn.Module):
    """``LSTM(Linear_{2->emb}(Δx))`` final hidden state. ``(T, N, 2) -> (N, h)``.

    ``mask (T, N)`` (optional): steps where it is False leave an agent's LSTM state unchanged
    (zero before its first observed step), as if the agent's sequence had only its observed
    steps.
    """

    embedding_dim: int
    hidden_dim: int

    @nn.compact
    def __call__(self, displacements: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        embedded = nn.Dense(self.embedding_dim, name="spatial_embedding")(displacements)
        if mask is None:
            mask = jnp.ones(displacements.shape[:-1], bool)
        cell = nn.OptimizedLSTMCell(self.hidden_dim)
        carry = cell.initialize_carry(jax.random.key(0), embedded.shape[1:])

        def step(cell, carry, inputs):
            x, keep = inputs
            updated, _ = cell(carry, x)
            carry = jax.tree.map(lambda n, o: jnp.where(keep[..., None], n, o), updated, carry)
            return carry, None

        scan = nn.scan(step, variable_broadcast="params", split_rngs={"params": False})
        (_, hidden), _ = scan(cell, carry, (embedded, mask))
        return hidden


class DecoderStep(nn.Module):
    """One decoder step: ``Δx̂ = Linear(LSTM(emb(Δx̂_prev)))``, optional re-pooling."""

    config: SGANConfig

    @nn.compact
    def __call__(self, carry, _):
        cfg = self.config
        lstm_carry, last_displacement, position, valid = carry
        embedded = nn.Dense(cfg.embedding_dim, name="spatial_embedding")(last_displacement)
        lstm_carry, hidden = nn.OptimizedLSTMCell(cfg.decoder_h_dim, name="lstm")(
            lstm_carry, embedded
        )
        displacement = nn.Dense(2, name="hidden_to_position")(hidden)
        position = position + displacement
        if cfg.pool_every_step:
            pooled = PoolNet(
                cfg.embedding_dim, cfg.pool_hidden_dim, cfg.bottleneck_dim, name="pool"
            )(hidden, position, valid)
            hidden = MLP((cfg.mlp_dim, cfg.decoder_h_dim), name="pool_mlp")(
                jnp.concatenate([hidden, pooled], axis=-1)
            )
            lstm_carry = (lstm_carry[0], hidden)
        return (lstm_carry, displacement, position, valid), displacement


class Generator(nn.Module):
    """The S-GAN generator for one scene; ``context`` then ``decode`` (or ``__call__``)."""

    config: SGANConfig

    def setup(self):
        cfg = self.config
        self.encoder = Encoder(cfg.embedding_dim, cfg.encoder_h_dim)
        if cfg.pooling == "pool_net":
            self.pool = PoolNet(cfg.embedding_dim, cfg.pool_hidden_dim, cfg.bottleneck_dim)
        self.context_mlp = MLP((cfg.mlp_dim, cfg.decoder_h_dim - cfg.noise_dim))
        self.decoder = nn.scan(
            DecoderStep,
            variable_broadcast="params",
            split_rngs={"params": False},
            length=cfg.pred_len,
        )(cfg)

    def context(self, observed_displacements, last_positions, valid, step_mask=None):
        """Encoder and pooling, run once per scene. ``(T, N, 2), (N, 2), (N,) -> (N, C)``;
        ``step_mask (T, N)`` (optional): the encoder skips unobserved steps (see Encoder)."""
        hidden = self.encoder(observed_displacements, step_mask)
        if self.config.pooling == "pool_net":
            pooled = self.pool(hidden, last_positions, valid)
            hidden = jnp.concatenate([hidden, pooled], axis=-1)
        return self.context_mlp(hidden)

    def decode(self, context, noise, last_displacement, last_positions, valid):
        """Decoder for one noise sample: ``(N, C), (N, noise), (N, 2), (N, 2), (N,) -> (P, N, 2)``
        predicted displacements (metres per step)."""
        hidden = jnp.concatenate([context, noise], axis=-1)
        carry = ((jnp.zeros_like(hidden), hidden), last_displacement, last_positions, valid)
        _, displacements = self.decoder(carry, None)
        return displacements

    def __call__(self, observed_displacements, last_positions, valid, noise, step_mask=None):
        context = self.context(observed_displacements, last_positions, valid, step_mask)
        return self.decode(context, noise, observed_displacements[-1], last_positions, valid)


class Discriminator(nn.Module):
    """Per-agent real/fake logit of a whole ``(T + P, N, 2)`` trajectory. ``-> (N,)``."""

    config: SGANConfig

    @nn.compact
    def __call__(self, positions, displacements, valid):
        cfg = self.config
        hidden = Encoder(cfg.embedding_dim, cfg.discriminator_h_dim, name="encoder")(displacements)
        if cfg.discriminator_type == "global":
            hidden = PoolNet(
                cfg.embedding_dim, cfg.pool_hidden_dim, cfg.discriminator_h_dim, name="pool"
            )(hidden, positions[0], valid)
        logit = MLP((cfg.mlp_dim, 1), relu_last=cfg.logit_relu, name="classifier")(hidden)
        return logit[:, 0]


def sample_noise(key: jax.Array, config: SGANConfig, num_agents: int) -> jax.Array:
    """``z (N, noise_dim)``: N(0, 1) or U(-1, 1); one vector shared by the scene (global) or
    one per agent."""
    shape = (1 if config.noise_mix == "global" else num_agents, config.noise_dim)
    if config.noise_type == "gaussian":
        z = jax.random.normal(key, shape)
    else:
        z = jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    return jnp.broadcast_to(z, (num_agents, config.noise_dim))


@functools.partial(jax.jit, static_argnums=(1, 2))
def init_generator(key: jax.Array, config: SGANConfig, num_agents: int = 2):
    """Random generator params (one compiled program: the same values as Flax's op-by-op
    ``init``, which compiles each of its few hundred operations apart, 8 s of a training's
    start on this project's CPU)."""
    obs = jnp.zeros((config.obs_len, num_agents, 2))
    valid = jnp.ones((num_agents,), bool)
    noise = jnp.zeros((num_agents, config.noise_dim))
    return Generator(config).init(key, obs, obs[-1], valid, noise)["params"]


@functools.partial(jax.jit, static_argnums=(1, 2))
def init_discriminator(key: jax.Array, config: SGANConfig, num_agents: int = 2):
    """Random discriminator params (compiled as :func:`init_generator`)."""
    traj = jnp.zeros((config.obs_len + config.pred_len, num_agents, 2))
    valid = jnp.ones((num_agents,), bool)
    return Discriminator(config).init(key, traj, traj, valid)["params"]


def generate(
    params,
    key: jax.Array,
    config: SGANConfig,
    observed: jax.Array,
    valid: jax.Array,
    num_samples: int,
) -> jax.Array:
    """Sample futures for one scene; encoder and pooling once, decoder vmapped over samples.

    ``observed (T, N, 2)`` absolute metres, first displacement taken as zero (Social-GAN).
    Returns absolute positions ``(num_samples, P, N, 2)``.
    """
    displacements = relative(observed)
    return generate_from_displacements(
        params, key, config, displacements, observed[-1], valid, num_samples
    )


def generate_from_displacements(
    params, key, config: SGANConfig, displacements, last_positions, valid, num_samples: int
) -> jax.Array:
    """As ``generate`` from displacements ``(T, N, 2)`` and last positions ``(N, 2)``;
    returns absolute positions ``(num_samples, P, N, 2)``."""
    predicted = sample_displacements(
        params, key, config, displacements, last_positions, valid, num_samples
    )
    return last_positions + jnp.cumsum(predicted, axis=1)


def sample_displacements(
    params, key, config: SGANConfig, displacements, last_positions, valid, num_samples: int
) -> jax.Array:
    """Predicted displacements ``(num_samples, P, N, 2)``; context computed once."""
    model = Generator(config)
    variables = {"params": params}
    context = model.apply(variables, displacements, last_positions, valid, method=Generator.context)
    num_agents = valid.shape[0]
    keys = jax.random.split(key, num_samples)
    noise = jax.vmap(lambda k: sample_noise(k, config, num_agents))(keys)

    def one(z):
        return model.apply(
            variables, context, z, displacements[-1], last_positions, valid, method=Generator.decode
        )

    return jax.vmap(one)(noise)


def with_pred_len(config: SGANConfig, pred_len: int | None) -> SGANConfig:
    """``config`` with the decoder run for ``pred_len`` steps (None: the model's own).

    The decoder's step count is static (``nn.scan`` length) and no weight depends on it, so a
    model trained for 8 steps can be run for 4 or 12."""
    if pred_len is None or pred_len == config.pred_len:
        return config
    if isinstance(pred_len, bool) or not isinstance(pred_len, int) or pred_len < 1:
        raise ValueError(f"pred_len must be a positive integer, got {pred_len!r}")
    return dataclasses.replace(config, pred_len=pred_len)


def broadcast_noise(noise: jax.Array, config: SGANConfig, num_agents: int) -> jax.Array:
    """``(S, noise_dim)`` (one z per sample, shared by the scene) or ``(S, N, noise_dim)``
    -> ``(S, N, noise_dim)``."""
    noise = jnp.asarray(noise)
    if noise.ndim not in (2, 3) or noise.shape[-1] != config.noise_dim:
        raise ValueError(
            f"noise must be (S, {config.noise_dim}) or (S, N, {config.noise_dim}), "
            f"got shape {noise.shape}"
        )
    if noise.ndim == 2:
        noise = noise[:, None, :]
    return jnp.broadcast_to(noise, (noise.shape[0], num_agents, config.noise_dim))


def futures_from_displacements(
    params,
    config: SGANConfig,
    displacements: jax.Array,
    last_positions: jax.Array,
    valid: jax.Array,
    noise: jax.Array,
    step_mask: jax.Array | None = None,
    pred_len: int | None = None,
) -> jax.Array:
    """Absolute futures ``(S, P, N, 2)`` for given noise; encoder and pooling once.

    ``displacements (T, N, 2)``, ``last_positions (N, 2)``, ``valid (N,)`` agents present at
    the last step (pooling), ``noise`` as :func:`broadcast_noise`, ``step_mask (T, N)`` the
    encoder's observed steps (None: all), ``pred_len`` decoder steps (None: the model's)."""
    model = Generator(with_pred_len(config, pred_len))
    variables = {"params": params}
    context = model.apply(
        variables, displacements, last_positions, valid, step_mask, method=Generator.context
    )
    noise = broadcast_noise(noise, config, valid.shape[0])
    if config.pool_every_step:

        def one(z):
            return model.apply(
                variables,
                context,
                z,
                displacements[-1],
                last_positions,
                valid,
                method=Generator.decode,
            )

        predicted = jax.vmap(one)(noise)
    else:
        predicted = folded_decode(
            params["decoder"], context, noise, displacements[-1], model.config.pred_len
        )
    return last_positions + jnp.cumsum(predicted, axis=1)


def folded_decode(decoder, context, noise, last_displacement, pred_len: int) -> jax.Array:
    """The decoder without re-pooling (``pool_every_step=False``) for every noise sample at
    once, in folded form: predicted displacements ``(S, P, N, 2)`` of ``context (N, C)``,
    ``noise (S, N, noise)``, ``last_displacement (N, 2)``; the same function as
    :meth:`Generator.decode` (equal to float rounding, ``tests/test_sgan.py``).

    The step's input is the embedded previous displacement, itself linear in the previous
    hidden state (``Δx̂[s-1] = h[s-1] W_o + b_o``), so from the second step on the LSTM's gate
    pre-activations are one product ``h[s-1] (W_hh + W_o W_e W_ih) + b``: one ``(S N, dec_h) x
    (dec_h, 4 dec_h)`` matrix product per step instead of the embedding, the input and hidden
    products and the output layer."""
    lstm = decoder["lstm"]
    gates = "ifgo"  # flax OptimizedLSTMCell: i, f, o sigmoid; g tanh
    w_input = jnp.concatenate([lstm[f"i{g}"]["kernel"] for g in gates], axis=1)  # (emb, 4h)
    w_hidden = jnp.concatenate([lstm[f"h{g}"]["kernel"] for g in gates], axis=1)  # (h, 4h)
    b_hidden = jnp.concatenate([lstm[f"h{g}"]["bias"] for g in gates])
    w_embed = decoder["spatial_embedding"]["kernel"]  # (2, emb)
    b_embed = decoder["spatial_embedding"]["bias"]
    w_out = decoder["hidden_to_position"]["kernel"]  # (h, 2)
    b_out = decoder["hidden_to_position"]["bias"]
    displacement_to_gates = w_embed @ w_input  # (2, 4h)
    b_first = b_embed @ w_input + b_hidden
    w_recurrent = w_hidden + w_out @ displacement_to_gates
    b_recurrent = b_first + b_out @ displacement_to_gates

    def cell(c, pre):
        i, f, g, o = jnp.split(pre, 4, axis=-1)
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        return c, jax.nn.sigmoid(o) * jnp.tanh(c)

    num_samples = noise.shape[0]
    hidden = jnp.concatenate(
        [jnp.broadcast_to(context, (num_samples, *context.shape)), noise], axis=-1
    )  # (S, N, h)
    first = last_displacement @ displacement_to_gates + b_first  # (N, 4h), every sample's
    c, hidden = cell(jnp.zeros_like(hidden), first + hidden @ w_hidden)

    def step(carry, _):
        c, hidden = carry
        c, hidden = cell(c, hidden @ w_recurrent + b_recurrent)
        return (c, hidden), hidden @ w_out + b_out

    _, later = jax.lax.scan(step, (c, hidden), None, length=pred_len - 1)  # (P - 1, S, N, 2)
    displacements = jnp.concatenate([(hidden @ w_out + b_out)[None], later], axis=0)
    return jnp.moveaxis(displacements, 0, 1)


def generate_with_noise(
    params,
    config: SGANConfig,
    observed: jax.Array,
    valid: jax.Array,
    noise: jax.Array,
    pred_len: int | None = None,
) -> jax.Array:
    """Futures of one scene for given noise vectors, with Social-GAN's input convention.

    Args:
      observed: ``(T, N, 2)`` absolute positions, metres, oldest first (any ``T >= 1``).
      valid: ``(N,)`` bool (every step of a valid agent observed) or ``(T, N)`` per-step mask
        (see :func:`observed_suffix`). Each agent's first observed step has a zero
        displacement (``obs_rel[0] = 0``) and the encoder skips the steps before it, so an agent
        observed for its last ``L`` steps gets exactly the futures the model gives on those ``L``
        positions alone. Pooling uses the agents observed at the last step.
      noise: ``(S, noise_dim)`` (one z per sample for the whole scene: Social-GAN's global
        mixing, ``user_noise``) or ``(S, N, noise_dim)``.
      pred_len: decoder steps (None: ``config.pred_len``).

    Returns ``(S, pred_len, N, 2)`` absolute positions, ``observed[-1] + cumsum(Δx̂)``.
    """
    mask = observed_suffix(valid, observed.shape[0])
    displacements = masked_relative(observed, mask)
    return futures_from_displacements(
        params, config, displacements, observed[-1], mask[-1], noise, mask, pred_len
    )


def discriminate(params, config: SGANConfig, positions, displacements, valid) -> jax.Array:
    """Discriminator logits ``(N,)`` of one scene's full trajectories."""
    return Discriminator(config).apply({"params": params}, positions, displacements, valid)
