"""The effects (`jaxshade.effects`): registry, protocol, and each seed shader against an
independent NumPy evaluation of its formula.

Pixel-exact checks use `antialias=False` and the NumPy reference rasterizer of
tests/reference.py for coverage and perspective-correct barycentrics; pixels within 1/8
pixel of an edge (where a correct rasterizer may differ) are left out.

Renders are 32x32 (one 16x16 antialiased render) and reuse compiled draws: a draw is
compiled once per shader structure, image size and mesh shape, so the tests share meshes.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from reference import edge_mask, rasterize_ref

import jaxshade as js
from jaxshade import effects


SIZE = (32, 32)
SEED_EFFECTS = ("cel-shading", "vertex-color", "waves", "wireframe")


def render(shader, mesh, camera, **kwargs):
    return np.asarray(js.render(shader, mesh, camera, size=SIZE, antialias=False, **kwargs))


def clip_positions(points, camera, transform=None):
    """(V, 3) object points -> (V, 4) float64 clip positions through `camera`."""
    m = np.asarray(camera.world_to_clip(), np.float64)
    if transform is not None:
        m = m @ np.asarray(transform, np.float64)
    p = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], axis=1)
    return p @ m.T


def interior(clip, tri, culling="back", size=SIZE):
    """Reference rasterization and the covered pixels away from every edge."""
    ref = rasterize_ref(clip, tri, size, culling)
    ok = (ref.tri_id >= 0) & ~edge_mask(clip, tri, size, culling)
    return ref, ok


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# -- registry ------------------------------------------------------------------------------


def test_names_sorted_and_complete():
    names = effects.names()
    assert names == sorted(names)
    assert set(SEED_EFFECTS) <= set(names)


def test_get_returns_fresh_instances_with_options():
    classes = {
        "vertex-color": effects.VertexColor,
        "cel-shading": effects.CelShading,
        "wireframe": effects.Wireframe,
        "waves": effects.Waves,
    }
    for name, cls in classes.items():
        shader = effects.get(name)
        assert type(shader) is cls and isinstance(shader, js.Shader)
        assert effects.get(name) is not shader
        assert effects.get_class(name) is cls
    assert effects.get("wireframe", method="minko").method == "minko"
    assert effects.get("waves", kinds=("circular",)).kinds == ("circular",)


def test_unknown_effect_lists_valid_names():
    valid = ", ".join(effects.names())
    with pytest.raises(ValueError, match=rf"^unknown effect 'nope'; valid effects: {valid}$"):
        effects.get("nope")
    with pytest.raises(ValueError, match=r"unknown effect 'teapot'; valid effects: cel-shading"):
        effects.get_class("teapot")


def test_unknown_option():
    with pytest.raises(
        ValueError,
        match=r"effect 'cel-shading' does not take option\(s\) method; its options: "
        r"\(none\)",
    ):
        effects.get("cel-shading", method="minko")
    with pytest.raises(
        ValueError, match=r"effect 'wireframe' does not take option\(s\) kinds; its options: method"
    ):
        effects.get("wireframe", kinds=())


def test_effect_option_errors():
    with pytest.raises(
        ValueError, match=r"Wireframe: `method` must be 'window' or 'minko', got 'x'"
    ):
        effects.get("wireframe", method="x")
    msg = r"Waves: `kinds` must be a non-empty sequence of 'directional' / 'circular', got "
    with pytest.raises(ValueError, match=msg + r"\('spiral',\)"):
        effects.Waves(kinds=("spiral",))
    with pytest.raises(ValueError, match=msg + r"\(\)"):
        effects.Waves(kinds=())


def test_register(monkeypatch):
    registry = effects._registry
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))

    class Flat(effects.Effect):
        description = "a flat colour"

        def output_position(self):
            return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

        def output_color(self):
            return self.float4(self.param("color", (1.0, 0.0, 0.0, 1.0)))

    assert effects.register("flat", Flat) is Flat
    effects.register("flat", Flat)  # the same class again: a no-op
    assert "flat" in effects.names() and effects.get("flat").parameters == {
        "color": (1.0, 0.0, 0.0, 1.0)
    }
    with pytest.raises(ValueError, match=r"effect name 'flat' is already registered for .*Flat"):
        effects.register("flat", effects.VertexColor)
    with pytest.raises(ValueError, match=r"effect name must be a non-empty str without spaces"):
        effects.register(" flat ", Flat)
    with pytest.raises(TypeError, match=r"effect 'num': expected a jaxshade.Shader subclass"):
        effects.register("num", int)

    class Bare(js.Shader):
        pass

    with pytest.raises(
        TypeError,
        match=r"effect 'bare': Bare lacks default_mesh, default_camera, prepare_mesh, "
        r"render_kwargs, description; subclass jaxshade.effects.Effect",
    ):
        effects.register("bare", Bare)


# -- the effect protocol and default renders ------------------------------------------------


VARIANTS = [
    ("vertex-color", {}),
    ("cel-shading", {}),
    ("wireframe", {}),
    ("wireframe", {"method": "minko"}),
    ("waves", {}),
]


@pytest.mark.parametrize(("name", "options"), VARIANTS)
def test_default_scene_renders(name, options):
    shader = effects.get(name, **options)
    assert shader.description and "\n" not in shader.description
    assert shader.default_camera(aspect=2.0).aspect == pytest.approx(2.0)
    kwargs = shader.render_kwargs()
    assert isinstance(kwargs, dict)
    mesh = shader.prepare_mesh(shader.default_mesh())
    assert isinstance(mesh, js.Mesh)
    img = np.asarray(
        js.render(shader, mesh, shader.default_camera(), size=SIZE, antialias=False, **kwargs)
    )
    assert img.shape == (32, 32, 4) and np.all(np.isfinite(img))
    bg = np.asarray(kwargs.get("background", (0.0, 0.0, 0.0, 1.0)))
    assert np.any(np.abs(img - bg).max(axis=-1) > 0.05)  # something was drawn


def test_antialiased_16x16_render():
    shader = effects.get("vertex-color")
    img = np.asarray(js.render(shader, shader.default_mesh(), size=(16, 16)))
    assert img.shape == (16, 16, 4) and np.all(np.isfinite(img))


def test_parameters_have_the_seed_defaults():
    cel = effects.get("cel-shading").parameters
    assert cel == {
        "thickness": 0.04,
        "levels": 6,
        "light_direction": (1.0, -1.0, 0.0),
        "ambient": 0.2,
        "diffuse_color": (1.0, 1.0, 1.0, 1.0),
    }
    assert type(cel["levels"]) is int
    assert effects.get("cel-shading").parameter_info["levels"].integer
    assert effects.get("vertex-color").parameters == {}
    colors = {"wire_color": (1.0, 1.0, 1.0, 1.0), "surface_color": (0.05, 0.05, 0.1, 1.0)}
    assert effects.get("wireframe").parameters == {"wire_width": 1.0, **colors}
    assert effects.get("wireframe", method="minko").parameters == {"thickness": 20.0, **colors}
    waves = effects.get("waves").parameters
    assert {k: waves[k] for k in ("amplitude", "wavelength", "speed", "steepness")} == {
        "amplitude": (0.03, 0.0087, 0.0156, 0.0144),
        "wavelength": (1.0, 0.885, 0.657, 0.659),
        "speed": (0.8, 0.75, 0.65, 0.6),
        "steepness": (2.0, 1.0, 1.0, 2.0),
    }
    assert waves["direction"] == (1.0, 0.0, 0.1, 0.8, 0.4, -0.2, -2.5, 2.5)
    assert effects.get("waves").parameter_info["direction"].shape == (4, 2)
    assert {"light_direction", "deep_color", "shallow_color", "specular"} <= set(waves)
    # N waves -> arrays of N (N x 2 for direction)
    two = effects.get("waves", kinds=("circular", "directional")).parameters
    assert two["amplitude"] == (0.0144, 0.03) and len(two["direction"]) == 4


# -- vertex-color ---------------------------------------------------------------------------


def _rgb_streams():
    """The seed's triangle filled in the tutorial's three styles."""
    fmt = js.VertexFormat(js.VertexComponent.XY, js.VertexComponent.RGB)
    data = [(0.0, 0.5, 1.0, 0.0, 0.0), (-0.5, -0.5, 0.0, 1.0, 0.0), (0.5, -0.5, 0.0, 0.0, 1.0)]
    inline = js.VertexStream(fmt)
    vertices = js.VertexIterator(inline)
    for i, (x, y, r, g, b) in enumerate(data):
        vertices[i] = {"x": x, "y": y, "r": r, "g": g, "b": b}
    dynamic = js.VertexStream(fmt)
    vertices = js.VertexIterator(dynamic)
    for i, row in enumerate(data):
        for field, value in zip("xyrgb", row, strict=True):
            setattr(vertices[i], field, value)
    fast = js.VertexStream(fmt)
    fast.push(*[v for row in data for v in row])
    return inline, dynamic, fast


def test_vertex_color_stream_styles_are_equivalent():
    streams = _rgb_streams()
    default = effects.VertexColor().default_mesh()
    for s in streams:
        np.testing.assert_array_equal(s.data, streams[0].data)
        mesh = js.Mesh.from_streams(s)
        np.testing.assert_array_equal(mesh.positions, default.positions)
        np.testing.assert_array_equal(mesh.colors, default.colors)
        np.testing.assert_array_equal(mesh.triangles, default.triangles)
    np.testing.assert_array_equal(default.positions[:, :2], [[0, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    np.testing.assert_array_equal(default.colors, np.eye(3))


def test_vertex_color_pixels_are_barycentric_mixes():
    shader = effects.get("vertex-color")
    mesh = shader.default_mesh()
    img = render(shader, mesh, None)
    clip = np.concatenate([mesh.positions[:, :2], np.zeros((3, 1)), np.ones((3, 1))], axis=1)
    ref, ok = interior(clip, mesh.triangles)
    assert ok.sum() > 100
    expected = ref.bary[ok] @ np.asarray(mesh.colors, np.float64)
    np.testing.assert_allclose(img[ok][:, :3], expected, atol=1e-5)
    np.testing.assert_allclose(img[ok][:, 3], 1.0)
    np.testing.assert_array_equal(
        img[ref.tri_id < 0], [[0.0, 0.0, 0.0, 1.0]] * (ref.tri_id < 0).sum()
    )


# -- cel-shading ----------------------------------------------------------------------------

CEL_MESH = js.meshes.icosphere(2)
CEL_CAMERA = js.Camera.look_at(eye=(0.0, 0.0, 3.0))
MAGENTA = (1.0, 0.0, 1.0, 1.0)  # a background distinct from the black outline


def cel_reference(p):
    """NumPy evaluation of the seed's CelShadingShader on CEL_MESH: (clip, isEdge)."""
    pos = np.asarray(CEL_MESH.positions, np.float64)
    nrm = np.asarray(CEL_MESH.normals, np.float64)
    eye = np.asarray(CEL_CAMERA.eye, np.float64)
    eye_to_vertex = normalize(pos - eye)
    is_edge = (-0.05 < np.sum(nrm * eye_to_vertex, axis=1)).astype(np.float64)
    displaced = pos + is_edge[:, None] * nrm * p["thickness"]
    return clip_positions(displaced, CEL_CAMERA), is_edge


