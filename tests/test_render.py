"""`render`: transformations (jit, vmap, grad, jacfwd), retracing, and bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shaders import RGB, Flat, Lambert, UVColor

import jaxshade as js
from jaxshade import _render


SIZE = (24, 24)
LAMBERT = Lambert()
FLAT = Flat()
SPHERE = js.meshes.icosphere(2)
CAM = js.Camera.look_at(eye=(0.0, 0.0, 3.0))


def render(params=None, camera=CAM, shader=LAMBERT, mesh=SPHERE, **kw):
    return js.render(shader, mesh, camera, SIZE, params=params, **kw)


def test_rgb_triangle_matches_interpolated_colours():
    img = np.asarray(js.render(RGB(), js.meshes.triangle(), size=(8, 8),
                               antialias=False))  # fmt: skip
    # Pixel (row 5, col 4): centre (4.5, 5.5) -> NDC (0.125, -0.375).
    x, y = 0.125, -0.375
    a, b, c = np.array([0.0, 0.5]), np.array([-0.5, -0.5]), np.array([0.5, -0.5])
    m = np.array([[a[0], b[0], c[0]], [a[1], b[1], c[1]], [1, 1, 1]])
    bary = np.linalg.solve(m, [x, y, 1.0])
    np.testing.assert_allclose(img[5, 4, :3], bary, atol=1e-5)
    assert img[0, 0, 3] == 1.0 and np.all(img[0, 0, :3] == 0.0)  # background


def test_jit_equals_eager():
    # Eager (op by op) at 8 x 8 on 20 triangles: every stage, antialiasing included, runs
    # outside jit (as under a debugger) at a fraction of the dispatch cost of SIZE.
    small = js.meshes.icosphere(0)
    params = {"ambient": 0.3}
    fast = js.render(LAMBERT, small, CAM, (8, 8), params=params)
    with jax.disable_jit():
        slow = js.render(LAMBERT, small, CAM, (8, 8), params=params)
    assert float(np.asarray(fast)[..., 0].std()) > 0.1  # a lit sphere, not a blank image
    np.testing.assert_allclose(fast, slow, atol=1e-5)
    wrapped = jax.jit(lambda a: render({"ambient": a}))(0.3)
    np.testing.assert_allclose(wrapped, render(params), atol=1e-6)


def test_new_parameter_value_never_retraces():
    render({"ambient": 0.11})
    before = _render.TRACES["render"]
    for a in (0.2, 0.3, 0.4):
        render({"ambient": a, "light_direction": (a, -1.0, -1.0)})
    render({"diffuse color": jnp.array([0.1, 0.2, 0.3, 1.0])})
    assert _render.TRACES["render"] == before
    js.render(Lambert(), SPHERE, CAM, SIZE)  # a new instance of the same graph: no retrace
    assert _render.TRACES["render"] == before


def test_a_differentiated_render_traces_its_draw_once():
    # Under grad and jacfwd the draw is traced once (jaxshade._render._render_traced):
    # before, the custom JVP that vmap needs traced it for its value and again in its
    # rule. Both are jits: views of one size in one loss, and a later derivative of
    # either mode at that size, reuse the trace. Lowered only: tracing is what is counted.
    cams = [CAM, js.Camera.look_at(eye=(1.0, 0.5, 2.5))]

    def traces(how, views, size):
        def loss(a):
            imgs = [js.render(LAMBERT, SPHERE, c, size, params={"ambient": a}) for c in views]
            return sum(jnp.mean(img) for img in imgs)

        before = _render.TRACES["render"]
        jax.jit(how(loss) if how else loss).lower(0.3)
        return _render.TRACES["render"] - before

    assert traces(jax.grad, cams[:1], (20, 20)) == 1
    assert traces(jax.jacfwd, cams[:1], (18, 18)) == 1
    assert traces(jax.grad, cams, (14, 14)) == 1  # two views, one trace
    assert traces(jax.jacfwd, cams, (20, 20)) == 0  # grad's trace at 20 x 20 serves
    assert traces(None, cams, (16, 16)) == 1  # undifferentiated: the vmap-ready draw


def test_vmap_over_params_equals_loop():
    ambients = jnp.array([0.0, 0.25, 0.5])
    batched = jax.vmap(lambda a: render({"ambient": a}))(ambients)
    for i, a in enumerate(ambients):
        np.testing.assert_allclose(batched[i], render({"ambient": a}), atol=1e-6)


def test_vmap_over_cameras_equals_loop():
    eyes = jnp.array([[0.0, 0.0, 3.0], [1.0, 0.5, 2.5], [-2.0, 1.0, 2.0]])
    batched = jax.vmap(lambda e: render(camera=js.Camera.look_at(eye=e)))(eyes)
    for i, e in enumerate(eyes):
        np.testing.assert_allclose(batched[i], render(camera=js.Camera.look_at(eye=e)), atol=1e-5)


def test_grad_of_vmap_over_cameras_equals_sum_of_grads():
    # Reverse mode through a vmap of the draw (a loss summed over views, the eyes moving
    # the geometry through the silhouette derivatives): it raised "Transpose rule for
    # 'stop_gradient' not implemented" when the antialiasing's chunk conds were batched.
    eyes = jnp.array([[0.0, 0.0, 3.0], [1.0, 0.5, 2.5]])
    l0 = jnp.array([1.0, -1.0, -1.0])

    def loss(light, eye):
        img = render({"light direction": light}, camera=js.Camera.look_at(eye=eye))
        return jnp.mean((img - 0.5) ** 2)

    total = lambda light, es: jnp.sum(jax.vmap(lambda e: loss(light, e))(es))
    (g_l, g_e), (s_l, s_e) = jax.jit(lambda light, es: (
        jax.grad(total, argnums=(0, 1))(light, es),
        jax.vmap(lambda e: jax.grad(loss, argnums=(0, 1))(light, e))(es)))(l0, eyes)  # fmt: skip
    assert float(jnp.abs(s_e).max()) > 1e-4  # the eyes do move the image
    np.testing.assert_allclose(g_l, s_l.sum(0), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(g_e, s_e, rtol=1e-4, atol=1e-7)


def _fd(f, x, eps):
    x = np.asarray(x, np.float32)
    out = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d.flat[i] = eps
        out.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(out, -1)


def test_grad_and_jacfwd_of_shading_params_match_finite_differences():
    # The default render's value is the aliased image and its derivative that of the
    # blended one (the silhouette surrogate): forward mode against central differences
    # of the blended render, reverse mode against forward mode.
    target = render({"ambient": 0.3, "diffuse color": (0.2, 0.9, 0.4, 1.0)})
    c0 = jnp.array([0.8, 0.3, 0.6, 1.0])
    dc = jnp.array([0.3, -0.2, 0.5, 0.0])
    l0 = jnp.array([1.0, -1.0, -1.0])

    def loss(c):
        return jnp.mean((render({"diffuse color": c}) - target) ** 2)

    def pixels(light):
        return render({"light direction": light})[8:16, 8:16, 0].reshape(-1)

    # The three derivatives in one program (one compile), each computed on its own:
    # a jvp, a vjp (grad) and a batched jvp (jacfwd).
    (img, d_img), g, jac = jax.jit(lambda c, t, light: (
        jax.jvp(lambda c: render({"diffuse color": c}), (c,), (t,)), jax.grad(loss)(c),
        jax.jacfwd(pixels)(light)))(c0, dc, l0)  # fmt: skip
    # The primal is the aliased image (two programs: equal to ~1e-7 at the suite's compile
    # options, see docs/testing.md; the blended one differs by more than 0.1, below).
    np.testing.assert_allclose(img, render({"diffuse color": c0}, antialias=False), atol=1e-5)
    blend = jax.jit(lambda c: render({"diffuse color": c}, antialias="blend"))
    assert np.abs(np.asarray(blend(c0)) - np.asarray(img)).max() > 0.1  # the blend differs
    h = 1e-2
    fd = (np.asarray(blend(c0 + h * dc)) - np.asarray(blend(c0 - h * dc))) / (2 * h)
    np.testing.assert_allclose(d_img, fd, atol=2e-4)  # its derivative is the default's

    want = 2 * np.mean((np.asarray(img) - np.asarray(target)) * np.asarray(d_img))
    np.testing.assert_allclose(float(g @ dc), want, rtol=1e-4, atol=1e-8)

    fdj = _fd(lambda v: np.asarray(pixels(jnp.asarray(v))), l0, 1e-2)
    assert jac.shape == (64, 3)
    np.testing.assert_allclose(jac, fdj, atol=2e-3)
    assert np.abs(jac).max() > 1e-2  # the light direction does change these pixels


def test_perspective_correct_and_window_linear_interpolation():
    from reference import rasterize_ref as ref_rasterize

    quad = js.meshes.quad(1.5)
    cam = js.Camera.look_at(eye=(0.0, -1.6, 1.2), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    clip = np.asarray(js.evaluate_vertices(UVColor(), quad, cam)["position"])
    ref = ref_rasterize(clip, np.asarray(quad.triangles), SIZE, culling="back")
    tri_id, bary = np.asarray(ref.tri_id), np.asarray(ref.bary)
    uv = np.asarray(quad.uvs)
    tri = np.asarray(quad.triangles)
    for persp in (True, False):
        img = np.asarray(js.render(UVColor(persp), quad, cam, SIZE, antialias=False))
        rows, cols = np.nonzero(tri_id >= 0)
        assert rows.size > 50
        for r, c in zip(rows, cols, strict=True):
            t = tri[tri_id[r, c]]
            b = bary[r, c]
            if not persp:  # window-linear weights from the perspective ones
                bw = b * clip[t, 3]
                b = bw / bw.sum()
            np.testing.assert_allclose(img[r, c, :2], b @ uv[t], atol=2e-5)
    lin = np.asarray(js.render(UVColor(False), quad, cam, SIZE, antialias=False))
    per = np.asarray(js.render(UVColor(True), quad, cam, SIZE, antialias=False))
    assert np.abs(lin - per).max() > 0.02  # the two really differ on a tilted quad


# ---------------------------------------------------------------------------------------
# Bad input


def test_unknown_parameter_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown parameter 'thicknes'; valid parameters: "
                       "ambient, diffuse_color, light_direction"):  # fmt: skip
        render({"thicknes": 1.0})


def test_wrong_parameter_shape():
    with pytest.raises(ValueError, match=r"parameter 'diffuse_color' must have 4 component"):
        render({"diffuse color": (1.0, 0.0)})
    with pytest.raises(ValueError, match="parameter 'ambient' must be numbers"):
        render({"ambient": "bright"})


@pytest.mark.parametrize(
    "size, match",
    [
        ((0, 16), "positive ints"),
        ((-4, 16), "positive ints"),
        ((16.5, 16), "positive ints"),
        ((100000, 16), "too large"),
        ("big", "pair"),
    ],
)
def test_bad_sizes(size, match):
    with pytest.raises(ValueError, match=match):
        js.render(LAMBERT, SPHERE, CAM, size)


def test_textures_unknown_and_missing():
    class Tex(js.Shader):
        def output_position(self):
            self._uv = self.vertex_uv
            return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

        def output_color(self):
            return self.sample_texture("diffuse", self.interpolate(self._uv))

    with pytest.raises(ValueError, match=r"samples texture\(s\) \['diffuse'\]"):
        js.render(Tex(), js.meshes.quad(), CAM, (8, 8))
    with pytest.raises(ValueError, match=r"unknown texture\(s\) \['difuse'\]; the shader samples"):
        js.render(Tex(), js.meshes.quad(), CAM, (8, 8), textures={"difuse": np.ones((2, 2, 3))})
    with pytest.raises(ValueError, match=r"must have shape \(H, W, C\)"):
        js.render(Tex(), js.meshes.quad(), CAM, (8, 8), textures={"diffuse": np.ones((2, 2, 7))})


def test_missing_vertex_attribute_is_named():
    bare = js.Mesh(np.asarray(SPHERE.positions), np.asarray(SPHERE.triangles))
    with pytest.raises(ValueError, match="reads vertex attribute 'UV' but the mesh has only"):
        js.render(UVColor(), bare, CAM, (8, 8))


@pytest.mark.parametrize("size", [(24, 24), (136, 132)])  # one shading chunk; several
def test_covered_pixels_are_composited_over_the_background(size):
    # A draw into a fresh target composites each shading chunk over the background
    # itself (`_Draw.shade(..., over=)`): the image must be the flat colour where the
    # rasterizer covers a pixel and the background elsewhere, and d(sum of the image) /
    # d(background) the number of uncovered pixels in each channel (antialiasing off:
    # no silhouette terms).
    bg = jnp.array([0.1, 0.2, 0.3, 0.9])
    f = lambda b: js.render(FLAT, SPHERE, CAM, size, background=b, antialias=False)
    img = np.asarray(f(bg))
    clip = np.c_[np.asarray(SPHERE.positions), np.ones(len(SPHERE.positions))]
    clip = clip @ np.asarray(CAM.world_to_clip()).T
    covered = np.asarray(js.rasterize(clip, SPHERE.triangles, size).tri_id) >= 0
    assert 0.2 < covered.mean() < 0.8
    want = np.where(covered[..., None], [1.0, 0.5, 0.25, 1.0], np.asarray(bg))
    np.testing.assert_array_equal(img, want.astype(np.float32))
    grad = jax.grad(lambda b: jnp.sum(f(b)))(bg)
    np.testing.assert_allclose(grad, np.full(4, (~covered).sum()), rtol=1e-6)


def test_empty_mesh_renders_background():
    empty = js.Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    img = js.render(FLAT, empty, CAM, (8, 8), background=(0.1, 0.2, 0.3, 1.0))
    np.testing.assert_allclose(img, np.broadcast_to([0.1, 0.2, 0.3, 1.0], (8, 8, 4)))


def test_nan_and_inf_vertices_are_skipped_without_nan_in_image():
    pos = np.asarray(SPHERE.positions).copy()
    pos[0] = np.nan
    pos[5] = [np.inf, 0.0, 0.0]
    mesh = js.Mesh(pos, np.asarray(SPHERE.triangles), normals=np.asarray(SPHERE.normals))
    img = np.asarray(js.render(LAMBERT, mesh, CAM, SIZE))
    assert np.all(np.isfinite(img))
    clean = np.asarray(render())
    assert (np.abs(img - clean).max(-1) > 1e-6).mean() < 0.2  # only the bad triangles differ


def test_a_camera_of_host_numbers_is_converted_on_the_host(monkeypatch):
    # jnp.asarray(tuple, float32) converts float64 on the device, a small XLA program
    # compiled in every new process (0.15 s of a second process's first frame): host
    # data goes through NumPy, JAX arrays and tracers (in a tuple too) as before.
    from jaxshade import _camera

    calls = []
    real = _camera.jnp.asarray
    monkeypatch.setattr(
        _camera.jnp, "asarray", lambda x, *a: (calls.append((x, a)), real(x, *a))[1]
    )
    cam = js.Camera.look_at(eye=(0.0, 0.5, 3.0), fov_y=40)
    assert len(calls) == 8 and all(
        isinstance(x, np.ndarray) and x.dtype == np.float32 and not a for x, a in calls
    )
    assert cam.eye.dtype == jnp.float32 and cam.fov_y.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(cam.eye), [0.0, 0.5, 3.0])
    calls.clear()
    g = jax.grad(lambda x: js.Camera.look_at(eye=(x, 0.5, 3.0)).view_matrix()[0, 0])(0.3)
    assert np.isfinite(float(g)) and any(a for _, a in calls)  # the traced eye: jax.numpy


def test_camera_and_shader_type_errors():
    with pytest.raises(TypeError, match="must be a jaxshade.Shader instance"):
        js.render(Lambert, SPHERE, CAM, (8, 8))
    with pytest.raises(TypeError, match="must be a jaxshade.Camera"):
        js.render(LAMBERT, SPHERE, "camera", (8, 8))
    with pytest.raises(ValueError, match="`fov_y` must be in"):
        js.Camera.look_at(fov_y=190.0)
    with pytest.raises(ValueError, match="`far` .* must be greater than `near`"):
        js.Camera.look_at(near=2.0, far=1.0)
    with pytest.raises(ValueError, match="`up` must not be parallel"):
        js.Camera.look_at(eye=(0, 3, 0), up=(0, 1, 0))
    with pytest.raises(ValueError, match="`culling` must be one of"):
        js.render(LAMBERT, SPHERE, CAM, (8, 8), culling="sideways")
    with pytest.raises(ValueError, match="`background` must be RGBA"):
        js.render(LAMBERT, SPHERE, CAM, (8, 8), background=(1, 2))


class _Tex(js.Shader):
    def __init__(self, mip):
        self.mip = mip

    def output_position(self):
        self._uv = self.vertex_uv
        return self.float4(self.vertex_position.xy * 2.0, 0.0, 1.0)

    def output_color(self):
        return self.sample_texture("checker", self.interpolate(self._uv), filter="nearest",
                                   mip=self.mip)  # fmt: skip


def test_mip_level_chosen_from_screen_derivatives():
    # 64x64 one-texel checker on a 16x16 screen: 4 texels per pixel -> level 2 (4x4 boxes).
    ij = np.add.outer(np.arange(64), np.arange(64)) % 2
    checker = np.repeat(ij[..., None].astype(np.float32), 3, axis=-1)
    quad = js.meshes.quad(1.0)
    kw = dict(size=(16, 16), textures={"checker": checker}, antialias=False, culling="none")
    flat = np.asarray(js.render(_Tex("none"), quad, CAM, **kw))[..., 0]
    mip = np.asarray(js.render(_Tex("nearest"), quad, CAM, **kw))[..., 0]
    assert set(np.unique(flat)) <= {0.0, 1.0}  # no mipmaps: raw texels
    np.testing.assert_allclose(mip, 0.5, atol=1e-6)  # level 2 averages the 4x4 checks


def test_inverse4_matches_numpy_and_its_derivative_is_minus_inv_dm_inv():
    # The built-in world_to_local_matrix (cofactors, not an LU): against NumPy's float64
    # inverse, on posed transforms (rotation, scale, translation) and a general matrix.
    rng = np.random.default_rng(3)
    mats = []
    for _ in range(8):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        m = np.eye(4)
        m[:3, :3] = q * rng.uniform(0.3, 3.0, size=3)
        m[:3, 3] = rng.normal(size=3) * 5
        mats.append(m)
    mats.append(rng.normal(size=(4, 4)) + 4 * np.eye(4))
    for m in mats:
        want = np.linalg.inv(m)
        got = np.asarray(_render.inverse4(jnp.asarray(m, jnp.float32)), np.float64)
        np.testing.assert_allclose(got, want, atol=2e-5 * np.abs(want).max())
    # d(M^-1) = -M^-1 dM M^-1, in one direction dM.
    m, dm = mats[0], rng.normal(size=(4, 4))
    _, tangent = jax.jvp(_render.inverse4, (jnp.asarray(m, jnp.float32),),
                         (jnp.asarray(dm, jnp.float32),))  # fmt: skip
    inv = np.linalg.inv(m)
    np.testing.assert_allclose(np.asarray(tangent), -inv @ dm @ inv, atol=1e-4)


def test_the_fragment_stage_tangent_reads_materialised_residuals():
    # `_materialise` must leave its values as a real conditional in the compiled program
    # (what keeps XLA from recomputing the fragment stage's primal chain inside the
    # tangent's fusion): neither JAX (forwarding an identity branch) nor XLA (folding a
    # constant predicate) may remove it, and the values pass unchanged.
    def f(x):
        y = _render._materialise([jnp.sin(x) * 2.0, x > 0.5], x[0] == x[0])
        return y[0] + jnp.where(y[1], 1.0, 0.0)

    x = jnp.linspace(0.0, 1.0, 64)
    assert "conditional(" in jax.jit(f).lower(x).compile().as_text()
    np.testing.assert_array_equal(jax.jit(f)(x), jnp.sin(x) * 2.0 + (x > 0.5))
    # And a draw's derivative goes through it: a jvp of the fragment stage
    # materialises its residuals (the forward frame does not).
    calls = []
    real = _render._materialise

    def spy(xs, true):
        calls.append(len(xs))
        return real(xs, true)

    _render._materialise = spy
    try:
        shader, mesh = Lambert(), js.meshes.icosphere(1)
        # A size no other test draws: its programs are traced here, not reused.
        f2 = lambda a: js.render(shader, mesh, None, (7, 5), {"ambient": a})  # noqa: E731
        jax.jit(f2).lower(0.2)
        assert calls == []
        jax.jit(lambda a: jax.jvp(f2, (a,), (1.0,))).lower(0.2)
        assert calls and calls[0] > 0
    finally:
        _render._materialise = real


def test_shading_in_chunks_of_whole_rows_matches_one_batch(monkeypatch):
    # The fragment stage runs in chunks of whole rows above SHADE_CHUNK pixels, each
    # chunk's pixel centres made from its first row (`pixel_ndc_rows`). Small chunks
    # here (2 rows of 9; the last chunk half padding) against one batch: the same image
    # and the same gradient (to round-off: the two programs are compiled differently).
    from jaxshade._raster import pixel_ndc_at, pixel_ndc_rows

    size = (9, 5)
    np.testing.assert_array_equal(
        pixel_ndc_rows(jnp.int32(3), 2, size), pixel_ndc_at(jnp.arange(27, 45), size)
    )
    light = jnp.array([0.6, -1.0, -0.8])

    def draw(light):  # a fresh jit: traced with the module's SHADE_CHUNK of the moment
        args = _render.render_args(LAMBERT, SPHERE, CAM, size, {"light direction": light},
                                   None, (0.0, 0.0, 0.0, 1.0), 0.0, None, None, True)  # fmt: skip
        fresh = lambda *a: _render._draw_image(*a)  # a new function: no cached trace
        return jax.jit(fresh, static_argnums=(0, 1, 2))(*args)[0]

    loss = lambda light: jnp.sum(draw(light)[..., :3] ** 2)
    whole, g_whole = draw(light), jax.grad(loss)(light)
    monkeypatch.setattr(_render, "SHADE_CHUNK", 20)
    chunked, g_chunked = draw(light), jax.grad(loss)(light)
    assert float(jnp.abs(whole[..., 0]).max()) > 0.1  # the sphere is lit
    np.testing.assert_allclose(chunked, whole, rtol=0, atol=1e-6)
    np.testing.assert_allclose(g_chunked, g_whole, rtol=1e-5, atol=1e-7)
