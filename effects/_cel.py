"""`cel-shading`: the seed's single-pass CelShadingShader (Jean-Marc Le Roux, January 2012).

A line-by-line port of the final shader of the "Single Pass Cel Shading" post
(minko-posts.txt; minko.md section 2.6). Two tricks in one pass:

* the outline: a vertex whose normal is nearly perpendicular to the eye-to-vertex vector
  (or faces away) is an edge vertex; it is pushed out along its normal by `thickness`,
  and the pixels its triangles cover are painted black;
* the light level function: the Lambert factor is quantised to `levels` bands with an
  Euclidean division, then the ambient term is added.

The seed's ActionScript, kept as comments beside each line of `output_position` and
`output_color`.
"""

from __future__ import annotations

import jaxshade as js

from ._registry import Effect


__all__ = ["CelShading"]


class CelShading(Effect):
    """Single-pass cel shading (quantised Lambert light plus a black outline).

    Named parameters (defaults from the seed's final CelShadingShader):

    - ``thickness`` (float, 0.04): how far edge vertices are pushed along their normal,
      in object units; the seed's `getNamedParameter("thickness", .04)` (the committed
      example 7ec1723 used .06).
    - ``levels`` (int, 6): number of light levels of the cel function; the seed's
      ``NUM_LEVELS`` constant, made a parameter (an integer one: `jaxshade.fit` searches
      it discretely).
    - ``light direction`` (float3, (1, -1, 0)): direction the light travels, normalized in
      the shader; the seed's ``DEFAULT_LIGHT_DIRECTION``.
    - ``ambient`` (float, 0.2): added to the quantised Lambert factor; ``DEFAULT_AMBIENT``.
    - ``diffuse color`` (float4, (1, 1, 1, 1)): surface colour (rgb scaled by the light,
      alpha copied); ``DEFAULT_DIFFUSE_COLOR``.

    The edge test ``less_than(-0.05, dot_product3(N, E))`` and the outline mask
    ``less_than(interpolate(isEdge), 0.1)`` keep the seed's literal thresholds. The mesh
    needs normals. Culling stays Minko's default (back faces culled): the outline is made
    by the front triangles stretched across the silhouette.
    """

    description = "the seed's single-pass cel shading: quantised Lambert light and a black outline"

    NUM_LEVELS = 6
    DEFAULT_THICKNESS = 0.04
    DEFAULT_AMBIENT = 0.2
    DEFAULT_LIGHT_DIRECTION = (1.0, -1.0, 0.0)
    DEFAULT_DIFFUSE_COLOR = (1.0, 1.0, 1.0, 1.0)

    def output_position(self):
        # var eyeToVertex : SValue = normalize(subtract(vertexPosition, cameraLocalPosition));
        eye_to_vertex = self.normalize(
            self.subtract(self.vertex_position, self.camera_local_position)
        )
        # _isEdge = lessThan(-0.05, dotProduct3(vertexNormal, eyeToVertex));
        self._is_edge = self.less_than(-0.05, self.dot_product3(self.vertex_normal, eye_to_vertex))
        # var thickness : SValue = getNamedParameter("thickness", .04);
        thickness = self.get_named_parameter(
            "thickness", self.DEFAULT_THICKNESS, bounds=(0.0, None)
        )  # bounds: for jaxshade.fit
        # var delta : SValue = multiply(_isEdge, vertexNormal.xyz, thickness);
        delta = self.multiply(self._is_edge, self.vertex_normal.xyz, thickness)
        # return multiply4x4(add(vertexPosition, float4(delta, 0)), localToScreenMatrix);
        return self.multiply4x4(
            self.add(self.vertex_position, self.float4(delta, 0.0)), self.local_to_screen_matrix
        )

    def output_color(self):
        # var vertexNormal : SValue = normalize(interpolate(vertexNormal));
        vertex_normal = self.normalize(self.interpolate(self.vertex_normal))
        # var lightDirection : SValue = getNamedParameter("light direction", ...);
        light_direction = self.get_named_parameter("light direction", self.DEFAULT_LIGHT_DIRECTION)
        # lightDirection.normalize();
        light_direction.normalize()

        # diffuse lighting
        # var lambertFactor : SValue = saturate(negate(dotProduct3(lightDirection, vertexNormal)));
        lambert_factor = self.saturate(
            self.negate(self.dot_product3(light_direction, vertex_normal))
        )

        # cel shading (NUM_LEVELS, made the integer parameter "levels")
        levels = self.get_named_parameter("levels", self.NUM_LEVELS, bounds=(1, 32))
        # lambertFactor = multiply(lambertFactor, NUM_LEVELS);
        lambert_factor = self.multiply(lambert_factor, levels)
        # lambertFactor = subtract(lambertFactor, fractional(lambertFactor));
        lambert_factor = self.subtract(lambert_factor, self.fractional(lambert_factor))
        # lambertFactor = divide(lambertFactor, NUM_LEVELS);
        lambert_factor = self.divide(lambert_factor, levels)

        # ambient lighting
        # var ambient : SValue = getNamedParameter("ambient", DEFAULT_AMBIENT);
        ambient = self.get_named_parameter("ambient", self.DEFAULT_AMBIENT)
        # lambertFactor.incrementBy(ambient);
        lambert_factor.increment_by(ambient)

        # var diffuseColor : SValue = getNamedParameter("diffuse color", DEFAULT_DIFFUSE_COLOR);
        diffuse_color = self.get_named_parameter("diffuse color", self.DEFAULT_DIFFUSE_COLOR)

        # outline
        # var outline : SValue = lessThan(interpolate(_isEdge), 0.1);
        outline = self.less_than(self.interpolate(self._is_edge), 0.1)
        # lambertFactor.scaleBy(outline);
        lambert_factor.scale_by(outline)

        # return float4(multiply(diffuseColor.rgb, lambertFactor), diffuseColor.a);
        return self.float4(self.multiply(diffuse_color.rgb, lambert_factor), diffuse_color.a)

    def default_mesh(self) -> js.Mesh:
        """The Utah teapot (Minko's example used `TeapotMesh(20)`)."""
        return js.meshes.teapot(12)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """Slightly above the teapot, 2.9 units away."""
        return js.Camera.look_at(eye=(0.0, 0.9, 2.8), target=(0.0, 0.0, 0.0), aspect=aspect)

    def render_kwargs(self) -> dict:
        """A light grey background, so the black outline shows."""
        return {"background": (0.85, 0.85, 0.9, 1.0)}
