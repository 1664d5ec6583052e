"""`waves`: GPU waves after GPU Gems 1 chapter 1 (the seed's ShaderLab "Waves Simulation").

Mark Finch, "Effective Water Simulation from Physical Models" (GPU Gems, 2004), as built
by Alexandre Cyprien in the Minko ShaderLab ("Circular And Directional Waves v2.mks") and
later in Minko 3's WaterMaterial (minko.md section 2.4). Each wave i has an amplitude
A_i, a wavelength L_i, a speed S_i, a steepness Q_i and a direction D_i (directional
waves) or a centre C_i (circular waves):

    w_i = 2 pi / L_i,  phi_i = S_i w_i,  theta_i = w_i D_i . (x, y) + phi_i t

and the Gerstner surface (GPU Gems Eq. 9) displaces the point (x, y, z) of the mesh to

    P = (x + sum Q_i A_i D_i.x cos theta_i,  y + sum Q_i A_i D_i.y cos theta_i,
         z + sum A_i sin theta_i).

The waves are unrolled with a Python loop, like Minko's compile-time AS3 loops: the
number and kinds of waves are static, their values are named array parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jaxshade as js

from ._registry import Effect


__all__ = ["KINDS", "Waves"]

KINDS = ("directional", "circular")

# Minko 3's water example (aerys/minko example/water, 2014; minko.md 2.4) on a 200 x 200
# plane, scaled by 1/20 in length (wavelengths and amplitudes, so each wave keeps its
# shape) to suit meshes.plane(64, 64, size=(4, 4)): 4 to 6 crests across the plane, 10 to
# 16 grid vertices per wavelength (the plane-size ratio 1/50 would keep Minko's 10 to 15
# crests but leave 4 to 6 vertices per wavelength). Speeds are jaxshade's choice. Rows 0-2
# and 3 are Minko's waves 0-2 and 4; the circular row 0 is Minko's wave 3 with its centre
# moved from (1000, 1000) (far away: nearly a plane wave) to beyond the plane's corner;
# circular row 1 is jaxshade's.
# (amplitude, wavelength, speed, steepness, direction)
_DIRECTIONAL = (
    (0.03, 1.0, 0.8, 2.0, (1.0, 0.0)),
    (0.0087, 0.885, 0.75, 1.0, (0.1, 0.8)),
    (0.0156, 0.657, 0.65, 1.0, (0.4, -0.2)),
    (0.0229, 0.65, 0.7, 1.0, (1.0, -0.1)),
)
# (amplitude, wavelength, speed, steepness, centre)
_CIRCULAR = (
    (0.0144, 0.659, 0.6, 2.0, (-2.5, 2.5)),
    (0.01, 0.45, 0.5, 1.0, (2.5, 2.5)),
)


def default_waves(kinds: Sequence[str]) -> dict[str, tuple]:
    """The default per-wave arrays for `kinds`: the k-th directional (circular) wave
    takes row k (modulo the table's length) of the directional (circular) table."""
    rows, counts = [], {"directional": 0, "circular": 0}
    for kind in kinds:
        table = _DIRECTIONAL if kind == "directional" else _CIRCULAR
        rows.append(table[counts[kind] % len(table)])
        counts[kind] += 1
    return {
        "amplitude": tuple(r[0] for r in rows),
        "wavelength": tuple(r[1] for r in rows),
        "speed": tuple(r[2] for r in rows),
        "steepness": tuple(r[3] for r in rows),
        "direction": tuple(r[4] for r in rows),
    }


class Waves(Effect):
    """Gerstner waves (GPU Gems 1 ch. 1, Eq. 9) with analytic normals and water shading.

    Args:
        kinds: static tuple of "directional" / "circular", one per wave (default three
            directional waves and one circular: Minko's ShaderLab sample was "Circular
            And Directional Waves"). Changing it builds a different graph.

    Height is along the mesh's z axis (`meshes.plane` is the XY plane facing +z) and the
    waves are evaluated in object space at the mesh's (x, y), `time` in seconds.

    Per-wave array parameters, N = len(kinds) (defaults: Minko 3's water example scaled
    by 1/20 in length to a 4 x 4 plane; its 5th wave is dropped and the circular centre
    moved from (1000, 1000) to the plane's corner so the rings show; speeds are jaxshade's
    choice, Minko's 0.05-0.11 units/s being too slow to see):

    - ``amplitude`` (N floats, (0.03, 0.0087, 0.0156, 0.0144)): A_i.
    - ``wavelength`` (N floats, (1.0, 0.885, 0.657, 0.659)): L_i; w_i = 2 pi / L_i.
    - ``speed`` (N floats, (0.8, 0.75, 0.65, 0.6)): S_i, crest speed in units per
      second; phi_i = S_i w_i.
    - ``steepness`` (N floats, (2, 1, 1, 2)): Gerstner Q_i (Minko's "sharpness", used
      directly as in Minko's shader); 0 gives the plain sum of sines, crests loop when
      sum_i Q_i w_i A_i > 1.
    - ``direction`` (N x 2 floats, ((1, 0), (0.1, 0.8), (0.4, -0.2), (-2.5, 2.5))):
      per wave, a direction D_i (normalized in the shader) for a directional wave, the
      centre C_i for a circular one (D_i = normalize((x, y) - C_i)).

    Shading parameters (jaxshade's choices; Minko's water used textures):

    - ``light direction`` (float3, (0.25, -0.9, -0.45)): direction the light travels (as
      in the cel shader), from beyond the waves towards the default camera so that it
      sees the glints.
    - ``deep color`` (float4, (0.02, 0.15, 0.3, 1)) and ``shallow color`` (float4,
      (0.1, 0.55, 0.6, 1)): mixed by height, troughs deep, crests shallow.
    - ``ambient`` (float, 0.35): the unlit fraction of the base colour.
    - ``specular`` (float, 0.8) and ``shininess`` (float, 64): Blinn highlight (Minko's
      DirectionalLight defaults).

    Normals: the exact normalized cross(B, T) of the Gerstner surface's partial
    derivatives, GPU Gems Eqs. 10 and 11 (B = dP/dx, T = dP/dy), not the approximate
    Eq. 12, which drops the cross terms of several waves. It is exact for directional
    waves; for a circular wave the derivative of D_i itself is neglected (as in GPU
    Gems), which matters only near its centre.

    Circular waves use theta_i = w_i |(x, y) - C_i| + phi_i t, i.e. the dot product
    D_i . ((x, y) - C_i), so the crests are circles around C_i and dtheta/dx = w_i D_i.x
    holds exactly; GPU Gems' literal D_i . (x, y) differs by the position-dependent
    phase w_i D_i . C_i, which bends the rings unless the centre is far away.
    """

    description = "GPU Gems 1 ch. 1 Gerstner waves (directional and circular) on a plane"
    animated = True  # time drives the waves: the demo also writes a GIF

    DEFAULT_KINDS = ("directional", "directional", "directional", "circular")

    def __init__(self, kinds: Sequence[str] = DEFAULT_KINDS):
        if isinstance(kinds, str):
            kinds = (kinds,)
        kinds = tuple(kinds)
        if not kinds or any(k not in KINDS for k in kinds):
            raise ValueError(
                "Waves: `kinds` must be a non-empty sequence of 'directional' / 'circular', "
                f"got {kinds!r}"
            )
        self.kinds = kinds
        self.defaults = default_waves(kinds)

    def __repr__(self) -> str:
        return f"Waves(kinds={self.kinds!r})"

    def gerstner(self):
        """Build the displaced position P (float3) and the unit normal (float3) of the
        current vertex; vertex stage only."""
        d = self.defaults
        amplitude = self.get_named_parameter("amplitude", d["amplitude"], bounds=(0.0, None))
        wavelength = self.get_named_parameter("wavelength", d["wavelength"], bounds=(1e-3, None))
        speed = self.get_named_parameter("speed", d["speed"])
        steepness = self.get_named_parameter("steepness", d["steepness"])
        direction = self.get_named_parameter("direction", d["direction"])
        xy = self.vertex_position.xy
        t = self.time
        position = self.vertex_position.xyz
        binormal = self.float3(1.0, 0.0, 0.0)  # B = dP/dx (Eq. 10)
        tangent = self.float3(0.0, 1.0, 0.0)  # T = dP/dy (Eq. 11)
        amp_sum = None
        for i, kind in enumerate(self.kinds):  # unrolled at graph-build time
            a, q = amplitude[i], steepness[i]
            w = self.divide(2.0 * math.pi, wavelength[i])
            phi = self.multiply(speed[i], w)
            origin = direction[2 * i : 2 * i + 2]
            if kind == "directional":
                dv = self.normalize(origin)
                dist = self.dot_product2(dv, xy)
            else:
                rel = self.subtract(xy, origin)
                dv = self.normalize(rel)
                dist = self.length(rel)  # = D_i . ((x, y) - C_i)
            theta = self.add(self.multiply(w, dist), self.multiply(phi, t))
            s, c = self.sin(theta), self.cos(theta)
            wa = self.multiply(w, a)
            qa = self.multiply(q, a)
            # Eq. 9
            position = self.add(
                position, self.float3(qa * dv.x * c, qa * dv.y * c, self.multiply(a, s))
            )
            # Eqs. 10 and 11
            qwas = self.multiply(q, wa, s)
            binormal = self.add(
                binormal, self.float3(-qwas * dv.x * dv.x, -qwas * dv.x * dv.y, wa * dv.x * c)
            )
            tangent = self.add(
                tangent, self.float3(-qwas * dv.x * dv.y, -qwas * dv.y * dv.y, wa * dv.y * c)
            )
            amp_sum = a if amp_sum is None else self.add(amp_sum, a)
        self._amp_sum = amp_sum
        normal = self.normalize(self.cross_product(binormal, tangent))
        return position, normal

    def output_position(self):
        self._position, self._normal = self.gerstner()
        return self.multiply4x4(self.float4(self._position, 1.0), self.local_to_screen_matrix)

    def output_color(self):
        normal = self.normalize(self.interpolate(self._normal))
        position = self.interpolate(self._position)
        light_direction = self.get_named_parameter("light direction", (0.25, -0.9, -0.45))
        light_direction.normalize()
        view = self.normalize(self.subtract(self.camera_local_position.xyz, position))
        # Lambert
        lambert = self.saturate(self.negate(self.dot_product3(light_direction, normal)))
        ambient = self.get_named_parameter("ambient", 0.35)
        light = self.add(ambient, self.multiply(self.subtract(1.0, ambient), lambert))
        # Blinn specular
        half = self.normalize(self.subtract(view, light_direction))
        shininess = self.get_named_parameter("shininess", 64.0)
        specular = self.get_named_parameter("specular", 0.8)
        n_dot_h = self.max(self.saturate(self.dot_product3(normal, half)), 1e-6)
        highlight = self.multiply(specular, self.power(n_dot_h, shininess))
        # deep / shallow colour by height (troughs deep, crests shallow)
        deep = self.get_named_parameter("deep color", (0.02, 0.15, 0.3, 1.0))
        shallow = self.get_named_parameter("shallow color", (0.1, 0.55, 0.6, 1.0))
        height = self.divide(position.z, self.max(self._amp_sum, 1e-6))
        base = self.mix(deep, shallow, self.saturate(self.add(0.5, self.multiply(0.5, height))))
        rgb = self.add(self.multiply(base.rgb, light), highlight)
        return self.float4(rgb, base.a)

    def default_mesh(self) -> js.Mesh:
        """`meshes.plane(64, 64, size=(4, 4))`: the XY plane, facing +z."""
        return js.meshes.plane(64, 64, size=(4.0, 4.0))

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """Looking down at the plane's centre from 35 degrees above it, z up."""
        elevation = math.radians(35.0)
        dist = 7.0
        eye = (0.0, -dist * math.cos(elevation), dist * math.sin(elevation))
        return js.Camera.look_at(eye=eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                                 aspect=aspect)  # fmt: skip

    def render_kwargs(self) -> dict:
        """A pale sky background and time 0 s."""
        return {"background": (0.62, 0.75, 0.88, 1.0), "time": 0.0}
