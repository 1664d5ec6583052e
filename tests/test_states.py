"""Render states and passes (`jaxshade.Pass`, `jaxshade.render_passes`) against their
equations: blending presets and factor pairs, submission-order compositing, depth tests
and depth write, culling, colour masks, render to texture, a shadow map checked against
an independent NumPy projection, a gradient across two passes, and the error messages.

Scenes are drawn directly in clip space (w = 1) so every pixel's expected value is known
in closed form. Quad edges lie on multiples of 1/8 in NDC, never on a pixel centre of the
16 x 16 images, so coverage is unambiguous. Many independent draws share one
`render_passes` call (each into its own target): one compilation for all of them.
"""

from __future__ import annotations

import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxshade.effects._rtt import BasicShader, merge_meshes, rotation
from jaxshade.effects._shadows import ShadowMapping

import jaxshade as js
from jaxshade import _passes, _render


W = H = 16
SIZE = (W, H)
SRC = np.array([0.2, 0.4, 0.6, 0.5], np.float32)
DST = np.array([0.9, 0.1, 0.3, 0.8], np.float32)


class Flat(js.Shader):
    """Clip position (x, y, z, 1) from the mesh's XYZ; colour: the parameter ``color``."""

    culling = "none"

    def output_position(self):
        return self.float4(self.vertex_position.xyz, 1.0)

    def output_color(self):
        return self.get_named_parameter("color", (1.0, 0.0, 0.0, 1.0))


class VColor(js.Shader):
    """Clip position (x, y, z, 1) from XYZ; colour: the interpolated vertex RGBA."""

    def output_position(self):
        self._c = self.vertex_rgba
        return self.float4(self.vertex_position.xyz, 1.0)

    def output_color(self):
        return self.interpolate(self._c)


class Copy(js.Shader):
    """Clip position from XYZ; colour: texture ``name`` at the vertex uv, NEAREST."""

    culling = "none"

    def __init__(self, name: str, filter: str = "nearest"):
        self.name, self.filter = name, filter

    def output_position(self):
        self._uv = self.vertex_uv
        return self.float4(self.vertex_position.xyz, 1.0)

    def output_color(self):
        return self.sample_texture(
            self.name, self.interpolate(self._uv), self.filter, "none", "clamp"
        )


FLAT, VCOLOR = Flat(), VColor()


def quads(*specs) -> js.Mesh:
    """Axis-aligned quads in clip space: specs of (x0, x1, y0, y1, z, rgba, ccw)."""
    pos, col, uv, tri = [], [], [], []
    for k, (x0, x1, y0, y1, z, rgba, ccw) in enumerate(specs):
        pos += [(x0, y1, z), (x1, y1, z), (x0, y0, z), (x1, y0, z)]
        uv += [(0, 0), (1, 0), (0, 1), (1, 1)]
        col += [rgba] * 4
        t = np.array([[0, 2, 3], [0, 3, 1]]) + 4 * k  # counter-clockwise in NDC
        tri += list(t if ccw else t[:, ::-1])
    return js.Mesh(np.array(pos), np.array(tri), uvs=np.array(uv), colors=np.array(col))


def centres() -> tuple[np.ndarray, np.ndarray]:
    """(x_ndc, y_ndc) of every pixel centre, (H, W) each (row 0 at the top)."""
    x = (np.arange(W) + 0.5) / W * 2 - 1
    y = 1 - (np.arange(H) + 0.5) / H * 2
    return np.meshgrid(x, y)


def inside(x0, x1, y0, y1) -> np.ndarray:
    x, y = centres()
    return (x > x0) & (x < x1) & (y > y0) & (y < y1)


FULL = quads((-1, 1, -1, 1, 0.0, (1, 1, 1, 1), True))


# -- blending ----------------------------------------------------------------------------


