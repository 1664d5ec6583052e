"""The default `render` against OpenGL (Mesa llvmpipe through moderngl), default settings.

`render`'s forward value is the aliased image a GPU draws (silhouette antialiasing shapes
derivatives only), so with no option at all it must match a real pipeline pixel for
pixel, up to what the two pipelines' snapping differs in: llvmpipe snaps vertices to
1/256 pixel and jaxshade to 1/16, so a pixel centre next to an edge, or where two
triangles nearly z-fight, may go to the other triangle. Scenes: the seed's RGB
triangle, a triangle soup (no shared vertex, so every edge is a silhouette), a crowded
stack of 60,000 triangles over a few pixels, and a shaded sphere.
"""

import numpy as np
import pytest
import reference as ref
from gl_reference import gl_unavailable_reason, render_gl
from shaders import Lambert

import jaxshade as js


REASON = gl_unavailable_reason()
GL_SKIP = pytest.mark.skipif(REASON is not None, reason=str(REASON))
BLACK = (0.0, 0.0, 0.0, 1.0)


class ClipColor(js.Shader):
    """Clip positions and RGBA colours straight from the mesh (a GPU's passthrough)."""

    def output_position(self):
        self._color = self.get_vertex_attribute("COLOR", 4)
        return self.float4(self.get_vertex_attribute("CLIP", 4))

    def output_color(self):
        return self.interpolate(self._color)


def _clip_mesh(pos, tri, colors):
    pos = np.asarray(pos, np.float32)
    return js.Mesh(pos[:, :3] / pos[:, 3:], tri,
                   attributes={"CLIP": pos, "COLOR": np.asarray(colors, np.float32)})  # fmt: skip


def _snapping(pos, tri, size, culling="back"):
    """(H, W) bool: pixels where two correct pipelines may differ (as in
    test_reference_self): centres within 1/8 pixel of an edge, z-fighting (a depth gap
    below 1e-4, snapped or not), and pixels whose winner depends on the snapping."""
    tolerated = ref.edge_mask(pos, tri, size, culling, dist=1 / 8)
    tolerated |= ref.zfight_mask(pos, tri, size, culling, eps=1e-4, subpixel=None)
    tolerated |= ref.zfight_mask(pos, tri, size, culling, eps=1e-4)
    exact = ref.rasterize_ref(pos, tri, size, culling, subpixel=None).tri_id
    return tolerated | (exact != ref.rasterize_ref(pos, tri, size, culling).tri_id)


@GL_SKIP
def test_seed_rgb_triangle_matches_opengl_exactly():
    size = (32, 32)
    mesh = js.meshes.triangle()
    shader = js.effects.get("vertex-color")
    ours = np.asarray(js.render(shader, mesh, None, size, background=BLACK))
    clip = np.asarray(js.evaluate_vertices(shader, mesh)["position"])
    gl = render_gl(clip, np.asarray(mesh.triangles), size, np.asarray(mesh.colors)[:, :3],
                   "frag_color = vec4(v_attr0.rgb, 1.0);", background=BLACK)  # fmt: skip
    diff = np.abs(ours - gl).max(-1)
    assert (gl[..., :3].max(-1) > 0).mean() > 0.1  # the triangle is there
    assert (diff > 1e-5).sum() == 0, np.argwhere(diff > 1e-5)[:8].tolist()


@GL_SKIP
def test_triangle_soup_matches_opengl_at_default_settings():
    # 512 triangles sharing no vertex index: every edge is a silhouette. With the old
    # blended forward 21.7% of the pixels differed from OpenGL.
    size = (48, 48)
    pos, tri = ref.random_soup(5, 512, size, z_range=(-0.9, 0.9), spread=6.0)
    rng = np.random.default_rng(0)
    colors = np.concatenate([rng.uniform(0.1, 1.0, (len(pos), 3)), np.ones((len(pos), 1))], 1)
    mesh = _clip_mesh(pos, tri, colors)
    ours = np.asarray(js.render(ClipColor(), mesh, None, size, background=BLACK))
    off = np.asarray(js.render(ClipColor(), mesh, None, size, background=BLACK, antialias=False))
    np.testing.assert_array_equal(ours, off)  # the default forward is the aliased image
    gl = render_gl(pos, tri, size, colors, "frag_color = v_attr0;", background=BLACK)
    differ = np.abs(ours - gl).max(-1) > 1e-4
    assert (ours[..., :3].max(-1) > 0).mean() > 0.5
    # Every differing pixel is a snapping one (centre within 1/16 pixel of an edge).
    assert not (differ & ~_snapping(pos, tri, size)).any(), np.argwhere(differ)[:8]
    assert differ.mean() < 0.01  # 0.7% here; 21.7% on the soup with the blend


