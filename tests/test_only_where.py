"""``crowdjax.sim.orca.only_where``: a rare branch computed only for the rows that need it.

Under any nesting of ``jax.vmap`` the result must be that of computing the branch everywhere
and selecting, row by row (the compaction may change the work, never a value)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.sim.orca import only_where


def branch(x, scale):
    """Some work with a loop, as the 3-D fallback has: a rough square root of |x| * scale."""
    guess = jnp.abs(x) + 1.0
    guess = jax.lax.fori_loop(0, 6, lambda _, g: 0.5 * (g + jnp.abs(x) / g), guess)
    return guess * scale


def reference(needed, x, scale):
    return jnp.where(needed, branch(x, scale), -x)


@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.5, 1.0])
@pytest.mark.parametrize("chunk", [1, 3, 16])
def test_nested_vmaps_give_the_rowwise_select(fraction, chunk):
    key_x, key_needed = jax.random.split(jax.random.key(7))
    x = jax.random.normal(key_x, (3, 5, 7))
    needed = jax.random.uniform(key_needed, (3, 5, 7)) < fraction
    scale = jnp.float32(2.5)  # not batched: broadcast by the rule

    def one(needed, x):
        return only_where(needed, branch, -x, x, scale, chunk=chunk)

    got = jax.jit(jax.vmap(jax.vmap(jax.vmap(one))))(needed, x)
    want = reference(needed, x, scale)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_unbatched_is_a_cond_and_batched_arguments_may_be_pytrees():
    x = jnp.float32(-4.0)
    assert float(only_where(jnp.asarray(True), branch, -x, x, 1.0)) == float(branch(x, 1.0))
    assert float(only_where(jnp.asarray(False), branch, -x, x, 1.0)) == 4.0

    def pair_branch(pair):
        return {"sum": pair[0] + pair[1], "diff": pair[0] - pair[1]}

    a, b = jnp.arange(6.0), jnp.ones(6)
    needed = a % 2 == 0
    default = {"sum": jnp.zeros(6), "diff": jnp.zeros(6)}
    got = jax.vmap(lambda n, d, p: only_where(n, pair_branch, d, p, chunk=2))(
        needed, default, (a, b)
    )
    np.testing.assert_array_equal(np.asarray(got["sum"]), np.where(needed, a + b, 0.0))
    np.testing.assert_array_equal(np.asarray(got["diff"]), np.where(needed, a - b, 0.0))