@pytest.mark.parametrize(
    "params",
    [
        {},
        {"levels": 3, "ambient": 0.1, "light direction": (-0.5, -1.0, -1.0)},
        {"thickness": 0.1, "diffuse color": (0.9, 0.9, 1.0, 0.5)},
    ],
)
def test_cel_matches_numpy_seed_formula(params):
    p = {"thickness": 0.04, "levels": 6, "light direction": (1.0, -1.0, 0.0), "ambient": 0.2}
    p |= {"diffuse color": (1.0, 1.0, 1.0, 1.0)} | params
    shader = effects.get("cel-shading")
    img = render(shader, CEL_MESH, CEL_CAMERA, params=params, background=MAGENTA)
    clip, is_edge = cel_reference(p)
    ref, ok = interior(clip, CEL_MESH.triangles)
    tri = np.asarray(CEL_MESH.triangles)[ref.tri_id[ok]]  # (n, 3) vertex ids
    b = ref.bary[ok].astype(np.float64)
    nrm = np.asarray(CEL_MESH.normals, np.float64)
    n = normalize(np.einsum("ni,nik->nk", b, nrm[tri]))
    light = normalize(np.asarray(p["light direction"], np.float64))
    lam = np.clip(-(n @ light), 0.0, 1.0)
    edge = np.sum(b * is_edge[tri], axis=1)
    outline = (edge < 0.1).astype(np.float64)
    levels = p["levels"]
    expected = (np.floor(levels * lam) / levels + p["ambient"]) * outline
    diffuse = np.asarray(p["diffuse color"])
    # leave out the pixels where a float rounding could flip a band or the outline
    x = levels * lam
    safe = (np.abs(x - np.round(x)) > 1e-3) & (np.abs(edge - 0.1) > 1e-3)
    assert safe.sum() > 150 and outline[safe].min() == 0.0 and outline[safe].max() == 1.0
    np.testing.assert_allclose(
        img[ok][safe][:, :3], expected[safe, None] * diffuse[:3], atol=1e-5, rtol=0
    )
    np.testing.assert_allclose(img[ok][:, 3], diffuse[3])


