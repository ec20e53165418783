import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.metrics import displacement_errors


def test_hand_computed_best_of_k_protocols():
    # Two pedestrians, two samples, two steps; truth at the origin.
    truth = jnp.zeros((2, 2, 2))
    samples = jnp.zeros((2, 2, 2, 2))
    # Sample 0: ped 0 errors (1, 3), ped 1 errors (4, 4). Sample 1: ped 0 (2, 2), ped 1 (0, 6).
    errors = np.array([[[1.0, 4.0], [3.0, 4.0]], [[2.0, 0.0], [2.0, 6.0]]])  # (K, T, N)
    samples = samples.at[..., 0].set(errors)
    result = displacement_errors(samples, truth, jnp.array([True, True]))
    # ADE[k, i]: sample 0 -> (2, 4), sum 6; sample 1 -> (2, 3), sum 5 -> joint picks sample 1.
    np.testing.assert_allclose(result.ade_joint, [2.0, 3.0])
    # FDE[k, i]: sample 0 -> (3, 4), sum 7; sample 1 -> (2, 6), sum 8 -> joint picks sample 0.
    np.testing.assert_allclose(result.fde_joint, [3.0, 4.0])
    np.testing.assert_allclose(result.ade_per_agent, [2.0, 3.0])
    np.testing.assert_allclose(result.fde_per_agent, [2.0, 4.0])
    np.testing.assert_allclose(result.ade_mean, [2.0, 3.5])
    np.testing.assert_allclose(result.steps_min, [[1.0, 0.0], [2.0, 4.0]])
    np.testing.assert_allclose(result.steps_mean, [[1.5, 2.0], [2.5, 5.0]])


def test_padded_pedestrian_does_not_change_joint_choice():
    truth = jnp.zeros((1, 3, 2))
    samples = jnp.array(
        [[[[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]], [[[0.0, 0.0], [2.0, 0.0], [100.0, 0.0]]]]
    )  # (K=2, T=1, N=3, 2)
    with_pad = displacement_errors(samples, truth, jnp.array([True, True, False]))
    without = displacement_errors(samples[:, :, :2], truth[:, :2], jnp.array([True, True]))
    np.testing.assert_allclose(with_pad.ade_joint[:2], without.ade_joint)
    assert float(with_pad.ade_joint[2]) == 0.0
    np.testing.assert_allclose(without.ade_joint, [1.0, 1.0])


def test_jit_equals_no_jit():
    key = jax.random.key(0)
    samples = jax.random.normal(key, (20, 12, 4, 2))
    truth = jax.random.normal(jax.random.key(1), (12, 4, 2))
    valid = jnp.array([True, True, True, False])
    eager = displacement_errors(samples, truth, valid)
    jitted = jax.jit(displacement_errors)(samples, truth, valid)
    for a, b in zip(eager, jitted):
        np.testing.assert_allclose(a, b, rtol=1e-6)
