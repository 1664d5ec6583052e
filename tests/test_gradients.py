"""Gradient checks of every path, against central finite differences.

- Shading parameters (colours, ambient, light direction): forward and reverse mode
  against finite differences of the render itself (float32, a loose bound).
- Parameters that move geometry (cel `thickness`, wave amplitudes, a vertex offset, a
  2-D translation): the analytic derivative of the normal-resolution image against
  finite differences of a 4 x 4 supersampled render (16 samples a pixel, box-filtered):
  the edge-antialiasing pass must give the derivative of the pixel-area average to 15%.
- Step-like ops (`less_than`, `floor`, `fractional`, `kill`) with a parameter threshold:
  the forward image is exact; the surrogate derivative matches the supersampled one.
- Texture sampling with respect to uv and texel values: `js.texture` directly (float64)
  and through `render`.

Everything is a scalar functional F = sum(W * image[..., :3]) with smooth fixed weights
W, so a derivative is one number per parameter component. Images are <= 32 x 32.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shaders import Lambert

import jaxshade as js
from jaxshade import effects


EDGE_RTOL = 0.15  # geometry and step-like ops, against the supersampled render
SUPER = 4  # samples per pixel per axis of the reference


def weights(h: int, w: int) -> jax.Array:
    """(h, w, 3) smooth positive weights, different per channel."""
    y, x = np.mgrid[0:h, 0:w] + 0.5
    base = 1.0 + 0.5 * np.sin(2 * np.pi * x / w) * np.cos(2 * np.pi * y / h)
    return jnp.asarray(np.stack([base, 0.8 * base, 1.2 - 0.4 * base], -1), jnp.float32)


def functional(shader, mesh, camera, size, name, fixed=None, textures=None, wts=None, **kw):
    """F(value, s) = sum(W * render(...)[..., :3]) at s x s samples a pixel (W: `wts`,
    default `weights`)."""
    w, h = size
    wts = weights(h, w) if wts is None else wts
    _ = shader.program  # build the graph outside any trace

    def f(value, s=1, antialias=True):
        params = {**(fixed or {}), name: value}
        img = js.render(shader, mesh, camera, (w * s, h * s), params, textures,
                        antialias=antialias, **kw)  # fmt: skip
        if s > 1:
            img = img.reshape(h, s, w, s, 4).mean(axis=(1, 3))
        return jnp.sum(wts * img[..., :3])

    return f


def central_differences(f, x0, h: float) -> np.ndarray:
    """(n,) central differences of the scalar f at x0 (any shape) along each component."""
    x0 = jnp.asarray(x0, jnp.float32)
    fj = jax.jit(f)
    out = []
    for i in range(x0.size):
        e = jnp.zeros(x0.size, jnp.float32).at[i].set(h).reshape(x0.shape)
        out.append((float(fj(x0 + e)) - float(fj(x0 - e))) / (2 * h))
    return np.array(out)


def both_modes(f, x0, *args) -> tuple[np.ndarray, np.ndarray]:
    """(forward-mode, reverse-mode) derivatives of the scalar f(x, *args) with respect to
    x at x0, flattened. `args` are arrays passed to the program (not constants in it), so
    calls that differ only in them share one compile."""
    x0 = jnp.asarray(x0, jnp.float32)
    # One program holds both (one compile; XLA shares their common forward pass), and
    # each mode is still computed on its own: jvp for one, vjp for the other.
    fwd, rev = jax.jit(lambda x, *a: (jax.jacfwd(f)(x, *a), jax.grad(f)(x, *a)))(x0, *args)
    return np.asarray(fwd).reshape(-1), np.asarray(rev).reshape(-1)


def relative_error(got: np.ndarray, want: np.ndarray) -> float:
    """|got - want| / |want| (vector norms)."""
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def check_edge_gradient(f, x0, h: float, *args):
    """Both modes at normal resolution against the 4x4-supersampled differences (of
    f(x, *args), `args` passed as in `both_modes`)."""
    fwd, rev = both_modes(lambda x, *a: f(x, *a), x0, *args)
    # The reference: differences of the 4x4-supersampled *blended* render, a smooth
    # stand-in for the pixel-area average (the aliased one is a staircase at step h).
    fd = central_differences(lambda v: f(v, *args, s=SUPER, antialias="blend"), x0, h)
    np.testing.assert_allclose(fwd, rev, rtol=1e-4, atol=1e-4 * np.abs(fd).max())
    err = relative_error(fwd, fd)
    assert err <= EDGE_RTOL, f"analytic {fwd}, supersampled differences {fd}: error {err:.3f}"


# --------------------------------------------------------------------------------------
# Shading parameters: smooth in the interior


LAMBERT = Lambert()
SPHERE = js.meshes.icosphere(2)
CAM = js.Camera.look_at(eye=(0.0, 0.0, 3.0))
SHADING = {"ambient": 0.15, "diffuse_color": (0.9, 0.6, 0.3, 1.0),
           "light_direction": (0.6, -0.8, -1.0)}  # fmt: skip


def test_shading_parameters_match_finite_differences():
    # Every pixel's derivative with respect to every component of the three parameters:
    # forward mode (a (768, 8) Jacobian), reverse mode (the gradient of F), and central
    # differences of the float32 render. The default render's value is the aliased image
    # and its derivative that of the blended one (the silhouette surrogate), so the
    # differences are taken of the blended render (antialias="blend"): at 16² a fifth
    # of the sphere's pixels are on its outline, where the two differ.
    shader = LAMBERT
    _ = shader.program  # build the graph outside any trace
    wts = weights(16, 16).reshape(-1)
    p0 = {k: jnp.asarray(v, jnp.float32) for k, v in SHADING.items()}

    def pixels(p):
        return js.render(shader, SPHERE, CAM, (16, 16), p)[..., :3].reshape(-1)

    # Both modes in one program (one compile), each computed on its own.
    jac, grad = jax.jit(
        lambda p: (jax.jacfwd(pixels)(p), jax.grad(lambda q: jnp.sum(wts * pixels(q)))(p))
    )(p0)
    fj = jax.jit(lambda p: js.render(shader, SPHERE, CAM, (16, 16), p, antialias="blend")
                 [..., :3].reshape(-1))  # fmt: skip
    h = 1e-2
    for name, value in p0.items():
        jac_n = np.asarray(jac[name]).reshape(wts.shape[0], -1)
        for i in range(value.size):
            e = jnp.zeros(value.size).at[i].set(h).reshape(value.shape)
            plus, minus = ({**p0, name: value + d} for d in (e, -e))
            fd = (np.asarray(fj(plus)) - np.asarray(fj(minus))) / (2 * h)
            # All but the few pixels whose differences straddle the terminator (the kink
            # of saturate at lambert = 0) agree to float32 accuracy.
            close = np.abs(fd - jac_n[:, i]) < 2e-3
            assert close.mean() > 0.98, (name, i, np.sort(np.abs(fd - jac_n[:, i]))[-5:])
            g = float(np.asarray(grad[name]).reshape(-1)[i])
            assert abs(g - float(wts @ fd)) <= 2e-2 * (abs(g) + 1.0), (name, i, g, wts @ fd)
            np.testing.assert_allclose(g, float(wts @ jac_n[:, i]), rtol=1e-4, atol=1e-3)


class RootOfU(js.Shader):
    """A 2-D triangle (clip = XY) whose red is gain * sqrt(u): u is 0.5 to 1.25 on the
    triangle, but its extrapolation is negative on the image's left quarter."""

    culling = "none"

    def output_position(self):
        return self.float4(self.float2(self.get_vertex_attribute("XYZ")), 0.0, 1.0)

    def output_color(self):
        u = self.interpolate(self.vertex_uv).x
        return self.float4(self.param("gain", 0.5) * self.sqrt(u), 0.0, 0.0, 1.0)