def factor(name: str, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The blend factors, written out from their definitions."""
    one = np.ones(4)
    return {
        "zero": 0 * one,
        "one": one,
        "source_color": s,
        "one_minus_source_color": one - s,
        "source_alpha": s[3] * one,
        "one_minus_source_alpha": (1 - s[3]) * one,
        "destination_color": d,
        "one_minus_destination_color": one - d,
        "destination_alpha": d[3] * one,
        "one_minus_destination_alpha": (1 - d[3]) * one,
    }[name]


EXPECTED_PRESETS = {
    "opaque": SRC,
    "alpha": SRC * SRC[3] + DST * (1 - SRC[3]),
    "additive": SRC * SRC[3] + DST,  # Minko 2012: SRC_ALPHA | ONE
    "light": DST * SRC,  # ZERO | SRC_COLOR
    "modulate": SRC * DST + DST * SRC,  # DST_COLOR | SRC_COLOR
}
CUSTOM = {
    "c0": ("one_minus_destination_color", "source_alpha"),
    "c1": ("destination_alpha", "one_minus_source_color"),
    "c2": ("src_alpha", "one_minus_dst_alpha"),  # aliases
    "c3": ("one", "one"),  # Minko 2.3's ADDITIVE
}


@pytest.fixture(scope="module")
def blended():
    """Every preset and custom pair: a full-screen quad SRC over DST, one target each,
    plus two overlapping translucent quads drawn in both orders."""
    passes = []
    for name, blending in [*((p, p) for p in EXPECTED_PRESETS), *CUSTOM.items()]:
        passes.append(
            js.Pass(
                FLAT,
                FULL,
                target=name,
                params={"color": SRC},
                blending=blending,
                clear=DST,
                max_layers=1,
                antialias=False,
            )
        )
    a = (-0.75, 0.25, -0.5, 0.5, 0.0, (0.9, 0.2, 0.1, 0.6), True)
    b = (-0.25, 0.75, -0.75, 0.25, 0.0, (0.1, 0.3, 0.9, 0.3), True)
    for name, mesh in (("ab", quads(a, b)), ("ba", quads(b, a))):
        passes.append(
            js.Pass(
                VCOLOR,
                mesh,
                target=name,
                blending="alpha",
                depth_write=False,
                clear=DST,
                max_layers=2,
                antialias=False,
            )
        )
    _, targets = js.render_passes(passes, SIZE, return_targets=True)
    return {k: np.asarray(v[0]) for k, v in targets.items()}, a, b


@pytest.mark.parametrize("preset", list(EXPECTED_PRESETS))
def test_blending_preset_matches_its_equation(blended, preset):
    got = blended[0][preset]
    np.testing.assert_allclose(
        got, np.broadcast_to(EXPECTED_PRESETS[preset], got.shape), rtol=0, atol=1e-6
    )


@pytest.mark.parametrize("name", list(CUSTOM))
def test_custom_factor_pair_matches_its_equation(blended, name):
    src_f, dst_f = (js._states._factor_name(f) for f in CUSTOM[name])  # type: ignore[attr-defined]
    want = SRC * factor(src_f, SRC, DST) + DST * factor(dst_f, SRC, DST)
    got = blended[0][name]
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=0, atol=1e-6)


def _over(s, d):
    s, d = np.asarray(s, np.float64), np.asarray(d, np.float64)
    return s * s[3] + d * (1 - s[3])


def test_blended_fragments_composite_in_submission_order(blended):
    targets, a, b = blended
    in_a, in_b = inside(*a[:4]), inside(*b[:4])
    assert (in_a & in_b).sum() > 10 and (in_a & ~in_b).sum() > 10 and (in_b & ~in_a).sum() > 10
    ca, cb = np.array(a[5]), np.array(b[5])
    for name, first, second in (("ab", ca, cb), ("ba", cb, ca)):
        want = np.broadcast_to(DST.astype(np.float64), (H, W, 4)).copy()
        want[in_a & ~in_b] = _over(ca, DST)
        want[in_b & ~in_a] = _over(cb, DST)
        want[in_a & in_b] = _over(second, _over(first, DST))
        np.testing.assert_allclose(targets[name], want, rtol=0, atol=1e-6)
    # reversing the order changes exactly the overlap, by the predicted amount
    diff = np.abs(targets["ab"] - targets["ba"]).max(axis=-1) > 1e-4
    np.testing.assert_array_equal(diff, in_a & in_b)


# -- depth tests, depth write, culling, colour mask --------------------------------------

TESTS = ("never", "less", "equal", "greater", "not_equal", "always")
TEST_FN = {
    "never": lambda d, b: False,
    "less": lambda d, b: d < b,
    "equal": lambda d, b: d == b,
    "greater": lambda d, b: d > b,
    "not_equal": lambda d, b: d != b,
    "always": lambda d, b: True,
}
RED, GREEN, BLUE, GREY = (1, 0, 0, 1), (0, 1, 0, 1), (0, 0, 1, 1), (0.5, 0.5, 0.5, 1)
# A (red) covers x < 0.5 at z = 0 (window depth 0.5). B: top half at z = 0.5 (window
# 0.75, behind A), bottom half at z = 0 (the same depth as A), both x > -0.5.
QUAD_A = (-1, 0.5, -1, 1, 0.0)
QUAD_B1 = (-0.5, 1, 0, 1, 0.5)
QUAD_B2 = (-0.5, 1, -1, 0, 0.0)


@pytest.fixture(scope="module")
def states():
    """One render_passes call: each depth test, depth write on / off, each culling mode
    and two colour masks, each into its own target."""
    passes = []
    mesh_a = quads((*QUAD_A, RED, True))
    mesh_b = quads((*QUAD_B1, GREEN, True), (*QUAD_B2, BLUE, True))
    for i, test in enumerate(TESTS):
        passes.append(
            js.Pass(VCOLOR, mesh_a, target=test, clear=GREY, priority=10 - i, antialias=False)
        )
        passes.append(
            js.Pass(VCOLOR, mesh_b, target=test, depth_test=test, priority=10 - i, antialias=False)
        )
    near = quads((-1, 0.25, -1, 1, -0.5, RED, True))
    far = quads((-1, 1, -1, 1, 0.5, GREEN, True))
    for write in (True, False):
        name = f"write_{write}"
        passes.append(
            js.Pass(
                VCOLOR,
                near,
                target=name,
                depth_write=write,
                clear=GREY,
                priority=3,
                antialias=False,
            )
        )
        passes.append(js.Pass(VCOLOR, far, target=name, priority=2, antialias=False))
    facing = quads((-1, 0, -1, 1, 0.0, RED, True), (0, 1, -1, 1, 0.0, GREEN, False))
    for culling in ("none", "back", "front"):
        passes.append(
            js.Pass(
                VCOLOR,
                facing,
                target=f"cull_{culling}",
                culling=culling,
                clear=GREY,
                antialias=False,
            )
        )
    passes.append(
        js.Pass(
            FLAT,
            FULL,
            target="mask_opaque",
            params={"color": SRC},
            clear=DST,
            color_mask=(True, False, True, False),
            antialias=False,
        )
    )
    passes.append(
        js.Pass(
            FLAT,
            FULL,
            target="mask_alpha",
            params={"color": SRC},
            clear=DST,
            blending="alpha",
            color_mask=(False, True, False, True),
            max_layers=1,
            antialias=False,
        )
    )
    _, targets = js.render_passes(passes, SIZE, return_targets=True)
    return {k: (np.asarray(v[0]), np.asarray(v[1])) for k, v in targets.items()}


@pytest.mark.parametrize("test", TESTS)
def test_depth_test_function(states, test):
    color, depth = states[test]
    fn = TEST_FN[test]
    in_a = inside(*QUAD_A[:4])
    want = np.broadcast_to(np.array(GREY, np.float32), (H, W, 4)).copy()
    want_depth = np.ones((H, W))
    want[in_a], want_depth[in_a] = RED, 0.5
    for quad, rgba in ((QUAD_B1, GREEN), (QUAD_B2, BLUE)):
        frag = 0.5 * quad[4] + 0.5  # window depth of the quad
        for region, stored in ((inside(*quad[:4]) & in_a, 0.5), (inside(*quad[:4]) & ~in_a, 1.0)):
            assert region.sum() >= 8
            if fn(frag, stored):
                want[region], want_depth[region] = rgba, frag
    np.testing.assert_array_equal(color, want)
    np.testing.assert_allclose(depth, want_depth, rtol=0, atol=1e-6)


def test_depth_write_on_and_off(states):
    left = inside(-1, 0.25, -1, 1)
    on, _ = states["write_True"]
    off, _ = states["write_False"]
    np.testing.assert_array_equal(on[left], np.broadcast_to(RED, (left.sum(), 4)))
    np.testing.assert_array_equal(on[~left], np.broadcast_to(GREEN, ((~left).sum(), 4)))
    # without depth write the far quad passes LESS against the cleared depth everywhere
    np.testing.assert_array_equal(off, np.broadcast_to(np.array(GREEN, np.float32), (H, W, 4)))


@pytest.mark.parametrize("culling,ccw,cw", [("none", 1, 1), ("back", 1, 0), ("front", 0, 1)])
def test_culling(states, culling, ccw, cw):
    color, _ = states[f"cull_{culling}"]
    left = inside(-1, 0, -1, 1)
    np.testing.assert_array_equal(
        color[left], np.broadcast_to(RED if ccw else GREY, (left.sum(), 4))
    )
    np.testing.assert_array_equal(
        color[~left], np.broadcast_to(GREEN if cw else GREY, ((~left).sum(), 4))
    )


def test_color_mask(states):
    opaque, _ = states["mask_opaque"]
    np.testing.assert_allclose(
        opaque, np.broadcast_to([SRC[0], DST[1], SRC[2], DST[3]], opaque.shape), atol=1e-7
    )
    alpha, _ = states["mask_alpha"]
    blend = SRC * SRC[3] + DST * (1 - SRC[3])
    np.testing.assert_allclose(
        alpha, np.broadcast_to([DST[0], blend[1], DST[2], blend[3]], alpha.shape), atol=1e-6
    )


# -- render to texture -------------------------------------------------------------------


def test_render_to_texture_round_trip_equals_the_direct_render():
    """A lit torus drawn by `render` directly, and drawn into a target that a screen-
    filling quad copies to the screen with NEAREST filtering (both without antialiasing):
    equal to float32 round-off (the copy samples each texel at its centre, so it is exact up
    to the uv interpolation's rounding)."""
    torus = merge_meshes(
        [(js.meshes.torus(0.8, 0.3, 12, 8), rotation((1, 0, 0), 1.0), (0.9, 0.6, 0.3))]
    )
    cam = js.Camera.look_at(eye=(0.0, 0.5, 3.0))
    lit = BasicShader((-0.3, -0.5, -1.0), 0.2)
    bg = (0.1, 0.2, 0.3, 1.0)
    size = (24, 24)
    screen_quad = quads((-1, 1, -1, 1, 0.0, (1, 1, 1, 1), True))
    passes = [
        js.Pass(lit, torus, cam, target="rt", clear=bg, priority=1, antialias=False),
        js.Pass(Copy("rt"), screen_quad, antialias=False),
    ]
    screen = np.asarray(js.render_passes(passes, size, background=(1, 0, 1, 1)))
    direct = np.asarray(js.render(lit, torus, cam, size, background=bg, antialias=False))
    assert (np.abs(direct - np.asarray(bg)).max(-1) > 0.05).sum() > 100  # the torus is there
    # Two programs computing the same float32 values (fused differently): equal to
    # round-off (6e-6 seen); a wrong or blended texel would be off by 1e-3 or more.
    np.testing.assert_allclose(screen, direct, rtol=0, atol=5e-5)


# -- shadow mapping ----------------------------------------------------------------------


def _polygon_inside(points: np.ndarray, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(inside, distance to the nearest edge) of (..., 2) points in a convex polygon."""
    signs, dist = [], []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = b - a
        cross = e[0] * (points[..., 1] - a[1]) - e[1] * (points[..., 0] - a[0])
        signs.append(cross)
        dist.append(np.abs(cross) / np.linalg.norm(e))
    sign = np.stack(signs)
    return np.asarray((sign > 0).all(0) | (sign < 0).all(0)), np.min(dist, axis=0)


def horizontal_quad(x0, x1, z0, z1, y, up: bool = True) -> js.Mesh:
    """The rectangle [x0, x1] x [z0, z1] at height y, facing +y (or -y)."""
    pos = np.array([[x0, y, z0], [x1, y, z0], [x0, y, z1], [x1, y, z1]], np.float32)
    tri = np.array([[0, 2, 3], [0, 3, 1]])
    normal = [0.0, 1.0 if up else -1.0, 0.0]
    return js.Mesh(pos, tri if up else tri[:, ::-1], normals=np.tile(normal, (4, 1)))


@pytest.mark.parametrize("quality", ["hard", "medium"])
def test_shadow_map_darkens_exactly_the_projected_occluder(quality):
    """A horizontal square at height 1 above the ground, facing down (so the default
    FRONT-culled depth pass stores it, and the camera above does not see it), a
    directional light at an angle, an orthographic camera looking straight down.

    Expected in NumPy, independently of the shaders: the occluder's corners projected into
    the light's map (its orthographic view, snapped to the rasterizer's 1/16-texel grid)
    give the covered texels (centre inside the projected quad); a ground pixel's point
    projected into the map falls in a texel; with NEAREST sampling it is lit iff that
    texel is not covered, and with PCF the lit
    fraction is the mean over the quality's offsets (clamped at the map's border). Ground
    points outside the map are lit; the ground itself never shadows itself (no acne)."""
    light = np.array([0.47, -1.0, 0.29])
    width_l, n_map, size = 6.0, 16, (32, 32)
    fx = ShadowMapping(quality=quality, map_size=n_map)
    ambient, diffuse = 0.3, 0.8
    params = {
        "light direction": light,
        "light spin": 0.0,
        "shadow width": width_l,
        "shadow max z": 40.0,
        "ambient": ambient,
        "light diffuse": diffuse,
    }
    x0, x1, z0, z1, h = -0.73, 0.52, -0.61, 0.43, 1.0
    ground_rgb = (0.8, 0.8, 0.8)
    scene = merge_meshes(
        [
            (horizontal_quad(x0, x1, z0, z1, h, up=False), None, (0.9, 0.2, 0.2)),
            (horizontal_quad(-4, 4, -4, 4, 0.0), None, ground_rgb),
        ]
    )
    width_c = 6.0
    cam = js.Camera.orthographic(eye=(0, 10, 0), target=(0, 0, 0), up=(0, 0, -1), width=width_c)
    img = np.asarray(js.render_passes(fx.passes(scene, scene, cam, params, antialias=False), size))

    # NumPy: the light's basis and the map position (in texels) of world points
    f = light / np.linalg.norm(light)
    s = np.cross(f, [0.0, 1.0, 0.0])
    s /= np.linalg.norm(s)
    u = np.cross(s, f)

    def texels(p):
        return np.stack([0.5 + p @ s / width_l, 0.5 - p @ u / width_l], -1) * n_map

    corners = np.array([[x0, h, z0], [x1, h, z0], [x1, h, z1], [x0, h, z1]])
    tc = np.stack(np.meshgrid(np.arange(n_map) + 0.5, np.arange(n_map) + 0.5), -1)  # (x, y)
    # the rasterizer snaps window positions to 1/16 texel (jaxshade._raster.SUBPIXEL)
    corner_t = texels(corners) * 16.0
    assert (np.abs(corner_t - np.floor(corner_t) - 0.5) > 1e-3).all()  # no rounding tie
    covered, edge_dist = _polygon_inside(tc, np.round(corner_t) / 16.0)
    assert covered.sum() >= 6 and edge_dist.min() > 1e-3  # no texel centre on an edge
    # screen pixel -> ground point (the camera looks down -y; screen up is -z)
    w, hh = size
    xn = (np.arange(w) + 0.5) / w * 2 - 1
    yn = 1 - (np.arange(hh) + 0.5) / hh * 2
    gx, gz = np.meshgrid(xn * width_c / 2, -yn * width_c / 2)
    t = texels(np.stack([gx, np.zeros_like(gx), gz], -1))
    in_map = (t >= 0).all(-1) & (t < n_map).all(-1)
    ambiguous = (np.abs(t - np.round(t)) < 1e-3).any(-1)  # on a texel border
    lit = []
    for ox, oy in fx.offsets:
        ti = np.clip(np.floor(t + np.array([ox, oy])).astype(int), 0, n_map - 1)
        lit.append(~covered[ti[..., 1], ti[..., 0]])
    shadow = np.where(in_map, np.mean(lit, axis=0), 1.0)
    assert ambiguous.sum() <= 4 and (shadow < 1).sum() >= 12

    lambert = -f @ np.array([0.0, 1.0, 0.0])
    want = np.array(ground_rgb) * (ambient + diffuse * lambert * shadow[..., None])
    ok = ~ambiguous
    np.testing.assert_allclose(img[..., :3][ok], want[ok], rtol=0, atol=1e-5)
    if quality == "hard":  # the darkened pixels are exactly the expected ones
        dark = np.abs(img[..., :3] - np.array(ground_rgb) * ambient).max(-1) < 1e-4
        np.testing.assert_array_equal(dark[ok], (shadow == 0)[ok])
        assert ((shadow > 0) | (shadow == 0)).all() and set(np.unique(shadow)) <= {0.0, 1.0}


# -- gradients across passes -------------------------------------------------------------


class Gradient(js.Shader):
    """First pass: colour (sin(3 k.x u), k.y v^2, k.x k.y, 1) of the screen-filling quad."""

    culling = "none"

    def output_position(self):
        self._uv = self.vertex_uv
        return self.float4(self.vertex_position.xyz, 1.0)

    def output_color(self):
        k = self.get_named_parameter("k", (0.7, 0.4))
        uv = self.interpolate(self._uv)
        return self.float4(self.sin(3.0 * k.x * uv.x), k.y * uv.y * uv.y, k.x * k.y, 1.0)


class Square(js.Shader):
    """Second pass: the square of texture "t" (linear filtering) on a smaller quad."""

    culling = "none"

    def output_position(self):
        self._uv = self.vertex_uv
        return self.float4(self.vertex_position.xyz, 1.0)

    def output_color(self):
        t = self.sample_texture(
            "t", self.interpolate(self._uv) * 0.8 + 0.07, "linear", "none", "clamp"
        )
        return self.float4(t.rgb * t.rgb, 1.0)


def test_gradient_through_two_passes_matches_central_differences():
    first, second = Gradient(), Square()
    small = quads((-0.75, 0.5, -0.5, 0.75, 0.0, (1, 1, 1, 1), True))
    weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (8, 8, 4)), jnp.float32)

    def loss(k):
        passes = [
            js.Pass(
                first, FULL, target="t", size=(5, 5), params={"k": k}, priority=1, antialias=False
            ),
            js.Pass(second, small, antialias=False),
        ]
        img = js.render_passes(passes, (8, 8))
        assert isinstance(img, jax.Array)
        return jnp.sum(img * weights)

    k0 = jnp.array([0.7, 0.4])
    f = jax.jit(jax.value_and_grad(loss))  # one compilation for the gradient and the values
    grad = np.asarray(f(k0)[1])
    eps = 1e-2
    fd = np.array([(f(k0 + eps * e)[0] - f(k0 - eps * e)[0]) / (2 * eps) for e in jnp.eye(2)])
    assert np.all(np.abs(grad) > 0.1)
    np.testing.assert_allclose(grad, fd, rtol=2e-3, atol=1e-3)


# -- passes of one draw, drawn as one batch ----------------------------------------------


def _runs(passes, textures=None) -> list[list[int]]:
    """The runs of passes `render_passes` draws as one batch each (indices in order)."""
    statics, dyn = _passes._pass_inputs(passes, SIZE, textures)
    return _passes._groups(statics, dyn)


def test_consecutive_passes_of_one_draw_into_fresh_buffers_are_one_batch():
    """Which passes are batched (no pixels): one shader, size, states and input shapes,
    each into a buffer nothing has drawn into yet, consecutive in drawing order."""

    def to(target=None, shader=FLAT, mesh=FULL, **kw):
        return js.Pass(shader, mesh, target=target, **kw)

    nine = quads(
        *[(-1 + 0.2 * i, -0.9 + 0.2 * i, -1, 1, 0.0, (1, 1, 1, 1), True) for i in range(9)]
    )
    assert _runs([to("a"), to("b", params={"color": SRC}), to()]) == [[0, 1, 2]]
    assert _runs([to("a"), to("a")]) == [[0], [1]]  # the second draws over the first
    assert _runs([to(), to(), to("a"), to("b")]) == [[0], [1], [2, 3]]  # the screen twice
    assert _runs([to("a"), to("b", shader=VCOLOR)]) == [[0], [1]]
    assert _runs([to("a"), to("b", blending="alpha")]) == [[0], [1]]
    assert _runs([to("a"), to("b", size=(8, 8))]) == [[0], [1]]
    assert _runs([to("a"), to("b", mesh=nine)]) == [[0], [1]]  # another size class
    assert _runs([to("a"), to("b", shader=VCOLOR, priority=1), to("c")]) == [[0], [1, 2]]
    copy = Copy("t")  # two copies of a target written before them: one batch
    assert _runs([to("t", priority=1), to("u", copy), to("v", copy)]) == [[0], [1, 2]]
    # The first copy samples the user's "t" and overwrites it; the second samples that.
    user = {"t": np.zeros((4, 4, 4), np.float32)}
    assert _runs([to("t", copy), to("u", copy)], user) == [[0], [1]]


def test_a_batch_of_passes_equals_its_draws_one_by_one_in_value_and_gradient():
    """A lit torus from three cameras, into two targets and the screen (each its own
    light direction): one draw traced for the three, whose images and gradient equal
    three `render` calls' (to float32 round-off: two programs, fused differently)."""
    torus = merge_meshes(
        [(js.meshes.torus(0.8, 0.3, 12, 8), rotation((1, 0, 0), 1.0), (0.9, 0.6, 0.3))]
    )
    lit = BasicShader((-0.3, -0.5, -1.0), 0.2)
    eyes = ((0.0, 0.5, 3.0), (2.0, 1.0, 2.0), (-1.5, -0.5, 2.5))
    cams = [js.Camera.look_at(eye=e) for e in eyes]
    size, bg = (20, 18), (0.1, 0.2, 0.3, 1.0)
    weights = jnp.asarray(np.random.default_rng(3).uniform(0.5, 1.5, (3, 18, 20, 4)))
    turn = jnp.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, -0.4, 0.2]])

    def batched(light):
        params = [{"light direction": light + d} for d in turn]
        passes = [
            js.Pass(lit, torus, cams[0], target="a", clear=bg, params=params[0]),
            js.Pass(lit, torus, cams[1], target="b", clear=bg, params=params[1]),
            js.Pass(lit, torus, cams[2], params=params[2]),
        ]
        screen, targets = js.render_passes(passes, size, bg, return_targets=True)
        imgs = jnp.stack([targets["a"][0], targets["b"][0], screen])
        return jnp.sum(imgs * weights), imgs

    def one_by_one(light):
        imgs = jnp.stack([
            js.render(lit, torus, c, size, {"light direction": light + d}, background=bg)
            for c, d in zip(cams, turn, strict=True)
        ])  # fmt: skip
        return jnp.sum(imgs * weights), imgs

    light = jnp.array([-0.3, -0.5, -1.0])
    before = _render.TRACES["render"]
    (_, imgs), grad = jax.jit(jax.value_and_grad(batched, has_aux=True))(light)
    assert _render.TRACES["render"] - before == 1  # one draw for the three passes
    (_, ref), ref_grad = jax.jit(jax.value_and_grad(one_by_one, has_aux=True))(light)
    imgs, ref = np.asarray(imgs), np.asarray(ref)
    for k in range(3):  # each view is its own: the torus is there, seen differently
        assert (np.abs(imgs[k] - np.asarray(bg)).max(-1) > 0.05).sum() > 40
        assert np.abs(imgs[k] - imgs[k - 1]).max() > 0.1
    np.testing.assert_allclose(imgs, ref, rtol=0, atol=5e-5)
    assert np.abs(np.asarray(ref_grad)).max() > 1.0
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-4, atol=1e-3)


