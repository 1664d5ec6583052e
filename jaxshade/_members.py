"""`any_member`: a branch predicate that stays unbatched under `jax.vmap`.

Under `jax.vmap`, a `lax.cond` whose predicate differs between batch members becomes a
`select` that runs both branches for every member. The draw's conds skip work (shading
chunks no triangle covers, silhouette chunks past the candidates) and are correct for
any member when taken (a taken branch with nothing to do adds nothing), so their
predicates ask whether *any* member needs the branch: one real `cond` for the batch.

It also keeps JAX from batching those conds inside a custom JVP rule (the antialiasing's
silhouette derivative): batched, JAX's cond puts a `stop_gradient` on each operand,
tangents included, and reverse mode of a `vmap` of the draw then failed ("Transpose rule
for 'stop_gradient' not implemented").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_batching.custom_vmap
def any_member(x: jax.Array) -> jax.Array:
    """() bool: whether any element of `x` (bool, any shape) is set, over the elements
    and, under `jax.vmap`, over every batch member (the result is never batched)."""
    return jnp.any(x)


@any_member.def_vmap
def _any_member_vmap(axis_size, in_batched, x):
    del axis_size, in_batched
    return jnp.any(x), False
