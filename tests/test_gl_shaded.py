"""One shaded scene against a real GPU pipeline: OpenGL (Mesa llvmpipe) through moderngl.

The same mesh, camera and per-pixel Lambert shading, written once in jaxshade's DSL and
once in GLSL. Tolerance: the mean absolute difference over pixels covered by both must
stay below 2e-3, and 99% of those pixels within 1e-2 (the remaining ones are silhouette
and fill-rule pixels, where llvmpipe's 1/256-pixel snapping differs from jaxshade's 1/16).
"""

import numpy as np
import pytest
from gl_reference import gl_unavailable_reason, render_gl
from shaders import Lambert

import jaxshade as js


REASON = gl_unavailable_reason()

GLSL = """
vec3 n = normalize(v_attr0.xyz);
vec3 l = normalize(vec3(1.0, -1.0, -1.0));
float lam = clamp(-dot(l, n), 0.0, 1.0);
frag_color = vec4(vec3(1.0, 0.8, 0.6) * (lam + 0.1), 1.0);
"""


@pytest.mark.skipif(REASON is not None, reason=str(REASON))
def test_lambert_scene_matches_opengl():
    size = (48, 48)
    mesh = js.meshes.torus()
    cam = js.Camera.look_at(eye=(0.5, 1.8, 2.2))
    clip = np.asarray(js.evaluate_vertices(Lambert(), mesh, cam)["position"])
    gl = render_gl(clip, np.asarray(mesh.triangles), size, np.asarray(mesh.normals), GLSL)
    ours = np.asarray(js.render(Lambert(), mesh, cam, size, antialias=False))
    both = (gl[..., 3] > 0) & (np.abs(ours - [0, 0, 0, 1]).max(-1) > 0)
    assert both.mean() > 0.25
    err = np.abs(ours[..., :3] - gl[..., :3]).max(-1)[both]
    assert err.mean() < 2e-3
    assert np.mean(err < 1e-2) > 0.99