def test_a_batch_of_blended_passes_gives_each_pass_its_own_gradient():
    """Two full-screen quads of colours c1 and c2 alpha-blended over DST, batched into
    targets "a" and "b" (the one-pass compositor's scan inside the batch's loop): the
    gradient of a weighted sum equals its closed form, out = c c.a + DST (1 - c.a) in
    every channel, each colour seeing only its own target's weights."""
    rng = np.random.default_rng(5)
    w = jnp.asarray(rng.uniform(0.5, 1.5, (2, H, W, 4)), jnp.float32)

    def loss(c1, c2):
        passes = [
            js.Pass(FLAT, FULL, target=t, params={"color": c}, blending="alpha",
                    depth_write=False, clear=DST, antialias=False)
            for t, c in (("a", c1), ("b", c2))
        ]  # fmt: skip
        assert _runs(passes) == [[0, 1]]
        _, targets = js.render_passes(passes, SIZE, return_targets=True)
        return jnp.sum(w[0] * targets["a"][0]) + jnp.sum(w[1] * targets["b"][0])

    c1, c2 = np.array([0.2, 0.4, 0.6, 0.5], np.float32), np.array([0.7, 0.1, 0.3, 0.8], np.float32)
    grads = jax.grad(loss, argnums=(0, 1))(c1, c2)
    for c, wk, g in zip((c1, c2), np.asarray(w), grads, strict=True):
        jac = np.diag(np.full(4, c[3]))  # d out / d c: c.a on the diagonal ...
        jac[:, 3] += c - DST  # ... and c - DST along c.a (so 2 c.a - DST.a for alpha)
        np.testing.assert_allclose(g, wk.sum((0, 1)) @ jac, rtol=1e-4)