@GL_SKIP
def test_crowded_stack_keeps_its_front_triangle_everywhere():
    # 60,000 triangles over the same few pixels: the front one (red, nearest) must show
    # on every pixel it covers, as on a GPU; the blended forward kept it on 73% of them.
    size = (16, 16)
    n = 60_000
    rng = np.random.default_rng(1)
    base = np.array([[-0.6, -0.5], [0.7, -0.4], [-0.1, 0.6]], np.float32)
    xy = base[None] + rng.normal(0, 0.05, (n, 3, 2)).astype(np.float32)
    z = np.linspace(-0.9, 0.9, n, dtype=np.float32)[:, None, None] * np.ones((1, 3, 1))
    pos = np.concatenate([xy, z, np.ones((n, 3, 1), np.float32)], -1).reshape(-1, 4)
    tri = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    colors = np.tile([0.0, 0.0, 1.0, 1.0], (3 * n, 1)).astype(np.float32)
    colors[:3] = [1.0, 0.0, 0.0, 1.0]  # triangle 0, the nearest
    mesh = _clip_mesh(pos, tri, colors)
    ours = np.asarray(js.render(ClipColor(), mesh, None, size, background=BLACK, culling="none"))
    gl = render_gl(pos, tri, size, colors, "frag_color = v_attr0;", culling="none",
                   background=BLACK)  # fmt: skip
    front = np.asarray(js.rasterize(pos[:3], tri[:1], size, culling="none").tri_id) == 0
    assert front.sum() >= 20
    red = np.tile([1.0, 0.0, 0.0, 1.0], (front.sum(), 1))
    np.testing.assert_allclose(ours[front], red, atol=1e-6)  # interpolated: 1 - 1 ulp
    differ = np.abs(ours - gl).max(-1) > 1e-4
    assert not (differ & ~ref.edge_mask(pos[:3], tri[:1], size, "none", dist=1 / 8)).any()


@GL_SKIP
def test_shaded_sphere_matches_opengl_at_default_settings():
    size = (48, 48)
    mesh = js.meshes.icosphere(2)
    cam = js.Camera.look_at(eye=(0.4, 0.5, 2.6))
    glsl = """
vec3 n = normalize(v_attr0.xyz);
vec3 l = normalize(vec3(1.0, -1.0, -1.0));
float lam = clamp(-dot(l, n), 0.0, 1.0);
frag_color = vec4(vec3(1.0, 0.8, 0.6) * (lam + 0.1), 1.0);
"""
    clip = np.asarray(js.evaluate_vertices(Lambert(), mesh, cam)["position"])
    gl = render_gl(clip, np.asarray(mesh.triangles), size, np.asarray(mesh.normals), glsl,
                   background=BLACK)  # fmt: skip
    ours = np.asarray(js.render(Lambert(), mesh, cam, size, background=BLACK))
    inside = (gl[..., :3].max(-1) > 0) | (ours[..., :3].max(-1) > 0)
    err = np.abs(ours - gl).max(-1)
    assert inside.mean() > 0.3
    # Coverage agrees but for snapping pixels (a blended outline would differ on every
    # silhouette pixel); shading to float32 accuracy but for those.
    snapping = _snapping(clip, np.asarray(mesh.triangles), size)
    cover_differs = (gl[..., :3].max(-1) > 0) != (ours[..., :3].max(-1) > 0)
    assert not (cover_differs & ~snapping).any(), np.argwhere(cover_differs & ~snapping)
    assert cover_differs.mean() < 0.005
    assert (err[inside & ~snapping] < 1e-3).all()
