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


def edge_table(pos: jax.Array, tri: jax.Array) -> jax.Array:
    """(T, 3, 3) homogeneous edge lines of each triangle, oriented positive inside.

    Row i is the line through the triangle's vertices i+1 and i+2 (the edge opposite
    vertex i) in homogeneous NDC: e_i(p) = row_i · (x_ndc, y_ndc, 1). Differentiable in
    `pos` (V, 4) clip space.
    """
    h = pos[tri][..., jnp.array([0, 1, 3])]  # (T, 3, xyw)
    c = jnp.cross(jnp.roll(h, -1, axis=1), jnp.roll(h, -2, axis=1))  # (T, 3, 3)
    det = jnp.sum(h[:, 0] * c[:, 0], axis=-1)
    return c * jnp.where(det >= 0, 1.0, -1.0)[:, None, None]


def neighbours(tri: jax.Array) -> jax.Array:
    """(T, 3) int32: the triangle across the edge opposite each vertex, -1 if none.

    Edges are matched by their two vertex indices (a sort of the 3T edges), so this is
    the mesh topology; an edge used by more than two triangles pairs them up in order.
    """
    n_tri = tri.shape[0]
    a, b = jnp.roll(tri, -1, axis=1).reshape(-1), jnp.roll(tri, -2, axis=1).reshape(-1)
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    slot = jnp.arange(3 * n_tri, dtype=jnp.int32)
    lo_s, hi_s, slot_s = jax.lax.sort((lo, hi, slot), num_keys=2)
    same_next = (lo_s[:-1] == lo_s[1:]) & (hi_s[:-1] == hi_s[1:])
    partner = jnp.full((3 * n_tri,), -1, jnp.int32)
    partner = partner.at[slot_s[:-1]].set(jnp.where(same_next, slot_s[1:] // 3, -1))
    nxt = jnp.where(same_next, slot_s[:-1] // 3, -1)
    partner = partner.at[slot_s[1:]].max(nxt)
    return partner.reshape(n_tri, 3)


def _pair_blend(col_a, col_b, id_a, id_b, dep_a, dep_b, p_a, p_b, lines, nbr):
    """Colour changes (delta_a, delta_b) for pairs of neighbouring pixels a, b."""
    a_front = dep_a < dep_b
    front_id = jnp.where(a_front, id_a, id_b)
    other_id = jnp.where(a_front, id_b, id_a)
    ok = (id_a != id_b) & (front_id >= 0)
    t_front = jnp.where(ok, front_id, 0)
    c = lines[t_front]  # (..., 3 edges, 3)
    pf = jnp.where(a_front[..., None], p_a, p_b)
    po = jnp.where(a_front[..., None], p_b, p_a)
    e_f = c[..., 0] * pf[..., None, 0] + c[..., 1] * pf[..., None, 1] + c[..., 2]
    e_o = c[..., 0] * po[..., None, 0] + c[..., 1] * po[..., None, 1] + c[..., 2]
    crosses = (e_o < 0) & (e_f >= 0)
    t = jnp.where(crosses, e_f / jnp.where(crosses, e_f - e_o, 1.0), 2.0)
    edge = jnp.argmin(t, axis=-1)
    t = jnp.min(t, axis=-1)  # fraction of the way from the front pixel to the other
    # Only silhouettes: skip an edge shared with the other pixel's triangle.
    shared = jnp.take_along_axis(nbr[t_front], edge[..., None], axis=-1)[..., 0] == other_id
    ok = ok & (t <= 1.0) & ~shared
    t = jnp.where(ok, t, 0.5)
    col_f = jnp.where(a_front[..., None], col_a, col_b)
    col_o = jnp.where(a_front[..., None], col_b, col_a)
    d_o = jnp.maximum(t - 0.5, 0.0)[..., None] * (col_f - col_o)  # front spills over
    d_f = jnp.maximum(0.5 - t, 0.0)[..., None] * (col_o - col_f)  # other spills over
    return jnp.where(a_front[..., None], d_f, d_o), jnp.where(a_front[..., None], d_o, d_f)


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
    lines, nbr = edge_table(pos, tri), neighbours(tri)
    out = color
    if w > 1:
        da, db = _pair_blend(
            color[:, :-1], color[:, 1:], ids[:, :-1], ids[:, 1:], dep[:, :-1], dep[:, 1:],
            p[:, :-1], p[:, 1:], lines, nbr,
        )  # fmt: skip
        out = out.at[:, :-1].add(da).at[:, 1:].add(db)
    if h > 1:
        da, db = _pair_blend(
            color[:-1], color[1:], ids[:-1], ids[1:], dep[:-1], dep[1:], p[:-1], p[1:],
            lines, nbr,
        )  # fmt: skip
        out = out.at[:-1].add(da).at[1:].add(db)
    return out