def test_pixels_no_triangle_covers_leave_no_nan_in_the_gradient():
    # The fragment stage also runs for the pixels no triangle covers (their values are
    # discarded). Shaded with triangle 0 at their own centres, sqrt(u) was NaN there, and
    # the discarded value's zero cotangent times its NaN derivative made jax.grad NaN
    # (jacfwd, which masks tangents, was right). They are now shaded at a point inside a
    # fixed triangle. F is linear in the gain: F(g) = g * S + (the constant alpha), so
    # both modes must give S = F(1) - F(0).
    xy = np.array([[0.0, -0.75], [0.75, -0.75], [0.0, 0.75]], np.float32)
    mesh = js.Mesh(xy, [[0, 1, 2]], uvs=np.stack([xy[:, 0] + 0.5, 0 * xy[:, 0]], 1))
    shader = RootOfU()
    _ = shader.program

    def f(g):
        return jnp.sum(js.render(shader, mesh, None, (8, 8), {"gain": g}, antialias="off"))

    fwd, rev = both_modes(f, 0.5)
    fj = jax.jit(f)
    slope = float(fj(1.0)) - float(fj(0.0))
    assert slope > 1.0  # the triangle covers pixels
    np.testing.assert_allclose(rev, [slope], rtol=1e-5)
    np.testing.assert_allclose(fwd, [slope], rtol=1e-5)


