"""The scans behind one-pass compositing and binning (`jaxshade._segscan`).

`segmented_compose` against a NumPy fold of the affine maps, segment by segment, at
lengths around its group size (one level, two, a padded last group) and with groups of
2 and 3 (deep recursions); its forward- and reverse-mode derivatives against those of a
plain loop of the same compositions (the fold, in jax.numpy). `prefix_sum` against
`np.cumsum`, `compact` against `jnp.nonzero`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshade._segscan import GROUP, compact, prefix_sum, segmented_compose


def _maps(n: int, seed: int, tail=(3,)):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.2, 1.2, (n,) + tail).astype(np.float32)
    b = rng.uniform(-1.0, 1.0, (n,) + tail).astype(np.float32)
    first = rng.random(n) < 0.15
    first[0] = seed % 2 == 0  # a sequence that does not open with a segment start too
    return a, b, first


def _fold(a, b, first, xp=np):
    """The composition of each segment's maps up to every element, in order, as a plain
    loop of `xp` (NumPy, or jax.numpy for its derivatives) operations."""
    outs_a, outs_b = [], []
    ca, cb = xp.ones_like(a[0]), xp.zeros_like(b[0])
    for i in range(a.shape[0]):
        if first[i]:
            ca, cb = xp.ones_like(a[0]), xp.zeros_like(b[0])
        ca, cb = a[i] * ca, a[i] * cb + b[i]  # x -> a_i (ca x + cb) + b_i
        outs_a.append(ca)
        outs_b.append(cb)
    return xp.stack(outs_a), xp.stack(outs_b)


@pytest.mark.parametrize(("n", "group"), [(1, GROUP), (GROUP, GROUP), (GROUP + 1, GROUP),
                                          (3 * GROUP + 5, GROUP), (4096, GROUP), (65, 2),
                                          (100, 3)])  # fmt: skip
def test_segmented_compose_equals_a_fold_of_the_maps(n, group):
    a, b, first = _maps(n, seed=n + group)
    got_a, got_b = jax.jit(segmented_compose, static_argnums=3)(a, b, first, group)
    want_a, want_b = _fold(a.astype(np.float64), b.astype(np.float64), first)
    np.testing.assert_allclose(np.asarray(got_a), want_a, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got_b), want_b, rtol=1e-5, atol=1e-5)
    if n > 1:
        assert first[1:].any() and not first.all()  # segments of several maps were tested


def test_segmented_compose_derivatives_equal_a_loops_in_both_modes():
    a, b, first = _maps(37, seed=4, tail=(2,))
    w = jnp.asarray(np.random.default_rng(5).uniform(0.5, 1.5, (2, 37, 2)), jnp.float32)

    def scalar(fn):
        def f(a, b):
            ra, rb = fn(a, b)
            return jnp.sum(w[0] * ra + w[1] * rb)

        return f

    ours = scalar(lambda a, b: segmented_compose(a, b, jnp.asarray(first), 4))
    loop = scalar(lambda a, b: _fold(a, b, first, jnp))
    got = jax.jit(jax.grad(ours, argnums=(0, 1)))(a, b)
    want = jax.grad(loop, argnums=(0, 1))(a, b)
    for g, h in zip(got, want, strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(h), rtol=1e-5, atol=1e-5)
        assert np.abs(np.asarray(h)).max() > 0.1  # a derivative that does not vanish
    rng = np.random.default_rng(6)  # two different tangent directions
    ta, tb = (jnp.asarray(rng.normal(size=a.shape), jnp.float32) for _ in range(2))
    _, got_t = jax.jit(lambda a, b: jax.jvp(ours, (a, b), (ta, tb)))(a, b)
    _, want_t = jax.jvp(loop, (a, b), (ta, tb))
    np.testing.assert_allclose(float(got_t), float(want_t), rtol=1e-5)


def test_prefix_sum_equals_cumsum_on_every_row():
    x = np.random.default_rng(7).integers(0, 1000, (2, 5001)).astype(np.int32)
    np.testing.assert_array_equal(np.asarray(jax.jit(prefix_sum)(x)), np.cumsum(x, axis=1))
    np.testing.assert_array_equal(np.asarray(prefix_sum(x[0, :1])), x[0, :1])
    batched = jax.vmap(prefix_sum)(x)  # as a batch of views runs it
    np.testing.assert_array_equal(np.asarray(batched), np.cumsum(x, axis=1))


@pytest.mark.parametrize("size", [40, 100])
def test_compact_equals_nonzero(size):
    mask = np.random.default_rng(size).random(100) < 0.6
    got = jax.jit(compact, static_argnums=(1, 2))(mask, size, 99)
    want = jnp.nonzero(mask, size=size, fill_value=99)[0]
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert 40 < mask.sum() < 100  # truncated at 40, filled at 100


def test_empty_sequences_pass_through():
    assert prefix_sum(jnp.zeros((2, 0), jnp.int32)).shape == (2, 0)
    a, b = segmented_compose(jnp.zeros((0, 2)), jnp.zeros((0, 2)), jnp.zeros((0,), bool))
    assert a.shape == b.shape == (0, 2)
