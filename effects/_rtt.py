"""`render-to-texture`: a lit teapot rendered into a texture mapped onto a cube.

After "Render To Texture With Minko 2" (Jean-Marc Le Roux, April 2012; minko.md sections
1.8 and 2.2): "the pre-passes render the scene in one or more textures. This texture can
then be sampled to provide per-pixel data during the rendering pass." Minko's example
(`RenderToTextureExample.as@4837bec`) renders a teapot into 512 x 512 `RenderTarget`s and
shows them on sprites; here the texture is mapped onto a spinning cube:

1. priority 1: the teapot, lit by `BasicShader` (Minko 2012's BasicShader lighting),
   spinning about y, into the target "scene" (cleared to a dark blue);
2. priority 0: the cube, textured with "scene" (every face shows the whole target).

This module also holds the helpers the other multi-pass effects share: `BasicShader`,
`MultiPassEffect` (parameters shared by name across passes) and `merge_meshes`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer

import jaxshade as js
from jaxshade._ops import canonical_name

from ._registry import Effect, canonical_params, register


__all__ = [
    "BasicShader",
    "MultiPassEffect",
    "RenderToTexture",
    "TexturedShader",
    "host_xp",
    "merge_meshes",
    "rotation",
    "translation",
]


# --------------------------------------------------------------------------------------
# Helpers shared by the multi-pass effects


def host_xp(*xs):
    """NumPy while every input is concrete, jax.numpy as soon as one is traced.

    A scene's matrices and merged meshes are built eagerly before the compiled draw: in
    jax.numpy each operation compiles a small XLA program of its own (about 60 of them,
    1-2 s, in a new process's first portal frame), in NumPy it costs microseconds. Traced
    inputs (an animated angle under `jit` or `vmap`, a fitted matrix) keep jax.numpy,
    so the scene stays traceable and differentiable."""
    leaves = jax.tree_util.tree_leaves(xs)
    return jnp if any(isinstance(x, Tracer) for x in leaves) else np


def _homogeneous(xp, m3, offset):
    """(4, 4) [[m3, offset], [0 0 0 1]] from a (3, 3) block and a (3,) column."""
    bottom = xp.asarray([[0.0, 0.0, 0.0, 1.0]], xp.float32)
    return xp.concatenate([xp.concatenate([m3, offset[:, None]], axis=1), bottom])


def rotation(axis, angle) -> Any:
    """(4, 4) float32 rotation by `angle` radians about `axis` (column vectors; a NumPy
    array for concrete inputs, traceable: `host_xp`)."""
    xp = host_xp(axis, angle)
    a = xp.asarray(axis, xp.float32)
    a = a / xp.linalg.norm(a)
    angle = xp.asarray(angle, xp.float32)
    c, s = xp.cos(angle), xp.sin(angle)
    x, y, z = a[0], a[1], a[2]
    r = xp.stack([
        xp.stack([c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s]),
        xp.stack([y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s]),
        xp.stack([z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)]),
    ]).astype(xp.float32)  # fmt: skip
    return _homogeneous(xp, r, xp.zeros(3, xp.float32))


def translation(offset, scale=1.0) -> Any:
    """(4, 4) float32 uniform scale by `scale` then translation by `offset` (column
    vectors; NumPy for concrete inputs: `host_xp`)."""
    xp = host_xp(offset, scale)
    m3 = xp.eye(3, dtype=xp.float32) * xp.asarray(scale, xp.float32)
    return _homogeneous(xp, m3, xp.asarray(offset, xp.float32).reshape(3))


def merge_meshes(parts: Sequence[tuple[js.Mesh, Any, Sequence[float] | None]]) -> js.Mesh:
    """One mesh from `parts` = [(mesh, (4, 4) local-to-world matrix or None, rgb)].

    Positions and normals are transformed (in NumPy while everything is concrete; in JAX
    as soon as a matrix or mesh is traced, so a traced matrix animates the part), each
    part gets the constant vertex colour `rgb` (component RGB; None keeps the mesh's own
    colours) and keeps its uvs (zeros where it has none). One mesh means one draw per
    pass for the whole scene.
    """
    pos, nrm, uvs, rgb, tri = [], [], [], [], []
    base = 0
    for mesh, matrix, color in parts:
        n = mesh.normals if mesh.normals is not None else mesh.with_normals().normals
        xp = host_xp(matrix, mesh.positions, n)
        m = xp.eye(4, dtype=xp.float32) if matrix is None else xp.asarray(matrix, xp.float32)
        p = xp.asarray(mesh.positions, xp.float32)
        pos.append(p @ m[:3, :3].T + m[:3, 3])
        n = xp.asarray(n, xp.float32) @ xp.linalg.inv(m[:3, :3])
        nrm.append((n / xp.linalg.norm(n, axis=1, keepdims=True)).astype(xp.float32))
        v = mesh.num_vertices
        uvs.append(np.zeros((v, 2), np.float32) if mesh.uvs is None else np.asarray(mesh.uvs))
        if color is None:
            rgb.append(np.asarray(mesh.component("RGB"), np.float32))
        else:
            rgb.append(np.tile(np.asarray(color, np.float32)[:3], (v, 1)))
        tri.append(np.asarray(mesh.triangles) + base)
        base += v
    xp = host_xp(pos, nrm)
    return js.Mesh(
        xp.concatenate(pos), np.concatenate(tri), normals=xp.concatenate(nrm),
        uvs=np.concatenate(uvs), colors=np.concatenate(rgb),
    )  # fmt: skip


class MultiPassEffect(Effect):
    """An effect drawn by several passes (`render_scene`), whose shaders share named
    parameters: `parameters` is the union over `pass_shaders()` (the main shader first;
    a name shared by several passes takes one value in all of them), and `split_params`
    hands each pass the values its shader declares."""

    def pass_shaders(self) -> list[js.Shader]:
        """The shaders of the other passes (default none)."""
        return []

    def _all_shaders(self) -> list[js.Shader]:
        return [self, *self.pass_shaders()]

    def build_programs(self) -> None:
        """Build (and cache) the graphs of every pass now. Effects call it when they are
        constructed: a graph first built inside a `jax.jit` trace (`jaxshade.animate`
        vmaps `render_scene`) fails in the compiler's constant folding."""
        for s in self._all_shaders():
            _ = s.program

    @property
    def parameters(self) -> dict:
        """{name: default} of the named parameters of every pass (main shader first)."""
        out: dict = {}
        for s in self._all_shaders():
            for k, v in js.Shader.parameters.fget(s).items():  # type: ignore[union-attr]
                out.setdefault(k, v)
        return out

    @property
    def parameter_info(self) -> dict:
        """{name: ParamInfo} of the named parameters of every pass (main shader first)."""
        out: dict = {}
        for s in self._all_shaders():
            for k, v in js.Shader.parameter_info.fget(s).items():  # type: ignore[union-attr]
                out.setdefault(k, v)
        return out

    def split_params(self, params: Mapping[str, Any] | None, shader: js.Shader) -> dict:
        """The entries of `params` that `shader` declares (names canonicalised).

        Raises:
            ValueError: a name no pass declares (the message lists the valid ones).
        """
        own = js.Shader.parameters.fget(shader)  # type: ignore[union-attr]
        return {k: v for k, v in canonical_params(params, self.parameters).items() if k in own}

    def param_value(self, params: Mapping[str, Any] | None, name: str):
        """The value of parameter `name`: given in `params`, else its default (jnp)."""
        for raw, value in (params or {}).items():
            if canonical_name(str(raw)) == name:
                return jnp.asarray(value, jnp.float32)
        return jnp.asarray(self.parameters[name], jnp.float32)


# --------------------------------------------------------------------------------------
# Shaders


class BasicShader(js.Shader):
    """Minko 2012's BasicShader lighting (`BasicShader.as@e2a73e34`), per pixel:

        lambert = saturate(-n . normalize(L)) * light diffuse
        rgb = diffuse.rgb * (ambient + lambert),  diffuse = vertex RGB * diffuse color

    with n the world-space normal. Named parameters:

    - ``diffuse color`` (float4, constructor `diffuse_color`, default (1, 1, 1, 1)):
      multiplies the vertex colour (RGB; the mesh must have colours, see
      `merge_meshes`); alpha is output as is.
    - ``light direction`` (float3, constructor `light_direction`): direction the light
      travels, world space, normalized in the shader.
    - ``ambient`` (float, constructor `ambient`): Minko's lightAmbient * lightAmbientColor.
    - ``light diffuse`` (float, 1): Minko's lightDiffuse (its RTT example: 1).
    """

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

    def __init__(self, light_direction=(0.1, 0.1, -1.0), ambient: float = 0.25,
                 diffuse_color=(1.0, 1.0, 1.0, 1.0)):  # fmt: skip
        self.light_direction = tuple(float(x) for x in light_direction)
        self.ambient = float(ambient)
        self.diffuse_color = tuple(float(x) for x in diffuse_color)

    def output_position(self):
        world = self.multiply4x4(self.vertex_position, self.local_to_world_matrix)
        self._normal = self.multiply3x3(self.vertex_normal, self.local_to_world_matrix)
        self._rgb = self.vertex_rgb
        return self.multiply4x4(world, self.world_to_screen_matrix)

    def lighting(self, normal):
        """ambient + lambert (fragment stage), for a unit world normal."""
        light = self.get_named_parameter("light direction", self.light_direction)
        light.normalize()
        diffuse = self.get_named_parameter("light diffuse", 1.0)
        lambert = self.saturate(self.negate(self.dot_product3(normal, light))) * diffuse
        return self.add(self.get_named_parameter("ambient", self.ambient), lambert)

    def output_color(self):
        normal = self.normalize(self.interpolate(self._normal))
        color = self.get_named_parameter("diffuse color", self.diffuse_color)
        rgb = self.interpolate(self._rgb) * color.rgb
        return self.float4(rgb * self.lighting(normal), color.a)


class TexturedShader(js.Shader):
    """A mesh textured with the texture `texture` at its uvs, lit by Lambert:
    rgb = texel.rgb * (ambient + (1 - ambient) * lambert) (the texture keeps its own
    brightness where fully lit). Sampled linear, mip linear, clamp. Named parameters
    ``light direction`` and ``ambient`` as `BasicShader` (constructor defaults)."""

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

    def __init__(self, texture: str = "scene", light_direction=(0.1, 0.1, -1.0),
                 ambient: float = 0.25):  # fmt: skip
        self.texture = texture
        self.light_direction = tuple(float(x) for x in light_direction)
        self.ambient = float(ambient)

    def output_position(self):
        self._normal = self.multiply3x3(self.vertex_normal, self.local_to_world_matrix)
        self._uv = self.vertex_uv
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        normal = self.normalize(self.interpolate(self._normal))
        light = self.get_named_parameter("light direction", self.light_direction)
        light.normalize()
        lambert = self.saturate(self.negate(self.dot_product3(normal, light)))
        ambient = self.get_named_parameter("ambient", self.ambient)
        texel = self.sample_texture(self.texture, self.interpolate(self._uv), "linear",
                                    "linear", "clamp")  # fmt: skip
        return self.float4(texel.rgb * (ambient + (1.0 - ambient) * lambert), 1.0)


# --------------------------------------------------------------------------------------
# The effect


class RenderToTexture(TexturedShader, MultiPassEffect):
    """Render to texture: a lit, spinning teapot rendered into the target "scene", which
    textures a spinning cube in the second pass.

    Args:
        target_size: the target's edge in texels (Minko's example: 512).
        spin: the teapot's spin in radians per second.

    Named parameters (shared by both passes where both declare them):

    - ``light direction`` (float3, (0.1, 0.1, -1)): Minko's RTT example light (.1, .1, 1)
      in its left-handed frame, whose camera looks down +z; jaxshade's camera looks down
      -z, so the same light from behind the viewer is (0.1, 0.1, -1).
    - ``ambient`` (float, 0.25): both passes' ambient term.
    - ``light diffuse`` (float, 1), ``diffuse color`` (float4, (1, 0.62, 0.25, 1)): the
      teapot pass (`BasicShader`).

    `time` (s) turns the teapot (`spin` radians a second, constructor option, default 1)
    and the cube (0.4 spin about a tilted axis).
    """

    description = "render to texture: a lit teapot rendered into a texture mapped onto a cube"
    animated = True
    TARGET = "scene"

    def __init__(self, target_size: int = 512, spin: float = 1.0):
        super().__init__(texture=self.TARGET)
        self.target_size = int(target_size)
        self.spin = float(spin)
        self.inner = BasicShader(self.light_direction, self.ambient, (1.0, 0.62, 0.25, 1.0))
        self._teapot: js.Mesh | None = None
        self.build_programs()  # outside any jax trace (see MultiPassEffect.build_programs)

    def __repr__(self) -> str:
        return f"RenderToTexture(target_size={self.target_size})"

    def pass_shaders(self) -> list[js.Shader]:
        return [self.inner]

    def default_mesh(self) -> js.Mesh:
        """The cube the texture is mapped on (each face shows the whole target)."""
        return js.meshes.cube(1.6)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return js.Camera.look_at(eye=(0.0, 0.0, 4.2), aspect=aspect)

    def inner_camera(self) -> js.Camera:
        """The camera of the teapot pass (the target is square)."""
        return js.Camera.look_at(eye=(0.0, 0.7, 2.6), target=(0.0, 0.0, 0.0))

    def render_kwargs(self) -> dict:
        return {"background": (0.12, 0.12, 0.14, 1.0)}

    def passes(self, mesh: js.Mesh, camera: js.Camera, params=None, time=0.0) -> list[js.Pass]:
        """[the teapot into "scene" (priority 1), the cube sampling it (priority 0)]."""
        if self._teapot is None:
            self._teapot = js.meshes.teapot(8)
        spin = self.spin
        teapot = merge_meshes([(self._teapot, rotation((0, 1, 0), spin * time), (1, 1, 1))])
        inner = self.split_params(params, self.inner)
        turn = rotation((0.3, 1.0, 0.2), 0.4 * spin * time + 0.6)
        t = self.target_size
        return [
            js.Pass(self.inner, teapot, self.inner_camera(), target=self.TARGET, size=(t, t),
                    params=inner, clear=(0.1, 0.14, 0.3, 1.0), priority=1.0),
            js.Pass(self, mesh, camera, params=self.split_params(params, self), transform=turn),
        ]  # fmt: skip

    def render_scene(self, size, params=None, mesh=None, time=0.0):
        mesh = self.default_mesh() if mesh is None else mesh
        cam = self.default_camera(aspect=size[0] / size[1])
        bg = self.render_kwargs()["background"]
        return js.render_passes(self.passes(mesh, cam, params, time), size, bg, time=time)


register("render-to-texture", RenderToTexture)