def _covered(img, bg=MAGENTA):
    return np.abs(img - np.asarray(bg, np.float32)).max(axis=-1) > 1e-6


def test_cel_colours_are_the_quantised_levels():
    shader = effects.get("cel-shading")
    for levels in (6, 3):
        img = render(shader, CEL_MESH, CEL_CAMERA, params={"levels": levels}, background=MAGENTA)
        rgb = img[_covered(img)][:, :3]
        np.testing.assert_allclose(rgb, np.repeat(rgb[:, :1], 3, axis=1), atol=1e-6)  # white
        allowed = np.concatenate([np.arange(levels + 1) / levels + 0.2, [0.0]])
        distance = np.abs(rgb[:, 0, None] - allowed[None, :]).min(axis=1)
        assert distance.max() < 1e-6
        found = {int(k) for k in np.round((rgb[rgb[:, 0] > 0, 0] - 0.2) * levels)}
        assert len(found) >= levels - 1  # most bands appear on the sphere
        if levels == 6:
            six = img
    assert np.abs(six - img).max() > 0.1  # `levels` changes the bands


def test_cel_thickness_grows_a_black_outline():
    shader = effects.get("cel-shading")
    counts, images = [], []
    for thickness in (0.0, 0.04, 0.15):
        img = render(
            shader, CEL_MESH, CEL_CAMERA, params={"thickness": thickness}, background=MAGENTA
        )
        counts.append(_covered(img).sum())
        images.append(img)
    assert counts[0] < counts[1] < counts[2]
    ring = _covered(images[2]) & ~_covered(images[0])  # covered only thanks to the outline
    assert ring.sum() > 20
    # the pixels outside the plain silhouette are the outline: black (but for a few pixels
    # where a stretched triangle's interpolated isEdge stays below the 0.1 threshold)
    black = np.all(images[2][ring] == [0.0, 0.0, 0.0, 1.0], axis=-1)
    assert black.mean() > 0.95


