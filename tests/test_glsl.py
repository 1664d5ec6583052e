"""GLSL export (`js.to_glsl`): every single-pass effect on a real pipeline (OpenGL on Mesa's
llvmpipe through moderngl, the tests' shared context) against `js.render` with its
defaults (whose forward value is the aliased image a GPU draws; blended effects: their
one `render_passes` pass, also aliased). Each effect is drawn as `jaxshade demo` draws it
(prepared default mesh, default camera, 24 x 24, `time` an input): one compiled draw
serves this file, test_cli's demo and test_effects_seed2 (in one worker, or through the
run's compilation cache, see tests/conftest.py).

Both dialects run on llvmpipe: "330" as GLSL 3.30 core, "webgl2" as GLSL ES 3.00 (a GL 4.5
core context compiles ES 3.00 shaders), which checks the ES emulation of window-linear
varyings too. Thresholds: colour differences per channel at most `TOL` except on a few
pixels (`FRACTION`), each of which must be an edge pixel (its 3x3 neighbourhood in
jaxshade's triangle ids holds another triangle or the background): llvmpipe snaps vertices
to 1/256 pixel and jaxshade to 1/16, so pixel centres on or next to edges may pick
another triangle.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from gl_reference import get_context, gl_unavailable_reason

import jaxshade as js
from jaxshade import effects
from jaxshade._glsl import GLSLExportError


REASON = gl_unavailable_reason()
needs_gl = pytest.mark.skipif(REASON is not None, reason=str(REASON))

SIZE = (24, 24)
TOL = 2e-2  # per channel, off the edges
FRACTION = 0.04  # of the pixels may differ more, all of them on edges
MULTI_PASS = {"portal", "render-to-texture", "shadow-mapping"}
SINGLE_PASS = [n for n in effects.names() if n not in MULTI_PASS]


def draw_gl(glsl, mesh, camera, size, *, params=None, textures=None, background=(0, 0, 0, 1),
            time=0.0):  # fmt: skip
    """Draw `mesh` with the exported program on the shared moderngl context: (H, W, 4)
    float32, row 0 on top (a float target: nothing is clamped, as in jaxshade)."""
    import moderngl

    ctx = get_context()
    w_img, h_img = size
    objects = []
    try:
        prog = ctx.program(vertex_shader=glsl.vertex, fragment_shader=glsl.fragment)
        objects.append(prog)
        for name, value in glsl.uniform_values(camera, params, time=time, size=size).items():
            if name in prog:
                prog[name].write(value.astype("f4").tobytes())
        arrays = glsl.mesh_arrays(mesh)
        content = []
        for name, data in arrays.attributes.items():
            if name in prog:
                buf = ctx.buffer(np.ascontiguousarray(data, "f4").tobytes())
                objects.append(buf)
                content.append((buf, f"{data.shape[1]}f", name))
        ibo = ctx.buffer(arrays.indices.astype("u4").tobytes())
        objects.append(ibo)
        vao = ctx.vertex_array(prog, content, index_buffer=ibo, index_element_size=4)
        objects.append(vao)
        for s, levels in glsl.texture_levels(textures or {}).items():
            info = next(x for x in glsl.samplers if x.name == s)
            h, w = levels[0].shape[:2]
            tex = ctx.texture((w, h), 4, levels[0].tobytes(), dtype="f4")
            objects.append(tex)
            if len(levels) > 1:
                tex.build_mipmaps()
                for k, level in enumerate(levels[1:], 1):
                    tex.write(np.ascontiguousarray(level).tobytes(), level=k)
            tex.filter = (
                getattr(moderngl, info.gl_min_filter),
                getattr(moderngl, info.gl_mag_filter),
            )
            tex.repeat_x = tex.repeat_y = info.wrap == "repeat"
            tex.use(location=info.unit)
            if s in prog:
                prog[s].value = info.unit
        color = ctx.texture((w_img, h_img), 4, dtype="f4")
        depth = ctx.depth_texture((w_img, h_img))
        fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        objects += [color, depth, fbo]
        fbo.use()
        ctx.viewport = (0, 0, w_img, h_img)
        st = glsl.states
        ctx.front_face = "ccw"
        if st["culling"] == "none":
            ctx.disable(moderngl.CULL_FACE)
        else:
            ctx.enable(moderngl.CULL_FACE)
            ctx.cull_face = st["culling"]
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        fbo.clear(*background, depth=1.0)
        fbo.depth_mask = st["depth_write"]
        if st["blending"] == ["one", "zero"]:
            ctx.disable(moderngl.BLEND)
        else:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = tuple(getattr(moderngl, f) for f in st["gl_blend"])
        vao.render(moderngl.TRIANGLES)
        ctx.finish()
        fbo.depth_mask = True
        ctx.disable(moderngl.BLEND)
        return np.frombuffer(color.read(), np.float32).reshape(h_img, w_img, 4)[::-1].copy()
    finally:
        for obj in objects[::-1]:
            obj.release()


def scene(name: str, time: float = 0.0, **options):
    """(shader, mesh as drawn, camera, render keywords, jaxshade's aliased image)."""
    shader = effects.get(name, **options)
    aspect = SIZE[0] / SIZE[1]
    kw = dict(shader.render_kwargs())
    kw["time"] = time
    mesh = shader.prepare_mesh(shader.default_mesh())
    cam = shader.default_camera(aspect=aspect)
    if hasattr(shader, "render_scene"):  # blended single-pass effects: their one pass
        if hasattr(shader, "passes"):  # particles: the mesh sorted back to front at `time`
            (draw,) = shader.passes(mesh, cam, None, time)
            mesh = draw.mesh
        ours = shader.render_scene(SIZE, time=time)
        return shader, mesh, cam, kw, np.asarray(ours)
    ours = js.render(shader, mesh, cam, SIZE, **kw)  # the defaults: a GPU's aliased image
    return shader, mesh, cam, kw, np.asarray(ours)


def edge_pixels(shader, mesh, cam, time, blended: bool) -> np.ndarray:
    """(H, W) bool: pixels next to an edge. Opaque draws: the 3x3 neighbourhood sees two
    of jaxshade's visible triangle ids (or the background). Blended draws, where every
    layer shows: the 3x3 neighbourhood crosses the boundary of any triangle."""
    clip = np.asarray(js.evaluate_vertices(shader, mesh, cam, time=time)["position"])
    tri = np.asarray(mesh.triangles)
    w_img, h_img = SIZE
    if blended:
        xs = (np.arange(w_img) + 0.5) / w_img * 2 - 1
        ys = 1 - (np.arange(h_img) + 0.5) / h_img * 2
        px, py = np.meshgrid(xs, ys)
        v = clip[tri]  # (T, 3, 4)
        ndc = v[..., :2] / v[..., 3:4]
        inside = np.ones((len(tri), h_img, w_img), bool)
        for i in range(3):
            a, b = ndc[:, i], ndc[:, (i + 1) % 3]
            e = (b[:, 0, None, None] - a[:, 0, None, None]) * (py - a[:, 1, None, None]) - (
                b[:, 1, None, None] - a[:, 1, None, None]
            ) * (px - a[:, 0, None, None])
            d1, d2 = ndc[:, 1] - ndc[:, 0], ndc[:, 2] - ndc[:, 0]
            area = np.sign(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
            inside &= e * area[:, None, None] >= 0
        labels = inside  # (T, H, W)
    else:
        culling = shader.culling
        labels = np.asarray(js.rasterize(clip, tri, SIZE, culling=culling).tri_id)[None]
    pad = np.pad(labels, ((0, 0), (1, 1), (1, 1)), mode="edge")
    edge = np.zeros((h_img, w_img), bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            edge |= np.any(pad[:, 1 + dy : 1 + dy + h_img, 1 + dx : 1 + dx + w_img] != labels, 0)
    return edge


# every single-pass effect (at a time where `time` matters for the animated ones), and
# the Minko method of the wireframe
TIMES = {"waves": 0.7, "flag": 0.4, "particles": 0.9, "explosion": 0.3, "spritesheet": 0.5}
CASES = [(n, {}, TIMES.get(n, 0.0)) for n in SINGLE_PASS] + [
    ("wireframe", {"method": "minko"}, 0.0)
]


@needs_gl
@pytest.mark.parametrize("name, options, time", CASES)
def test_effect_glsl_matches_render(name, options, time):
    shader, mesh, cam, kw, ours = scene(name, time, **options)
    edges = edge_pixels(shader, mesh, cam, time, blended=hasattr(shader, "render_scene"))
    bg = np.asarray(kw.get("background", (0, 0, 0, 1)), np.float32)
    for dialect in ("330", "webgl2"):
        glsl = js.to_glsl(shader, dialect=dialect)
        gl = draw_gl(glsl, mesh, cam, SIZE, textures=kw.get("textures"), time=time,
                     background=bg)  # fmt: skip
        err = np.abs(ours - gl).max(-1)
        bad = err > TOL
        off = err[~edges].max() if (~edges).any() else 0.0
        print(f"{name} {options} t={time} {dialect}: max {err.max():.2e}, off-edge max "
              f"{off:.2e}, > {TOL}: {bad.mean():.2%}")  # fmt: skip
        assert np.all(np.isfinite(gl))
        assert bad.mean() <= FRACTION, (dialect, bad.mean())
        assert not np.any(bad & ~edges), (dialect, np.argwhere(bad & ~edges))
        # something other than the background was drawn
        assert np.abs(gl - bg).max(-1).mean() > 1e-3


def test_webgl2_source_has_es_header_and_precision():
    glsl = js.to_glsl(effects.get("cel-shading"), dialect="webgl2")
    for src in (glsl.vertex, glsl.fragment):
        assert src.startswith("#version 300 es\n")
        assert "precision highp float;" in src
    assert "noperspective" not in glsl.vertex + glsl.fragment
    g330 = js.to_glsl(effects.get("cel-shading"), dialect="330")
    assert g330.vertex.startswith("#version 330 core")


def test_one_statement_per_instruction_and_table():
    shader = effects.get("cel-shading")
    glsl = js.to_glsl(shader, dialect="330")
    prog = shader.program
    stmts = sum(line.lstrip().startswith(("float t", "vec")) and " t" in line.split("=")[0]
                for line in (glsl.vertex + glsl.fragment).splitlines())  # fmt: skip
    assert stmts == glsl.instructions["vertex"] + glsl.instructions["fragment"]
    assert stmts <= len(prog.instrs)
    table = json.loads(glsl.to_json())
    params = {u["parameter"]: u for u in table["uniforms"] if u["kind"] == "parameter"}
    assert set(params) == set(shader.parameters)
    assert params["levels"]["integer"] and params["levels"]["default"] == [6.0]
    assert params["light_direction"]["type"] == "vec3"
    built = {u["builtin"]: u for u in table["uniforms"] if u["kind"] == "builtin"}
    assert built["local_to_screen_matrix"]["computed"] == "P @ V @ M"
    assert [a["component"] for a in table["attributes"]] == ["XYZ", "NORMAL"]
    assert [a["location"] for a in table["attributes"]] == [0, 1]


def test_uniform_values_follow_render_builtins():
    shader = effects.get("waves")
    glsl = js.to_glsl(shader, dialect="webgl2")
    cam = js.Camera.look_at(eye=(1.0, 2.0, 3.0))
    vals = glsl.uniform_values(cam, {"ambient": 0.5}, time=2.0, size=(40, 30))
    m = np.asarray(cam.projection_matrix() @ cam.view_matrix())
    # a GL mat4 reads the flat array column-major: its columns are the matrix's columns
    assert np.allclose(vals["u_local_to_screen_matrix"].reshape(4, 4).T, m, atol=1e-6)
    assert vals["p_ambient"][0] == 0.5 and vals["u_time"][0] == 2.0
    assert vals["p_direction"].shape == (8,)  # the per-wave (4, 2) array, flat
    assert "uniform float p_direction[8];" in glsl.vertex


def test_wireframe_mesh_is_deindexed_with_barycentrics():
    glsl = js.to_glsl(effects.get("wireframe"), dialect="webgl2")
    mesh = js.meshes.icosphere(1)
    arrays = js.glsl_mesh(glsl, mesh)
    t = mesh.num_triangles
    assert glsl.deindex and arrays.deindexed
    assert arrays.indices.shape == (t, 3) and arrays.indices.max() == 3 * t - 1
    bary = arrays.attributes["a_js_bary"]
    assert bary.shape == (3 * t, 3) and np.array_equal(bary[:3], np.eye(3))
    xyz = arrays.attributes["a_XYZ"]
    assert np.allclose(
        xyz[:, :3], np.asarray(mesh.positions)[np.asarray(mesh.triangles).reshape(-1)]
    )
    assert np.all(xyz[:, 3] == 1.0)  # vertex_position's w, padded as jaxshade pads it
    assert "v_js_bary * gl_FragCoord.w" in glsl.fragment  # ES: window-linear emulated


def test_spritesheet_sampler_table():
    glsl = js.to_glsl(effects.get("spritesheet"), dialect="webgl2")
    (s,) = glsl.samplers
    assert (s.texture, s.filter, s.mip, s.wrap) == ("diffuseMap", "linear", "linear", "clamp")
    assert (s.gl_min_filter, s.gl_mag_filter, s.gl_wrap) == (
        "LINEAR_MIPMAP_LINEAR", "LINEAR", "CLAMP_TO_EDGE")  # fmt: skip
    levels = glsl.texture_levels({"diffuseMap": np.zeros((8, 4, 3), np.float32)})[s.name]
    assert [lv.shape for lv in levels] == [(8, 4, 4), (4, 2, 4), (2, 1, 4), (1, 1, 4)]
    assert glsl.states["blending"] == ["source_alpha", "one"] and not glsl.states["depth_write"]


@pytest.mark.parametrize("name", sorted(MULTI_PASS))
def test_multipass_effects_raise_the_documented_error(name):
    shader = effects.get(name)
    with pytest.raises(GLSLExportError, match="is a multi-pass effect .* pass_only=True"):
        js.to_glsl(shader)
    for dialect in ("330", "webgl2"):
        glsl = js.to_glsl(shader, dialect=dialect, pass_only=True)  # its own pass alone
        assert "void main()" in glsl.fragment
        if REASON is None:  # and it compiles
            get_context().program(
                vertex_shader=glsl.vertex, fragment_shader=glsl.fragment
            ).release()


def test_unknown_dialect_and_array_arithmetic_raise():
    with pytest.raises(GLSLExportError, match="unknown GLSL dialect 'gles2'; valid dialects: "
                       "webgl2, 330"):  # fmt: skip
        js.to_glsl(effects.get("cel-shading"), dialect="gles2")

    class ArrayMath(js.Shader):
        def output_position(self):
            return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

        def output_color(self):
            a = self.param("weights", (0.1, 0.2, 0.3, 0.4, 0.5))
            b = self.multiply(a, 2.0)  # arithmetic on a float[5]: no GLSL type
            return self.float4(b[0], b[1], b[2], 1.0)

    with pytest.raises(GLSLExportError, match=r"ArrayMath: `multiply` on a 5-component value"):
        js.to_glsl(ArrayMath())


def test_cli_export_writes_sources_and_table(tmp_path, capsys):
    from jaxshade._cli import main

    out = tmp_path / "glsl"
    assert main(["export", "wireframe", "--glsl", str(out), "--dialect", "330"]) == 0
    assert (out / "vertex.glsl").read_text().startswith("#version 330 core")
    assert "js_edge_distance" in (out / "fragment.glsl").read_text()
    table = json.loads((out / "uniforms.json").read_text())
    assert table["dialect"] == "330" and table["deindex"] is True
    assert main(["export", "portal", "--glsl", str(out)]) == 2
    assert "multi-pass" in capsys.readouterr().err
    assert main(["export", "wirefram", "--glsl", str(out)]) == 2


class EveryOp(js.Shader):
    """Every operation of the DSL's vocabulary, each in a safe domain, summed into the
    colour channels with small weights (a wrong lowering shows in the sums)."""

    culling = "none"

    def output_position(self):
        uv = self.vertex_uv
        self._uv = uv
        m = self.param("m4", tuple(np.eye(4).reshape(-1) * 0.5 + 0.01 * np.arange(16)))
        self._vp = self.multiply4x4(self.vertex_position, m)  # a mat4 parameter
        self._idx = self.divide(self.vertex_index, 4.0)
        self._n3 = self.multiply3x3(self.vertex_normal, self.local_to_world_matrix)
        p = self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)
        self._flat_uv = uv  # interpolated window-linear below
        return p

    def output_color(self):
        s = self
        uv = s.interpolate(s._uv)
        luv = s.interpolate(s._flat_uv, perspective=False)
        u, v = uv.x, uv.y
        x = s.add(s.multiply(u, 1.7), 0.2)  # in [0.2, 1.9]
        y = s.add(s.multiply(v, 0.8), 0.1)  # in [0.1, 0.9]
        arr = s.param("arr", (0.3, -0.7, 1.1, 0.25, 2.0))
        k = s.param("k", 3.0)
        g1 = [
            s.negate(x), s.reciprocal(x), s.fractional(s.multiply(x, 3.3)),
            s.floor(s.multiply(x, 2.2)), s.ceil(s.multiply(y, 2.2)), s.absolute(s.subtract(y, 0.5)),
            s.sign(s.subtract(u, 0.5)), s.saturate(s.multiply(x, 0.7)), s.exp(y), s.exp2(y),
            s.log(x), s.log2(x), s.sqrt(x), s.rsqrt(x), s.sin(x), s.cos(x), s.tan(y),
            s.asin(y), s.acos(y), s.atan(x), s.logical_not(s.floor(y)),
        ]  # fmt: skip
        g2 = [
            s.min(x, y, 0.6), s.max(x, y), s.power(x, k), s.power(s.negate(x), 2.0),
            s.modulo(x, 0.7), s.atan2(y, s.subtract(x, 1.0)), s.less_than(x, 1.0),
            s.greater_equal(y, 0.5), s.greater_than(x, y), s.less_equal(x, 1.2),
            s.equal(s.floor(s.multiply(x, 2.0)), 2.0), s.not_equal(s.floor(y), 0.0),
            s.logical_and(s.floor(x), s.floor(s.multiply(y, 2.0))),
            s.logical_or(s.floor(x), 0.0), s.clamp(x, 0.5, y), s.mix(x, y, 0.3),
            s.smoothstep(0.2, 1.5, x), s.linstep(0.0, 2.0, x), s.ternary(s.less_than(u, 0.3), x, y),
        ]  # fmt: skip
        a3 = s.float3(x, y, 0.5)
        b3 = s.float3(y, 0.25, x)
        n3 = s.interpolate(s._n3)
        vp = s.interpolate(s._vp)
        q = s.float4(a3, 1.0)
        q.yz = s.float2(0.3, y)  # overwrite
        g3 = [
            s.dot_product2(a3, b3), s.dot_product3(a3, b3), s.dot_product4(q, vp),
            s.cross_product(a3, b3).x, s.normalize(b3).y, s.length(a3), s.reflect(a3, b3).z,
            s.multiply3x3(a3, s.world_to_local_matrix).y, s.length(n3),
            s.unpack(s.pack(s.multiply(y, 0.9))), s.float1(s.float2(x, 3.0)),
            arr[1], s.multiply(arr[2], arr[4]), s.interpolate(s._idx),
            s.divide(s.fragment_position.x, s.viewport_size.x), s.camera_local_position.z,
            s.multiply(s.time, 0.1), s.normalize(x), s.sign(s.negate(luv.y)), luv.x,
        ]  # fmt: skip
        t = s.sample_texture("tex", s.multiply(uv, 1.5), "nearest", "none", "repeat")
        t2 = s.sample_texture("tex", uv, "linear", "nearest", "clamp")
        s.kill(s.subtract(u, 0.2))  # a strip of the plane is discarded

        def total(terms):
            out = terms[0]
            for term in terms[1:]:
                out = s.add(out, term)
            return out

        r = s.add(0.5, s.multiply(0.01, total(g1)))
        g = s.add(0.5, s.multiply(0.01, total(g2)))
        b = s.add(0.5, s.multiply(0.01, total(g3)))
        return s.float4(r, g, b, s.add(s.multiply(t.x, 0.5), s.multiply(t2.y, 0.5)))


@needs_gl
def test_every_operation_matches_render():
    shader = EveryOp()
    ops_used = {ins.op for ins in shader.program.instrs}
    from jaxshade._glsl import SUPPORTED_OPS

    assert ops_used <= SUPPORTED_OPS
    mesh = js.meshes.plane(3, 3, size=(1.6, 1.6))
    cam = js.Camera.look_at(eye=(0.4, -0.5, 3.0), up=(0.0, 1.0, 0.0))
    rng = np.random.default_rng(0)
    tex = {"tex": rng.uniform(0, 1, (8, 8, 4)).astype(np.float32)}
    ours = np.asarray(js.render(shader, mesh, cam, SIZE, textures=tex, antialias=False,
                                time=1.5))  # fmt: skip
    for dialect in ("330", "webgl2"):
        glsl = js.to_glsl(shader, dialect=dialect)
        gl = draw_gl(glsl, mesh, cam, SIZE, textures=tex, time=1.5)
        err = np.abs(ours - gl).max(-1)
        print(dialect, np.sort(err.reshape(-1))[-8:])
        # measured on llvmpipe: at most 4e-6 anywhere (kill boundary and silhouette too)
        assert np.mean(err > 1e-3) < 0.02, dialect
        assert np.mean(err > 0.05) < 0.01, dialect