# --------------------------------------------------------------------------------------
# Parameters that move geometry: silhouette gradients from the antialiasing pass


class Offset(js.Shader):
    """A flat-coloured mesh translated by the parameter `offset` (float3)."""

    def output_position(self):
        p = self.vertex_position.xyz + self.param("offset", (0.0, 0.0, 0.0))
        return self.multiply4x4(self.float4(p, 1.0), self.local_to_screen_matrix)

    def output_color(self):
        return self.param("color", (1.0, 0.5, 0.25, 1.0))


class Shift2D(js.Shader):
    """A white 2-D shape (clip = XY * 0.6 + `offset`): no perspective, no depth."""

    culling = "none"

    def output_position(self):
        xy = self.float2(self.get_vertex_attribute("XY")) * 0.6 + self.param("offset", (0.0, 0.0))
        return self.float4(xy, 0.0, 1.0)

    def output_color(self):
        return self.float4(1.0, 1.0, 1.0, 1.0)


@pytest.mark.parametrize("mesh_name", ["quad", "triangle"])
def test_2d_translation_matches_supersampled_differences(mesh_name):
    shader, mesh, n = Shift2D(), getattr(js.meshes, mesh_name)(), 16
    _ = shader.program  # build the graph outside any trace

    def f(v, wts, s=1, antialias=True):
        img = js.render(shader, mesh, None, (n * s, n * s), {"offset": v}, antialias=antialias)
        img = img.reshape(n, s, n, s, 4).mean(axis=(1, 3)) if s > 1 else img
        return jnp.sum(wts * img[..., :3])

    v0 = (0.0371, 0.0583)
    # The plainest case first: moving the shape inside the image keeps its area (the sum
    # of its pixels), so d(area)/d(offset) ~ 0; 0.15 x a 4-pixel edge's derivative at most.
    # (The weights are an argument of the program: the check below reuses its compile.)
    ones = jnp.ones((n, n, 3), jnp.float32) / 3
    fwd, rev = both_modes(f, v0, ones)
    np.testing.assert_allclose(fwd, rev, atol=1e-3)
    assert np.abs(fwd).max() < EDGE_RTOL * (n / 2) * 4, f"d(area)/d(offset) = {fwd}"
    # Smooth weights: h is 2 sample spacings of the reference (2 / (16 * 4) NDC each),
    # since the quad's edges are axis-aligned and all their rows cross samples together.
    check_edge_gradient(f, v0, 4.0 / (n * SUPER), weights(n, n))


@jax.jit
def _edge_images(ds, slant):
    """(m, 9, 9) antialiased coverage of one long triangle whose right edge, slanted by
    `slant`, crosses x = d (NDC / 1.7), for each d of `ds` (m,): one call (`lax.map`, the
    positions one after another) and, slant an argument, one compile for every slant."""
    return jax.lax.map(lambda d: _edge_image(d, slant), ds)


def _edge_image(d, slant):
    tri = jnp.array([[0, 1, 2]], jnp.int32)
    xy = jnp.stack([jnp.array([-30.0, -3.0]), jnp.stack([d - 3 * slant, -3.0]),
                    jnp.stack([d + 3 * slant, 3.0])])  # fmt: skip
    pos = jnp.concatenate([xy * 1.7, jnp.full((3, 2), 1.7) * jnp.array([0.5, 1.0])], 1)
    r = js.rasterize(pos, tri, (9, 9), culling="none")
    col = jnp.broadcast_to(jnp.where(r.tri_id >= 0, 1.0, 0.0)[..., None], (9, 9, 3))
    return js.antialias(col, r, pos, tri, behind=jnp.zeros(3))[..., 0]