# -- wireframe ------------------------------------------------------------------------------


@pytest.mark.parametrize("wire_width", [1.0, 2.5])
def test_wireframe_window_intensity(wire_width):
    shader = effects.get("wireframe")
    mesh = js.meshes.cube(1.2)  # big faces: pixels up to several pixels from an edge
    camera = js.Camera.look_at(eye=(1.6, 1.3, 2.4))
    params = {} if wire_width == 1.0 else {"wire width": wire_width}
    img = render(shader, mesh, camera, params=params)
    clip = clip_positions(mesh.positions, camera)
    ref, ok = interior(clip, mesh.triangles, culling="none")
    rows, cols = np.nonzero(ok)
    corners = np.asarray(mesh.triangles)[ref.tri_id[ok]]  # (n, 3)
    xw = (clip[:, 0] / clip[:, 3] + 1) / 2 * SIZE[0]
    yw = (1 - clip[:, 1] / clip[:, 3]) / 2 * SIZE[1]
    px, py = cols + 0.5, rows + 0.5
    dists = []
    for i in range(3):  # edge j -> k of the projected triangle
        j, k = corners[:, (i + 1) % 3], corners[:, (i + 2) % 3]
        ex, ey = xw[k] - xw[j], yw[k] - yw[j]
        dists.append(np.abs(ex * (py - yw[j]) - ey * (px - xw[j])) / np.hypot(ex, ey))
    d = np.min(dists, axis=0)
    intensity = np.exp2(-2.0 * (d / wire_width) ** 2)
    assert np.sum((intensity > 0.05) & (intensity < 0.95)) > 20  # the lines' soft profile
    assert np.sum(intensity < 0.05) > (20 if wire_width == 1.0 else 0)  # surface in between
    wire, surface = np.ones(4), np.array([0.05, 0.05, 0.1, 1.0])
    expected = intensity[:, None] * wire + (1 - intensity[:, None]) * surface
    np.testing.assert_allclose(img[ok], expected, atol=2e-5, rtol=0)