def test_a_batch_raises_the_fragment_budget_of_any_of_its_passes():
    """Two blended quads batched into two targets, with a budget of 256 fragments (16
    pairs): a small quad's 8 pairs fit, the full screen's 32 do not, in either order."""
    small = quads((-0.25, 0.25, -0.25, 0.25, 0.0, (0.2, 0.4, 0.6, 0.5), True))

    def draw(mesh, target):
        return js.Pass(VCOLOR, mesh, target=target, blending="alpha", depth_write=False,
                       clear=DST, max_fragments=256, antialias=False)  # fmt: skip

    fits = [draw(small, "a"), draw(small, "b")]
    assert _runs(fits) == [[0, 1]]
    _, targets = js.render_passes(fits, SIZE, return_targets=True)
    over = SRC * SRC[3] + DST * (1 - SRC[3])
    for name in "ab":
        img, quad = np.asarray(targets[name][0]), inside(-0.25, 0.25, -0.25, 0.25)
        np.testing.assert_allclose(img, np.where(quad[..., None], over, DST), atol=1e-6)
    for order in ([small, FULL], [FULL, small]):
        assert _runs([draw(order[0], "a"), draw(order[1], "b")]) == [[0, 1]]
        with pytest.raises(RuntimeError, match=r"more than max_fragments=256 fragments"):
            js.render_passes([draw(order[0], "a"), draw(order[1], "b")], SIZE)


