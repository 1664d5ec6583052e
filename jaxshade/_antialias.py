"""Analytic edge antialiasing: visibility gradients at silhouette and occlusion edges.

In the spirit of nvdiffrast's `antialias` (Laine et al. 2020): for every pair of
horizontally or vertically adjacent pixels showing different triangles, the edge of the
nearer ("front") triangle that separates them is located analytically, at a fraction t
of the way from the front pixel centre to the other. The two colours are then blended as
a box filter across that edge would: if t > 1/2 the front colour covers part of the other
pixel, if t < 1/2 the other colour covers part of the front pixel. t is a differentiable
function of the clip-space vertex positions, so the image gets gradients with respect to
everything that moves geometry, in forward and in reverse mode.

Edges shared by the two triangles (the inside of one surface) are left alone; only
silhouettes (against the background or a farther surface) are blended.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._raster import Rast, pixel_ndc


def _pair_blend(col_a, col_b, id_a, id_b, dep_a, dep_b, p_a, p_b, pos, tri):
    """Colour changes (delta_a, delta_b) for pairs of neighbouring pixels a, b."""
    differ = id_a != id_b
    a_front = dep_a < dep_b
    front_id = jnp.where(a_front, id_a, id_b)
    other_id = jnp.where(a_front, id_b, id_a)
    ok = differ & (front_id >= 0)
    t_front = jnp.where(ok, front_id, 0)
    verts = tri[t_front]  # (..., 3)
    v = pos[verts][..., jnp.array([0, 1, 3])]  # (..., 3 vertices, xyw), clip space
    pf = jnp.where(a_front[..., None], p_a, p_b)
    po = jnp.where(a_front[..., None], p_b, p_a)
    pf = jnp.concatenate([pf, jnp.ones_like(pf[..., :1])], axis=-1)
    po = jnp.concatenate([po, jnp.ones_like(po[..., :1])], axis=-1)
    det = jnp.linalg.det(v)
    sgn = jnp.where(det >= 0, 1.0, -1.0)[..., None]
    c = jnp.stack([jnp.cross(v[..., (i + 1) % 3, :], v[..., (i + 2) % 3, :]) for i in range(3)], -2)
    e_f = sgn * jnp.sum(pf[..., None, :] * c, axis=-1)  # (..., 3) edge functions, inside > 0
    e_o = sgn * jnp.sum(po[..., None, :] * c, axis=-1)
    crosses = (e_o < 0) & (e_f >= 0)
    denom = jnp.where(crosses, e_f - e_o, 1.0)
    t = jnp.where(crosses, e_f / denom, 2.0)  # fraction from the front pixel to the other
    edge = jnp.argmin(t, axis=-1)
    t = jnp.take_along_axis(t, edge[..., None], axis=-1)[..., 0]
    ok = ok & (t <= 1.0)
    # Skip edges shared with the other triangle (not a silhouette).
    e0 = jnp.take_along_axis(verts, ((edge + 1) % 3)[..., None], axis=-1)[..., 0]
    e1 = jnp.take_along_axis(verts, ((edge + 2) % 3)[..., None], axis=-1)[..., 0]
    other = tri[jnp.where(other_id >= 0, other_id, 0)]
    shared = (
        (other_id >= 0) & jnp.any(other == e0[..., None], -1) & jnp.any(other == e1[..., None], -1)
    )
    ok = ok & ~shared
    t = jnp.where(ok, jnp.clip(t, 0.0, 1.0), 0.5)
    col_f = jnp.where(a_front[..., None], col_a, col_b)
    col_o = jnp.where(a_front[..., None], col_b, col_a)
    w_o = jnp.maximum(t - 0.5, 0.0)[..., None]  # front colour spilling over the other pixel
    w_f = jnp.maximum(0.5 - t, 0.0)[..., None]  # other colour spilling over the front pixel
    d_o = w_o * (col_f - col_o)
    d_f = w_f * (col_o - col_f)
    d_a = jnp.where(a_front[..., None], d_f, d_o)
    d_b = jnp.where(a_front[..., None], d_o, d_f)
    return d_a, d_b


def antialias(color: jax.Array, rast: Rast, pos: jax.Array, tri: jax.Array) -> jax.Array:
    """Blend colours across silhouette edges so the image is differentiable there.

    **Arguments:**

    - `color`: (H, W, C) float32 shaded image (row 0 at the top).
    - `rast`: the `Rast` of the same draw (`tri_id`, `depth`).
    - `pos`: (V, 4) float32 clip-space positions (gradients flow to them).
    - `tri`: (T, 3) int32 triangles.

    **Returns:** (H, W, C) float32, equal to `color` away from silhouette edges.
    """
    if tri.shape[0] == 0:
        return color
    h, w = rast.tri_id.shape
    p = pixel_ndc((w, h))
    ids, dep = rast.tri_id, jax.lax.stop_gradient(rast.depth)
    out = color
    if w > 1:
        da, db = _pair_blend(
            color[:, :-1], color[:, 1:], ids[:, :-1], ids[:, 1:], dep[:, :-1], dep[:, 1:],
            p[:, :-1], p[:, 1:], pos, tri,
        )  # fmt: skip
        out = out.at[:, :-1].add(da).at[:, 1:].add(db)
    if h > 1:
        da, db = _pair_blend(
            color[:-1], color[1:], ids[:-1], ids[1:], dep[:-1], dep[1:], p[:-1], p[1:], pos, tri
        )
        out = out.at[:-1].add(da).at[1:].add(db)
    return out