def test_wireframe_culling_is_none():
    assert effects.Wireframe.culling == "none" and effects.get("cel-shading").culling == "back"


def test_minko_weights_on_a_known_triangle():
    positions = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    weights = effects.wireframe_weights(positions, np.array([[0, 1, 2]]))
    d0 = 2 / math.sqrt(5)  # v0 to the line x/2 + y = 1
    np.testing.assert_allclose(weights, [[0, 0, d0], [0, 2.0, 0], [1.0, 0, 0]], rtol=1e-6)
    # a degenerate triangle gives zero altitudes, not NaN
    flat = effects.wireframe_weights(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    np.testing.assert_array_equal(flat, np.zeros((3, 3)))
    # JAX in, JAX out
    jw = effects.wireframe_weights(jnp.asarray(positions), jnp.asarray([[0, 1, 2]]))
    np.testing.assert_allclose(np.asarray(jw), weights, rtol=1e-6)


def test_minko_prepare_mesh_and_vertex_weights():
    shader = effects.get("wireframe", method="minko")
    quad = js.meshes.quad(2.0)  # 4 vertices, 2 triangles
    assert effects.get("wireframe").prepare_mesh(quad) is quad
    mesh = shader.prepare_mesh(quad)
    assert mesh.num_vertices == 6 and mesh.num_triangles == 2
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [3, 4, 5]])
    w = np.asarray(mesh.attributes["w1_w2_w3"])
    # the two halves of a 2 x 2 square: altitudes sqrt(2) to the diagonal, 2 to the sides
    np.testing.assert_allclose(np.sort(w.max(axis=1)), [math.sqrt(2)] * 2 + [2.0] * 4, rtol=1e-6)
    assert np.all(np.count_nonzero(w, axis=1) == 1)
    # vertex stage: weight = w * (2000 - 50 thickness) / |eye - world| * x-scale
    camera = js.Camera.look_at(eye=(0.5, 1.0, 4.0))
    transform = np.diag([2.0, 2.0, 2.0, 1.0])
    out = js.evaluate_vertices(
        shader, mesh, camera, params={"thickness": 10.0}, transform=transform
    )
    world = np.asarray(mesh.positions, np.float64) * 2.0
    dist = np.linalg.norm(world - np.asarray(camera.eye, np.float64), axis=1)
    expected = w * (2000 - 50 * 10.0) / dist[:, None] * 2.0
    np.testing.assert_allclose(np.asarray(out["varyings"]), expected, rtol=1e-5)
    np.testing.assert_allclose(
        np.asarray(out["position"]), clip_positions(mesh.positions, camera, transform), atol=1e-5
    )


# -- waves ----------------------------------------------------------------------------------

WAVE_MESH = js.meshes.plane(6, 6, size=(4.0, 4.0))


def gerstner_reference(xy, kinds, p, t):
    """NumPy GPU Gems Eq. 9 (positions) and Eqs. 10-11 (B, T) at points `xy` (n, 2)."""
    n = len(xy)
    pos = np.concatenate([xy, np.zeros((n, 1))], axis=1)
    binormal = np.tile([1.0, 0.0, 0.0], (n, 1))
    tangent = np.tile([0.0, 1.0, 0.0], (n, 1))
    origin = np.asarray(p["direction"], np.float64).reshape(-1, 2)
    for i, kind in enumerate(kinds):
        a, q = p["amplitude"][i], p["steepness"][i]
        w = 2 * np.pi / p["wavelength"][i]
        phi = p["speed"][i] * w
        if kind == "directional":
            d = np.tile(normalize(origin[i]), (n, 1))
            theta = w * (xy @ d[0]) + phi * t
        else:
            rel = xy - origin[i]
            d = normalize(rel)
            theta = w * np.linalg.norm(rel, axis=1) + phi * t
        s, c = np.sin(theta), np.cos(theta)
        pos += np.stack([q * a * d[:, 0] * c, q * a * d[:, 1] * c, a * s], axis=1)
        wa = w * a
        binormal += np.stack(
            [-q * d[:, 0] ** 2 * wa * s, -q * d[:, 0] * d[:, 1] * wa * s, d[:, 0] * wa * c], 1
        )
        tangent += np.stack(
            [-q * d[:, 0] * d[:, 1] * wa * s, -q * d[:, 1] ** 2 * wa * s, d[:, 1] * wa * c], 1
        )
    return pos, normalize(np.cross(binormal, tangent))