@pytest.mark.parametrize("slant", [0.0, 0.013, 0.21, 0.9])
def test_antialiasing_is_continuous_as_an_edge_crosses_pixel_centres(slant):
    """A long edge (vertices far outside the 9 x 9 image) swept across a column of pixel
    centres in steps of 1/740 pixel: each pixel changes by about that much a step. The
    rasterizer decides coverage on vertices snapped to 1/16 pixel, the blend on the exact
    edge; where they disagree the blend used to drop out (a jump of 0.5 at a pixel, what
    stalled the 128² waves fit on a plateau). Now a jump is at most the snapping offset."""
    sl = jnp.float32(slant)
    steps = np.asarray(_edge_images(jnp.linspace(-0.03, 0.03, 201, dtype=jnp.float32), sl))
    covered = steps.sum(axis=(1, 2))
    assert covered[-1] - covered[0] > 9 * 0.2  # the edge did move across the column
    jumps = np.abs(np.diff(steps, axis=0)).max()
    assert jumps < 0.05, f"a pixel jumped by {jumps:.3f} in one 1/740-pixel step"


def test_antialiasing_leaves_a_pair_on_one_surface_alone_near_its_outline():
    """Pixels a (column 3) and b (column 4) of one tilted surface (a nearer), in different
    triangles of different colours, with the surface's right outline swept from b's centre
    to 0.2 pixel beyond it. b changes only through its pair with the background on its
    right (linearly in the outline's position): the walk from a ends in b's own triangle,
    and the snapping slack past b's centre must not make the outline count for (a, b)."""
    xs, n = np.array([-3.0, -1.0 / 9.0, 0.0]), 9  # the last x is set to the outline
    tri = jnp.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]], jnp.int32)

    @jax.jit
    def image(outline):
        x = jnp.asarray(xs).at[2].set(outline)
        xy = jnp.stack([jnp.stack([x, jnp.full(3, -3.0)], 1),
                        jnp.stack([x, jnp.full(3, 3.0)], 1)]).reshape(6, 2)  # fmt: skip
        z = 0.5 + 0.01 * xy[:, :1]  # nearer on the left: a is the front pixel of (a, b)
        pos = jnp.concatenate([xy, z, jnp.ones((6, 1))], 1)
        r = js.rasterize(pos, tri, (n, n), culling="none")
        col = jnp.where(r.tri_id >= 2, 0.5, jnp.where(r.tri_id >= 0, 1.0, 0.0))
        col = jnp.broadcast_to(col[..., None], (n, n, 3))
        return js.antialias(col, r, pos, tri, behind=jnp.zeros(3))[..., 0]

    # Pixels beyond b's centre (x = 0), from where the rasterizer covers b (nearer than
    # 1/32 pixel the snapped outline leaves b out, and the pair model can only spill a's
    # colour into it).
    offsets = np.linspace(0.04, 0.2, 81)
    b = np.array([np.asarray(image(jnp.float32(d * 2 / n)))[4, 4] for d in offsets])
    np.testing.assert_allclose(b, 0.25 + 0.5 * offsets, atol=0.02)


def test_vertex_offset_matches_supersampled_differences():
    # At this offset the sphere reaches the right border of the image: the edges between
    # the last column's centres and the border are blended against what is behind the
    # draw (antialias's `behind`); without that the x derivative is 2x off.
    f = functional(Offset(), SPHERE, CAM, (24, 24), "offset")
    check_edge_gradient(f, (0.1, -0.05, 0.2), h=0.02)


def test_cel_thickness_matches_supersampled_differences():
    cel = effects.get("cel-shading")
    f = functional(cel, js.meshes.icosphere(3), cel.default_camera(), (32, 32), "thickness",
                   {"levels": 4}, **cel.render_kwargs())  # fmt: skip
    check_edge_gradient(f, 0.06, h=0.01)


