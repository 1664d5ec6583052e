"""`flag`: the seed's procedural animated French flag (Minko ShaderLab).

The seed says only that Jean-Marc Le Roux used Alexandre Cyprien's GPU waves "to create a
French flag with a simple blue-white-red procedural texture" (minko.md section 2.3; no
parameter, colour or layout was published). jaxshade's version:

* the mesh is `meshes.plane(48, 32, size=(3, 2))` (the XY plane facing +z, uv (0, 0) at
  the top-left corner), the pole along its left edge x = -1.5 (u = 0);
* the height z is a sum of sines (GPU Gems 1 ch. 1, Eqs. 1-2, the formulas of the
  `waves` effect with steepness 0), multiplied by an amplitude ramp r(x) that is 0 at
  the pole and grows towards the fly end, so the cloth is held at the pole:

      H(x, y, t) = r(x) sum_i A_i sin(w_i D_i . (x, y) - phi_i t),
      w_i = 2 pi / L_i,  phi_i = S_i w_i,  r(x) = s^p,  s = saturate((x - pole) / length)

  (``- phi_i t``: the crests travel along +D_i, away from the pole);
* the normal is analytic: N = normalize(-dH/dx, -dH/dy, 1), with
  dH/dx = r'(x) S + r(x) sum_i w_i D_i.x A_i cos(...), dH/dy = r(x) sum_i w_i D_i.y A_i
  cos(...), and r'(x) = p s^(p - 1) / length;
* the texture is procedural: vertical thirds of u, blue for u < 1/3 (the hoist, next to
  the pole), white, then red for u >= 2/3;
* lighting is two-sided Lambert plus ambient (the normal is flipped towards the viewer).
"""

from __future__ import annotations

import math

import jaxshade as js

from ._registry import Effect, register


__all__ = ["Flag"]


