"""Analytic edge antialiasing: visibility gradients at silhouette and occlusion edges.

In the spirit of nvdiffrast's `antialias` (Laine et al. 2020): for every pair of
horizontally or vertically adjacent pixels showing different triangles, the silhouette
edge of the nearer ("front") triangle that separates them is located analytically, at a
fraction t of the way from the front pixel centre to the other. The two colours are then
blended as a box filter across that edge would: if t > 1/2 the front colour covers part
of the other pixel, if t < 1/2 the other colour covers part of the front pixel. t is a
differentiable function of the clip-space vertex positions, so the image gets gradients
with respect to everything that moves geometry, in forward and in reverse mode.

Silhouette edges (as in nvdiffrast) are the mesh-boundary edges and the edges between a
front-facing and a back-facing triangle; edges inside one smooth surface are left alone.
The pairs that touch a silhouette triangle are few (they follow the outline), so they
are compacted into chunks of static capacity and only those are blended, chunk after
chunk until every candidate is done (nothing is ever dropped).

Coverage comes from the rasterizer, on vertices snapped to 1/16 pixel; t from the exact
edges. Where the two disagree (a pixel centre within the snapping offset of an edge),
the exit is clamped into the segment, t in [0, 1] (up to `T_SLACK` past the other
centre), so the blend never drops out: a pixel then jumps by at most that offset's share
instead of half its colour difference.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array, Float, Int

from . import _linear
from ._members import any_member
from ._raster import SUBPIXEL, Rast, pixel_ndc_at
from ._segscan import prefix_sum


def edge_line(xj, yj, wj, xk, yk, wk) -> tuple[Any, Any, Any]:
    """(a, b, c): the homogeneous line through clip vertices j and k (their x, y, w, any
    matching shapes), e(p) = a x + b y + c at NDC point (x, y); the same products in the
    same order wherever a line is formed, so every copy of an edge's t agrees bit for bit."""
    return yj * wk - wj * yk, wj * xk - xj * wk, xj * yk - yj * xk