def test_wave_amplitudes_match_supersampled_differences():
    # Without the Blinn highlight: at 32² its shininess-64 lobe varies within a pixel
    # faster than a derivative taken at the pixel centre follows (one pixel: -331 against
    # the pixel average's -22, which was the whole 21% error). That is shading aliasing
    # (supersample the fit), not a silhouette gradient, which this checks.
    wv = effects.get("waves", kinds=("directional",) * 3)
    f = functional(wv, js.meshes.plane(32, 32, size=(4.0, 4.0)), wv.default_camera(), (32, 32),
                   "amplitude", {"specular": 0.0}, **wv.render_kwargs())  # fmt: skip
    check_edge_gradient(f, (0.045, 0.02, 0.03), h=0.004)


# --------------------------------------------------------------------------------------
# Step-like operations with a parameter threshold


class Steps(js.Shader):
    """A full-screen quad (clip = 2 XY) showing one step-like op of u and `threshold`."""

    culling = "none"

    def __init__(self, op: str):
        self.op = op

    def output_position(self):
        return self.float4(self.float2(self.get_vertex_attribute("XY")) * 2.0, 0.0, 1.0)

    def output_color(self):
        u = self.interpolate(self.vertex_uv).x
        t = self.param("threshold", 0.5)
        if self.op == "less_than":
            v = self.less_than(u, t)
        elif self.op == "floor":
            v = self.floor(u * 4.0 + t) * 0.25
        elif self.op == "fractional":
            v = self.fractional(u * 3.0 + t)
        else:  # kill: the quad is white where u >= t, the black background elsewhere
            self.kill(u - t)
            v = u * 0.0 + 1.0
        return self.float4(v, v * 0.5, 1.0 - v, 1.0)


@functools.cache
def _uv(n: int) -> np.ndarray:
    """(n, n) u of each pixel centre of the full-screen quad, as `Steps` interpolates it."""

    class U(js.Shader):
        culling = "none"

        def output_position(self):
            return self.float4(self.float2(self.get_vertex_attribute("XY")) * 2.0, 0.0, 1.0)

        def output_color(self):
            return self.float4(self.interpolate(self.vertex_uv).x, 0.0, 0.0, 1.0)

    return np.asarray(js.render(U(), js.meshes.quad(), None, (n, n)))[..., 0]


def _expected(op: str, u: np.ndarray, threshold: float) -> np.ndarray:
    t = np.float32(threshold)
    if op == "less_than":
        v = (u < t).astype(np.float32)
    elif op == "floor":
        v = np.floor(u * np.float32(4) + t) * np.float32(0.25)
    elif op == "fractional":
        x = u * np.float32(3) + t
        v = x - np.floor(x)
    else:
        v = (u - t >= 0).astype(np.float32)
        return np.stack([v, v * 0.5, 0 * v, np.ones_like(v)], -1)  # killed: background
    return np.stack([v, v * 0.5, 1 - v, np.ones_like(v)], -1)


STEP_T = {"less_than": 0.4119, "floor": 0.2331, "fractional": 0.1267, "kill": 0.5913}


@pytest.mark.parametrize("op", ["less_than", "floor", "fractional", "kill"])
def test_step_like_op_forward_is_exact(op):
    n, t = 24, STEP_T[op]
    u = _uv(n)
    img = np.asarray(js.render(Steps(op), js.meshes.quad(), None, (n, n), {"threshold": t}))
    want = _expected(op, u, t)
    np.testing.assert_allclose(img, want, atol=1e-6)


# How fast the op's edges move in u per unit of threshold.
EDGE_SPEED = {"less_than": 1.0, "floor": 0.25, "fractional": 1 / 3, "kill": 1.0}


