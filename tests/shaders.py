"""Tiny shaders used across the tests (module-level so their programs are shared)."""

import jaxshade as js


class Lambert(js.Shader):
    """Per-pixel Lambert with a diffuse colour: the benchmark's shading."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        n = self.normalize(self.interpolate(self.vertex_normal))
        light = self.normalize(self.param("light direction", (1.0, -1.0, -1.0)))
        lam = self.saturate(-self.dot_product3(light, n))
        c = self.param("diffuse color", (1.0, 0.8, 0.6, 1.0))
        return self.float4(c.rgb * (lam + self.param("ambient", 0.1)), c.a)


class Flat(js.Shader):
    """A flat colour parameter; position from the built-in matrix."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.param("color", (1.0, 0.5, 0.25, 1.0))


class UVColor(js.Shader):
    """Shows the interpolated uv (perspective-correct or window-linear)."""

    def __init__(self, perspective=True):
        self.perspective = perspective

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        uv = self.interpolate(self.vertex_uv, perspective=self.perspective)
        return self.float4(uv, 0.0, 1.0)


class RGB(js.Shader):
    """The seed's RGBShader (vertex attributes interpolated into the fragment shader)."""

    def output_position(self):
        xy = self.float2(self.get_vertex_attribute("XY"))
        self._color = self.get_vertex_attribute("RGB")
        return self.float4(xy, 0.0, 1.0)

    def output_color(self):
        return self.interpolate(self._color)