# -- errors ------------------------------------------------------------------------------


def test_sampling_a_texture_no_pass_writes_names_it_and_the_passes():
    p = js.Pass(Copy("nowhere"), FULL, name="copy pass")
    w = js.Pass(FLAT, FULL, target="elsewhere", name="writer")
    msg = (
        "copy pass samples texture 'nowhere', which no earlier pass writes (targets: "
        "elsewhere) and `textures` does not give"
    )
    with pytest.raises(ValueError, match=re.escape(msg)):
        js.render_passes([w, p], SIZE)


def test_a_cycle_or_wrong_priority_is_an_error():
    reader = js.Pass(Copy("a"), FULL, priority=1, name="reader")
    writer = js.Pass(FLAT, FULL, target="a", priority=0, name="writer")
    with pytest.raises(
        ValueError,
        match=r"reader samples texture 'a', written by writer, which "
        r"does not run before it \(a cycle, or the wrong "
        r"priorities\)",
    ):
        js.render_passes([reader, writer], SIZE)
    x = js.Pass(Copy("y"), FULL, target="x", name="x pass")
    y = js.Pass(Copy("x"), FULL, target="y", name="y pass")
    with pytest.raises(ValueError, match=r"x pass samples texture 'y', written by y pass"):
        js.render_passes([x, y], SIZE)


