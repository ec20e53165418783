import dataclasses
import functools
from pathlib import Path

import jax
import numpy as np
import pytest

from crowdjax.predict import available, get_predictor, load_params

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"


def straight_lines(num_agents=3, obs_len=8):
    """Agent i walks with velocity (0.1 i + 0.2, -0.05 i) per step from (i, 2i); float32 on the
    host (the tests slice it freely; on the device every new slice would compile)."""
    t = np.arange(obs_len + 12, dtype=np.float32)[:, None, None]
    agents = np.arange(num_agents, dtype=np.float32)
    start = np.stack([agents, 2 * agents], -1)
    velocity = np.stack(
        [np.float32(0.1) * agents + np.float32(0.2), np.float32(-0.05) * agents], -1
    )
    return start + t * velocity


def test_registry_names_and_unknown_name():
    assert {"cv", "cvn"} <= set(available())
    with pytest.raises(ValueError, match="unknown predictor 'nope'"):
        get_predictor("nope")


def test_a_predictor_holds_no_weights_and_is_one_cache_key_for_every_checkpoint():
    """S-GAN built from two checkpoints of one model: equal, one hash, one cache entry (the
    study's compiled batch), no array inside; its weights come from ``load_params`` with the
    checkpoint (different for each), random ones from ``init`` without one."""
    from crowdjax.evaluate import make_device_batch
    from crowdjax.predict.sgan.checkpoint import load_checkpoint
    from crowdjax.profiles import get_profile

    paths = {scene: str(CHECKPOINTS / f"sgan_{scene}") for scene in ("eth", "hotel")}
    eth, hotel = (get_predictor("sgan-1", checkpoint=paths[s]) for s in ("eth", "hotel"))
    assert eth == hotel and hash(eth) == hash(hotel)
    assert not [f for f in eth if isinstance(f, jax.Array | np.ndarray)]
    built = []

    @functools.lru_cache(maxsize=None)
    def compiled(predictor):
        built.append(predictor)
        return object()

    assert compiled(eth) is compiled(hotel) and len(built) == 1
    config, devices = get_profile("crowdjax").trial_config("sgan-1", True), tuple(jax.devices())
    assert make_device_batch(eth, config, devices) is make_device_batch(hotel, config, devices)
    assert eth.needs_checkpoint and not get_predictor("cv").needs_checkpoint
    weights = {s: load_params(p, paths[s], None) for s, p in (("eth", eth), ("hotel", hotel))}
    expected = jax.tree.leaves(load_checkpoint(paths["eth"]).params)
    for a, b in zip(jax.tree.leaves(weights["eth"]), expected, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not all(
        np.array_equal(a, b)
        for a, b in zip(*(jax.tree.leaves(w) for w in weights.values()), strict=True)
    )
    fresh = load_params(eth, None, jax.random.key(0))  # no checkpoint: init(key)
    assert jax.tree.structure(fresh) == jax.tree.structure(weights["eth"])
    assert not np.array_equal(jax.tree.leaves(fresh)[0], expected[0])


def test_a_checkpoint_of_another_model_is_refused_and_plain_predictors_ignore_it():
    from crowdjax.predict.sgan.checkpoint import load_checkpoint

    loaded = load_checkpoint(CHECKPOINTS / "sgan_eth")
    predictor = get_predictor("sgan-20", checkpoint=loaded)
    other = loaded._replace(config=dataclasses.replace(loaded.config, encoder_h_dim=16))
    with pytest.raises(ValueError, match="another model"):
        load_params(predictor, other, None)
    for name in available():
        plain = get_predictor(name)
        hash(plain)  # every registered predictor is hashable (a cache key)
        if not plain.needs_checkpoint:
            assert load_params(plain, loaded, jax.random.key(0)) == plain.init(jax.random.key(0))


def test_cv_is_exact_on_straight_lines():
    track = straight_lines()
    predictor = get_predictor("cv")
    future = np.asarray(predictor.predict({}, jax.random.key(0), track[:8], np.ones(3, bool)))
    assert future.shape == (1, 12, 3, 2)
    np.testing.assert_allclose(future[0], track[8:], atol=1e-5)


def test_cvn_angle_statistics_and_speed():
    track = straight_lines(num_agents=2)
    predictor = get_predictor("cvn", num_samples=4000)
    futures = np.asarray(predictor.predict({}, jax.random.key(1), track[:8], np.ones(2, bool)))
    assert futures.shape == (4000, 12, 2, 2)
    step = futures[:, 0] - track[7]  # (K, N, 2)
    true_step = track[8] - track[7]
    angle = np.arctan2(step[..., 1], step[..., 0]) - np.arctan2(
        true_step[..., 1], true_step[..., 0]
    )
    angle = np.degrees(np.angle(np.exp(1j * np.asarray(angle))))
    assert abs(angle.mean()) < 1.5
    assert 24.0 < angle.std() < 26.0
    np.testing.assert_allclose(
        np.linalg.norm(step, axis=-1),
        np.broadcast_to(np.linalg.norm(true_step, axis=-1), (4000, 2)),
        rtol=1e-5,
    )
    # Each sample is a straight line: step t is t times the first step.
    np.testing.assert_allclose(futures[:, -1] - track[7], 12 * step, rtol=1e-4, atol=1e-5)
    # Independent angles per agent.
    assert abs(np.corrcoef(angle[:, 0], angle[:, 1])[0, 1]) < 0.05


@pytest.mark.parametrize(
    "name, options", [("cv", {}), ("cvn", {}), ("cvn", {"angle_per": "sample"})], ids=str
)
def test_jit_equals_no_jit_and_padded_agents_stand_still(name, options):
    """A padded agent (garbage: a fast walk far away) gets no velocity: its future is its last
    slot position; real agents keep their own (cv: exact) straight-line futures."""
    predictor = get_predictor(name, **options)
    track = straight_lines(num_agents=3)
    track[:, 2] = 50.0 + 10.0 * track[:, 2]
    valid = np.array([True, True, False])
    key = jax.random.key(3)
    eager = np.asarray(predictor.predict({}, key, track[:8], valid))
    jitted = jax.jit(predictor.predict)({}, key, track[:8], valid)
    np.testing.assert_allclose(eager, jitted, atol=1e-6)
    np.testing.assert_array_equal(
        eager[:, :, 2], np.broadcast_to(track[7, 2], eager[:, :, 2].shape)
    )
    speed = np.linalg.norm(track[8, :2] - track[7, :2], axis=-1)
    np.testing.assert_allclose(
        np.linalg.norm(eager[:, 0, :2] - track[7, :2], axis=-1),
        np.broadcast_to(speed, (predictor.num_samples, 2)),
        rtol=1e-5,
    )
    if name == "cv":
        np.testing.assert_allclose(eager[0, :, :2], track[8:, :2], atol=1e-5)


@pytest.mark.parametrize("name", ["cv", "cvn"])
def test_an_agent_observed_once_stands_still(name):
    """Per-step masks: an agent seen only at the last step has no velocity; one seen at the
    last two steps has its last displacement (cv: its exact future)."""
    predictor = get_predictor(name)
    track = straight_lines(num_agents=3)
    valid = np.ones((8, 3), bool)
    valid[:7, 1] = valid[:6, 0] = False
    futures = np.asarray(predictor.predict({}, jax.random.key(0), track[:8], valid))
    np.testing.assert_array_equal(
        futures[:, :, 1], np.broadcast_to(track[7, 1], futures[:, :, 1].shape)
    )
    moved = np.linalg.norm(futures[:, -1, [0, 2]] - track[7, [0, 2]], axis=-1)
    expected = 12 * np.linalg.norm(track[8, [0, 2]] - track[7, [0, 2]], axis=-1)
    np.testing.assert_allclose(moved, np.broadcast_to(expected, moved.shape), rtol=1e-5)
    if name == "cv":
        np.testing.assert_allclose(futures[0][:, [0, 2]], track[8:, [0, 2]], atol=1e-5)


def test_cvn_one_angle_per_sample_turns_every_agent_alike():
    """``angle_per="sample"``: one angle per sample for all agents, so dropping a padded agent
    changes nothing for the others (per-agent angles: test_cvn_angle_statistics_and_speed)."""
    predictor = get_predictor("cvn", num_samples=50, angle_per="sample")
    track = straight_lines(num_agents=3)
    key = jax.random.key(2)
    futures = np.asarray(predictor.predict({}, key, track[:8], np.array([True, True, False])))
    step = futures[:, 0] - track[7]
    true_step = track[8] - track[7]
    angle = np.arctan2(step[..., 1], step[..., 0]) - np.arctan2(
        true_step[..., 1], true_step[..., 0]
    )
    angle = np.angle(np.exp(1j * angle))
    assert np.degrees(angle[:, 0]).std() > 10.0  # the samples do turn
    np.testing.assert_allclose(angle[:, 1], angle[:, 0], atol=1e-4)
    alone = predictor.predict({}, key, track[:8, :2], np.array([True, True]))
    np.testing.assert_allclose(alone, futures[:, :, :2], atol=1e-6)


def test_vmap_over_scenes_matches_loop():
    predictor = get_predictor("cvn", num_samples=5)
    tracks = np.stack([straight_lines() + i for i in range(4)])
    keys = jax.random.split(jax.random.key(0), 4)
    valid = np.ones((4, 3), bool)
    batched = jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0))({}, keys, tracks[:, :8], valid)
    for i in range(4):
        np.testing.assert_allclose(
            batched[i], predictor.predict({}, keys[i], tracks[i, :8], valid[i]), atol=1e-5
        )
