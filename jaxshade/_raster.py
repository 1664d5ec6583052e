"""The binned triangle rasterizer: a DSL-free, jit-compiled JAX primitive.

`rasterize` answers, for every pixel, *which* triangle is visible there (an integer, not
differentiable) and at what depth. `barycentrics` then recomputes the perspective-correct
barycentrics of that triangle at each pixel centre *differentiably* from the clip-space
positions, so gradients flow to vertex positions (and to whatever moved them) inside
triangles. Silhouette gradients come from `jaxshade.antialias`.

Conventions (also in docs/conventions.md):

* Clip space as OpenGL: visible when -w <= x, y, z <= w.
* Window coordinates: x_win = (x_ndc + 1)/2 * W, y_win = (1 - y_ndc)/2 * H, so image row 0
  is the top. Pixel (row r, col c) has its centre at (c + 0.5, r + 0.5).
* Vertex window positions are snapped to a 1/16-pixel grid before coverage is decided (as
  GPUs snap to sub-pixel precision); z is not snapped.
* Front faces are counter-clockwise in NDC; the facing of a triangle is the sign of the
  determinant of its (x, y, w) clip coordinates, which stays right for triangles that
  reach behind the eye.
* Top-left fill rule: a pixel centre exactly on an edge belongs to the triangle for which
  that edge is a top or a left edge, so shared edges are covered exactly once.
* Triangles crossing the near plane (z = -w) are clipped against it (into at most two
  pieces), never dropped. The far plane is applied per fragment.
* Depth test LESS with depth write; with equal depth the earlier triangle wins.
* Triangles with a NaN or infinite coordinate, and degenerate ones, are skipped.

Binning: each (clipped) triangle's bounding box is covered by `tile` x `tile` pixel tiles
starting at its top-left pixel (the blended compositor uses the image's grid of tiles
instead; on a coarse mesh, `COARSE` or more pixels per triangle, a large triangle takes
tiles twice as wide, in a second loop); the (triangle, tile) pairs are enumerated with a
prefix sum and processed in fixed-size chunks by a `lax.while_loop` whose trip count is
the number of pairs divided by the chunk size. A frame in which some triangle reaches
behind the near plane takes two such passes, the first and then the second pieces of
the clipped triangles; any other frame takes one, of the triangles as they are. Each
chunk tests `tile**2` pixels per pair and scatter-mins a 64-bit (depth, triangle id) key
into the depth buffer. The cost therefore grows with the pixels plus the covered
triangle-tiles, never with pixels x triangles, and no triangle is ever dropped, however
many land in one tile.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._segscan import prefix_sum


Culling = Literal["back", "front", "none"]
CULLING_MODES = ("back", "front", "none")
SUBPIXEL = 16.0  # vertex snapping grid: 1/16 pixel
MAX_SIZE = 16384  # largest width or height accepted
TILE = 4  # default side of the binning tiles, in pixels
# Pixels per triangle (W * H / T, from the shapes) at and above which the rasterizer bins
# a large piece into tiles twice as wide: a coarse mesh on a large image. Below it (every
# fine mesh) there is one class and one loop, as a second loop costs compile time
# (+0.06-0.29 s at the tests' XLA options) and, on fine meshes, ran 1.09-1.17x slower.
COARSE = 256


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Rast:
    """What `rasterize` returns, one entry per pixel (row 0 at the top).

    Attributes:
        tri_id: (H, W) int32, index into `tri` of the visible triangle, -1 where none.
        bary: (H, W, 3) float32, perspective-correct barycentrics of the visible triangle
            at the pixel centre, weights of (tri[t, 0], tri[t, 1], tri[t, 2]); 0 where none.
        depth: (H, W) float32, window depth z_ndc * 0.5 + 0.5 of the visible fragment in
            [0, 1); 1.0 where none.
    """

    tri_id: Int[Array, "H W"]
    bary: Float[Array, "H W 3"]
    depth: Float[Array, "H W"]

    @property
    def mask(self) -> Bool[Array, "H W"]:
        """(H, W) bool: True where a triangle covers the pixel."""
        return self.tri_id >= 0


def check_size(size) -> tuple[int, int]:
    """Validate a (W, H) image size and return it as two Python ints."""
    try:
        w, h = (int(s) for s in size)
        ok = all(float(s) == int(s) for s in size)
    except (TypeError, ValueError):
        raise ValueError(f"`size` must be a pair (W, H) of positive ints, got {size!r}") from None
    if not ok or w <= 0 or h <= 0:
        raise ValueError(f"`size` must be a pair (W, H) of positive ints, got {size!r}")
    if w > MAX_SIZE or h > MAX_SIZE:
        raise ValueError(
            f"`size` {size!r} is too large: width and height must be at most {MAX_SIZE}; "
            "render in tiles or lower the resolution"
        )
    return w, h


def _check_pos_tri(pos, tri) -> None:
    if pos.ndim != 2 or pos.shape[-1] != 4:
        raise ValueError(
            f"`pos` must be clip-space positions of shape (V, 4), got shape {tuple(pos.shape)}"
        )
    if tri.ndim != 2 or tri.shape[-1] != 3:
        raise ValueError(f"`tri` must have shape (T, 3), got shape {tuple(tri.shape)}")
    if not jnp.issubdtype(tri.dtype, jnp.integer):
        raise ValueError(f"`tri` must hold integer vertex indices, got dtype {tri.dtype}")


# For each inside pattern 4 in0 + 2 in1 + in2 of a triangle's vertices: its clipped
# polygon's vertices among the candidates (v0, x01, v1, x12, v2, x20), 0 past the last,
# and their number.
_POLYGON = ((0, 0, 0, 0), (3, 4, 5, 0), (1, 2, 3, 0), (1, 2, 4, 5),
            (0, 1, 5, 0), (0, 1, 3, 4), (0, 2, 3, 5), (0, 2, 4, 0))  # fmt: skip
_POLYGON_SIZE = (0, 3, 3, 4, 3, 4, 4, 3)


def _clip_near(v: jax.Array, idx: jax.Array, piece: jax.Array | None = None):
    """Clip triangles against the near plane z = -w (clip space) into <= 2 pieces each.

    v: (T, 3, 4) clip positions; idx: (T, 3) global vertex indices (used only to order
    each edge's endpoints canonically, so that two triangles sharing an edge compute
    bit-identical intersection points and stay watertight).
    Returns pieces (2, T, 3, 4) and their validity (2, T); with `piece` (a traced 0 or 1),
    only that piece of each triangle: (T, 3, 4) and (T,).
    """
    d = v[..., 2] + v[..., 3]  # (T, 3) signed distance to the near plane; inside when >= 0
    inside = d >= 0
    # Edge i runs from vertex i to vertex i+1; `a` is its endpoint of lower global index.
    vn, dn = jnp.roll(v, -1, axis=1), jnp.roll(d, -1, axis=1)
    swap = idx > jnp.roll(idx, -1, axis=1)
    a = jnp.where(swap[..., None], vn, v)
    b = jnp.where(swap[..., None], v, vn)
    da, db = jnp.where(swap, dn, d), jnp.where(swap, d, dn)
    t = da / jnp.where(da == db, 1.0, da - db)
    cross = a + t[..., None] * (b - a)  # (T, 3, 4) edge / near-plane intersections
    # Polygon candidates in order v0, x01, v1, x12, v2, x20; which of them are the
    # polygon's (3 or 4) vertices, in that order, depends only on which vertices are
    # inside: a table lookup (a per-triangle compaction took twice as long).
    pts = jnp.stack([v, cross], axis=2).reshape(-1, 6, 4)
    code = jnp.sum(inside * jnp.array([4, 2, 1]), axis=1)  # (T,) in 0..7
    src = jnp.array(_POLYGON)[code]  # (T, 4)
    poly = jnp.take_along_axis(pts, src[..., None], axis=1)  # (T, 4, 4)
    count = jnp.array(_POLYGON_SIZE)[code]
    fan = jnp.array([[0, 1, 2], [0, 2, 3]])  # the polygon as a fan of <= 2 triangles
    if piece is not None:
        return poly[:, fan[piece]], jnp.where(piece == 0, count >= 3, count == 4)
    pieces = poly[:, fan]  # (T, 2, 3, 4)
    return jnp.moveaxis(pieces, 1, 0), jnp.stack([count >= 3, count == 4])


def _setup(pieces, ok, tri_index, size, tile, grid, classes):
    """Per-piece edge functions, depth plane and tile bounding box, in window space.

    pieces: (P, 3, 4) clip positions of the pieces; ok: (P,) bool; tri_index: (P,) int32.
    Returns a float table (P, 22), an int table (P, 4) = (x0, y0, ntx, tri index) and the
    number of tiles of each piece per tile class (`classes`, P) int32 (0 for pieces that
    draw nothing and in the class a piece does not use): class k's tiles are `tile` * 2**k
    pixels wide, ntx per row, the first at pixel (x0, y0); with `grid` (one class) they
    are tiles of the image's grid of tiles (x0 and y0 multiples of `tile`).
    Written on (P,) vectors, one per vertex and component (structure of arrays: a (P, 3)
    array with a small minor axis does not vectorise on the CPU; 3x faster at 40k pieces).
    """
    w_img, h_img = size
    f32 = jnp.float32
    # Window space, y down, snapped to the sub-pixel grid: q = (qx[i], qy[i]), vertex i.
    qx, qy, z = [], [], []
    for i in range(3):
        w = pieces[:, i, 3]
        den = jnp.where(ok & (w != 0), w, 1.0)
        nx, ny, nz = pieces[:, i, 0] / den, pieces[:, i, 1] / den, pieces[:, i, 2] / den
        qx.append(jnp.round(nx * f32(0.5 * w_img * SUBPIXEL) + f32(0.5 * w_img * SUBPIXEL))
                  / SUBPIXEL)  # fmt: skip
        qy.append(jnp.round(ny * f32(-0.5 * h_img * SUBPIXEL) + f32(0.5 * h_img * SUBPIXEL))
                  / SUBPIXEL)  # fmt: skip
        z.append(nz)
        ok = ok & jnp.isfinite(qx[i]) & jnp.isfinite(qy[i]) & jnp.isfinite(nz)
    area2 = (qx[1] - qx[0]) * (qy[2] - qy[0]) - (qy[1] - qy[0]) * (qx[2] - qx[0])
    ok = ok & (area2 != 0)  # twice the signed window-space area
    sgn = jnp.sign(area2)
    # Edge i runs from vertex i to i+1. Canonical direction (lexicographically smaller
    # endpoint first): two triangles sharing an edge evaluate the very same expression,
    # hence exactly opposite signs, so a shared edge is never covered twice nor cracked.
    cols = []
    for i in range(3):
        j = (i + 1) % 3
        flip = (qx[j] < qx[i]) | ((qx[j] == qx[i]) & (qy[j] < qy[i]))
        ux, uy = jnp.where(flip, qx[j], qx[i]), jnp.where(flip, qy[j], qy[i])
        dx = jnp.where(flip, qx[i] - qx[j], qx[j] - qx[i])
        dy = jnp.where(flip, qy[i] - qy[j], qy[j] - qy[i])
        s = jnp.where(flip, -1.0, 1.0) * sgn  # interior positive
        # E = s*((py-uy)*dx - (px-ux)*dy) = A px + B py + C with A = -s dy, B = s dx.
        a_coef, b_coef = -s * dy, s * dx
        tie = ((a_coef > 0) | ((a_coef == 0) & (b_coef > 0))).astype(f32)
        cols += [ux, uy, dx, dy, s, tie]
    # Edge i is opposite vertex i+2: z = (E0 z2 + E1 z0 + E2 z1) / |area2|.
    inv_area = 1.0 / jnp.where(ok, jnp.abs(area2), 1.0)
    ftab = jnp.stack([*cols, z[2], z[0], z[1], inv_area], axis=1)
    # Pixel-centre bounding box, clamped to the window, then in tiles.
    lo_x = jnp.maximum(jnp.ceil(jnp.minimum(jnp.minimum(qx[0], qx[1]), qx[2]) - 0.5), 0.0)
    lo_y = jnp.maximum(jnp.ceil(jnp.minimum(jnp.minimum(qy[0], qy[1]), qy[2]) - 0.5), 0.0)
    hi_x = jnp.minimum(jnp.floor(jnp.maximum(jnp.maximum(qx[0], qx[1]), qx[2]) - 0.5),
                       w_img - 1.0)  # fmt: skip
    hi_y = jnp.minimum(jnp.floor(jnp.maximum(jnp.maximum(qy[0], qy[1]), qy[2]) - 0.5),
                       h_img - 1.0)  # fmt: skip
    ok = ok & (hi_x >= lo_x) & (hi_y >= lo_y)
    x0, y0, x1, y1 = (jnp.where(ok, c, 0.0).astype(jnp.int32) for c in (lo_x, lo_y, hi_x, hi_y))
    if grid:  # tiles of the image's grid (compositing groups fragments by tile)
        x0, y0 = x0 // tile * tile, y0 // tile * tile
    # Otherwise tiles start at the box's corner: a small triangle straddling grid lines
    # needs fewer tiles (a 5 x 5 box: 4 tiles, not up to 9; 23% fewer tests at 20k).
    ntx, nty = (x1 - x0) // tile + 1, (y1 - y0) // tile + 1
    if classes == 1:
        ntiles = jnp.where(ok, ntx * nty, 0).astype(jnp.int32)[None]
        return ftab, jnp.stack([x0, y0, ntx, tri_index], axis=1), ntiles
    # Two classes: a piece whose box needs at most a third as many tiles twice as wide
    # takes those (a quarter of the pairs, each of 4x the pixels, for about as many
    # tests: rasterization takes 0.84-0.92x the time on the 1,280-triangle
    # sphere at 1024²); a small piece keeps its `tile`-wide tiles.
    btx, bty = (x1 - x0) // (2 * tile) + 1, (y1 - y0) // (2 * tile) + 1
    big = 3 * btx * bty <= ntx * nty
    ntiles = jnp.stack([jnp.where(ok & ~big, ntx * nty, 0), jnp.where(ok & big, btx * bty, 0)])
    itab = jnp.stack([x0, y0, jnp.where(big, btx, ntx), tri_index], axis=1)
    return ftab, itab, ntiles.astype(jnp.int32)


def _chunk_coverage(base, ftab, itab, starts, ends, size, tile, chunk, mode):
    """Coverage of `chunk` (piece, tile) pairs from pair index `base`, in window space.

    Returns inside (C, tile**2) bool (covered, in the window, passing the depth test
    against `mode.depth`), pix (C, tile**2) int32 (H*W where not inside), depth
    (C, tile**2) window depth, tri (C, 1) int32 triangle index and tile (C,) int32 tile
    index (row-major over the ceil(W/tile) x ceil(H/tile) tiles; -1 past the last pair).
    """
    w_img, h_img = size
    j = base + jnp.arange(chunk, dtype=jnp.int32)
    piece = jnp.searchsorted(ends, j, side="right").astype(jnp.int32)
    live = j < ends[-1]
    piece = jnp.where(live, piece, 0)
    f = ftab[piece]  # (C, 22)
    it = itab[piece]  # (C, 4)
    local = j - starts[piece]
    x0 = it[:, 0] + local % it[:, 2] * tile  # the tile's top-left pixel, window space
    y0 = it[:, 1] + local // it[:, 2] * tile
    off = jnp.arange(tile, dtype=jnp.int32)
    pxi = (x0[:, None, None] + off[None, None, :]).reshape(chunk, 1, tile)
    pyi = (y0[:, None, None] + off[None, :, None]).reshape(chunk, tile, 1)
    pxi = jnp.broadcast_to(pxi, (chunk, tile, tile)).reshape(chunk, tile * tile)
    pyi = jnp.broadcast_to(pyi, (chunk, tile, tile)).reshape(chunk, tile * tile)
    px = pxi.astype(jnp.float32) + 0.5  # pixel centres, window space
    py = pyi.astype(jnp.float32) + 0.5
    e = f[:, :18].reshape(chunk, 3, 6)[..., None]  # (C, 3, 6, 1)
    ux, uy, dx, dy, s, tie = (e[:, :, k] for k in range(6))
    # Edge functions of all three edges in one expression (bit-identical per edge).
    ev = s * ((py[:, None] - uy) * dx - (px[:, None] - ux) * dy)  # (C, 3, tile*tile)
    inside = jnp.all((ev > 0) | ((ev == 0) & (tie > 0)), axis=1)
    zf = f[:, 18:21, None]
    z_ndc = jnp.sum(ev * zf, axis=1) * f[:, 21:22]
    depth = z_ndc * 0.5 + 0.5
    inside = inside & (z_ndc >= -1.0) & (depth < 1.0) & (pxi < w_img) & (pyi < h_img)
    inside = inside & live[:, None]
    depth = jnp.maximum(depth, 0.0)  # +0.0 so that the float bits order like the values
    pix = jnp.where(inside, pyi * w_img + pxi, w_img * h_img)
    if mode.depth is not None:  # depth test against the target's existing depth buffer
        inside = inside & _DEPTH_TESTS[mode.test](depth, mode.depth[pix])
    tile_id = jnp.where(live, y0 // tile * (-(-w_img // tile)) + x0 // tile, -1)
    return inside, jnp.where(inside, pix, w_img * h_img), depth, it[:, 3:4], tile_id


def _raster_chunk(keys, base, ftab, itab, starts, ends, size, tile, chunk, mode):
    """Test `chunk` (piece, tile) pairs from pair index `base` and depth-test them into keys.

    keys: (H*W + 1,) uint64 depth buffer of (depth bits << 32 | triangle index).
    """
    n_pix = size[0] * size[1]
    inside, pix, depth, tri_index, _ = _chunk_coverage(
        base, ftab, itab, starts, ends, size, tile, chunk, mode
    )
    key = _key(depth, tri_index, mode)
    if mode.after is not None:  # peeling: only fragments at or after the given keys
        inside = inside & (key >= mode.after[pix])
    # Fragments that are not inside go out of range (n_pix + 1, past the pad slot) and
    # are dropped by the scatter, not min-ed into a slot: 73% of the 2.35M tests at 80k
    # triangles, 1024² (rasterization 40.2 -> 38.2 ms, min of 20 interleaved rounds).
    pix = jnp.where(inside, pix, n_pix + 1)
    return keys.at[pix.reshape(-1)].min(key.reshape(-1), mode="drop")


_DEPTH_TESTS = {
    "never": lambda d, b: jnp.zeros_like(d, dtype=bool),
    "less": lambda d, b: d < b,
    "less_equal": lambda d, b: d <= b,
    "equal": lambda d, b: d == b,
    "greater_equal": lambda d, b: d >= b,
    "greater": lambda d, b: d > b,
    "not_equal": lambda d, b: d != b,
    "always": lambda d, b: jnp.ones_like(d, dtype=bool),
}
DEPTH_TESTS = tuple(_DEPTH_TESTS)
# Which fragment a pixel keeps, per depth test (as a GPU drawing in submission order
# would): the nearest, the farthest, or the last one drawn; ties go to the first drawn
# for strict tests and to the last drawn for non-strict ones.
_SELECT = {
    "never": ("none", "first"),
    "less": ("near", "first"),
    "less_equal": ("near", "last"),
    "equal": ("none", "last"),
    "greater_equal": ("far", "last"),
    "greater": ("far", "first"),
    "not_equal": ("none", "last"),
    "always": ("none", "last"),
}


@dataclass(frozen=True)
class _Mode:
    """How fragments are keyed: primary (near / far / none), order (first / last)."""

    primary: str = "near"
    order: str = "first"
    test: str = "less"
    depth: jax.Array | None = None  # (H*W + 1,) buffer for the depth test
    after: jax.Array | None = None  # (H*W + 1,) uint64 keys of the previous layer


_EMPTY = 0xFFFFFFFFFFFFFFFF  # no fragment


def _key(depth: jax.Array, tri_index: jax.Array, mode: _Mode) -> jax.Array:
    """uint64 sort key (smaller wins) of fragments: (primary << 32) | order."""
    dbits = jax.lax.bitcast_convert_type(depth.astype(jnp.float32), jnp.uint32)
    if mode.primary == "far":
        dbits = jnp.uint32(0xFFFFFFFF) - dbits
    elif mode.primary == "none":
        dbits = jnp.zeros_like(dbits)
    idx = tri_index.astype(jnp.uint32)
    if mode.order == "last":
        idx = jnp.uint32(0xFFFFFFFF - 1) - idx
    return (dbits.astype(jnp.uint64) << jnp.uint64(32)) | idx.astype(jnp.uint64)


def _decode(keys: jax.Array, mode: _Mode):
    """(triangle index, depth or None, covered) from winning keys."""
    low = (keys & jnp.uint64(0xFFFFFFFF)).astype(jnp.uint32)
    if mode.order == "last":
        low = jnp.uint32(0xFFFFFFFF - 1) - low
    dbits = (keys >> jnp.uint64(32)).astype(jnp.uint32)
    if mode.primary == "far":
        dbits = jnp.uint32(0xFFFFFFFF) - dbits
    depth = jax.lax.bitcast_convert_type(dbits, jnp.float32) if mode.primary != "none" else None
    return low.astype(jnp.int32), depth


def rasterize(
    pos: Float[Array, "V 4"],
    tri: Int[Array, "T 3"],
    size: tuple[int, int],
    *,
    culling: Culling = "back",
    depth: Float[Array, "H W"] | None = None,
    depth_test: str = "less",
    tile: int = TILE,
    chunk: int = 8192,
) -> Rast:
    """Rasterize triangles: visible triangle, barycentrics and depth at every pixel.

    **Arguments:**

    - `pos`: (V, 4) float32 clip-space vertex positions (x, y, z, w), OpenGL convention.
    - `tri`: (T, 3) int32 vertex indices; counter-clockwise (in NDC) is front-facing.
    - `size`: (W, H) image width and height in pixels.
    - `culling`: "back" (default, Minko's), "front" or "none".
    - `depth`: optional (H, W) float32 existing depth buffer (window depth, 1.0 = far);
      fragments must pass `depth_test` against it.
    - `depth_test`: "less" (default), "less_equal", "equal", "greater_equal", "greater",
      "not_equal", "always" or "never": which fragment each pixel keeps, as a GPU drawing
      the triangles in order would with depth writes on (the nearest for less, the
      farthest for greater, the last drawn for equal / not_equal / always).
    - `tile`: side in pixels of the binning tiles (a performance knob); on a coarse mesh
      (`W * H >= COARSE * T`, `COARSE` = 256) large triangles use tiles twice as wide.
    - `chunk`: (triangle, tile) pairs processed per loop iteration (a memory knob).

    **Returns:** a [`Rast`][jaxshade.Rast] with `tri_id` (H, W) int32 (-1 = background), `bary`
    (H, W, 3) float32 and `depth` (H, W) float32. Row 0 of each image is the top.

    The result is not differentiable (which triangle covers a pixel is a discrete
    choice); use `barycentrics(pos, tri, rast.tri_id)` to get barycentrics that are.
    Works under `jax.jit` and `jax.vmap`. See the module docstring for every convention.
    """
    if culling not in CULLING_MODES:
        raise ValueError(f"`culling` must be one of {CULLING_MODES}, got {culling!r}")
    if depth_test not in DEPTH_TESTS:
        raise ValueError(f"`depth_test` must be one of {DEPTH_TESTS}, got {depth_test!r}")
    w_img, h_img = check_size(size)
    if depth is not None:
        depth = jax.lax.stop_gradient(jnp.asarray(depth, jnp.float32))
        if depth.shape != (h_img, w_img):
            raise ValueError(
                f"`depth` must have shape (H, W) = {(h_img, w_img)}, got {depth.shape}"
            )
    # `raster_keys` checks pos and tri while it is traced (a ValueError, before any work).
    return _rasterize_jit(pos, tri, depth, (w_img, h_img), culling, depth_test, tile, chunk)


def _rasterize_impl(pos, tri, depth, size, culling, depth_test, tile, chunk) -> Rast:
    primary, order = _SELECT[depth_test]
    tri_id, dep = raster_keys(pos, tri, size, culling, primary, order, depth, depth_test,
                              None, tile, chunk)[:2]  # fmt: skip
    pos = jax.lax.stop_gradient(jnp.asarray(pos, jnp.float32))
    tri = jnp.asarray(tri).astype(jnp.int32)
    if dep is None:
        dep = depth_at(pos, tri, tri_id)
    bary = barycentrics(pos, tri, tri_id)
    return Rast(tri_id=tri_id, bary=bary, depth=dep)


# Compiled once per size, modes and shapes: a direct call is not dispatched op by op.
_rasterize_jit = jax.jit(_rasterize_impl, static_argnums=(3, 4, 5, 6, 7))


def raster_keys(pos, tri, size, culling, primary, order, depth, depth_test, after, tile, chunk):
    """The binned rasterization loop. Returns (tri_id (H, W), depth (H, W) or None,
    keys (H*W,) uint64 of the kept fragments). `after` (H*W,) uint64 keeps only fragments
    whose key is >= it (peeling: `next_after(keys)` gives the next layer)."""
    w_img, h_img = size
    pos = jax.lax.stop_gradient(jnp.asarray(pos, jnp.float32))
    tri = jnp.asarray(tri)
    _check_pos_tri(pos, tri)
    tri = tri.astype(jnp.int32)
    n_pix = w_img * h_img
    if tri.shape[0] == 0 or pos.shape[0] == 0:
        with jax.enable_x64(True):
            keys = jnp.full((n_pix,), jnp.uint64(_EMPTY), jnp.uint64)
        return jnp.full((h_img, w_img), -1, jnp.int32), None, keys
    statics = (size, culling, primary, order, depth_test, tile, chunk)
    args = [pos, tri]
    if depth is not None:
        args.append(jax.lax.stop_gradient(depth))
    if after is not None:
        args.append(after)
    keys = _raster_loop(statics, depth is not None, after is not None)(*args)
    with jax.enable_x64(True):
        idx, dep = _decode(keys, _Mode(primary, order, depth_test))
        covered = keys != jnp.uint64(_EMPTY)
    tri_id = jnp.where(covered, idx, -1).reshape(h_img, w_img)
    if dep is not None:
        dep = jnp.where(covered, dep, 1.0).reshape(h_img, w_img)
    return tri_id, dep, keys


@functools.lru_cache(maxsize=256)
def _raster_loop(statics, has_depth: bool, has_after: bool):
    """The loop of `raster_keys` for one set of static options: (pos, tri[, depth][,
    after]) -> keys (H*W,) uint64.

    Under `jax.vmap` (a batch of cameras, meshes or times) it runs once per batch member
    in a `lax.map` (`sequential_vmap`) instead of one batched `while_loop`: a batched
    loop runs every member until the longest is done, and its data-dependent steps turn
    into selects, which made a vmap over 8 cameras slower than 8 calls.
    """
    size, culling, primary, order, depth_test, tile, chunk = statics

    def loop(pos, tri, *rest):
        rest = list(rest)
        depth = rest.pop(0) if has_depth else None
        after = rest.pop(0) if has_after else None
        v, valid, near = _triangles(pos, tri, culling, depth_test)
        classes = tile_classes(size, tri.shape[0])
        with jax.enable_x64(True):
            empty = jnp.uint64(_EMPTY)
            pad = lambda a, fill: jnp.concatenate([a.reshape(-1), jnp.full((1,), fill, a.dtype)])
            mode = _Mode(
                primary, order, depth_test,
                None if depth is None else pad(depth, 1.0),
                None if after is None else pad(after, empty),
            )  # fmt: skip

            def run(keys, tables):  # one while loop per tile class
                ftab, itab, bins = tables
                # Each class tests the same pixels per iteration; the depth buffer's min
                # is order-free, so the classes (and the passes) may run one by one.
                for side, starts, ends in bins:
                    n = max(1, chunk * tile * tile // (side * side))

                    def body(state, side=side, starts=starts, ends=ends, n=n):
                        base, keys = state
                        keys = _raster_chunk(keys, base, ftab, itab, starts, ends, size, side,
                                             n, mode)  # fmt: skip
                        return base + n, keys

                    cond = lambda st, ends=ends: st[0] < ends[-1]
                    _, keys = jax.lax.while_loop(cond, body, (jnp.int32(0), keys))
                return keys

            # One pass over the T triangles as they are, or two where some drawn one
            # reaches behind the near plane (most frames have none): see `_pass`.
            cut = jnp.any(near)

            def tables(k):
                with jax.enable_x64(False):  # as the rest of the set-up (32-bit indices)
                    return _pass(v, valid, cut, tri, k, size, tile, classes)

            n_pass = jnp.where(cut, 2, 1)
            step = lambda st: (st[0] + 1, run(st[1], tables(st[0])))
            keys = jnp.full((size[0] * size[1] + 1,), empty, jnp.uint64)
            _, keys = jax.lax.while_loop(lambda st: st[0] < n_pass, step, (jnp.int32(0), keys))
            return keys[:-1]

    return jax.custom_batching.sequential_vmap(loop)


def tile_classes(size, n_tri: int) -> int:
    """How many tile classes the depth-buffered loop bins into: 2 on a coarse mesh (the
    image has `COARSE` or more pixels per triangle, from the static shapes), else 1."""
    return 2 if size[0] * size[1] >= COARSE * n_tri else 1


def _triangles(pos, tri, culling, depth_test):
    """Gather, cull and classify triangles, in clip space.

    pos: (V, 4) clip positions; tri: (T, 3) int32. Returns v (T, 3, 4) their clip
    positions, valid (T,) bool drawn (finite, not degenerate, not culled), near (T,) bool
    drawn and reaching behind the near plane (some vertex with z < -w: to be clipped).
    """
    v = pos[jnp.clip(tri, 0, pos.shape[0] - 1)]  # (T, 3, 4)
    valid = jnp.all(jnp.isfinite(v), axis=(1, 2))
    det = _det3(v[..., jnp.array([0, 1, 3])])  # facing, clip space
    valid = valid & (det != 0)
    if culling == "back":
        valid = valid & (det > 0)
    elif culling == "front":
        valid = valid & (det < 0)
    if depth_test == "never":
        valid = valid & False
    return v, valid, valid & jnp.any(v[..., 2] + v[..., 3] < 0, axis=1)


def _bins(pieces, ok, tri_index, size, tile, grid, classes):
    """`_setup` of pieces (P, 3, 4) and, per tile class, (tile side, each piece's first
    pair (P,), each piece's end pair (P,)): a piece's [start, end) pair range in that
    class's loop (empty where it draws nothing or uses the other class)."""
    ftab, itab, ntiles = _setup(pieces, ok, tri_index, size, tile, grid, classes)
    ends = prefix_sum(ntiles)
    return ftab, itab, [(tile << k, ends[k] - ntiles[k], ends[k]) for k in range(len(ntiles))]


def _pass(v, valid, cut, tri, k, size, tile, classes):
    """The tables (`_bins`) of rasterization pass k (traced 0 or 1) of T pieces.

    v: (T, 3, 4), valid: (T,) and tri: (T, 3) as from `_triangles`; cut: () bool, whether
    some drawn triangle reaches behind the near plane. Without one there is one pass, of
    the triangles as they are; with one, two: the first and then the second pieces of
    every triangle clipped against the near plane (`_clip_near`).

    Why not one pass of 2T pieces chosen by a `cond` (as `_bin`): that wrote 2T pieces
    every frame and set up twice as many, 7 of the 42 ms of rasterization at 80k
    triangles, 1024² (the whole frame: 0.86x the time with this).
    """

    def clipped():
        pieces, ok = _clip_near(v, tri, k)  # piece k of each triangle: (T, 3, 4), (T,)
        return pieces, ok & valid

    pieces, ok = jax.lax.cond(cut, clipped, lambda: (v, valid))
    return _bins(pieces, ok, jnp.arange(tri.shape[0], dtype=jnp.int32), size, tile, False,
                 classes)  # fmt: skip


def _bin(pos, tri, size, culling, depth_test, tile):
    """The blended compositor's binning: every triangle set up in one table, in
    primitive submission order, on the image's grid of tiles (one class).

    pos: (V, 4) clip positions; tri: (T, 3) int32 (T >= 1). Triangle t gives pieces 2t
    and 2t + 1 (the second exists only where the near plane cuts it). Returns what
    `_bins` returns. (The depth-buffered loop of `raster_keys` sets up its passes with
    `_pass` instead.)
    """
    n_tri = tri.shape[0]
    v, valid, near = _triangles(pos, tri, culling, depth_test)
    unclipped = lambda: (
        jnp.stack([v, jnp.zeros_like(v)]), jnp.stack([jnp.ones_like(valid), jnp.zeros_like(valid)])
    )  # piece 1 is the triangle itself; no piece 2  # fmt: skip
    pieces, ok = jax.lax.cond(jnp.any(near), lambda: _clip_near(v, tri), unclipped)
    tabs = _setup(pieces.reshape((2 * n_tri, 3, 4)), (ok & valid).reshape(-1),
                  jnp.tile(jnp.arange(n_tri, dtype=jnp.int32), 2), size, tile, True, 1)  # fmt: skip
    # Interleaved: pieces t and T + t -> 2t and 2t + 1 (axis 0 of the tables, 1 of ntiles).
    inter = lambda x, a: jnp.swapaxes(x.reshape(x.shape[:a] + (2, n_tri) + x.shape[a + 1:]),
                                      a, a + 1).reshape(x.shape)  # fmt: skip
    ftab, itab, ntiles = inter(tabs[0], 0), inter(tabs[1], 0), inter(tabs[2], 1)
    ends = prefix_sum(ntiles[0])
    return ftab, itab, [(tile, ends - ntiles[0], ends)]


def next_after(keys: jax.Array) -> jax.Array:
    """The `after` bound of the layer following the one whose kept keys are `keys`."""
    with jax.enable_x64(True):
        empty = jnp.uint64(_EMPTY)
        return jnp.where(keys == empty, empty, keys + jnp.uint64(1))


def depth_at(pos: jax.Array, tri: jax.Array, tri_id: jax.Array) -> jax.Array:
    """(H, W) window depth of triangle `tri_id` at each pixel centre (1.0 where none)."""
    bary = barycentrics(pos, tri, tri_id)
    t = jnp.where(tri_id >= 0, tri_id, 0)
    v = pos[tri[t]] if tri.shape[0] else jnp.ones(tri_id.shape + (3, 4))
    z = jnp.sum(bary * v[..., 2], -1) / jnp.where(tri_id >= 0, jnp.sum(bary * v[..., 3], -1), 1.0)
    return jnp.where(tri_id >= 0, z * 0.5 + 0.5, 1.0)


def _det3(m: jax.Array) -> jax.Array:
    """Determinant of (..., 3, 3) matrices (rows are vertices)."""
    return jnp.sum(m[..., 0, :] * jnp.cross(m[..., 1, :], m[..., 2, :]), axis=-1)


def pixel_ndc(size: tuple[int, int]) -> jax.Array:
    """(H, W, 2) float32 NDC (x, y) of every pixel centre (row 0 at the top)."""
    w_img, h_img = size
    x = _ndc_x(jnp.arange(w_img, dtype=jnp.int32), w_img)
    y = _ndc_y(jnp.arange(h_img, dtype=jnp.int32), h_img)
    return jnp.stack(jnp.broadcast_arrays(x[None, :], y[:, None]), axis=-1)


def pixel_ndc_at(flat: jax.Array, size: tuple[int, int]) -> jax.Array:
    """(N, 2) float32 NDC (x, y) of the pixel centres of flat indices `flat` (N,) int32
    (row * W + column), bit for bit those of `pixel_ndc`: computed where they are used
    instead of gathered from a whole image's table."""
    w_img, h_img = size
    return jnp.stack([_ndc_x(flat % w_img, w_img), _ndc_y(flat // w_img, h_img)], axis=-1)


def pixel_ndc_rows(row0: jax.Array, rows: int, size: tuple[int, int]) -> jax.Array:
    """(rows * W, 2) float32 NDC (x, y) of the pixel centres of image rows row0 ..
    row0 + rows - 1 (row0 () int32), row-major, bit for bit those of `pixel_ndc_at`.

    Why: a run of whole rows needs no integer division per pixel (the column is a
    constant, the row a constant plus row0); at 1024² the division and modulo of
    `pixel_ndc_at` were a tenth of Lambert's fragment stage."""
    w_img, h_img = size
    col = jnp.tile(jnp.arange(w_img, dtype=jnp.int32), rows)
    row = row0 + jnp.repeat(jnp.arange(rows, dtype=jnp.int32), w_img)
    return jnp.stack([_ndc_x(col, w_img), _ndc_y(row, h_img)], axis=-1)


def _ndc_x(col, w_img):
    return (col.astype(jnp.float32) + 0.5) / w_img * 2.0 - 1.0


def _ndc_y(row, h_img):
    return 1.0 - (row.astype(jnp.float32) + 0.5) / h_img * 2.0


def barycentrics(
    pos: Float[Array, "V 4"], tri: Int[Array, "T 3"], tri_id: Int[Array, "H W"]
) -> Float[Array, "H W 3"]:
    """Perspective-correct barycentrics at each pixel centre, differentiable in `pos`.

    **Arguments:**

    - `pos`: (V, 4) float32 clip-space positions (gradients flow to them).
    - `tri`: (T, 3) int32 vertex indices.
    - `tri_id`: (H, W) int32 visible triangle per pixel, -1 for none (from `rasterize`).

    **Returns:** (H, W, 3) float32 weights of the triangle's three vertices, 0 where
    `tri_id` is -1.

    With p = (x_ndc, y_ndc, 1) the pixel centre and v_i = (x_i, y_i, w_i), the weights are
    beta_i = det(p, v_j, v_k) normalised to sum to one: exact perspective-correct
    interpolation (homogeneous rasterization, Olano & Greer 1997), valid also for
    triangles clipped by the near plane.
    """
    h_img, w_img = tri_id.shape
    if tri.shape[0] == 0:
        return jnp.zeros((h_img, w_img, 3), jnp.float32)
    covered = tri_id >= 0
    t = jnp.where(covered, tri_id, 0)
    v = pos[tri[t]][..., jnp.array([0, 1, 3])]  # (H, W, 3 vertices, xyw)
    p = pixel_ndc((w_img, h_img))
    p = jnp.concatenate([p, jnp.ones_like(p[..., :1])], axis=-1)  # (H, W, 3)
    beta = jnp.stack(
        [
            jnp.sum(p * jnp.cross(v[..., (i + 1) % 3, :], v[..., (i + 2) % 3, :]), axis=-1)
            for i in range(3)
        ],
        axis=-1,
    )
    total = jnp.sum(beta, axis=-1, keepdims=True)
    safe = jnp.where(covered[..., None] & (total != 0), total, 1.0)
    return jnp.where(covered[..., None], beta / safe, 0.0)
