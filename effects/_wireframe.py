"""`wireframe`: single-pass wireframe rendering ("Minko 2.0 New Feature: Wireframe Rendering").

Two methods (minko.md section 2.7):

* ``"window"`` (default): the single-pass method of Baerentzen, Nielsen, Gjøl and
  Larsen, "Shader-Based Wireframe Drawing" (2008), that the seed quotes: "the intensity
  of a fragment centered at p is computed based on the window space distances d1, d2,
  and d3 to the three edges of the triangle"; I(d) = exp2(-2 d^2) with d the smallest,
  and the colour I(d)·C_line + (1 - I(d))·C_face. jaxshade's fragment built-in
  `edge_distance` gives the three window-space distances in pixels directly, so no
  geometry pre-processing is needed.
* ``"minko"``: what Minko actually shipped (aerys/minko-effects@ceae967). Stage3D has no
  geometry shader, so the mesh is de-indexed on the CPU and given an extra stream of
  object-space altitudes (`minko_wireframe_mesh`); the vertex stage scales them by the
  inverse camera distance and the fragment stage uses I = 2^(-2 d^6).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxshade as js

from ._registry import Effect


__all__ = ["WEIGHTS", "Wireframe", "minko_wireframe_mesh", "wireframe_weights"]

WEIGHTS = js.VertexComponent.create(["w1", "w2", "w3"])
"""Minko's custom FLOAT_3 component of per-corner altitudes (component name "w1_w2_w3")."""

METHODS = ("window", "minko")


def wireframe_weights(positions: Any, triangles: Any) -> Any:
    """The (3T, 3) `WEIGHTS` stream of the de-indexed mesh (Minko's WireframeGeometry).

    For triangle (v0, v1, v2), with object-space altitudes

    - d0 = |(v0 - v1) x (v2 - v1)| / |v2 - v1|  (v0 to the edge v1 v2),
    - d1 = |(v1 - v0) x (v2 - v0)| / |v2 - v0|  (v1 to the edge v0 v2),
    - d2 = |(v2 - v1) x (v1 - v0)| / |v1 - v0|  (v2 to the edge v0 v1),

    corner 3t gets (0, 0, d0), corner 3t + 1 (0, d1, 0) and corner 3t + 2 (d2, 0, 0), so
    that the interpolated weights are the distances to the three edges. A zero-length
    edge gives an altitude of 0. NumPy in, NumPy out; JAX in, JAX out.
    """
    xp = jnp if isinstance(positions, jax.Array) or isinstance(triangles, jax.Array) else np
    p = xp.asarray(positions)
    tri = xp.asarray(triangles)
    v0, v1, v2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]

    def altitude(num_a, num_b, base):
        length = xp.linalg.norm(base, axis=1)
        area2 = xp.linalg.norm(xp.cross(num_a, num_b), axis=1)
        return xp.where(length > 0, area2 / xp.where(length > 0, length, 1.0), 0.0)

    d0 = altitude(v0 - v1, v2 - v1, v2 - v1)
    d1 = altitude(v1 - v0, v2 - v0, v2 - v0)
    d2 = altitude(v2 - v1, v1 - v0, v1 - v0)
    z = xp.zeros_like(d0)
    corners = xp.stack(
        [
            xp.stack([z, z, d0], axis=1),
            xp.stack([z, d1, z], axis=1),
            xp.stack([d2, z, z], axis=1),
        ],
        axis=1,
    )  # (T, 3 corners, 3)
    out = corners.reshape(-1, 3)
    return out.astype(np.float32) if xp is np else out


def minko_wireframe_mesh(mesh: js.Mesh) -> js.Mesh:
    """`mesh` de-indexed (3 vertices per triangle) with the `WEIGHTS` attribute added."""
    flat = mesh.deindexed()
    weights = wireframe_weights(mesh.positions, mesh.triangles)
    return flat.with_attributes(**{WEIGHTS.name: weights})


