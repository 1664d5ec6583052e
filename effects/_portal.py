"""`portal`: a quad that shows the scene from a second camera, through a render target.

The seed's RTT post ends with "RTT can also be used to create portals!". jaxshade's
portal joins an entrance (a 1.6 x 2.2 quad standing at `ENTRANCE`, facing the viewer) to
an exit (`EXIT`, turned half a turn about y). Three passes, one jit:

1. priority 1: the scene (one merged mesh, `BasicShader`) through the *virtual camera*
   into the target "portal", the size of the screen. The virtual camera is the main
   camera carried from the entrance to the exit: eye' = X + R (eye - E), target' = X +
   R (target - E), up' = R up (R the half turn), so it looks at the scene from behind;
2. priority 0: the scene through the main camera, to the screen;
3. priority -1: the portal surface (`Portal`, the effect's main shader), depth-tested
   against the scene: each of its pixels shows the target's pixel at the same screen
   position (uv = fragment_position.xy / viewport_size, NEAREST), a window onto the
   exit, with a glowing rim.

Nothing stands between the exit and the virtual camera, so no oblique near plane is
needed. `time` (s) sways the main camera sideways, and the view through the portal
follows it (parallax, as through a real window).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

import jaxshade as js

from ._registry import register
from ._rtt import BasicShader, MultiPassEffect, host_xp, merge_meshes, rotation, translation


__all__ = ["Portal", "checker_ground", "portal_camera"]

ENTRANCE = (0.0, 1.1, 1.2)
EXIT = (0.0, 1.1, -5.2)
EXIT_TURN = math.pi  # radians about +y from the entrance to the exit


def checker_ground(tiles: int = 10, size: float = 10.0, colors=((0.85, 0.85, 0.82),
                   (0.3, 0.32, 0.36))) -> js.Mesh:  # fmt: skip
    """A `tiles` x `tiles` checkerboard, `size` wide, in the XY plane facing +z, with
    per-vertex colours (one colour per tile: its triangles are de-indexed)."""
    mesh = js.meshes.plane(tiles, tiles, size).deindexed()
    p = np.asarray(mesh.positions).reshape(-1, 3, 3).mean(axis=1)
    cell = np.floor(p[:, 0] / (size / tiles)) + np.floor(p[:, 1] / (size / tiles))
    parity = np.repeat(np.mod(cell, 2).astype(int), 3)
    return mesh.replace(colors=np.asarray(colors, np.float32)[parity])


def portal_camera(camera_eye, camera_target, entrance=ENTRANCE, exit_=EXIT, turn=EXIT_TURN,
                  aspect: float = 1.0, fov_y: float = 45.0) -> js.Camera:  # fmt: skip
    """The virtual camera: the main camera (eye, target, up +y) carried from the entrance
    to the exit (traceable in the eye and target)."""
    xp = host_xp(camera_eye, camera_target, entrance, exit_, turn)
    r = rotation((0.0, 1.0, 0.0), turn)[:3, :3]
    e, x = xp.asarray(entrance, xp.float32), xp.asarray(exit_, xp.float32)
    eye = x + r @ (xp.asarray(camera_eye, xp.float32) - e)
    target = x + r @ (xp.asarray(camera_target, xp.float32) - e)
    return js.Camera.look_at(eye=eye, target=target, up=r @ xp.asarray([0.0, 1.0, 0.0]),
                             fov_y=fov_y, aspect=aspect)  # fmt: skip


class Portal(MultiPassEffect):
    """A portal: a quad showing the scene from a second (virtual) camera, rendered into
    the screen-sized target "portal" and sampled at the same screen positions.

    Named parameters:

    - ``rim color`` (float3, (0.35, 0.75, 1.0)) and ``rim width`` (float, 0.06, in the
      portal's uv units): the glow along the portal's border (its uvs), mixed in with
      1 - smoothstep(0, rim width, distance to the border).
    - ``light direction`` (float3, (-0.5, -1.0, -0.6)), ``ambient`` (0.3), ``light
      diffuse`` (1.0), ``diffuse color`` (float4, (1, 1, 1, 1)): the scene's
      `BasicShader` (jaxshade's choices).

    The portal mesh is `default_mesh()` (a 1.6 x 2.2 quad) or any mesh with uvs, placed
    at the entrance.
    """

    description = "a portal: a quad showing the scene from a second camera via a render target"
    animated = True
    culling = "none"
    TARGET = "portal"

    if TYPE_CHECKING:

        def __getattr__(self, name: str) -> Any: ...

    def __init__(self):
        self.scene_shader = BasicShader((-0.5, -1.0, -0.6), 0.3)
        self._scene: js.Mesh | None = None
        self.build_programs()  # outside any jax trace (see MultiPassEffect.build_programs)

    def pass_shaders(self) -> list[js.Shader]:
        return [self.scene_shader]

    def output_position(self):
        self._uv = self.vertex_uv
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        screen = self.divide(self.fragment_position.xy, self.viewport_size)
        view = self.sample_texture(self.TARGET, screen, "nearest", "none", "clamp")
        uv = self.interpolate(self._uv)
        border = self.min(self.min(uv.x, self.subtract(1.0, uv.x)),
                          self.min(uv.y, self.subtract(1.0, uv.y)))  # fmt: skip
        width = self.get_named_parameter("rim width", 0.06)
        rim = self.subtract(1.0, self.smoothstep(0.0, width, border))
        color = self.get_named_parameter("rim color", (0.35, 0.75, 1.0))
        return self.float4(self.mix(view.rgb, color, rim), 1.0)

    # -- the scene -----------------------------------------------------------------------
    def scene_mesh(self) -> js.Mesh:
        """Checker ground, an orange teapot, a teal torus, a red sphere (built once)."""
        if self._scene is None:
            tea = js.meshes.teapot(6)
            lift = -0.9 * float(tea.positions[:, 1].min())
            flat = rotation((1.0, 0.0, 0.0), -math.pi / 2)  # XY plane -> XZ ground
            self._scene = merge_meshes([
                (checker_ground(), flat, None),
                (tea, translation((-1.7, lift, -0.6), 0.9) @ rotation((0, 1, 0), 0.7),
                 (0.95, 0.55, 0.25)),
                (js.meshes.torus(0.6, 0.2, 24, 12), translation((1.8, 0.85, -0.9)),
                 (0.2, 0.7, 0.65)),
                (js.meshes.icosphere(2), translation((0.2, 0.55, -2.8), 0.55),
                 (0.85, 0.2, 0.2)),
            ])  # fmt: skip
        return self._scene

    def default_mesh(self) -> js.Mesh:
        """The portal surface: a 1.6 x 2.2 quad (placed at the entrance when drawn)."""
        return js.meshes.plane(1, 1, (1.6, 2.2))

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """Meshes with uvs as they are; others get zero uvs (no rim)."""
        return mesh if mesh.uvs is not None else mesh.replace(
            uvs=np.full((mesh.num_vertices, 2), 0.5, np.float32))  # fmt: skip

    def camera_at(self, time, aspect: float = 1.0) -> js.Camera:
        """The main camera at `time`: swaying sideways (1.6 sin(0.6 t)), 6.5 units away."""
        xp = host_xp(time)
        eye = xp.stack([1.6 * xp.sin(0.6 * xp.asarray(time, xp.float32)),
                        xp.float32(1.8), xp.float32(6.8)]).astype(xp.float32)  # fmt: skip
        return js.Camera.look_at(eye=eye, target=(0.0, 1.0, 0.0), aspect=aspect)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return self.camera_at(0.0, aspect)

    def render_kwargs(self) -> dict:
        return {"background": (0.1, 0.1, 0.16, 1.0)}

    def passes(self, portal: js.Mesh, camera: js.Camera, size, params=None) -> list[js.Pass]:
        """[scene -> "portal" (virtual camera), scene -> screen, portal surface -> screen]."""
        scene = self.scene_mesh()
        virtual = portal_camera(camera.eye, camera.target, aspect=size[0] / size[1])
        sp = self.split_params(params, self.scene_shader)
        bg = self.render_kwargs()["background"]
        return [
            js.Pass(self.scene_shader, scene, virtual, target=self.TARGET, size=size,
                    params=sp, clear=bg, priority=1.0),
            js.Pass(self.scene_shader, scene, camera, params=sp, priority=0.0),
            js.Pass(self, portal, camera, params=self.split_params(params, self),
                    transform=translation(ENTRANCE), priority=-1.0),
        ]  # fmt: skip

    def render_scene(self, size, params=None, mesh=None, time=0.0):
        portal = self.prepare_mesh(self.default_mesh() if mesh is None else mesh)
        cam = self.camera_at(time, aspect=size[0] / size[1])
        bg = self.render_kwargs()["background"]
        return js.render_passes(self.passes(portal, cam, size, params), size, bg, time=time)


register("portal", Portal)