def test_unknown_blend_factor_or_depth_test_lists_the_valid_ones():
    factors = ", ".join(js._states.FACTORS)  # type: ignore[attr-defined]
    with pytest.raises(
        ValueError, match=re.escape(f"unknown blend factor 'sauce'; valid factors: {factors}")
    ):
        js.render_passes([js.Pass(FLAT, FULL, blending=("one", "sauce"))], SIZE)
    with pytest.raises(
        ValueError,
        match=r"unknown blending 'glow'; presets: opaque, normal, "
        r"alpha, additive, light, modulate",
    ):
        js.render_passes([js.Pass(FLAT, FULL, blending="glow")], SIZE)
    with pytest.raises(
        ValueError,
        match=r"unknown depth test 'sometimes'; valid tests: never, "
        r"less, less_equal, equal, greater_equal, greater, "
        r"not_equal, always",
    ):
        js.render_passes([js.Pass(FLAT, FULL, depth_test="sometimes")], SIZE)


class KillDark(VColor):
    """VColor's draw, its fragments killed where the vertex red is below 0.5."""

    culling = "none"

    def output_color(self):
        c = self.interpolate(self._c)
        self.kill(c.x - 0.5)
        return c


def test_killed_layers_peel_into_a_cached_program_and_too_many_raise(caplog, xla_cache):
    """A single-pass `render` whose fragments `kill` is peeled front to back: two killed
    quads in front of a kept one show the kept one. Its layer check is an output of the
    program, not a host callback, so the executable reaches the persistent cache
    (`xla_cache`, tests/conftest.py); 70 killed layers, over `max_layers`' 64, raise."""
    dark, light = (0.1, 0.2, 0.3, 1.0), (0.9, 0.8, 0.7, 1.0)
    stack = lambda n: quads(*[(-1, 1, -1, 1, -0.9 + 0.02 * i, dark, True) for i in range(n)],
                            (-0.5, 0.5, -0.5, 0.5, 0.95, light, True))  # fmt: skip
    caplog.set_level(logging.DEBUG, logger="jax._src.compiler")
    caplog.set_level(logging.DEBUG, logger="jax._src.compilation_cache")
    img = np.asarray(js.render(KillDark(), stack(2), None, (6, 6), antialias=False))
    np.testing.assert_allclose(img[2:4, 2:4], np.broadcast_to(light, (2, 2, 4)), atol=1e-6)
    np.testing.assert_allclose(img[0, 0], (0, 0, 0, 1))  # killed everywhere else
    logs = [r.getMessage() for r in caplog.records if "_render_impl" in r.getMessage()]
    assert any(m.startswith("Writing jit__render_impl to persistent") for m in logs), logs
    assert not any("host callbacks" in m for m in logs), logs
    with pytest.raises(RuntimeError, match=r"more than max_layers=64 overlapping fragments"):
        js.render(KillDark(), stack(70), None, (6, 6), antialias=False)


def test_too_many_blended_layers_raises_instead_of_dropping():
    """A blended draw that writes depth is peeled (its writes change later tests)."""
    a = (-0.75, 0.25, -0.5, 0.5, 0.0, (0.9, 0.2, 0.1, 0.6), True)
    b = (-0.25, 0.75, -0.75, 0.25, 0.0, (0.1, 0.3, 0.9, 0.3), True)
    draw = js.Pass(
        VCOLOR, quads(a, b), blending="alpha", depth_test="always", max_layers=1,
        antialias=False,
    )  # fmt: skip
    with pytest.raises(Exception, match=r"more than max_layers=1 overlapping fragments"):
        np.asarray(js.render_passes([draw], SIZE))
