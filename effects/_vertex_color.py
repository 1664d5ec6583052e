"""`vertex-color`: the seed's RGBShader ("Vertex Attributes In The Fragment Shader").

The Minko 1 original (minko-posts.txt, December 2011)::

    public class RGBShader extends ActionScriptShader {
        private var _color : SValue = null;
        override protected function getOutputPosition() : SValue {
            var xy : SValue = float2(getVertexAttribute(VertexComponent.XY));
            _color = getVertexAttribute(VertexComponent.RGB);
            return float4(xy, 0., 1.);
        }
        override protected function getOutputColor() : SValue {
            return interpolate(_color);
        }
    }
"""

from __future__ import annotations

import jaxshade as js

from ._registry import Effect


__all__ = ["VertexColor", "rgb_triangle"]


def rgb_triangle() -> js.Mesh:
    """The seed's RGB triangle, filled like the tutorial with the inline-object style::

        var vstream : VertexStream = new VertexStream(null, format);
        var vertices : VertexIterator = new VertexIterator(vstream);
        vertices[0] = {x: 0., y: .5, r: 1., g: 0., b: 0.};

    Format (XY, RGB): (0, .5) red, (-.5, -.5) green, (.5, -.5) blue, front-facing.
    """
    fmt = js.VertexFormat(js.VertexComponent.XY, js.VertexComponent.RGB)
    vstream = js.VertexStream(fmt)
    vertices = js.VertexIterator(vstream)
    # the inline version
    vertices[0] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0, "b": 0.0}
    vertices[1] = {"x": -0.5, "y": -0.5, "r": 0.0, "g": 1.0, "b": 0.0}
    vertices[2] = {"x": 0.5, "y": -0.5, "r": 0.0, "g": 0.0, "b": 1.0}
    return js.Mesh.from_streams(vstream)


class VertexColor(Effect):
    """Per-vertex RGB colours interpolated across the triangle (the seed's RGBShader).

    No named parameters. The vertex stage reads the XY vertex component and writes it
    directly as the clip position `float4(xy, 0, 1)` (no camera matrix, as in the seed,
    so the camera passed to `render` is ignored); the RGB component is passed to the
    fragment stage with `interpolate` (perspective-correct, which is linear here since
    w = 1) and output as the colour (alpha 1).

    Needs a mesh with an RGB component; `default_mesh()` is the seed's triangle built
    through a `VertexStream` and a `VertexIterator`.
    """

    description = "the seed's RGBShader: per-vertex XY positions and interpolated RGB colours"

    def output_position(self):
        xy = self.float2(self.get_vertex_attribute(js.VertexComponent.XY))
        self._color = self.get_vertex_attribute(js.VertexComponent.RGB)
        return self.float4(xy, 0.0, 1.0)

    def output_color(self):
        return self.interpolate(self._color)

    def default_mesh(self) -> js.Mesh:
        """The seed's RGB triangle (`rgb_triangle()`)."""
        return rgb_triangle()