class Wireframe(Effect):
    """Single-pass wireframe: every triangle edge drawn as a smooth line over the surface.

    Args:
        method: ``"window"`` (default; Baerentzen et al., window-space distances in
            pixels) or ``"minko"`` (Minko's object-space altitudes, which needs
            `prepare_mesh`).

    Named parameters, both methods:

    - ``wire color`` (float4, (1, 1, 1, 1)): line colour C_l. Minko's WireframeStyle had
      "wireframe wire color" (default 0, i.e. the diffuse colour); white is jaxshade's
      choice so that the lines show on the default dark surface.
    - ``surface color`` (float4, (0.05, 0.05, 0.1, 1)): face colour C_f. Minko's default
      was 0x00000000 drawn with additive blending (a transparent surface); jaxshade
      draws opaque, so it picks a dark blue.

    ``method="window"``:

    - ``wire width`` (float, 1.0, pixels): I = exp2(-2 (d / wire_width)^2) with d the
      smallest window-space distance from the pixel centre to the triangle's edges;
      1.0 is exactly the paper's I = exp2(-2 d^2).

    ``method="minko"``:

    - ``thickness`` (float, 20): Minko's "wireframe wire thickness coefficient"
      (default 20); the vertex weight is w · coeff / |camera_position - world_position|
      · |x-scale of local_to_world| with coeff = 2000 - 50 · thickness (1000 at the
      default), and I = 2^(-2 d^6) with d = min(iw.x, iw.y, iw.z) of the
      perspective-interpolated weights. The line width is in object units over camera
      distance, so it does not stay one pixel wide: larger thickness, thicker lines.

    Culling is "none", as Minko's WireframeEffect sets (back faces show their edges too).
    """

    description = "single-pass wireframe after Baerentzen et al. (method='window' or 'minko')"
    culling = "none"

    DEFAULT_WIRE_COLOR = (1.0, 1.0, 1.0, 1.0)
    DEFAULT_SURFACE_COLOR = (0.05, 0.05, 0.1, 1.0)

    def __init__(self, method: str = "window"):
        if method not in METHODS:
            raise ValueError(f"Wireframe: `method` must be 'window' or 'minko', got {method!r}")
        self.method = method

    def __repr__(self) -> str:
        return f"Wireframe(method={self.method!r})"

    def output_position(self):
        if self.method == "minko":
            # var weights : SValue = getVertexAttribute(w1, w2, w3)
            weights = self.get_vertex_attribute(WEIGHTS)
            thickness = self.get_named_parameter("thickness", 20.0)
            coeff = self.subtract(2000.0, self.multiply(50.0, thickness))
            world_position = self.multiply4x4(self.vertex_position, self.local_to_world_matrix)
            camera_distance = self.length(self.subtract(self.camera_position, world_position).xyz)
            x_scale = self.length(
                self.multiply3x3(self.float3(1.0, 0.0, 0.0), self.local_to_world_matrix)
            )
            self._weights = self.multiply(
                self.divide(self.multiply(weights, coeff), camera_distance), x_scale
            )
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        wire_color = self.get_named_parameter("wire color", self.DEFAULT_WIRE_COLOR)
        surface_color = self.get_named_parameter("surface color", self.DEFAULT_SURFACE_COLOR)
        if self.method == "minko":
            iw = self.interpolate(self._weights)
            d = self.min(iw.x, iw.y, iw.z)
            intensity = self.exp2(self.multiply(-2.0, self.power(d, 6.0)))
        else:
            dist = self.edge_distance  # window-space distances (pixels) to the 3 edges
            d = self.min(dist.x, dist.y, dist.z)
            wire_width = self.get_named_parameter("wire width", 1.0, bounds=(0.0, None))
            x = self.divide(d, wire_width)
            intensity = self.exp2(self.multiply(-2.0, x, x))
        return self.mix(surface_color, wire_color, intensity)

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """``"minko"``: de-index and add the `WEIGHTS` stream; ``"window"``: unchanged."""
        return minko_wireframe_mesh(mesh) if self.method == "minko" else mesh

    def default_mesh(self) -> js.Mesh:
        """The teapot, coarsely tessellated (Minko's example wired `TeapotGeometry(10)`)."""
        return js.meshes.teapot(4)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """Slightly above the teapot, 2.9 units away."""
        return js.Camera.look_at(eye=(0.0, 0.9, 2.8), target=(0.0, 0.0, 0.0), aspect=aspect)

    def render_kwargs(self) -> dict:
        """A black background."""
        return {"background": (0.0, 0.0, 0.0, 1.0)}