def edge_table(pos: jax.Array, tri: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Homogeneous edge lines of each triangle and its facing.

    Returns `lines` (T, 9) float32: for i = 0, 1, 2, the line (a, b, c) through vertices
    i+1 and i+2 (the edge opposite vertex i) in homogeneous NDC, e_i(p) = a x + b y + c,
    oriented positive inside; and `front` (T,) bool, counter-clockwise in NDC.
    Differentiable in `pos` (V, 4) clip space.
    """
    h = pos[tri]  # (T, 3, 4)
    x, y, w = h[..., 0].T, h[..., 1].T, h[..., 3].T  # (3, T) each
    rows = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        rows.append(jnp.stack(edge_line(x[j], y[j], w[j], x[k], y[k], w[k])))
    lines = jnp.stack(rows)  # (3 edges, 3 coefs, T)
    det = x[0] * lines[0, 0] + y[0] * lines[0, 1] + w[0] * lines[0, 2]
    lines = lines * jnp.where(det >= 0, 1.0, -1.0)
    return lines.reshape(9, -1).T, det > 0


def neighbours(tri) -> np.ndarray | jax.Array:
    """(T, 3) int32: the triangle across the edge opposite each vertex, -1 if none.

    Edges are matched by their two vertex indices. NumPy for concrete input (meshes are
    static: `render` computes this once per mesh), JAX (a sort) for traced input.
    """
    xp = np if isinstance(tri, np.ndarray) else jnp
    n_tri = tri.shape[0]
    a = xp.roll(tri, -1, axis=1).reshape(-1)
    b = xp.roll(tri, -2, axis=1).reshape(-1)
    lo, hi = xp.minimum(a, b), xp.maximum(a, b)
    slot = xp.arange(3 * n_tri, dtype=np.int32)
    if xp is np:
        order = np.lexsort((hi, lo))
        lo_s, hi_s, slot_s = lo[order], hi[order], slot[order]
        same = (lo_s[:-1] == lo_s[1:]) & (hi_s[:-1] == hi_s[1:])
        partner = np.full(3 * n_tri, -1, np.int32)
        partner[slot_s[:-1][same]] = slot_s[1:][same] // 3
        partner[slot_s[1:][same]] = slot_s[:-1][same] // 3
        return partner.reshape(n_tri, 3)
    # One uint64 key per edge, (lo << 32) | hi (injective on int32 pairs), sorted stably
    # as `lexsort` orders them: a two-key sort takes XLA's generic comparator path (80k
    # triangles: 72 -> 55 ms a call, min of 15 interleaved; 20k: 17 -> 13 ms).
    with jax.enable_x64(True):
        hi32 = jnp.asarray(hi).astype(jnp.uint32).astype(jnp.uint64)
        key = (jnp.asarray(lo).astype(jnp.uint64) << jnp.uint64(32)) | hi32
        key_s, slot_s = jax.lax.sort((key, jnp.asarray(slot)), num_keys=1, is_stable=True)
        same = key_s[:-1] == key_s[1:]
    partner = jnp.full((3 * n_tri,), -1, jnp.int32)
    partner = partner.at[slot_s[:-1]].max(jnp.where(same, slot_s[1:] // 3, -1))
    partner = partner.at[slot_s[1:]].max(jnp.where(same, slot_s[:-1] // 3, -1))
    return partner.reshape(n_tri, 3)


def _silhouette(nbr: jax.Array, front: jax.Array) -> jax.Array:
    """(T, 3) bool: edge i of triangle t is a silhouette (boundary, or facing changes)."""
    other = front[jnp.where(nbr >= 0, nbr, 0)]
    return (nbr < 0) | (other != front[:, None])


WALK = 6  # triangles walked from the front one to find the silhouette edge crossed
# How far past the other centre (in pixel spacings) an exit is snapping: a vertex moves
# up to 1/32 pixel per axis, an edge blended by pairs along x (steeper than 45 degrees)
# up to 1/16 along x; the same for y.
T_SLACK = 1.1 / SUBPIXEL


def _edge_exit(pos, tri, t_id, edge, pf, po):
    """Fraction t (N,) of the way from pf to po (2, N) NDC at which the segment crosses
    the line of edge `edge` (N,) int32 (opposite that vertex) of triangles `t_id` (N,):
    e(pf) / (e(pf) - e(po)), differentiable in `pos` (V, 4). The line's orientation and
    scale cancel, so it is the walk's t bit for bit (`edge_line`, as `edge_table`)."""
    rows = tri[t_id]  # (N, 3)
    vj = pos[jnp.take_along_axis(rows, ((edge + 1) % 3)[:, None], 1)[:, 0]]  # (N, 4)
    vk = pos[jnp.take_along_axis(rows, ((edge + 2) % 3)[:, None], 1)[:, 0]]
    a, b, c = edge_line(vj[:, 0], vj[:, 1], vj[:, 3], vk[:, 0], vk[:, 1], vk[:, 3])
    e_f = a * pf[0] + b * pf[1] + c
    e_o = a * po[0] + b * po[1] + c
    return e_f / jnp.where(e_f != e_o, e_f - e_o, 1.0)


def _blend_pairs(col_a, col_b, id_a, id_b, dep_a, dep_b, p_a, p_b, lines, sil, nbr, horiz, size,
                 pos, tri):  # fmt: skip
    """Colour changes (delta_a, delta_b) for N pairs of neighbouring pixels (a, b).

    col (N, C); id, dep (N,); p (2, N) NDC pixel centres; `lines` (T, 9) (values only);
    `sil` (T, 3); `nbr` (T, 3); `horiz` (N,) bool: b is a's right neighbour (else the one
    below); `pos` (V, 4) clip positions and `tri` (T, 3), through which t is differentiated.

    The segment from the front pixel centre to the other is walked through the mesh
    (homogeneous NDC): from the front triangle, out through the edge it leaves by, into
    the triangle across, up to `WALK` triangles, until it leaves through a silhouette
    edge, at a fraction t of the way. Near the outline of a tessellated surface the
    silhouette edge is often that of a thin triangle covering no pixel centre, hence the
    walk. Each edge is blended by one family of pairs only, as in nvdiffrast: horizontal
    pairs for edges steeper than 45 degrees in window space, vertical pairs for the
    others (a slanted edge would otherwise be counted twice). Written edge by edge on
    whole arrays (no small-axis reductions: see _lower).

    The walk itself is discrete (which edges, which triangle): it runs on values and
    records the edge whose exit t is the blend's (the running maximum of the exits, as
    clamped below); t is then recomputed differentiably from that one edge's vertices
    (`_edge_exit`), so reverse mode does not go back through WALK steps of selects.
    """
    w_img, h_img = size
    lines = jax.lax.stop_gradient(lines)
    a_front = dep_a < dep_b
    front_id = jnp.where(a_front, id_a, id_b)
    id_o = jnp.where(a_front, id_b, id_a)
    ok = (id_a != id_b) & (front_id >= 0)
    pf = jnp.where(a_front, p_a, p_b)
    po = jnp.where(a_front, p_b, p_a)
    pf_v, po_v = jax.lax.stop_gradient(pf), jax.lax.stop_gradient(po)
    zi = jnp.zeros(id_a.shape, jnp.int32)
    zb = jnp.zeros(id_a.shape, bool)

    def step(carry, _):
        cur, t_in, src, hit_src, found, steep, walking = carry
        c, s, n = lines[cur].T, sil[cur].T, nbr[cur].T  # (9, N), (3, N), (3, N)
        t_out, out_sil, out_nbr = jnp.full(cur.shape, 2.0), zb, cur
        out_steep, out_edge = zb, zi
        for i in range(3):
            e_f = c[3 * i] * pf_v[0] + c[3 * i + 1] * pf_v[1] + c[3 * i + 2]
            e_o = c[3 * i] * po_v[0] + c[3 * i + 1] * po_v[1] + c[3 * i + 2]
            leaving = e_o < e_f  # decreasing: the segment exits through this edge's line
            t = jnp.where(leaving, e_f / jnp.where(leaving, e_f - e_o, 1.0), 2.0)
            first = leaving & (t < t_out)  # the first exit, by the unclamped t
            t_out = jnp.where(first, t, t_out)
            out_sil = jnp.where(first, s[i], out_sil)
            out_nbr = jnp.where(first, n[i], out_nbr)
            out_edge = jnp.where(first, i, out_edge)
            # Window-space normal (a·2/W, b·2/H): a steep edge has the larger x part.
            is_steep = jnp.abs(c[3 * i]) * h_img >= jnp.abs(c[3 * i + 1]) * w_img
            out_steep = jnp.where(first, is_steep, out_steep)
        # The segment is inside `cur` from t_in on (the rasterizer put the front centre in
        # the first triangle), so an exit before t_in is snapping or rounding (the centre
        # just outside the exact edge): it is at t_in. `mine`: (triangle, edge, valid) of
        # the exit that t_out now is (none while it is the initial 0).
        raised = t_out > t_in
        now = (cur, out_edge, raised)
        mine = tuple(jnp.where(raised, new, old) for new, old in zip(now, src, strict=True))
        t_out = jnp.maximum(t_out, t_in)
        # So is an exit up to T_SLACK past the other centre, when the rasterizer put that
        # centre in another triangle than `cur` (the exact edge is just beyond it).
        slack = jnp.where(cur != id_o, T_SLACK, 0.0)
        hit = walking & out_sil & (t_out <= 1.0 + slack)
        hit_src = tuple(jnp.where(hit, m, h) for m, h in zip(mine, hit_src, strict=True))
        found = found | hit
        steep = jnp.where(hit, out_steep, steep)
        walking = walking & ~out_sil & (t_out <= 1.0) & (out_nbr >= 0)
        cur = jnp.where(walking, out_nbr, cur)
        t_in = jnp.where(walking, t_out, t_in)
        src = tuple(jnp.where(walking, m, o) for m, o in zip(mine, src, strict=True))
        return (cur, t_in, src, hit_src, found, steep, walking), None

    # A scan, not an unrolled loop: one compiled step (compile time).
    none = (zi, zi, zb)
    init = (jnp.where(ok, front_id, 0), jnp.zeros(id_a.shape), none, none, zb, zb, ok)
    (_, _, _, (h_tri, h_edge, h_ok), found, steep, _), _ = jax.lax.scan(
        step, init, None, length=WALK
    )
    ok = ok & found & (steep == horiz)
    # t: the recorded exit, clamped to the other centre as in the walk (0 when every exit
    # came before the front centre: snapping, a constant).
    t_src = _edge_exit(pos, tri, h_tri, h_edge, pf, po)
    best = jnp.where(h_ok, jnp.minimum(t_src, 1.0), 0.0)
    t = jnp.where(ok, best, 0.5)[:, None]
    col_f = jnp.where(a_front[:, None], col_a, col_b)
    col_o = jnp.where(a_front[:, None], col_b, col_a)
    d_o = jnp.maximum(t - 0.5, 0.0) * (col_f - col_o)  # front colour spills over
    d_f = jnp.maximum(0.5 - t, 0.0) * (col_o - col_f)  # other colour spills over
    return jnp.where(a_front[:, None], d_f, d_o), jnp.where(a_front[:, None], d_o, d_f)


WORD = 32  # candidate flags per packed word of `_compaction` (uint32: no 64-bit mode needed)


def _compaction(mask: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Packed form of `mask` (N,) bool for `_select`: (words (M,) uint32, the flags in
    WORD-long groups, bit j = flag WORD*m + j; counts (M,) int32 set bits per word; ends
    (M,) int32 their inclusive prefix sum, ends[-1] the number of set flags).

    Why: `jnp.nonzero(mask, size=...)` over every neighbour pair of the image (two
    prefix sums and a scatter of N = 2HW elements) was half of the antialiasing's primal
    (7 of 14 ms at 512²); packed, the prefix sum runs over N / 32 words and each selected
    slot finds its flag by binary searches (`_select`), work in the slots, not in N."""
    n = mask.shape[0]
    m = -(-n // WORD)
    flags = jnp.concatenate([mask, jnp.zeros((m * WORD - n,), bool)]).reshape(m, WORD)
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    words = jnp.sum(flags.astype(jnp.uint32) << shifts, axis=1, dtype=jnp.uint32)
    counts = jax.lax.population_count(words).astype(jnp.int32)
    return words, counts, prefix_sum(counts)


def _select(table, start, size: int) -> tuple[jax.Array, jax.Array]:
    """Indices (size,) int32 of the set flags number start .. start + size - 1 (in index
    order) of the mask packed in `table` (`_compaction`), and which slots hold one (size,)
    bool (the others hold index 0)."""
    words, counts, ends = table
    k = start + jnp.arange(size, dtype=jnp.int32)
    valid = k < ends[-1]
    m = jnp.minimum(jnp.searchsorted(ends, k, side="right"), ends.shape[0] - 1)
    r = k - (ends[m] - counts[m])  # rank of the wanted flag within its word
    x, pos = words[m], jnp.zeros((size,), jnp.int32)
    width = WORD // 2
    while width:  # binary search for the r-th set bit of x
        low = jax.lax.population_count(x & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        high = r >= low
        r = jnp.where(high, r - low, r)
        x = jnp.where(high, x >> jnp.uint32(width), x)
        pos = jnp.where(high, pos + width, pos)
        width //= 2
    return jnp.where(valid, m * WORD + pos, 0), valid


def _pairs(h: int, w: int, border: bool):
    """Flat pixel indices (a, b) of every horizontal then vertical neighbour pair, and
    whether each is horizontal (b right of a; else b below a). With `border`, then pairs
    of each border pixel with a virtual pixel just outside the image, numbered H*W + k
    for k in 0 .. 2(H + W) - 1 (left, right, top, bottom columns / rows)."""
    idx = np.arange(h * w, dtype=np.int32).reshape(h, w)
    a = [idx[:, :-1].reshape(-1), idx[:-1].reshape(-1)]
    b = [idx[:, 1:].reshape(-1), idx[1:].reshape(-1)]
    horiz = [np.ones(h * (w - 1), bool), np.zeros((h - 1) * w, bool)]
    if border:
        v = h * w + np.arange(2 * (h + w), dtype=np.int32)
        vl, vr, vt, vb = v[:h], v[h : 2 * h], v[2 * h : 2 * h + w], v[2 * h + w :]
        a += [vl, idx[:, -1], vt, idx[-1]]
        b += [idx[:, 0], vr, idx[0], vb]
        horiz += [np.ones(2 * h, bool), np.zeros(2 * w, bool)]
    return np.concatenate(a), np.concatenate(b), np.concatenate(horiz)


def _virtual_sources(h: int, w: int) -> np.ndarray:
    """(2(H + W),) int32: the border pixel (flat index) beside each virtual pixel (order
    of `_pairs`): a virtual pixel shows what is behind the draw there."""
    idx = np.arange(h * w, dtype=np.int32).reshape(h, w)
    return np.concatenate([idx[:, 0], idx[:, -1], idx[0], idx[-1]])


def _virtual_centres(h: int, w: int) -> jax.Array:
    """(2, 2(H + W)) NDC centres of the virtual pixels (order of `_pairs`): `pixel_ndc`'s
    formula at indices -1 and W (H), in float64 then rounded once: an edge on the image
    border then sits exactly halfway and blends nothing (a float32 recomputation is an
    ulp off and leaks ~1e-6)."""
    xs = (np.arange(w) + 0.5) / w * 2 - 1
    ys = 1 - (np.arange(h) + 0.5) / h * 2
    px = np.concatenate([np.full(h, -1 - 1 / w), np.full(h, 1 + 1 / w), xs, xs])
    py = np.concatenate([ys, ys, np.full(w, 1 + 1 / h), np.full(w, -1 - 1 / h)])
    return jnp.asarray(np.stack([px, py]), jnp.float32)


def antialias(
    color: Float[Array, "H W C"],
    rast: Rast,
    pos: Float[Array, "V 4"],
    tri: Int[Array, "T 3"],
    nbr: Int[Array, "T 3"] | None = None,
    capacity: int | None = None,
    behind: Float[Array, "H W C"] | None = None,
    forward: str = "blend",
) -> Float[Array, "H W C"]:
    """Blend colours across silhouette edges so the image is differentiable there.

    **Arguments:**

    - `color`: (H, W, C) float32 shaded image (row 0 at the top).
    - `rast`: the `Rast` of the same draw (`tri_id`, `depth`).
    - `pos`: (V, 4) float32 clip-space positions (gradients flow to them).
    - `tri`: (T, 3) int32 triangles.
    - `nbr`: optional (T, 3) int32 topology from `neighbours(tri)` (computed if None).
    - `capacity`: static number of candidate pixel pairs blended per chunk
      (default 16·(W + H)); more candidates take more chunks.
    - `behind`: optional (H, W, C) (or broadcastable) colour behind the draw, such as
      the target before it. With it, an edge between a border pixel's centre and the
      image border is blended too (against a virtual pixel outside showing `behind`), so
      geometry that leaves the image keeps its gradients; without it, such edges are not.

    - `forward`: "blend" (default) returns the blended image; "exact" returns `color`
      itself, bit for bit, whose derivatives (forward and reverse mode: a custom JVP)
      are those of the blended image. An undifferentiated call with "exact" does none
      of the blending work. `render` uses "exact" by default: the GPU's aliased image,
      with silhouette gradients.

    **Returns:** (H, W, C) float32, equal to `color` away from silhouette edges.
    """
    if forward not in ("blend", "exact"):
        raise ValueError(f"`forward` must be 'blend' or 'exact', got {forward!r}")
    if tri.shape[0] == 0:
        return color
    if forward == "exact":
        return _exact_forward(
            (capacity, behind is not None), color,
            color if behind is None else jnp.broadcast_to(behind, color.shape),
            pos, rast.tri_id, rast.depth, tri,
            jnp.asarray(neighbours(tri) if nbr is None else nbr, jnp.int32),
        )  # fmt: skip
    return _blend(color, rast, pos, tri, nbr, capacity, behind)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _exact_forward(cfg, color, behind, pos, tri_id, depth, tri, nbr):
    """`color` unchanged: the value of the exact forward (see `antialias`)."""
    return color


@functools.partial(_exact_forward.defjvp, symbolic_zeros=True)
def _exact_forward_jvp(cfg, primals, tangents):
    # The derivative of the blended image (the silhouette surrogate, as a step-like op's
    # is its pixel-area average): colour steps across silhouettes weighted by coverage,
    # plus each edge's motion times the step.
    color, behind, pos, tri_id, depth, tri, nbr = primals
    capacity, has_behind = cfg
    tans = [None if isinstance(t, SymbolicZero) else t for t in tangents[:3]]
    if all(t is None for t in tans):
        return color, jnp.zeros_like(color)
    rast = Rast(tri_id, jnp.zeros(tri_id.shape + (3,), jnp.float32), depth)
    b = _Blend(color, rast, pos, tri, nbr, capacity, behind if has_behind else None)
    # The virtual pixels' colours (a few rows), not the image behind: chunks then read
    # and (transposed) write nothing image-sized besides the colour.
    dvirt = None if tans[1] is None or not has_behind else b.virtual(tans[1])
    tans = [tans[0], dvirt, tans[2]]
    primal = (color, b.virtual(behind) if has_behind else None, pos)
    keep = tuple(t is not None for t in tans)

    def first(*moved):  # the image with chunk 0's blend (the blend's primal is dead code)
        c, bh, p = _merge(primal, keep, moved)
        return b.chunk(0, b.flat(c), c, bh, p)

    # The tangent image is the colour's tangent with the blends' scattered into it, and
    # only the inputs that move are differentiated: no image-sized zeros, sums or copies
    # beside it (a third of a colour-only `jvp`).
    d_moved = tuple(t for t in tans if t is not None)
    _, dout = jax.jvp(first, _moving(primal, keep), d_moved)
    if b.n_chunks > 1:
        dout = b.more_tangent(primal, keep, dout, d_moved)
    return color, dout.reshape(color.shape)


def _moving(primal, keep):
    """The entries of `primal` (a tuple) flagged in `keep`, in order."""
    return tuple(x for x, k in zip(primal, keep, strict=True) if k)


def _merge(primal, keep, moved):
    """`primal` with the entries flagged in `keep` replaced, in order, by `moved` (as
    many as are flagged): the inverse of `_moving`."""
    it = iter(moved)
    return tuple(next(it) if k else x for x, k in zip(primal, keep, strict=True))


class _Blend:
    """The blended forward of `antialias` (its arguments, validated), in parts: the
    set-up on values (`__init__`), one chunk of candidate pairs (`chunk`), the chunks
    after the first (`more`, and `more_tangent`, their derivative with its own
    transpose).

    Pixels are flat indices: 0 .. H*W - 1 the image's, H*W + k the virtual pixel k
    outside the border (`_pairs`), which shows `behind` at the border pixel beside it and
    lies far away. A chunk gathers what its pairs read (colours, ids, depths, NDC
    centres) from the images and the virtual pixels' small tables by index, and scatters
    its blends into an image (H*W, C), dropping the virtual pixels': nothing image-sized
    is concatenated, padded or sliced per call."""

    def __init__(self, color, rast, pos, tri, nbr, capacity, behind):
        h, w = rast.tri_id.shape
        self.h, self.w, self.has_behind = h, w, behind is not None
        nbr = jnp.asarray(neighbours(tri) if nbr is None else nbr)
        lines, front = edge_table(jax.lax.stop_gradient(pos), tri)
        sil = _silhouette(nbr, front)
        ids = rast.tri_id.reshape(-1)
        dep = jax.lax.stop_gradient(rast.depth).reshape(-1)
        self.pairs = _pairs(h, w, behind is not None)
        # A pair is a candidate when it shows two different triangles, one of which is
        # within WALK - 1 steps of a silhouette edge (the walk can reach it).
        id2 = rast.tri_id
        near = jnp.any(sil, axis=1)
        for _ in range(WALK - 1):
            near = near | jnp.any(near[jnp.maximum(nbr, 0)] & (nbr >= 0), axis=1)
        on_sil = (id2 >= 0) & near[jnp.maximum(id2, 0)]
        cand_h = (id2[:, :-1] != id2[:, 1:]) & (on_sil[:, :-1] | on_sil[:, 1:])
        cand_v = (id2[:-1] != id2[1:]) & (on_sil[:-1] | on_sil[1:])
        cand = [cand_h.reshape(-1), cand_v.reshape(-1)]
        if behind is not None:  # border pixels on a silhouette triangle (order of `_pairs`)
            cand += [on_sil[:, 0], on_sil[:, -1], on_sil[0], on_sil[-1]]
        table = _compaction(jnp.concatenate(cand))
        n_pairs = self.pairs[0].shape[0]
        cap = int(capacity) if capacity is not None else 16 * (w + h)
        self.cap = max(1, min(cap, n_pairs))
        self.n_chunks = -(-n_pairs // self.cap)
        # Everything a chunk reads besides the colours and positions, passed explicitly
        # (`more_tangent`'s functions close over no array).
        self.aux = (ids, dep, table, lines, sil, nbr, tri)

    @staticmethod
    def count(aux) -> jax.Array:
        """() int32: the number of candidate pairs (the packed table's last prefix sum)."""
        return aux[2][2][-1]

    @staticmethod
    def flat(image):
        """(H*W, C): an (H, W, C) image as the chunks index it."""
        return image.reshape(-1, image.shape[-1])

    def virtual(self, behind):
        """(2(H + W), C): the virtual pixels' colours, `behind` (H, W, C) beside each."""
        return self.flat(behind)[_virtual_sources(self.h, self.w)]

    def _read(self, idx, color, virt, ids, dep):
        """What the pixels `idx` (N,) int32 show: colours (N, C), triangle ids and depths
        (N,), NDC centres (2, N); a virtual pixel: its colour in `virt` (`virtual`), -1,
        1.0 (far)."""
        n_img = self.h * self.w
        inside = idx < n_img
        at = jnp.minimum(idx, n_img - 1)
        col = self.flat(color)[at]
        p = pixel_ndc_at(at, (self.w, self.h)).T
        if not self.has_behind:
            return col, ids[at], dep[at], p
        k = jnp.clip(idx - n_img, 0, 2 * (self.h + self.w) - 1)
        col = jnp.where(inside[:, None], col, virt[k])
        p = jnp.where(inside, p, _virtual_centres(self.h, self.w)[:, k])
        return col, jnp.where(inside, ids[at], -1), jnp.where(inside, dep[at], 1.0), p

    def chunk(self, k, out, color, virt, pos, aux=None):
        """`out` (H*W, C) plus the blends of candidates number k*cap .. (k+1)*cap - 1
        (usually all of them: k = 0), differentiable in `out`, `color` (H, W, C), `virt`
        (`virtual`; None without `behind`) and `pos`."""
        ids, dep, table, lines, sil, nbr, tri = self.aux if aux is None else aux
        pa, pb, horiz = (jnp.asarray(x) for x in self.pairs)
        sel, valid = _select(table, k * self.cap, self.cap)
        sa = jnp.where(valid, pa[sel], 0)  # an empty slot: pixel 0 with itself, no blend
        sb = jnp.where(valid, pb[sel], 0)
        # Both pixels of every pair in one gather and one scatter: reverse mode then
        # scatters the colours' cotangent into one image, not two.
        s_ab = jnp.concatenate([sa, sb])
        col, ids_ab, dep_ab, p_ab = self._read(s_ab, color, virt, ids, dep)
        n = self.cap
        da, db = _blend_pairs(col[:n], col[n:], ids_ab[:n], ids_ab[n:], dep_ab[:n],
                              dep_ab[n:], p_ab[:, :n], p_ab[:, n:], lines, sil, nbr,
                              horiz[sel], (self.w, self.h), pos, tri)  # fmt: skip
        # A virtual pixel's blend is outside the image: dropped (added to pixel 0 as 0).
        inside = s_ab < self.h * self.w
        d_ab = jnp.where(inside[:, None], jnp.concatenate([da, db]), 0.0)
        return out.at[jnp.where(inside, s_ab, 0)].add(d_ab)

    def _loop(self, step, init, n_cand):
        """`step(k, acc)` for every chunk k >= 1 that holds candidates, in a static-length
        scan of `lax.cond`s (reverse-mode AD cannot go through a loop of dynamic length),
        itself skipped unless there are more candidates than one chunk. `any_member`: one
        real cond under `vmap` (see jaxshade._members)."""
        cap = self.cap

        def body(acc, k):
            return jax.lax.cond(any_member(k * cap < n_cand), lambda a: step(k, a),
                                lambda a: a, acc), None  # fmt: skip

        def run(acc):
            return jax.lax.scan(body, acc, jnp.arange(1, self.n_chunks))[0]

        return jax.lax.cond(any_member(n_cand > cap), run, lambda a: a, init)

    def more(self, out, color, virt, pos):
        """`out` plus the blends of the chunks after the first (the blended forward).
        Rematerialised (`jax.checkpoint`): under reverse mode a `cond` keeps the residuals
        of both branches, so the untaken scan would otherwise write and read WALK x
        capacity residuals per chunk (cel shading's thickness gradient at 256²: 131 -> 84
        ms)."""
        step = lambda k, o: self.chunk(k, o, color, virt, pos)
        return jax.checkpoint(lambda o: self._loop(step, o, self.count(self.aux)))(out)

    def more_tangent(self, primal, keep, dout, tans):
        """`dout` (H*W, C) plus the derivative of the chunks after the first at `primal`
        (color, virt, pos: `chunk`'s) along `tans`, the tangents of the entries flagged in `keep`
        (the others do not move). Given with its transpose (`jaxshade._linear`), so
        reverse mode does not copy the loop's inputs out of its `cond` as residuals."""
        res = (tuple(primal), self.aux)

        def tangent(res, lin):
            primal, aux = res
            acc, *d = lin

            moved = _moving(primal, keep)

            def step(k, acc):
                def f(a, *m):
                    c, v, p = _merge(primal, keep, m)
                    return self.chunk(k, a, c, v, p, aux)

                return jax.jvp(f, (jnp.zeros_like(acc), *moved), (acc, *d))[1]

            return self._loop(step, acc, self.count(aux))

        def transpose(res, ct):
            primal, aux = res
            moved = _moving(primal, keep)

            def step(k, acc):
                def f(*m):
                    c, v, p = _merge(primal, keep, m)
                    return self.chunk(k, jnp.zeros_like(ct), c, v, p, aux)

                _, vjp = jax.vjp(f, *moved)
                return tuple(a + g for a, g in zip(acc, vjp(ct), strict=True))

            g = self._loop(step, tuple(jnp.zeros_like(x) for x in moved), self.count(aux))
            return (ct, *g)

        lin = (dout, *tans)
        if _linear.AVAILABLE:
            return _linear.linear_map(tangent, transpose, res, lin)
        return tangent(res, lin)  # plain JAX (reverse mode copies the loop's inputs)


def _blend(color, rast, pos, tri, nbr, capacity, behind):
    """The blended forward of `antialias` (its arguments, validated)."""
    b = _Blend(color, rast, pos, tri, nbr, capacity, behind)
    virt = None
    if behind is not None:
        virt = b.virtual(jnp.broadcast_to(jnp.asarray(behind, color.dtype), color.shape))
    # Chunks until every candidate is done: nothing is dropped, however long the
    # outline. The first chunk (usually all of them) always runs.
    out = b.chunk(0, b.flat(color), color, virt, pos)
    if b.n_chunks > 1:
        out = b.more(out, color, virt, pos)
    return out.reshape(color.shape)
