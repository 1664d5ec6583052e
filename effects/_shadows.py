"""`shadow-mapping`: a directional light's depth pre-pass, then the lit receiver pass.

The seed's RTT post: "Shadow mapping is a technique to create projected shadows. The
shadow mapping rendering pass will require access to the depth of each pixel as seen
from the light source [...] we will have to add a pre-pass for each light in the scene
to generate it's 'depth map'." Formulas and defaults are Minko 2's (minko-lighting 2012,
minko.md section 2.2) unless stated:

1. **Depth pass** (priority 1), `ShadowDepthShader`: the scene through the light's
   orthographic camera (`light_camera`) into the target "shadow_map" (512 x 512 by
   default, Minko's ``shadowMapSize``), cleared to (1, 1, 1, 1) (Minko's 0xffffffff);
   each texel stores the window depth d in [0, 1) packed with Minko 2's `pack` into
   RGBA (``pixel = pack(interpolate(clip).z)``). jaxshade's targets are float32, so
   the colour target could hold d as it is (and the target's "shadow_map.depth"
   texture holds it too); the packing is kept to follow Minko and to exercise
   `pack` / `unpack`, whose round trip is exact to ~1e-7.
2. **Receiver pass** (priority 0), `ShadowMapping` (the effect's main shader): each
   pixel's world position is taken to the light's uv and depth (Minko's
   ``light_worldToUV``), and tested as Minko 2 does:
   ``current = min(1 - bias, depth)``; ``lit = (current - bias) <= unpack(texel)``,
   sampled NEAREST, no mip, CLAMP; uvs outside [0, 1] are lit. The colour is
   ``diffuse * (ambient + light diffuse * lambert * shadow)``.

The light. A directional light of direction L, centred on the world origin: its
orthographic camera looks along L from the eye -L * maxZ / 2 at the origin, up (0, 1, 0)
(or (1, 0, 0) when L is within 2.6 degrees of vertical), near 0, far ``shadow max z``,
view volume ``shadow width`` wide (Minko's DirectionalLight ``shadowMapWidth`` 20 and
``shadowMapMaxZ`` 1000; Minko's projection diag(2/width, 2/width, 2/zFar, 1) measured z
from the light, jaxshade's box is centred on the origin). With f = normalize(L),
s = normalize(f x up), u = s x f, a world point p maps to

    uv = (0.5 + p.s / width, 0.5 - p.u / width),   depth = p.f / maxZ + 0.5,

which is exactly the window position of p in the depth pass (the receiver computes it
per vertex from the same named parameters, so the passes cannot disagree).

Soft shadows (PCF), Minko's ``ShadowMappingQuality`` (offsets in units of ``sampling
distance`` / map size texels):

- ``hard``: the texel under the pixel (1 sample);
- ``low``: + its 8 neighbours at +-1 (9 samples);
- ``medium``: + 4 samples at +-2 along the axes (13);
- ``high``: + 8 samples at (+-2, +-1) and (+-1, +-2) (21).

This is the evident intent of Minko's code; as written, Minko's third block runs for
every non-hard quality (so low used 17 samples, medium and high 21). The result is the
plain average of the tests, centre included (jaxshade's choice). Minko's
(1 + sum) / (2 n + 1), n the number of float4 uv registers (two samples each), adds 1 to
the 2n tests: read literally, an always-lit extra sample, so its umbra never reaches 0.

Bias. Minko 2012's default 1/256/256 (about 1.5e-5 in depth, 0.015 world units with
maxZ 1000) is kept: it is enough at float32 because the depth pass culls FRONT faces
(Minko 1's `DepthPass` did too; Minko 2 used the mesh's culling), so a lit surface is
compared with the far side of its own object, never with itself: no shadow acne and no
dependence on the surface's slope. Measured on the default scene at 128 x 128 against
the front-culled image: with ``depth_culling="back"`` (Minko 2's) the same bias leaves
acne on the ground (434 of 16384 pixels differ by more than 0.05), a bias of 1e-4 (0.1
world units) removes it (36 differ, along the contact), and Minko 2011's 1/100 (10 world
units at maxZ 1000) detaches and erases the shadows (511 differ).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import jaxshade as js

from ._registry import register
from ._rtt import MultiPassEffect, host_xp, merge_meshes, rotation, translation


__all__ = ["QUALITIES", "ShadowDepthShader", "ShadowMapping", "light_basis", "pcf_offsets"]

_AXIS1 = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]
_AXIS2 = [(-2, 0), (2, 0), (0, -2), (0, 2)]
_KNIGHT = [(-2, -1), (2, -1), (-2, 1), (2, 1), (-1, -2), (1, -2), (-1, 2), (1, 2)]
QUALITIES = {
    "hard": [(0, 0)],
    "low": [(0, 0), *_AXIS1],
    "medium": [(0, 0), *_AXIS1, *_AXIS2],
    "high": [(0, 0), *_AXIS1, *_AXIS2, *_KNIGHT],
}
"""PCF sample offsets (in texels, (x right, y down)) of each quality."""

DEFAULT_BIAS = 1.0 / 256.0 / 256.0  # Minko 2012 (minko-lighting DEFAULT_BIAS)
LIGHT_DIRECTION = (0.75, -1.0, -0.35)
LIGHT_SPIN = 0.5
_VERTICAL = 0.999  # |f.y| above this: the light is vertical, use up = (1, 0, 0)


def pcf_offsets(quality: str) -> list[tuple[int, int]]:
    """The PCF offsets of `quality` ("hard", "low", "medium", "high")."""
    if quality not in QUALITIES:
        raise ValueError(f"unknown shadow quality {quality!r}; valid: {', '.join(QUALITIES)}")
    return list(QUALITIES[quality])


def light_basis(direction):
    """(f, s, u) unit vectors of the light's view (NumPy for a concrete direction:
    `host_xp`): f = normalize(direction), s = normalize(f x up), u = s x f, with up as in
    the module docstring."""
    xp = host_xp(direction)
    f = xp.asarray(direction, xp.float32)
    f = f / xp.linalg.norm(f)
    s = xp.cross(f, _light_up(xp, f))
    s = s / xp.linalg.norm(s)
    return f, s, xp.cross(s, f)


def _light_up(xp, f):
    return xp.where(xp.abs(f[1]) > _VERTICAL, xp.asarray([1.0, 0.0, 0.0], xp.float32),
                    xp.asarray([0.0, 1.0, 0.0], xp.float32))  # fmt: skip


def spun_direction(direction, spin, time):
    """``direction`` turned about +y by ``spin * time`` radians (the shader's
    `ShadowMapping.light_direction`; NumPy for concrete inputs: `host_xp`)."""
    xp = host_xp(direction, spin, time)
    d = xp.asarray(direction, xp.float32)
    angle = xp.asarray(spin, xp.float32) * xp.asarray(time, xp.float32)
    c, s = xp.cos(angle), xp.sin(angle)
    return xp.stack([c * d[0] + s * d[2], d[1], c * d[2] - s * d[0]]).astype(xp.float32)


def light_camera(direction, width: Any = 20.0, max_z: Any = 1000.0) -> js.Camera:
    """The directional light's orthographic camera (traceable in all arguments)."""
    xp = host_xp(direction, width, max_z)
    f, _, _ = light_basis(direction)
    far: Any = xp.asarray(max_z, xp.float32)
    return js.Camera.orthographic(eye=-f * far / 2, target=(0.0, 0.0, 0.0), up=_light_up(xp, f),
                                  width=width, aspect=1.0, near=0.0, far=far)  # fmt: skip


