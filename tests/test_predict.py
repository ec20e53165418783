import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.predict import available, get_predictor


def straight_lines(num_agents=3, obs_len=8):
    """Agent i walks with velocity (0.1 i + 0.2, -0.05 i) per step from (i, 2i)."""
    t = jnp.arange(obs_len + 12, dtype=jnp.float32)[:, None, None]
    start = jnp.stack([jnp.arange(num_agents), 2 * jnp.arange(num_agents)], -1).astype(jnp.float32)
    velocity = jnp.stack([0.1 * jnp.arange(num_agents) + 0.2, -0.05 * jnp.arange(num_agents)], -1)
    return start + t * velocity


def test_registry_names_and_unknown_name():
    assert {"cv", "cvn"} <= set(available())
    with pytest.raises(ValueError, match="unknown predictor 'nope'"):
        get_predictor("nope")


def test_cv_is_exact_on_straight_lines():
    track = straight_lines()
    predictor = get_predictor("cv")
    future = predictor.predict({}, jax.random.key(0), track[:8], jnp.ones(3, bool))
    assert future.shape == (1, 12, 3, 2)
    np.testing.assert_allclose(future[0], track[8:], atol=1e-5)


def test_cvn_angle_statistics_and_speed():
    track = straight_lines(num_agents=2)
    predictor = get_predictor("cvn", num_samples=4000)
    futures = predictor.predict({}, jax.random.key(1), track[:8], jnp.ones(2, bool))
    assert futures.shape == (4000, 12, 2, 2)
    step = futures[:, 0] - track[7]  # (K, N, 2)
    true_step = track[8] - track[7]
    angle = jnp.arctan2(step[..., 1], step[..., 0]) - jnp.arctan2(
        true_step[..., 1], true_step[..., 0]
    )
    angle = np.degrees(np.angle(np.exp(1j * np.asarray(angle))))
    assert abs(angle.mean()) < 1.5
    assert 24.0 < angle.std() < 26.0
    np.testing.assert_allclose(
        jnp.linalg.norm(step, axis=-1),
        jnp.broadcast_to(jnp.linalg.norm(true_step, axis=-1), (4000, 2)),
        rtol=1e-5,
    )
    # Each sample is a straight line: step t is t times the first step.
    np.testing.assert_allclose(futures[:, -1] - track[7], 12 * step, rtol=1e-4, atol=1e-5)
    # Independent angles per agent.
    assert abs(np.corrcoef(angle[:, 0], angle[:, 1])[0, 1]) < 0.05


@pytest.mark.parametrize("name", ["cv", "cvn"])
def test_jit_equals_no_jit_and_padding_changes_nothing(name):
    predictor = get_predictor(name)
    track = straight_lines(num_agents=3)
    valid = jnp.array([True, True, False])
    key = jax.random.key(3)
    eager = predictor.predict({}, key, track[:8], valid)
    jitted = jax.jit(predictor.predict)({}, key, track[:8], valid)
    np.testing.assert_allclose(eager, jitted, atol=1e-6)
    garbage = track.at[:, 2].set(1e6)
    other = predictor.predict({}, key, garbage[:8], valid)
    np.testing.assert_allclose(eager[:, :, :2], other[:, :, :2], atol=1e-6)


def test_vmap_over_scenes_matches_loop():
    predictor = get_predictor("cvn", num_samples=5)
    tracks = jnp.stack([straight_lines() + i for i in range(4)])
    keys = jax.random.split(jax.random.key(0), 4)
    valid = jnp.ones((4, 3), bool)
    batched = jax.vmap(predictor.predict, in_axes=(None, 0, 0, 0))({}, keys, tracks[:, :8], valid)
    for i in range(4):
        np.testing.assert_allclose(
            batched[i], predictor.predict({}, keys[i], tracks[i, :8], valid[i]), atol=1e-5
        )
