"""Scans that are cheap to compile and to run: a segmented scan of affine maps (one-pass
blended compositing), and integer prefix sums and compaction (binning, the blends'
fragments, the antialiasing's pairs).

One-pass blended compositing (`jaxshade._render._composite_tiles`) composes, for each
tile, the maps dst -> a * dst + b of its fragments in submission order. The fragments
arrive as a sequence grouped by tile (a segment per tile), so what it needs is a
segmented scan. `jax.lax.associative_scan` does that in log2(n) levels of slices, pads
and concatenations of a different shape each: for 4,096 fragment blocks, 3.2 s of XLA
compile in every blended draw's program (of the spritesheet's 6.6 s) and a fifth of the
fog's frame. Here the sequence is cut into groups of `GROUP` elements, each group is
scanned by a short sequential `lax.scan` vectorised over all groups, the groups' totals
are scanned the same way (recursively), and each element is then composed with what its
group carries in: two loops of 64 steps for 4,096 elements, the work of a sequential
scan, and one loop body per level in the program (measured on 4,096 blocks of (16, 4)
maps: compile 6.6 s -> 0.6 s, run 3.1 -> 0.7 ms).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


GROUP = 64  # elements a sequential step covers at each level (4,096 = 64^2: 2 levels)


def _restart(f, like):
    """The bool array `f` with singleton axes appended, to broadcast against `like`."""
    return f.reshape(f.shape + (1,) * (like.ndim - f.ndim))


def _sequential(a, b, first):
    """Inclusive segmented scan along axis 0 by a `lax.scan`: a, b (n, g, ...) float32,
    first (n, g) bool (True where a segment starts). Returns (a, b, seen): the prefix
    maps, and whether a segment started at or before each element."""

    def step(carry, x):
        ca, cb, cf = carry
        xa, xb, xf = x
        r = _restart(xf, xa)
        na, nb = jnp.where(r, xa, xa * ca), jnp.where(r, xb, xa * cb + xb)
        nf = cf | xf
        return (na, nb, nf), (na, nb, nf)

    init = (jnp.ones_like(a[0]), jnp.zeros_like(b[0]), jnp.zeros_like(first[0]))
    _, out = jax.lax.scan(step, init, (a, b, first))
    return out


def segmented_compose(a, b, first, group: int = GROUP):
    """Inclusive segmented scan of affine maps x -> a * x + b, in order along axis 0.

    **Arguments:** `a`, `b` (n, ...) float32, the maps (any trailing shape, e.g. a tile's
    (16, 4) pixels and channels); `first` (n,) bool, True where a segment starts (the
    prefix restarts there). **Returns** (a, b) (n, ...): element i is the composition of
    the maps from its segment's start to i (the later map applied last), as
    `jax.lax.associative_scan` of that composition would give. Differentiable in forward
    and reverse mode; `group` (>= 2) is the sequential step's length.
    """
    n = a.shape[0]
    if n == 0:
        return a, b
    if n <= group:
        f = first.reshape(n, 1)
        ra, rb, _ = _sequential(a[:, None], b[:, None], f)
        return ra[:, 0], rb[:, 0]
    g = -(-n // group)
    pad = g * group - n  # identity maps at the end: they change no prefix before them
    if pad:
        tail = (pad,) + a.shape[1:]
        a = jnp.concatenate([a, jnp.ones(tail, a.dtype)])
        b = jnp.concatenate([b, jnp.zeros(tail, b.dtype)])
        first = jnp.concatenate([first, jnp.zeros((pad,), bool)])

    def by_step(x):  # (g * group, ...) -> (group, g, ...): the scan runs over a group
        return jnp.swapaxes(x.reshape((g, group) + x.shape[1:]), 0, 1)

    la, lb, seen = _sequential(by_step(a), by_step(b), by_step(first))
    # Each group's total (from its last segment start, if any) scanned over the groups.
    ta, tb = segmented_compose(la[-1], lb[-1], seen[-1], group)
    # What flows into group j: the prefix at the end of group j - 1 (identity for j = 0).
    ia = jnp.concatenate([jnp.ones_like(ta[:1]), ta[:-1]])
    ib = jnp.concatenate([jnp.zeros_like(tb[:1]), tb[:-1]])
    r = _restart(seen, la)  # a segment started inside the group: nothing flows in
    ra, rb = jnp.where(r, la, la * ia), jnp.where(r, lb, la * ib + lb)

    def back(x):  # (group, g, ...) -> (n, ...)
        return jnp.swapaxes(x, 0, 1).reshape((g * group,) + x.shape[2:])[:n]

    return back(ra), back(rb)


def prefix_sum(x):
    """Inclusive prefix sum along the last axis of the integer array `x` (..., n).

    A sequential `lax.scan`: XLA's CPU backend runs such a loop at a few nanoseconds an
    element, where `jnp.cumsum` (an associative scan of log2(n) levels) compiled 3-4x
    longer and ran 2-3x slower on a triangle count of 20,480 to 81,920 (integers: no
    derivative to keep)."""

    def step(c, v):
        c = c + v
        return c, c

    if x.shape[-1] == 0:
        return x
    xs = jnp.moveaxis(x, -1, 0)
    return jnp.moveaxis(jax.lax.scan(step, jnp.zeros_like(xs[0]), xs)[1], 0, -1)


def compact(mask, size: int, fill: int):
    """Indices (size,) int32 of the True elements of `mask` (n,) bool in increasing
    order, then `fill`: `jnp.nonzero(mask, size=size, fill_value=fill)[0]`, with its
    prefix sum taken by `prefix_sum` (in a blended draw's chunk of 65,536 fragments)."""
    n = mask.shape[0]
    rank = prefix_sum(mask.astype(jnp.int32)) - 1
    dest = jnp.where(mask, rank, size)  # past `size`: dropped, as nonzero truncates
    out = jnp.full((size,), fill, jnp.int32)
    return out.at[dest].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