class ShadowDepthShader(js.Shader):
    """Minko 2's MatrixShadowMapShader: the window depth from the light, packed.

    Position: vertex x localToScreen (the light camera's); colour: pack(depth) with
    depth the fragment's window depth (OpenGL's z_ndc / 2 + 1/2, the depth buffer's
    value; Minko's Direct3D-style clip z in [0, 1] is the same quantity).
    """

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.pack(self.fragment_position.z)


class ShadowMapping(MultiPassEffect):
    """Shadow mapping from a directional light: a teapot casting onto a ground plane.

    Args:
        quality: "hard" (Minko's default), "low", "medium" or "high" (PCF, see the module
            docstring); static (it sets the number of samples).
        map_size: the shadow map's edge in texels (Minko: 512).
        depth_culling: culling of the depth pass ("front" by default, see Bias).

    Named parameters:

    - ``bias`` (float, 1/256/256): Minko 2012's DEFAULT_BIAS, in window depth.
    - ``light direction`` (float3, (0.75, -1.0, -0.35)): direction the light travels at
      time 0.
    - ``light spin`` (float, 0.5): the light turns about +y at this many radians per
      second of `time` (a moving sun; 0 keeps it still).
    - ``shadow width`` (float, 20): the light's view volume edge, world units (Minko).
    - ``shadow max z`` (float, 1000): the light's depth range, world units (Minko).
    - ``sampling distance`` (float, 1): PCF offset unit in texels (Minko's
      ``shadowMapSamplingDistance``); declared by the PCF qualities only.
    - ``ambient`` (float, 0.3) and ``light diffuse`` (float, 0.8): jaxshade's choices.
    - ``diffuse color`` (float4, (1, 1, 1, 1)): multiplies the vertex colours (the
      scene's teapot is orange, its ground grey).

    The scene (`scene_mesh`): the teapot scaled by 3 (5.8 x 2.8 x 3.6 units) standing on
    a 16 x 16 plane, inside Minko's 20-unit light box.
    """

    description = "shadow mapping: a directional light's depth pre-pass, hard or PCF shadows"
    animated = True
    MAP = "shadow_map"
    TEAPOT_SCALE = 3.0

    def __init__(self, quality: str = "hard", map_size: int = 512, depth_culling: str = "front"):
        self.offsets = pcf_offsets(quality)
        self.quality = quality
        self.map_size = int(map_size)
        if depth_culling not in ("front", "back", "none"):
            raise ValueError(f"`depth_culling` must be front, back or none, got {depth_culling!r}")
        self.depth_culling = depth_culling
        self.depth_shader = ShadowDepthShader()
        self._scene: js.Mesh | None = None
        self.build_programs()  # outside any jax trace (see MultiPassEffect.build_programs)

    def pass_shaders(self) -> list[js.Shader]:
        return [self.depth_shader]

    def __repr__(self) -> str:
        return f"ShadowMapping(quality={self.quality!r}, map_size={self.map_size})"

    # -- the receiver shader -------------------------------------------------------------
    def light_direction(self):
        """The light's direction at `time`: ``light direction`` turned about +y by
        ``light spin`` * time radians (uniform stage; `spun_direction` in JAX)."""
        light = self.get_named_parameter("light direction", LIGHT_DIRECTION)
        angle = self.multiply(self.get_named_parameter("light spin", LIGHT_SPIN), self.time)
        c, s = self.cos(angle), self.sin(angle)
        return self.float3(c * light.x + s * light.z, light.y, c * light.z - s * light.x)

    def light_space(self, world):
        """(u, v, depth) of the world point `world` (float3) in the light's map."""
        light = self.light_direction()
        width = self.get_named_parameter("shadow width", 20.0)
        max_z = self.get_named_parameter("shadow max z", 1000.0)
        f = self.normalize(light)
        vertical = self.greater_than(self.absolute(f.y), _VERTICAL)
        up = self.mix(self.float3(0.0, 1.0, 0.0), self.float3(1.0, 0.0, 0.0), vertical)
        s = self.normalize(self.cross_product(f, up))
        u = self.cross_product(s, f)
        return self.float3(
            0.5 + self.dot_product3(world, s) / width,
            0.5 - self.dot_product3(world, u) / width,
            self.dot_product3(world, f) / max_z + 0.5,
        )

    def output_position(self):
        world = self.multiply4x4(self.vertex_position, self.local_to_world_matrix)
        self._normal = self.multiply3x3(self.vertex_normal, self.local_to_world_matrix)
        self._light_uvd = self.light_space(world.xyz)
        self._rgb = self.vertex_rgb
        return self.multiply4x4(world, self.world_to_screen_matrix)

    def shadow(self, uvd):
        """The lit fraction in [0, 1] at the light-space (u, v, depth) `uvd`."""
        bias = self.get_named_parameter("bias", DEFAULT_BIAS)
        distance = self.get_named_parameter("sampling distance", 1.0)
        current = self.min(self.subtract(1.0, bias), uvd.z)
        texel = distance / float(self.map_size)
        lit = None
        for ox, oy in self.offsets:  # unrolled when the graph is built
            uv = uvd.xy if (ox, oy) == (0, 0) else uvd.xy + self.float2(ox, oy) * texel
            stored = self.unpack(self.sample_texture(self.MAP, uv, "nearest", "none", "clamp"))
            test = self.less_equal(self.subtract(current, bias), stored)
            lit = test if lit is None else lit + test
        lit = self.divide(lit, float(len(self.offsets)))
        outside = self.max(self.less_than(uvd.x, 0.0), self.greater_than(uvd.x, 1.0),
                           self.less_than(uvd.y, 0.0), self.greater_than(uvd.y, 1.0))  # fmt: skip
        return self.max(lit, outside)

    def output_color(self):
        normal = self.normalize(self.interpolate(self._normal))
        light = self.normalize(self.light_direction())
        lambert = self.saturate(self.negate(self.dot_product3(normal, light)))
        shadow = self.shadow(self.interpolate(self._light_uvd))
        ambient = self.get_named_parameter("ambient", 0.3)
        diffuse = self.get_named_parameter("light diffuse", 0.8)
        color = self.get_named_parameter("diffuse color", (1.0, 1.0, 1.0, 1.0))
        rgb = self.interpolate(self._rgb) * color.rgb
        return self.float4(rgb * (ambient + diffuse * lambert * shadow), color.a)

    # -- the scene -----------------------------------------------------------------------
    def scene_mesh(self) -> js.Mesh:
        """The teapot (orange, scaled by 3, standing on y = 0) on the grey ground."""
        tea = js.meshes.teapot(8)
        k = self.TEAPOT_SCALE
        lift = -k * float(tea.positions[:, 1].min())  # the bottom on y = 0
        turn = rotation((0.0, 1.0, 0.0), 0.5)
        teapot = translation((0.0, lift, 0.0), k) @ turn
        ground = rotation((1.0, 0.0, 0.0), -math.pi / 2)
        return merge_meshes([
            (tea, teapot, (0.95, 0.55, 0.25)),
            (js.meshes.plane(1, 1, 16.0), ground, (0.82, 0.82, 0.8)),
        ])  # fmt: skip

    def light_camera(self, params=None, time=0.0) -> js.Camera:
        """The light's orthographic camera for `params` (defaults where not given)."""
        light = spun_direction(self.param_value(params, "light_direction"),
                               self.param_value(params, "light_spin"), time)  # fmt: skip
        return light_camera(light,
                            self.param_value(params, "shadow_width"),
                            self.param_value(params, "shadow_max_z"))  # fmt: skip

    def passes(self, caster, receiver, camera, params=None, time=0.0, caster_transform=None,
               receiver_transform=None, antialias: bool = True) -> list[js.Pass]:  # fmt: skip
        """[the depth pass of `caster` into "shadow_map" (priority 1), the receiver pass
        of `receiver` to the screen (priority 0, `antialias` as `Pass`)]; both meshes
        need normals and colours (`merge_meshes`), and `time` turns the light."""
        n = self.map_size
        return [
            js.Pass(self.depth_shader, caster, self.light_camera(params, time), target=self.MAP,
                    size=(n, n), clear=(1.0, 1.0, 1.0, 1.0), culling=self.depth_culling,
                    transform=caster_transform, priority=1.0, antialias=False),
            js.Pass(self, receiver, camera, params=self.split_params(params, self),
                    transform=receiver_transform, antialias=antialias),
        ]  # fmt: skip

    def default_mesh(self) -> js.Mesh:
        """`scene_mesh()` (built once)."""
        if self._scene is None:
            self._scene = self.scene_mesh()
        return self._scene

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """Meshes with colours as they are; others get normals and a light grey colour."""
        if mesh.colors is not None and mesh.normals is not None:
            return mesh
        return merge_meshes([(mesh, None, (0.85, 0.85, 0.85))])

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return js.Camera.look_at(eye=(7.5, 7.0, 10.5), target=(0.0, 0.6, 0.0), fov_y=42.0,
                                 aspect=aspect)  # fmt: skip

    def render_kwargs(self) -> dict:
        return {"background": (0.55, 0.65, 0.78, 1.0)}

    def render_scene(self, size, params=None, mesh=None, time=0.0):
        """`mesh` (default: the teapot scene) casting onto itself, the light at `time`."""
        mesh = self.default_mesh() if mesh is None else self.prepare_mesh(mesh)
        cam = self.default_camera(aspect=size[0] / size[1])
        bg = self.render_kwargs()["background"]
        return js.render_passes(self.passes(mesh, mesh, cam, params, time), size, bg, time=time)


register("shadow-mapping", ShadowMapping)
