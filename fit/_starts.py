"""Several starts in one batch: `fit(..., starts=N)`.

With N > 1, `fit` scores N start points in ONE batched render (`jax.vmap` of the loss
over the points, sharded over `devices=` as the integer candidates are, `jaxshade._shard`)
at the first pyramid level, and the fit goes on from the best of them. The points are
the start (init over defaults: always point 0) and N - 1 drawn by `draw`, seeded (the
same N and seed give the same points), each component inside its bounds:

- bounded on both sides (colours): uniform in (lo, hi);
- bounded on one side (a thickness >= 0): the start's distance to the bound times
  exp(`SPREAD` x a standard normal) (a factor within about 2 of it, most draws);
- free (a light direction): the start plus `SPREAD` x a standard normal times the
  parameter's largest start magnitude (1 when that is 0), so a (1, -1, 0) light can
  turn into any quadrant.

Components that are frozen keep their start, and so do integer parameters
(`KEEP_INTEGERS`: the integer search explores them; drawn uniformly in their bounds
they favoured high band counts, whose coarse images score lower: BENCHMARKS.md).

Costs: N renders at the first level (a coarse level renders at full size and filters,
`fit._solve`), whatever the devices; the solve itself runs once, from the best point.
The measurements behind the default N = 1: BENCHMARKS.md, "Several starts in one
batch"."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._params import _BOTH, _FREE, _LOWER, _UPPER, Packing, Transform, _to_z


__all__ = ["SEED", "SPREAD", "draw"]

SPREAD = 0.7
"""The spread of the drawn starts of parameters with at most one bound (see above)."""

SEED = 0
"""The seed of `draw` in `fit` (`numpy.random.default_rng`)."""

KEEP_INTEGERS = True
"""Integer parameters keep their start in the drawn points (the integer search explores
them); False draws them uniformly in their bounds too."""


def draw(
    packing: Packing, tf: Transform, z0, n: int, keep: np.ndarray | None = None, seed: int = SEED
) -> np.ndarray:
    """(n, k) float32: z0 (k,) then n - 1 points drawn inside the bounds (module
    docstring). `keep` (k,) bool: components that stay at z0 (frozen ones always do)."""
    rng = np.random.default_rng(seed)
    z0 = np.asarray(z0, np.float32)
    kinds = np.asarray(packing.kinds, np.int64)
    lo, hi = np.asarray(tf.lo, np.float64), np.asarray(tf.hi, np.float64)
    scale = np.asarray(tf.scale, np.float64)
    values = packing.from_z(jnp.asarray(z0), tf).values()
    x0 = np.concatenate([np.asarray(v, np.float64) for v in values])
    mag = np.ones_like(x0)  # per component: its parameter's largest start magnitude
    for sl in packing.slices().values():
        m = float(np.max(np.abs(x0[sl]))) if sl.stop > sl.start else 0.0
        mag[sl] = m if m > 0 else 1.0
    fixed = np.asarray(tf.frozen) > 0
    if keep is not None:
        fixed = fixed | np.asarray(keep, bool)
    out = [z0]
    for _ in range(n - 1):
        g = rng.standard_normal(x0.shape)
        u = rng.uniform(size=x0.shape)
        x = np.select(
            [kinds == _BOTH, kinds == _LOWER, kinds == _UPPER, kinds == _FREE],
            [
                lo + (hi - lo) * u,
                lo + (x0 - lo) * np.exp(SPREAD * g),
                hi - (hi - x0) * np.exp(SPREAD * g),
                x0 + SPREAD * mag * g,
            ],
        )
        z = _to_z(kinds, lo, hi, scale, x)
        out.append(np.where(fixed, z0, z).astype(np.float32))
    return np.stack(out)


@eqx.filter_jit
def _scores(problem, zs, data):
    """The loss (n,) at each of the n points zs (n, k): one batched render (`vmap`)."""
    return jax.vmap(lambda z: problem.loss(z, data))(zs)


@eqx.filter_jit
def _scores_sharded(problem, zs, data, mesh):
    """`_scores` with the points (a multiple of the device count) sharded over `mesh`:
    each device renders its n / D points in one batch."""
    from jaxshade import _shard

    one = lambda z, shared: shared[0].loss(z, shared[1])
    return _shard.shard_vmap(one, zs, (problem, data), mesh=mesh)


def score(sess, zs: np.ndarray, tf: Transform, size) -> np.ndarray:
    """The loss (n,) float64 of each row of zs (n, k) at pyramid level `size`, scored in
    one batch; sharded over the session's candidates mesh (one view and several
    devices; with several views, their renders are sharded inside the loss). Counts
    n renders."""
    problem, data = sess.problem(), sess.data(tuple(size), tf)
    mesh = sess.candidates_mesh
    if mesh is not None and len(zs) > 1:
        from jaxshade import _shard

        m = _shard.padded_length(len(zs), mesh)
        placed = _shard.place(_shard.pad_batch(np.asarray(zs, np.float32), m), mesh,
                              _shard.P(_shard.AXIS))  # fmt: skip
        out = np.asarray(_shard.gather(_scores_sharded(problem, placed, data, mesh)))[: len(zs)]
    else:
        out = np.asarray(_scores(problem, jnp.asarray(zs, jnp.float32), data))
    sess.renders += len(zs)
    return out.astype(np.float64)


def choose(sess, z0, tf: Transform, n: int, size, keep: np.ndarray | None = None):
    """(the best of `draw`'s n points (k,), the losses (n,) of all of them, its index).
    A non-finite loss never wins; ties: the earliest (the start first)."""
    zs = draw(sess.packing, tf, z0, n, keep)
    losses = score(sess, zs, tf, size)
    ranked = np.where(np.isfinite(losses), losses, np.inf)
    best = int(np.argmin(ranked))
    return zs[best], losses, best