class Flag(Effect):
    """A French flag waving in the wind: sum-of-sines displacement, analytic normals.

    Named parameters (jaxshade's choices; the seed published none):

    - ``amplitude`` (3 floats, (0.2, 0.08, 0.035)): A_i, in object units, at the fly end.
    - ``wavelength`` (3 floats, (1.7, 0.95, 0.55)): L_i; w_i = 2 pi / L_i.
    - ``speed`` (3 floats, (1.9, 1.5, 1.1)): S_i, crest speed in units per second.
    - ``direction`` (3 x 2 floats, ((1, 0.12), (1, -0.35), (0.85, 0.5))): D_i,
      normalized in the shader; mostly +x, away from the pole.
    - ``pole`` (float, -1.5): x of the pole (the plane's left edge); r = 0 there.
    - ``length`` (float, 3.0): x distance over which the ramp s grows from 0 to 1.
    - ``ramp power`` (float, 1.3): p of the amplitude ramp r = s^p (>= 1 keeps r' finite).
    - ``blue`` (float3, (0.0, 0.14, 0.58)), ``white`` (float3, (1, 1, 1)), ``red`` (float3,
      (0.94, 0.25, 0.21)): the stripe colours (blue is close to the 1976 flag's #002395,
      red to the #EF4135 of the Pantone variant); stripes are u < 1/3, 1/3 <= u < 2/3,
      u >= 2/3.
    - ``light direction`` (float3, (0.7, -0.35, -0.6)): direction the light travels
      (normalized), from the default camera's side.
    - ``ambient`` (float, 0.35): unlit fraction; colour = stripe * (ambient + (1 -
      ambient) * lambert), so ``ambient`` 1 shows the flat stripe colours.

    `time` (seconds) drives the waves. The mesh needs positions and uvs.
    """

    description = "the seed's procedural animated French flag: sum-of-sines waves, analytic normals"
    animated = True
    culling = "none"  # both sides of the cloth are visible in the folds

    WAVES = 3
    DEFAULTS = {
        "amplitude": (0.2, 0.08, 0.035),
        "wavelength": (1.7, 0.95, 0.55),
        "speed": (1.9, 1.5, 1.1),
        "direction": ((1.0, 0.12), (1.0, -0.35), (0.85, 0.5)),
    }
    BLUE = (0.0, 0.14, 0.58)
    WHITE = (1.0, 1.0, 1.0)
    RED = (0.94, 0.25, 0.21)

    def __init__(self):
        _ = self.program  # built outside any jax trace (see MultiPassEffect.build_programs)

    def displacement(self):
        """(height H, dH/dx, dH/dy) of the current vertex (vertex stage)."""
        d = self.DEFAULTS
        amplitude = self.get_named_parameter("amplitude", d["amplitude"])
        wavelength = self.get_named_parameter("wavelength", d["wavelength"])
        speed = self.get_named_parameter("speed", d["speed"])
        direction = self.get_named_parameter("direction", d["direction"])
        pole = self.get_named_parameter("pole", -1.5)
        length = self.get_named_parameter("length", 3.0)
        power = self.get_named_parameter("ramp power", 1.3)
        xy = self.vertex_position.xy
        t = self.time
        s_sum = h_x = h_y = None
        for i in range(self.WAVES):  # unrolled when the graph is built
            a = amplitude[i]
            w = self.divide(2.0 * math.pi, wavelength[i])
            phi = self.multiply(speed[i], w)
            dv = self.normalize(direction[2 * i : 2 * i + 2])
            theta = self.subtract(self.multiply(w, self.dot_product2(dv, xy)), phi * t)
            wave = self.multiply(a, self.sin(theta))
            wac = self.multiply(w, a, self.cos(theta))
            s_sum = wave if s_sum is None else s_sum + wave
            h_x = wac * dv.x if h_x is None else h_x + wac * dv.x
            h_y = wac * dv.y if h_y is None else h_y + wac * dv.y
        s = self.saturate(self.divide(self.subtract(xy.x, pole), length))
        s = self.max(s, 1e-4)  # keeps s^(p - 1) finite at the pole
        ramp = self.power(s, power)
        inside = self.less_than(xy.x - pole, length)  # r' = 0 beyond the ramp
        ramp_dx = power * self.power(s, power - 1.0) / length * inside
        height = ramp * s_sum
        dh_dx = ramp_dx * s_sum + ramp * h_x
        dh_dy = ramp * h_y
        return height, dh_dx, dh_dy

    def output_position(self):
        height, dh_dx, dh_dy = self.displacement()
        position = self.vertex_position
        position.z = position.z + height
        self._position = position.xyz
        self._normal = self.normalize(self.float3(-dh_dx, -dh_dy, 1.0))
        self._u = self.vertex_uv.x
        return self.multiply4x4(position, self.local_to_screen_matrix)

    def stripes(self, u):
        """The procedural texture: blue, white, red in vertical thirds of u (fragment)."""
        blue = self.get_named_parameter("blue", self.BLUE)
        white = self.get_named_parameter("white", self.WHITE)
        red = self.get_named_parameter("red", self.RED)
        color = self.mix(blue, white, self.greater_equal(u, 1.0 / 3.0))
        return self.mix(color, red, self.greater_equal(u, 2.0 / 3.0))

    def output_color(self):
        normal = self.normalize(self.interpolate(self._normal))
        position = self.interpolate(self._position)
        view = self.subtract(self.camera_local_position.xyz, position)
        # two-sided lighting: the normal of the side the viewer sees
        facing = self.subtract(self.multiply(2.0, self.greater_equal(
            self.dot_product3(normal, view), 0.0)), 1.0)  # fmt: skip
        normal = self.multiply(normal, facing)
        light_direction = self.get_named_parameter("light direction", (0.7, -0.35, -0.6))
        light_direction.normalize()
        lambert = self.saturate(self.negate(self.dot_product3(light_direction, normal)))
        ambient = self.get_named_parameter("ambient", 0.35)
        light = ambient + (1.0 - ambient) * lambert
        rgb = self.multiply(self.stripes(self.interpolate(self._u)), light)
        return self.float4(rgb, 1.0)

    def default_mesh(self) -> js.Mesh:
        """`meshes.plane(48, 32, size=(3, 2))`: a 3:2 flag, pole along x = -1.5."""
        return js.meshes.plane(48, 32, size=(3.0, 2.0))

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """In front of the flag, a little to the right and above."""
        return js.Camera.look_at(eye=(1.2, 0.5, 4.6), target=(0.1, 0.0, 0.0), aspect=aspect)

    def render_kwargs(self) -> dict:
        """A sky-blue background and time 0 s."""
        return {"background": (0.55, 0.72, 0.9, 1.0), "time": 0.0}


register("flag", Flag)
