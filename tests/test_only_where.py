"""``crowdjax.sim.orca.only_where``: a rare branch computed only for the rows that need it; and
``batch_max_switch``: the cheapest branch the whole batch allows.

Under any nesting of ``jax.vmap`` the result must be that of computing the branch everywhere
and selecting, row by row (the compaction may change the work, never a value)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.sim.orca import batch_max_switch, only_where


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


# --- batch_max_switch: the branch of the largest index in the batch, for every row ----------


def _padded_sum(width, x, count):
    """The sum of ``x``'s first ``count`` entries, computed on its first ``width`` only: right
    for every ``width >= count``; also says which width ran."""
    kept = jnp.arange(width) < count
    return jnp.sum(jnp.where(kept, x[:width], 0.0)), jnp.int32(width)


def test_batch_max_switch_runs_the_batchs_widest_needed_branch_for_every_row():
    widths = (2, 4, 8)
    branches = [lambda x, count, w=w: _padded_sum(w, x, count) for w in widths]
    x = jnp.arange(3 * 5 * 8, dtype=jnp.float32).reshape(3, 5, 8)
    counts = jnp.array([[1, 2, 1, 0, 2], [2, 3, 1, 1, 0], [1, 1, 2, 2, 1]])

    def one(x, count):
        index = jnp.sum(count > jnp.array(widths[:-1]))
        return batch_max_switch(index, branches, x, count)

    total, width = jax.jit(jax.vmap(jax.vmap(one)))(x, counts)
    want = np.where(np.arange(8) < np.asarray(counts)[..., None], np.asarray(x), 0.0).sum(-1)
    np.testing.assert_array_equal(np.asarray(total), want)
    assert np.all(np.asarray(width) == 4)  # one row needs 3 slots: the whole batch takes 4

    total, width = jax.jit(jax.vmap(jax.vmap(one)))(x, jnp.minimum(counts, 2))
    assert np.all(np.asarray(width) == 2)  # no row needs more than 2
    alone = [one(x[0, k], counts[0, k]) for k in range(5)]  # unbatched: each row's own branch
    assert [int(w) for _, w in alone] == [2, 2, 2, 2, 2]
    assert int(one(x[1, 1], counts[1, 1])[1]) == 4
