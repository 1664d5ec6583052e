"""Tests of the NumPy reference rasterizer itself (tests/reference.py).

1. Golden values of tiny scenes computed by hand (derivations in the comments).
2. Properties: shared edges covered exactly once, cyclic vertex order.
3. Agreement with a real GPU pipeline (OpenGL on Mesa llvmpipe, tests/gl_reference.py).

The golden scenes are also used by test_rasterize.py to test jaxshade directly.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest


sys.path.insert(0, str(Path(__file__).resolve().parent))
import gl_reference as glr  # noqa: E402
import reference as ref  # noqa: E402


GL_SKIP = pytest.mark.skipif(not glr.gl_available(), reason=str(glr.gl_unavailable_reason()))


def clip(xy, z=0.0, w=1.0, size=(4, 4)):
    """Clip positions from window positions (pixels, row 0 on top), z_ndc and w."""
    xy = np.asarray(xy, np.float64)
    return ref.window_to_clip(xy[:, 0], xy[:, 1], z, w, size)


def pixel_centres(size):
    W, H = size
    r, c = np.mgrid[0:H, 0:W]
    return r, c, c + 0.5, r + 0.5  # rows, cols, x, y of every pixel centre


# ---------------------------------------------------------------------------------------------
# Golden scenes. Each: (pos, tri, size, culling, expected tri_id, expected bary or None,
# expected depth or None). bary / depth are compared only where covered.
# ---------------------------------------------------------------------------------------------


def _half_screen():
    # 4x4, window vertices v0 (0,0), v1 (0,4), v2 (4,0), w = 1, z_ndc = (0, 0.5, -0.5).
    # NDC: (-1,1), (-1,-1), (1,1): twice the area = (0)(0) - (-2)(2) = 4 > 0, front facing.
    # Screen point = v0 + b1 (v1 - v0) + b2 (v2 - v0) = (4 b2, 4 b1): b = (1 - (x+y)/4, y/4, x/4)
    # (w = 1 so perspective = screen barycentrics). Hypotenuse x + y = 4: the interior is
    # towards -x - y, inward normal (-1, -1): A < 0, neither top nor left, so the centres on
    # it (c + r = 3) are NOT covered: covered iff c + r <= 2 (6 pixels).
    # z = 0.5 b1 - 0.5 b2 = (y - x)/8, depth = 1/2 + (y - x)/16.
    size = (4, 4)
    pos = clip([(0, 0), (0, 4), (4, 0)], z=[0.0, 0.5, -0.5], size=size)
    r, c, x, y = pixel_centres(size)
    ids = np.where(r + c <= 2, 0, -1)
    bary = np.stack([1 - (x + y) / 4, y / 4, x / 4], -1)
    return pos, [[0, 1, 2]], size, "back", ids, bary, 0.5 + (y - x) / 16


def _two_halves():
    # The half-screen triangle plus its complement (4,0), (0,4), (4,4) (NDC (1,1), (-1,-1),
    # (1,-1): twice the area (-2)(-2) - (-2)(0) = 4 > 0, front). For the complement the shared
    # hypotenuse has inward normal (1, 1): A > 0, a left edge, so it owns the 4 centres on it.
    # Every pixel exactly once: id 0 where c + r <= 2, id 1 where c + r >= 3.
    size = (4, 4)
    pos = clip([(0, 0), (0, 4), (4, 0), (4, 4)], size=size)
    r, c, _, _ = pixel_centres(size)
    return pos, [[0, 1, 2], [2, 1, 3]], size, "back", np.where(r + c <= 2, 0, 1), None, None


def _square_diagonal():
    # Square [0.5, 2.5]^2 (edges through pixel centres), split on the diagonal (0.5,0.5)-(2.5,2.5).
    # T0 = (0.5,0.5), (2.5,2.5), (2.5,0.5): the part x > y; T1 = (0.5,0.5), (0.5,2.5), (2.5,2.5).
    # (NDC twice-areas: T0 (1)(0) - (-1)(1) = 1, T1 (0)(-1) - (-1)(1) = 1, both front.)
    # Top edge y = 0.5 (inward +y: A = 0, B > 0, top) and left edge x = 0.5 (inward +x: A > 0)
    # are covered; bottom y = 2.5 and right x = 2.5 are not: rows 0-1 and columns 0-1 only.
    # Diagonal: inward normal of T0 is (1, -1) (A > 0, left), of T1 (-1, 1): T0 owns (0,0)
    # and (1,1). (0,1) = (1.5, 0.5) lies on T0's top edge; (1,0) = (0.5, 1.5) on T1's left edge.
    size = (4, 4)
    pos = clip([(0.5, 0.5), (2.5, 2.5), (2.5, 0.5), (0.5, 2.5)], size=size)
    ids = np.array([[0, 0, -1, -1], [1, 0, -1, -1], [-1] * 4, [-1] * 4])
    return pos, [[0, 1, 2], [0, 3, 1]], size, "back", ids, None, None


def _rect(x0, x1, size, z=0.0, culling="back"):
    """Two front-facing triangles covering [x0, x1] x [0, H] (window)."""
    H = size[1]
    pos = clip([(x0, 0), (x0, H), (x1, H), (x1, 0)], z=z, size=size)
    return pos, [[0, 1, 2], [0, 2, 3]]


# In a rectangle [x0, x1] x [0, 4], triangle 0 = (x0,0), (x0,4), (x1,4) is the part left of
# the diagonal from (x0, 0) to (x1, 4), triangle 1 = (x0,0), (x1,4), (x1,0) the part right of it.


def _snap_half_even_down():
    # Left edge at x0 = 0.53125 = 8.5/16: x*16 = 8.5 rounds half to even -> 8 -> 0.5, so the
    # column-0 centres lie ON the (left) edge and are covered, although the unsnapped edge is
    # right of them. Right edge x1 = 3: columns 0, 1, 2 covered. The diagonal x = 0.5 + 0.625 y
    # crosses the rows (y = 0.5 .. 3.5) at x = 0.8125, 1.4375, 2.0625, 2.6875: centres left of
    # it belong to triangle 0.
    size = (4, 4)
    pos, tri = _rect(0.53125, 3.0, size)
    ids = np.array([[0, 1, 1, -1], [0, 1, 1, -1], [0, 0, 1, -1], [0, 0, 0, -1]])
    return pos, tri, size, "back", ids, None, None


def _snap_half_even_up():
    # Left edge at x0 = 0.59375 = 9.5/16 -> 10/16 = 0.625: column 0 not covered; columns 1, 2.
    # Diagonal x = 0.625 + 0.59375 y: at the rows x = 0.921875, 1.515625, 2.109375, 2.703125.
    size = (4, 4)
    pos, tri = _rect(0.59375, 3.0, size)
    ids = np.array([[-1, 1, 1, -1], [-1, 0, 1, -1], [-1, 0, 1, -1], [-1, 0, 0, -1]])
    return pos, tri, size, "back", ids, None, None


def _perspective():
    # The half-screen triangle with v1 scaled to w = 2: clip v1 = (-2, -2, 1, 2). Same NDC
    # positions, so the same coverage and depth (z_ndc per vertex unchanged, window linear).
    # Perspective-correct barycentrics are the screen ones s divided by w, renormalised:
    # b = (s0, s1/2, s2) / (s0 + s1/2 + s2); at pixel (0, 0): s = (3/4, 1/8, 1/8) ->
    # (3/4, 1/16, 1/8) / (15/16) = (4/5, 1/15, 2/15).
    pos, tri, size, culling, ids, s, depth = _half_screen()
    pos = pos.copy()
    pos[1] *= 2
    b = s * np.array([1.0, 0.5, 1.0])
    b = b / b.sum(-1, keepdims=True)
    assert np.allclose(b[0, 0], [4 / 5, 1 / 15, 2 / 15])
    return pos, tri, size, culling, ids, b, depth


def _near_clip():
    # 8x8, w = 8 everywhere. Window v0 (0,8), v1 (8,8), v2 (0,0) -> clip v0 (-8,-8,-15,8),
    # v1 (8,-8,1,8), v2 (-8,8,1,8) (NDC twice-area (2)(2) - 0 = 4 > 0, front).
    # Near distances d = z + w = (-7, 9, 9): v0 is behind the near plane. Edge v0->v1 is cut at
    # t = 7/16: (3.5, 8) in window; edge v2->v0 at t = 9/16 from v2: (0, 4.5). The clipping
    # line through them is y - x = 4.5 (it misses every centre); the triangle is y >= x in
    # window, its diagonal y = x (inward normal (-1, 1), not top-left) is not covered. So
    # covered iff 1 <= r - c <= 4: 7 + 6 + 5 + 4 = 22 pixels.
    # Screen barycentrics (w constant): b0 = (y - x)/8, b1 = x/8, b2 = (8 - y)/8.
    # z_ndc = -15/8 b0 + 1/8 (b1 + b2) = 1/8 - 2 b0, depth = 9/16 - (r - c)/8 (from 7/16 on
    # the row next to the diagonal down to 1/16 next to the clipping line).
    size = (8, 8)
    pos = np.array([[-8, -8, -15, 8], [8, -8, 1, 8], [-8, 8, 1, 8]], np.float32)
    r, c, x, y = pixel_centres(size)
    ids = np.where((r - c >= 1) & (r - c <= 4), 0, -1)
    bary = np.stack([(y - x) / 8, x / 8, (8 - y) / 8], -1)
    return pos, [[0, 1, 2]], size, "back", ids, bary, 9 / 16 - (r - c) / 8


def _far_plane():
    # 4x4 full-screen rectangle, w = 1, z_ndc = (x - 0.5)/2 (vertices at x = 0: -1/4, at x = 4:
    # 7/4). Column centres x = 0.5, 1.5, 2.5, 3.5: z_ndc = 0, 0.5, 1, 1.5, depth 0.5, 0.75,
    # 1.0 (not less than the cleared 1.0: not drawn), 1.25 (z_ndc > 1: discarded).
    # The diagonal y = x goes through the centres r = c; triangle 1 (the part x > y) has
    # inward normal (1, -1) there (A > 0, left edge) and owns them.
    size = (4, 4)
    pos, tri = _rect(0.0, 4.0, size, z=[-0.25, -0.25, 1.75, 1.75])
    r, c, x, y = pixel_centres(size)
    ids = np.array([[1, 1, -1, -1], [0, 1, -1, -1], [0, 0, -1, -1], [0, 0, -1, -1]])
    return pos, tri, size, "back", ids, None, x / 4 + 0.375


def _culled(culling):
    # The half-screen triangle given clockwise (indices 0, 2, 1): back facing. Culling "back"
    # removes it; "front" and "none" draw it with the same pixels (the edge functions are
    # re-oriented, so the fill rule is unchanged) and barycentrics permuted like the indices.
    pos, _, size, _, ids, bary, depth = _half_screen()
    if culling == "back":
        ids = np.full_like(ids, -1)
    return pos, [[0, 2, 1]], size, culling, ids, bary[..., [0, 2, 1]], depth


def _depth_ties(order):
    # Rectangle A [0, 3] x [0, 4] at z_ndc 0 (depth 0.5) and B, the same at z_ndc -0.5 (depth
    # 0.25). Within a rectangle, the diagonal x = 0.75 y crosses the rows at x = 0.375, 1.125,
    # 1.875, 2.625; no centre lies on it. "AA": two equal copies of A, the earlier wins the
    # tie (LESS): ids 0/1. "AB": B (triangles 2/3) is nearer and wins. "BA": B first: ids 0/1.
    size = (4, 4)
    pa, ta = _rect(0.0, 3.0, size, z=0.0)
    pb, _ = _rect(0.0, 3.0, size, z=-0.5)
    pos = {"AA": np.concatenate([pa, pa]), "AB": np.concatenate([pa, pb])}.get(order)
    pos = np.concatenate([pb, pa]) if order == "BA" else pos
    tri = ta + [[i + 4 for i in t] for t in ta]
    split = np.array([[1, 1, 1, -1], [0, 1, 1, -1], [0, 0, 1, -1], [0, 0, 0, -1]])
    ids = np.where(split >= 0, split + (2 if order == "AB" else 0), -1)
    depth = np.full(size[::-1], 0.5 if order == "AA" else 0.25)
    return pos, tri, size, "back", ids, None, depth


def _skipped():
    # Triangles that must never be drawn, then the half-screen triangle (index 5):
    # 0 collinear (det = 0), 1 repeated index, 2 a NaN coordinate, 3 an inf coordinate (both
    # would otherwise cover the whole screen), 4 non-zero det but all three vertices snap to the
    # same 1/16 point (1, 1) (zero snapped area). Expected: id 5 exactly where _half_screen
    # covers.
    pos0, _, size, _, ids, bary, depth = _half_screen()
    big = clip([(-8, -8), (-8, 16), (16, -8)], size=size)
    nan, inf = big.copy(), big.copy()
    nan[0, 0] = np.nan
    inf[1, 3] = np.inf
    tiny = clip([(1.01, 1.01), (1.0, 1.02), (1.02, 1.0)], size=size)
    pos = np.concatenate([pos0, clip([(0, 0), (2, 2), (4, 4)], size=size), nan, inf, tiny])
    tri = [[3, 4, 5], [0, 0, 1], [6, 7, 8], [9, 10, 11], [12, 13, 14], [0, 1, 2]]
    return pos, tri, size, "none", np.where(ids >= 0, 5, -1), bary, depth


GOLDEN = {
    "half_screen": _half_screen,
    "two_halves": _two_halves,
    "square_diagonal": _square_diagonal,
    "snap_half_even_down": _snap_half_even_down,
    "snap_half_even_up": _snap_half_even_up,
    "perspective": _perspective,
    "near_clip": _near_clip,
    "far_plane": _far_plane,
    "culled_back": lambda: _culled("back"),
    "culled_front": lambda: _culled("front"),
    "culled_none": lambda: _culled("none"),
    "skipped": _skipped,
    "ties_AA": lambda: _depth_ties("AA"),
    "ties_AB": lambda: _depth_ties("AB"),
    "ties_BA": lambda: _depth_ties("BA"),
}


def check_golden(result, scene):
    """Compare a rasterization (tri_id, bary, depth attributes) with a golden scene."""
    _, _, _, _, ids, bary, depth = scene
    tri_id = np.asarray(result.tri_id)
    np.testing.assert_array_equal(tri_id, ids)
    cov = tri_id >= 0
    np.testing.assert_array_equal(np.asarray(result.bary)[~cov], 0)
    np.testing.assert_array_equal(np.asarray(result.depth)[~cov], 1)
    if bary is not None:
        np.testing.assert_allclose(np.asarray(result.bary)[cov], bary[cov], atol=1e-6)
    if depth is not None:
        np.testing.assert_allclose(np.asarray(result.depth)[cov], depth[cov], atol=1e-7)


@pytest.mark.parametrize("name", list(GOLDEN))
def test_golden(name):
    scene = GOLDEN[name]()
    pos, tri, size, culling = scene[:4]
    check_golden(ref.rasterize_ref(pos, tri, size, culling), scene)


def test_empty():
    r = ref.rasterize_ref(np.zeros((0, 4), np.float32), np.zeros((0, 3), np.int32), (5, 3))
    assert r.tri_id.shape == (3, 5) and np.all(r.tri_id == -1)
    assert r.bary.shape == (3, 5, 3) and np.all(r.bary == 0) and np.all(r.depth == 1)


def test_near_clip_polygon():
    # d = z + w = (-2, 2, 2): v0 behind. Edges v0->v1 and v2->v0 are cut halfway; the polygon
    # starts with the first intersection: [(0.5, 0, -1, 1), v1, v2, (0, 0.5, -1, 1)].
    v = np.array([[0, 0, -3, 1], [1, 0, 1, 1], [0, 1, 1, 1]], np.float64)
    expected = [[0.5, 0, -1, 1], [1, 0, 1, 1], [0, 1, 1, 1], [0, 0.5, -1, 1]]
    np.testing.assert_allclose(ref.clip_near(v), expected)
    # Two behind, d = (-2, -2, 2): [(0.5, 0.5, -1, 1), v2, (0, 0.5, -1, 1)].
    v[1, 2] = -3
    np.testing.assert_allclose(ref.clip_near(v), [[0.5, 0.5, -1, 1], [0, 1, 1, 1], [0, 0.5, -1, 1]])
    v[2, 2] = -3
    assert ref.clip_near(v).shape == (0, 4)


# ---------------------------------------------------------------------------------------------
# Properties of the reference.
# ---------------------------------------------------------------------------------------------


def coverage_count(pos, tri, size, culling="none"):
    """Number of fragments per pixel (coverage only: before the depth test)."""
    count = np.zeros(size[::-1], int)
    for _, rows, cols, _, _ in ref.fragments(pos, tri, size, culling):
        np.add.at(count, (rows, cols), 1)
    return count


@pytest.mark.parametrize("half_pixel", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_quad_grid_covered_exactly_once(seed, half_pixel):
    pos, tri = ref.quad_grid(seed, 7, 5, (48, 40), half_pixel=half_pixel)
    np.testing.assert_array_equal(coverage_count(pos, tri, (48, 40)), 1)


def test_fan_no_double_cover():
    pos, tri = ref.random_fan(3, 40, (64, 64))
    assert coverage_count(pos, tri, (64, 64)).max() == 1


def test_cyclic_vertex_order():
    # Rotating each triangle's indices keeps coverage and permutes the barycentrics.
    size = (64, 64)
    pos, tri = ref.random_soup(5, 120, size)
    a = ref.rasterize_ref(pos, tri, size, "none")
    b = ref.rasterize_ref(pos, np.roll(tri, 1, axis=1), size, "none")
    ok = ~ref.zfight_mask(pos, tri, size, "none")
    np.testing.assert_array_equal(a.tri_id[ok], b.tri_id[ok])
    np.testing.assert_allclose(a.bary[ok], np.roll(b.bary, -1, axis=-1)[ok], atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Agreement with OpenGL.
#
# llvmpipe snaps vertices to 1/256 pixel (not 1/16), uses its own rule for centres exactly on
# an edge, and interpolates depth from the unsnapped vertices. So we compare with the
# reference on UNSNAPPED geometry (subpixel=None), and require agreement of triangle ids at
# every pixel except
#   - pixel centres within 1/8 pixel of a visible edge (reference.edge_mask), and
#   - z-fighting pixels: the two nearest candidates differ by less than 1e-4 in depth
#     (reference.zfight_mask).
# For the real reference (1/16 snapping) we also exclude the pixels where the depth order
# itself depends on the snapping precision (the 1/16 and unsnapped references disagree there,
# away from edges: slivers whose depth plane tilts when their vertices move by 1/32 pixel).
# ---------------------------------------------------------------------------------------------


def behind_eye_scene(seed, n_tri, size):
    """Triangles around a perspective camera, many with vertices behind the eye (w < 0)."""
    rng = np.random.default_rng(seed)
    centre = np.stack(
        [rng.uniform(-2, 2, n_tri), rng.uniform(-2, 2, n_tri), rng.uniform(1.5, 4.5, n_tri)], 1
    )
    p = (centre[:, None] + rng.normal(0, 1.5, (n_tri, 3, 3))).reshape(-1, 3)
    pos = ref.snap_safe_clip(rng, ref.project(p, size, eye_z=3.0, near=0.5), size)
    return pos, np.arange(3 * n_tri, dtype=np.int32).reshape(n_tri, 3)


def gl_disagreement(ids, pos, tri, size, culling, gl_ids, snapped=True):
    """Pixels where `ids` and GL differ outside the tolerated pixels (see above)."""
    tolerated = ref.edge_mask(pos, tri, size, culling, dist=1 / 8)
    tolerated |= ref.zfight_mask(pos, tri, size, culling, eps=1e-4, subpixel=None)
    if snapped:
        tolerated |= ref.zfight_mask(pos, tri, size, culling, eps=1e-4)
        exact = ref.rasterize_ref(pos, tri, size, culling, subpixel=None).tri_id
        tolerated |= exact != ref.rasterize_ref(pos, tri, size, culling).tri_id
    return (ids != gl_ids) & ~tolerated


GL_SCENES = {
    "soup_back": lambda: (*ref.random_soup(0, 150, (64, 64), (-1.3, 1.3)), "back"),
    "soup_none": lambda: (*ref.random_soup(1, 150, (64, 64), (-1.3, 1.3)), "none"),
    "soup_front": lambda: (*ref.random_soup(2, 150, (64, 64), (-0.9, 0.9)), "front"),
    "behind_eye": lambda: (*behind_eye_scene(0, 60, (64, 64)), "none"),
    "grid": lambda: (*ref.quad_grid(0, 8, 8, (64, 64), half_pixel=True), "back"),
}


@GL_SKIP
@pytest.mark.parametrize("name", list(GL_SCENES))
def test_matches_opengl(name):
    pos, tri, culling = GL_SCENES[name]()
    size = (64, 64)
    gl = glr.rasterize_gl(pos, tri, size, culling)
    exact = ref.rasterize_ref(pos, tri, size, culling, subpixel=None)
    snapped = ref.rasterize_ref(pos, tri, size, culling)
    bad = gl_disagreement(exact.tri_id, pos, tri, size, culling, gl.tri_id, snapped=False)
    assert bad.sum() == 0, np.argwhere(bad)[:10]
    bad = gl_disagreement(snapped.tri_id, pos, tri, size, culling, gl.tri_id)
    assert bad.sum() == 0, np.argwhere(bad)[:10]
    assert (snapped.tri_id >= 0).mean() > 0.3  # the scene is not (nearly) empty
    # Where both cover with the same triangle, GL's perspective-correct barycentrics and depth
    # match the unsnapped reference (llvmpipe interpolates in float32).
    same = (exact.tri_id == gl.tri_id) & (gl.tri_id >= 0)
    np.testing.assert_allclose(gl.bary[same], exact.bary[same], atol=1e-3)
    np.testing.assert_allclose(gl.depth[same], exact.depth[same], atol=1e-4)


@GL_SKIP
@pytest.mark.parametrize("name", ["half_screen", "perspective", "near_clip", "far_plane"])
def test_golden_against_opengl(name):
    # GL on the golden scenes, away from edges (centres exactly on edges are GL's own call).
    pos, tri, size, culling, ids, bary, depth = GOLDEN[name]()
    gl = glr.rasterize_gl(pos, tri, size, culling)
    ok = ~ref.edge_mask(pos, tri, size, culling) & ~ref.zfight_mask(pos, tri, size, culling)
    np.testing.assert_array_equal(gl.tri_id[ok], ids[ok])
    cov = ok & (ids >= 0)
    if bary is not None:
        np.testing.assert_allclose(gl.bary[cov], bary[cov], atol=1e-5)
    if depth is not None:
        np.testing.assert_allclose(gl.depth[cov], depth[cov], atol=1e-5)


@GL_SKIP
def test_gl_harness():
    info = glr.gl_info()
    assert info is not None and isinstance(info["renderer"], str) and info["renderer"]
    # A full-screen rectangle with a per-vertex colour and a custom fragment shader.
    size = (8, 6)
    pos, tri = _rect(0.0, 8.0, size)
    attrs = np.array([[1, 0, 0, 0, 7], [0, 1, 0, 0, 7], [0, 0, 1, 0, 7], [1, 1, 1, 0, 7]], "f4")
    img = glr.render_gl(pos, tri, size, attrs, "frag_color = vec4(v_attr0.rgb, v_attr1.x);")
    assert img.shape == (6, 8, 4) and img.dtype == np.float32
    np.testing.assert_allclose(img[..., 3], 7)
    # Row 0 is the top: vertex 0 at window (0, 0) is red, vertex 1 at (0, H) is green.
    assert img[0, 0, 0] > 0.7 and img[-1, 0, 1] > 0.7
    # Culling: the clockwise copy is not drawn with back-face culling.
    img = glr.render_gl(pos, np.asarray(tri)[:, ::-1], size, None, None, "back")
    assert np.all(img == 0)
    img, z = glr.render_gl(pos, np.asarray(tri)[:, ::-1], size, culling="front", return_depth=True)
    assert np.all(img == 1) and np.allclose(z, 0.5)
