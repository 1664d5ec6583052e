"""jaxshade's rasterizer against the independent NumPy reference (and against OpenGL).

Exactness contract (DESIGN.md, "Testing strategy"): triangle ids match the reference EXACTLY
(np.array_equal) at every pixel, except z-fighting pixels: where the two nearest candidate
depths at the pixel (fragments of different triangles, or a fragment and the cleared 1.0 /
the near and far discard thresholds) differ by less than 1e-5. There the float32 depth of
jaxshade and the float64 depth of the reference may order the candidates differently.
Where both cover a pixel with the same triangle, depth matches at atol 1e-6 and barycentrics
at atol 1e-5 (plus 2^-22 times the triangle's conditioning |v0||v1||v2| / |det|, for the few
near-degenerate clip-space triangles where float32 cancellation alone exceeds 1e-5).

Scene vertices are "snap safe" (window positions at (k + u)/16 with |u| <= 0.3), so float32
and float64 agree on their 1/16-pixel snapped positions; vertices made by near-plane
clipping are not, and still match in every scene here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest


sys.path.insert(0, str(Path(__file__).resolve().parent))
import gl_reference as glr  # noqa: E402
import reference as ref  # noqa: E402
from test_reference_self import GOLDEN, behind_eye_scene, gl_disagreement  # noqa: E402

from jaxshade._raster import rasterize  # noqa: E402


GL_SKIP = pytest.mark.skipif(not glr.gl_available(), reason=str(glr.gl_unavailable_reason()))
SIZE = (64, 64)

_jit_rasterize = jax.jit(rasterize, static_argnames=("size", "culling"))

# Off-screen padding (x_ndc >= 3): a front-facing triangle that covers nothing.
_PAD_POS = np.array([[3, 3, 0, 1], [4, 3, 0, 1], [3, 4, 0, 1]], np.float32)


def js_rast(pos, tri, size, culling="back", pad=True):
    """jaxshade.rasterize under jit, as NumPy (tri_id, bary, depth).

    With pad, V is padded to 512 and T to 192 (or the next multiple of 64) with off-screen
    vertices and triangles, so that the scenes share a few compiled shapes (one per size and
    culling mode); padding changes no pixel. pad="vertices" pads V only.
    """
    pos = np.asarray(pos, np.float32).reshape(-1, 4)
    tri = np.asarray(tri, np.int32).reshape(-1, 3)
    V, T = len(pos), len(tri)
    if pad:
        nv = max(512, -(-(V + 3) // 64) * 64)
        nt = T if pad == "vertices" else max(192, -(-T // 64) * 64)
        extra = np.tile(_PAD_POS, (-(-(nv - V) // 3), 1))[: nv - V]
        pos = np.concatenate([pos, extra])
        tri = np.concatenate([tri, np.tile(np.arange(V, V + 3, dtype=np.int32), (nt - T, 1))])
    r = _jit_rasterize(jnp.asarray(pos), jnp.asarray(tri), size=size, culling=culling)
    tri_id, bary, depth = (np.asarray(a) for a in (r.tri_id, r.bary, r.depth))
    if pad:
        assert not np.any(tri_id >= T), "a padding triangle covered a pixel"
    return ref.RefRast(tri_id, bary, depth)


def conditioning(pos, tri):
    """Per triangle |v0| |v1| |v2| / |det(v0, v1, v2)| with v = (x, y, w) (>= 1)."""
    v = np.asarray(pos, np.float64)[np.asarray(tri).reshape(-1, 3)][..., [0, 1, 3]]
    det = np.abs(np.einsum("ti,ti->t", v[:, 0], np.cross(v[:, 1], v[:, 2])))
    with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf triangles never cover
        return np.prod(np.linalg.norm(v, axis=-1), axis=-1) / np.maximum(det, 1e-300)


def assert_matches_reference(pos, tri, size, culling, got=None):
    """tri_id exact outside z-fighting pixels; bary / depth where both pick the same triangle."""
    want = ref.rasterize_ref(pos, tri, size, culling)
    got = js_rast(pos, tri, size, culling) if got is None else got
    zfight = ref.zfight_mask(pos, tri, size, culling, eps=1e-5)
    bad = (got.tri_id != want.tri_id) & ~zfight
    assert not bad.any(), f"{bad.sum()} pixels differ, e.g. {np.argwhere(bad)[:5].tolist()}"
    assert zfight.mean() < 0.02  # the exception stays an exception
    same = got.tri_id == want.tri_id
    cov = same & (want.tri_id >= 0)
    np.testing.assert_allclose(got.depth[cov], want.depth[cov], atol=1e-6, rtol=0)
    kappa = conditioning(pos, tri)[want.tri_id[cov]]
    err = np.abs(got.bary[cov] - want.bary[cov]).max(-1)
    tol = 1e-5 + 2.0**-22 * kappa
    assert np.all(err <= tol), f"bary error {err.max()} (tolerance {tol[err.argmax()]})"
    np.testing.assert_array_equal(got.bary[same & (want.tri_id < 0)], 0)
    np.testing.assert_array_equal(got.depth[same & (want.tri_id < 0)], 1)
    return got, want


# ---------------------------------------------------------------------------------------------
# Golden scenes (hand-computed, see test_reference_self.py).
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(GOLDEN))
def test_golden(name):
    from test_reference_self import check_golden

    scene = GOLDEN[name]()
    pos, tri, size, culling = scene[:4]
    check_golden(js_rast(pos, tri, size, culling), scene)


# ---------------------------------------------------------------------------------------------
# Random soups and meshes against the reference.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("culling", ["back", "front", "none"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_soup(seed, culling):
    # 150 independent triangles, w in [0.5, 3], z_ndc in [-1.3, 1.3]: some vertices behind
    # the near plane (clipped), some fragments beyond the far plane (discarded).
    pos, tri = ref.random_soup(seed, 150, SIZE, z_range=(-1.3, 1.3))
    got, want = assert_matches_reference(pos, tri, SIZE, culling)
    assert (want.tri_id >= 0).mean() > 0.3


@pytest.mark.parametrize("culling", ["back", "none"])
def test_coarse_mesh_bins_large_triangles_in_wide_tiles(culling):
    # 24 triangles at 96 x 96 (384 pixels each, over COARSE): large pieces go to the loop
    # of 8-pixel tiles, small ones stay in 4-pixel tiles, some are clipped by the near
    # plane (z_ndc down to -1.3). Both classes must be in use, and the union must be the
    # reference's image: no pixel lost or doubled where the two loops meet.
    from jaxshade import _raster

    size = (96, 96)
    pos, tri = ref.random_soup(5, 24, size, z_range=(-1.3, 1.0), spread=30.0)
    assert size[0] * size[1] >= _raster.COARSE * len(tri)

    def first_pass(p, t):  # the tables of the rasterizer's first pass (all first pieces)
        v, valid, near = _raster._triangles(p, t, culling, "less")
        return _raster._pass(v, valid, jnp.any(near), t, jnp.int32(0), size, 4, 2)

    _, _, bins = jax.jit(first_pass)(jnp.asarray(pos), jnp.asarray(tri))
    assert [side for side, _, _ in bins] == [4, 8]
    pairs = [int(ends[-1]) for _, _, ends in bins]
    assert pairs[0] > 0 and pairs[1] > 0, pairs
    got, want = assert_matches_reference(
        pos, tri, size, culling, js_rast(pos, tri, size, culling, pad=False)
    )
    assert (want.tri_id >= 0).mean() > 0.3


def test_soup_small_triangles():
    # 160 triangles of a few pixels: many slivers, many vertices near pixel centres.
    pos, tri = ref.random_soup(7, 160, SIZE, spread=2.0)
    assert_matches_reference(pos, tri, SIZE, "none")


def test_fan():
    pos, tri = ref.random_fan(3, 40, SIZE)
    got, _ = assert_matches_reference(pos, tri, SIZE, "back")
    assert (got.tri_id >= 0).mean() > 0.2


def test_icosphere():
    # A closed mesh in perspective. With back-face culling every pixel of the silhouette is
    # covered by exactly one front face; with "none" the depth test hides the back faces.
    rng = np.random.default_rng(0)
    v, f = ref.icosphere(1)
    pos = ref.snap_safe_clip(rng, ref.project(v, SIZE, rotation=ref.random_rotation(rng)), SIZE)
    for culling in ("back", "none"):
        assert_matches_reference(pos, f, SIZE, culling)
    front = np.array([ref.facing_det(pos[t]) > 0 for t in f])
    count, _ = per_triangle_coverage(pos, f[front], SIZE)
    silhouette = ref.rasterize_ref(pos, f, SIZE, "none").tri_id >= 0
    np.testing.assert_array_equal(count, silhouette.astype(int))


def test_behind_the_eye():
    # Perspective scenes with many vertices behind the near plane and behind the eye (w < 0):
    # triangles with one and with two clipped vertices.
    for seed in (0, 1):
        pos, tri = behind_eye_scene(seed, 60, SIZE)
        behind = ((pos[:, 2] + pos[:, 3]) < 0).reshape(-1, 3).sum(1)
        assert (behind == 1).any() and (behind == 2).any() and (pos[:, 3] < 0).any()
        assert_matches_reference(pos, tri, SIZE, "none")
        assert_matches_reference(pos, tri, SIZE, "back")


# ---------------------------------------------------------------------------------------------
# Shared edges: a grid of quads tiles the window, every pixel covered exactly once.
# ---------------------------------------------------------------------------------------------


def per_triangle_coverage(pos, tri, size):
    """Render each triangle alone (culling none): (coverage count per pixel, coverage masks)."""
    masks = [js_rast(pos, [t], size, "none", pad="vertices").tri_id >= 0 for t in np.asarray(tri)]
    return np.sum(masks, axis=0), masks


@pytest.mark.parametrize("half_pixel", [False, True])
def test_quad_grid_exactly_once(half_pixel):
    # 8 x 8 jittered quads = 128 triangles, random diagonals, random w; with half_pixel the
    # vertices lie on the half-pixel grid, so many edges run through pixel centres.
    pos, tri = ref.quad_grid(4, 8, 8, SIZE, half_pixel=half_pixel)
    count, masks = per_triangle_coverage(pos, tri, SIZE)
    np.testing.assert_array_equal(count, 1)  # no crack, no double cover
    for t, mask in enumerate(masks):  # each triangle's own pixels, as in the reference
        np.testing.assert_array_equal(mask, ref.rasterize_ref(pos, [tri[t]], SIZE).tri_id >= 0)
    got, _ = assert_matches_reference(pos, tri, SIZE, "none")
    assert np.all(got.tri_id >= 0)


# ---------------------------------------------------------------------------------------------
# Invariances and edge cases.
# ---------------------------------------------------------------------------------------------


def test_cyclic_vertex_order():
    # Rotating each triangle's indices leaves coverage unchanged and permutes barycentrics.
    # (Unclipped triangles: for clipped ones the fan of the clipped polygon starts elsewhere,
    # which may move depths by the snapping error.)
    pos, tri = ref.random_soup(11, 150, SIZE)
    a = js_rast(pos, tri, SIZE, "none")
    ok = ~ref.zfight_mask(pos, tri, SIZE, "none")
    for shift in (1, 2):
        b = js_rast(pos, np.roll(tri, shift, axis=1), SIZE, "none")
        np.testing.assert_array_equal(a.tri_id[ok], b.tri_id[ok])
        cov = ok & (a.tri_id >= 0)
        np.testing.assert_allclose(a.bary[cov], np.roll(b.bary, -shift, -1)[cov], atol=1e-5)
        np.testing.assert_allclose(a.depth[cov], b.depth[cov], atol=1e-6)


def test_culling_modes():
    # The same soup under each culling mode: "back" keeps exactly the front faces' pixels of
    # "none" where they are visible, and front + back partition the triangles.
    pos, tri = ref.random_soup(12, 100, SIZE)
    front = np.array([ref.facing_det(pos[t]) > 0 for t in tri])
    only_front = js_rast(pos, tri[front], SIZE, "none")
    kept = np.flatnonzero(front)
    back = js_rast(pos, tri, SIZE, "back")
    np.testing.assert_array_equal(
        back.tri_id, np.where(only_front.tri_id >= 0, kept[only_front.tri_id], -1)
    )
    only_back = js_rast(pos, tri[~front], SIZE, "none")
    culled_front = js_rast(pos, tri, SIZE, "front")
    dropped = np.flatnonzero(~front)
    np.testing.assert_array_equal(
        culled_front.tri_id, np.where(only_back.tri_id >= 0, dropped[only_back.tri_id], -1)
    )


def test_degenerate_nan_inf_skipped():
    # Mixed into a soup: NaN, inf, collinear, repeated-index and zero-snapped-area triangles
    # (the first two would cover the whole window) change nothing; no NaN leaks out.
    pos, tri = ref.random_soup(13, 60, SIZE)
    big = [(-5, -5), (-5, 70), (70, -5)]
    points = big * 3 + [(10, 10), (20, 20), (30, 30)] + [(40.01, 40.01), (40, 40.02), (40.02, 40)]
    xy = np.array(points, np.float64)
    extra = ref.window_to_clip(xy[:, 0], xy[:, 1], 0.1, 1.0, SIZE)
    extra[0, 0] = np.nan  # triangle (0, 1, 2): NaN
    extra[4, 3] = np.inf  # triangle (3, 4, 5): inf
    n = len(pos)
    bad = n + np.array([[0, 1, 2], [3, 4, 5], [9, 10, 11], [6, 6, 7], [12, 13, 14]], np.int32)
    all_pos = np.concatenate([pos, extra])
    all_tri = np.concatenate([bad[:3], tri, bad[3:]])
    got = js_rast(all_pos, all_tri, SIZE, "none")
    assert np.all(np.isfinite(got.bary)) and np.all(np.isfinite(got.depth))
    clean = js_rast(pos, tri, SIZE, "none")
    np.testing.assert_array_equal(got.tri_id, np.where(clean.tri_id >= 0, clean.tri_id + 3, -1))
    assert_matches_reference(all_pos, all_tri, SIZE, "none", got)


def test_empty_triangle_list():
    r = rasterize(jnp.zeros((3, 4), jnp.float32), jnp.zeros((0, 3), jnp.int32), (6, 5))
    assert np.asarray(r.tri_id).shape == (5, 6) and np.all(np.asarray(r.tri_id) == -1)
    assert np.asarray(r.bary).shape == (5, 6, 3) and np.all(np.asarray(r.bary) == 0)
    assert np.all(np.asarray(r.depth) == 1)


def test_output_types():
    pos, tri = ref.random_soup(14, 10, (16, 8))
    r = rasterize(jnp.asarray(pos), jnp.asarray(tri), (16, 8))
    assert r.tri_id.shape == (8, 16) and r.tri_id.dtype == jnp.int32
    assert r.bary.shape == (8, 16, 3) and r.bary.dtype == jnp.float32
    assert r.depth.shape == (8, 16) and r.depth.dtype == jnp.float32
    # A direct call (compiled by `rasterize` itself) equals the tests' jit wrapper with
    # padded shapes; op-by-op execution is checked end to end by
    # test_render.py::test_jit_equals_eager (under jax.disable_jit).
    j = js_rast(pos, tri, (16, 8))
    np.testing.assert_array_equal(np.asarray(r.tri_id), j.tri_id)
    np.testing.assert_allclose(np.asarray(r.bary), j.bary, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r.depth), j.depth, atol=1e-7)
    assert_matches_reference(
        pos,
        tri,
        (16, 8),
        "back",
        ref.RefRast(*(np.asarray(a) for a in (r.tri_id, r.bary, r.depth))),
    )


# ---------------------------------------------------------------------------------------------
# Against OpenGL (Mesa llvmpipe).
# ---------------------------------------------------------------------------------------------


@GL_SKIP
@pytest.mark.parametrize("culling", ["back", "none"])
def test_soup_against_opengl(culling):
    # Triangle ids of jaxshade and of GL agree except (test_reference_self.gl_disagreement):
    # centres within 1/8 pixel of a visible edge, z-fighting pixels (depth gap < 1e-4, with
    # 1/16 snapping or unsnapped), and pixels where the depth order depends on the snapping
    # precision (GL snaps to 1/256). Outside those: no disagreement at all. Overall (all
    # pixels) the disagreement stays below 1% of the image.
    pos, tri = ref.random_soup(21, 120, SIZE, z_range=(-1.2, 1.2))
    got = js_rast(pos, tri, SIZE, culling)
    gl = glr.rasterize_gl(pos, tri, SIZE, culling)
    bad = gl_disagreement(got.tri_id, pos, tri, SIZE, culling, gl.tri_id)
    assert not bad.any(), np.argwhere(bad)[:10].tolist()
    assert (got.tri_id != gl.tri_id).mean() < 0.01
    same = (got.tri_id == gl.tri_id) & (gl.tri_id >= 0)
    np.testing.assert_allclose(got.bary[same], gl.bary[same], atol=1e-3)


@GL_SKIP
def test_behind_the_eye_against_opengl():
    pos, tri = behind_eye_scene(2, 60, SIZE)
    got = js_rast(pos, tri, SIZE, "none")
    gl = glr.rasterize_gl(pos, tri, SIZE, "none")
    assert not gl_disagreement(got.tri_id, pos, tri, SIZE, "none", gl.tri_id).any()
    assert (got.tri_id != gl.tri_id).mean() < 0.01