def _wave_params(shader):
    return {k: np.asarray(v, np.float64) for k, v in shader.parameters.items()}


class NormalProbe(effects.Waves):
    """Waves whose only varying is the normal (so evaluate_vertices returns it)."""

    def output_color(self):
        return self.float4(self.interpolate(self._normal), 1.0)


@pytest.mark.parametrize(
    ("kinds", "params", "t"),
    [
        (effects.Waves.DEFAULT_KINDS, {}, 0.7),
        (("circular", "directional"), {"steepness": (0.5, 0.0), "direction": (1, -1, 2, 1)}, 2.0),
    ],
)
def test_waves_vertices_follow_gerstner(kinds, params, t):
    shader = effects.Waves(kinds=kinds)
    camera = shader.default_camera()
    p = _wave_params(shader) | {k: np.asarray(v, np.float64) for k, v in params.items()}
    out = js.evaluate_vertices(shader, WAVE_MESH, camera, params=params, time=t)
    xy = np.asarray(WAVE_MESH.positions[:, :2], np.float64)
    pos, normal = gerstner_reference(xy, kinds, p, t)
    assert np.abs(pos - np.asarray(WAVE_MESH.positions)).max() > 0.01  # really displaced
    np.testing.assert_allclose(
        np.asarray(out["position"]), clip_positions(pos, camera), rtol=1e-5, atol=2e-5
    )
    probe = NormalProbe(kinds=kinds)
    got = np.asarray(
        js.evaluate_vertices(probe, WAVE_MESH, camera, params=params, time=t)["varyings"]
    )
    np.testing.assert_allclose(got, normal, atol=2e-5)


def test_waves_normals_are_exact_for_directional_waves():
    """cross(B, T) equals the normal of the displaced surface (central differences)."""
    kinds = ("directional", "directional", "directional")
    p = _wave_params(effects.Waves(kinds=kinds))
    xy = np.random.default_rng(0).uniform(-2, 2, (20, 2))
    h = 1e-5
    dx = (
        gerstner_reference(xy + [h, 0], kinds, p, 0.3)[0]
        - gerstner_reference(xy - [h, 0], kinds, p, 0.3)[0]
    )
    dy = (
        gerstner_reference(xy + [0, h], kinds, p, 0.3)[0]
        - gerstner_reference(xy - [0, h], kinds, p, 0.3)[0]
    )
    _, normal = gerstner_reference(xy, kinds, p, 0.3)
    np.testing.assert_allclose(normalize(np.cross(dx, dy)), normal, atol=1e-6)


def test_waves_time_moves_the_image():
    shader = effects.get("waves")
    mesh, camera = shader.default_mesh(), shader.default_camera()
    a = render(shader, mesh, camera, time=0.0)
    b = render(shader, mesh, camera, time=0.5)
    assert np.abs(a - b).max() > 0.05


def test_waves_zero_amplitude_is_flat():
    shader = effects.get("waves")
    mesh, camera = shader.default_mesh(), shader.default_camera()
    zero = {"amplitude": (0.0, 0.0, 0.0, 0.0)}
    out = js.evaluate_vertices(shader, mesh, camera, params=zero, time=1.3)
    np.testing.assert_allclose(
        np.asarray(out["position"]), clip_positions(mesh.positions, camera), atol=1e-5
    )
    bg = shader.render_kwargs()["background"]
    img = render(shader, mesh, camera, params=zero | {"specular": 0.0}, time=1.3, background=bg)
    covered = _covered(img, bg)
    assert covered.sum() > 200
    rgb = img[covered]
    assert np.abs(rgb - rgb[0]).max() < 1e-5  # one flat colour: constant normal and height
    moved = render(shader, mesh, camera, params=zero | {"specular": 0.0}, background=bg)
    np.testing.assert_allclose(moved, img, atol=1e-6)