@pytest.mark.parametrize("op", ["less_than", "floor", "fractional", "kill"])
def test_step_like_op_derivative_matches_supersampled_differences(op):
    n = 24
    # These edges are straight and vertical: every row's edge crosses the reference's
    # samples together, so h moves them by exactly 2 sample spacings (any other h is
    # off by up to one spacing in every row at once).
    h = (2.0 / (n * SUPER)) / EDGE_SPEED[op]
    wts = None
    if op == "fractional":  # the saw's slope and jumps cancel under smooth weights
        wts = weights(n, n) * jnp.asarray(np.arange(n) < n // 2, jnp.float32)[None, :, None]
    f = functional(Steps(op), js.meshes.quad(), None, (n, n), "threshold", wts=wts)
    check_edge_gradient(f, STEP_T[op], h=h)


# --------------------------------------------------------------------------------------
# Textures


def _texture(h: int = 5, w: int = 7) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.uniform(0.0, 1.0, (h, w, 4))


def test_texture_sampling_gradients_in_float64():
    with jax.enable_x64(True):
        tex = jnp.asarray(_texture(), jnp.float64)
        uv = jnp.asarray(np.random.default_rng(4).uniform(0.05, 0.95, (12, 2)), jnp.float64)
        wts = jnp.asarray(np.random.default_rng(5).uniform(0.5, 1.5, (12, 4)), jnp.float64)

        def f(uv, tex):
            return jnp.sum(wts * js.texture(tex, uv, filter="linear", wrap="repeat"))

        assert f(uv, tex).dtype == jnp.float64
        g_uv = np.asarray(jax.jacfwd(f, argnums=0)(uv, tex))
        r_uv, r_tex = (np.asarray(g) for g in jax.grad(f, argnums=(0, 1))(uv, tex))
        h = 1e-6
        fd_uv = np.zeros_like(g_uv)
        for i, j in np.ndindex(*uv.shape):
            e = jnp.zeros_like(uv).at[i, j].set(h)
            fd_uv[i, j] = (f(uv + e, tex) - f(uv - e, tex)) / (2 * h)
        np.testing.assert_allclose(g_uv, fd_uv, rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(r_uv, fd_uv, rtol=1e-3, atol=1e-6)
        # texels: the sample is linear in them, so a central difference is exact
        fj = jax.jit(f)
        fd_tex = np.zeros_like(r_tex)
        for idx in np.ndindex(*tex.shape):
            e = jnp.zeros_like(tex).at[idx].set(h)
            fd_tex[idx] = (fj(uv, tex + e) - fj(uv, tex - e)) / (2 * h)
        np.testing.assert_allclose(r_tex, fd_tex, rtol=1e-6, atol=1e-8)


class Textured(js.Shader):
    """A full-screen quad sampling texture "tex" at uv + `shift` (bilinear, repeat)."""

    culling = "none"

    def output_position(self):
        return self.float4(self.float2(self.get_vertex_attribute("XY")) * 2.0, 0.0, 1.0)

    def output_color(self):
        uv = self.interpolate(self.vertex_uv) + self.param("shift", (0.0, 0.0))
        return self.sample_texture("tex", uv, filter="linear", wrap="repeat")


def test_render_with_texture_gradients_uv_and_texels():
    shader, quad, size = Textured(), js.meshes.quad(), (16, 16)
    tex = jnp.asarray(_texture(), jnp.float32)
    # No pixel centre's uv is within 0.004 of a texel-centre line (a kink of bilinear
    # filtering), so the differences (h = 1e-3) see one linear piece.
    shift0 = jnp.array([0.009, -0.051], jnp.float32)
    wts = weights(16, 16)
    _ = shader.program  # build the graph outside any trace

    def f(shift, tex):
        img = js.render(shader, quad, None, size, {"shift": shift}, {"tex": tex})
        return jnp.sum(wts * img[..., :3])

    fwd = np.asarray(jax.jit(jax.jacfwd(f))(shift0, tex))
    rev_shift, rev_tex = (np.asarray(g) for g in jax.jit(jax.grad(f, argnums=(0, 1)))(shift0, tex))
    fd = central_differences(lambda s: f(s, tex), shift0, 3e-3)
    assert relative_error(fwd, fd) < 1e-2, (fwd, fd)
    assert relative_error(rev_shift, fd) < 1e-2, (rev_shift, fd)
    fj = jax.jit(f)
    for idx in [(0, 0, 0), (2, 3, 1), (4, 6, 2), (1, 5, 3)]:
        e = jnp.zeros_like(tex).at[idx].set(0.1)
        fd_t = (float(fj(shift0, tex + e)) - float(fj(shift0, tex - e))) / 0.2
        np.testing.assert_allclose(rev_tex[idx], fd_t, rtol=1e-3, atol=1e-3)
