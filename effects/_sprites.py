"""Sprites: Minko's spritesheet shader, camera-facing particles, an explosion and clouds.

`spritesheet` ports Minko 2's SpritesheetShader (Jean-Marc Le Roux, "Spritesheets With
Minko", April 2012; minko.md section 2.1) line by line:

* geometry: Minko's `BillboardsGeometry`, 4 vertices a quad with the vertex format
  (XY, ID): corners (-0.5, 0.5), (0.5, 0.5), (0.5, -0.5), (-0.5, -0.5), indices (0, 2, 1),
  (0, 3, 2) offset by 4 id (`billboards`);
* vertex stage, a camera-facing billboard: "transforming (0, 0, 0) into view space and
  then use the actual (x, y, z) position of the vertex as an offset":
  p = float4(0, 0, 0, 1) x localToView; p.xy += XY; out = p x projection;
* fragment stage: frame = floor(frame id); offset = (mod(frame, 5), floor(frame / 5));
  uv = (offset + 0.5 + XY) / 5; color = sampleTexture(diffuseMap, uv) (LINEAR, mip
  LINEAR, CLAMP). jaxshade wraps any frame id modulo 25 and flips v (0.5 - y), see
  `sheet_uv`;
* blending ADDITIVE (Minko 2012's SRC_ALPHA | ONE, added to the example in June 2012).

The particle effects (`particles`, `explosion`, `fog`) draw many such billboards in one
mesh, each quad carrying its own centre, velocity, size, start frame, phase and colour
as per-vertex attributes, sorted back to front by view depth where the blending needs it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import jax.numpy as jnp
import numpy as np
from jax.core import Tracer

import jaxshade as js

from . import _assets
from ._registry import Effect, canonical_params, register


__all__ = [
    "Explosion",
    "Fog",
    "ParticleEffect",
    "Particles",
    "Spritesheet",
    "billboards",
    "particle_centres",
    "particle_mesh",
    "sheet_uv",
    "sort_back_to_front",
]

# BillboardsGeometry (minko-as3 v2.3): the corners of a quad and its two triangles.
_CORNERS = np.array([[-0.5, 0.5], [0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]], np.float32)
_QUAD_TRIANGLES = np.array([[0, 2, 1], [0, 3, 2]], np.int32)

PARTICLE_ATTRIBUTES = ("ID", "offset", "velocity", "size", "frame", "phase")
"""The per-vertex attributes of a particle mesh (besides XY corners and RGBA colours)."""


def billboards(num_quads: int = 1) -> js.Mesh:
    """Minko's `BillboardsGeometry(numQuads)`: `num_quads` unit quads.

    Quad k has the vertices 4k..4k+3 with positions (x, y, 0) at the corners (-0.5, 0.5),
    (0.5, 0.5), (0.5, -0.5), (-0.5, -0.5) (the XY component) and the attribute ``ID`` = k,
    and the triangles (0, 2, 1), (0, 3, 2) offset by 4k (counter-clockwise, facing +z).
    """
    n = int(num_quads)
    if n < 1 or n != num_quads:
        raise ValueError(f"billboards: `num_quads` must be a positive int, got {num_quads!r}")
    xy = np.tile(_CORNERS, (n, 1))
    positions = np.concatenate([xy, np.zeros((4 * n, 1), np.float32)], axis=1)
    tri = (_QUAD_TRIANGLES[None] + 4 * np.arange(n, dtype=np.int32)[:, None, None]).reshape(-1, 3)
    ids = np.repeat(np.arange(n, dtype=np.float32), 4)[:, None]
    return js.Mesh(positions, tri, attributes={"ID": ids})


def sheet_uv(frame, corner, rows: int = 5, cols: int = 5):
    """NumPy reference of the spritesheet lookup (the formula the shaders implement).

    `frame` (...,) frame ids (any real: floored, then wrapped modulo rows * cols, so -1 is
    the last frame and rows * cols the first), `corner` (..., 2) billboard corners XY in
    [-0.5, 0.5]^2 (y up). Returns (..., 2) uv in the sheet, (0, 0) its top-left:

        k = floor(frame) mod (rows cols),  offset = (k mod cols, floor(k / cols)),
        uv = (offset + (0.5 + x, 0.5 - y)) / (cols, rows).

    The v flip (0.5 - y) is jaxshade's: Minko's shader used 0.5 + y, which shows a frame
    upside down in a top-row-first texture (its radially symmetric explosion hid it).
    """
    k = np.mod(np.floor(np.asarray(frame, np.float64)), rows * cols)
    corner = np.asarray(corner, np.float64)
    offset = np.stack([np.mod(k, cols), np.floor(k / cols)], axis=-1)
    local = np.stack([0.5 + corner[..., 0], 0.5 - corner[..., 1]], axis=-1)
    return (offset + local) / np.array([cols, rows], np.float64)


def _check_grid(rows, cols) -> tuple[int, int]:
    if int(rows) != rows or int(cols) != cols or rows < 1 or cols < 1:
        raise ValueError(f"spritesheet grid must be positive ints, got {rows!r} x {cols!r}")
    return int(rows), int(cols)


class _SheetMixin:
    """The frame-id-to-uv lookup shared by the spritesheet and the particles."""

    rows: int
    cols: int

    if TYPE_CHECKING:  # the DSL ops are attached to Shader; declared for the type checker

        def __getattr__(self, name: str) -> Any: ...

    def sheet_sample(self, frame, corner):
        """Sample "diffuseMap" at frame id `frame` (an integer-valued float, fragment or
        uniform stage) and the interpolated corner (float2, fragment stage)."""
        # Minko: offset = (modulo(frame, 5), floor(frame / 5)). Written with floor and
        # exact subtractions instead: for an integer-valued frame, (frame + 0.5) / cols is
        # never within 0.5 / cols of an integer, so the floors cannot round the wrong way
        # (modulo's division can: 4.9999995 mod 5 is not 0), and wrapping the row modulo
        # rows wraps the frame id modulo rows * cols (-1 is the last frame).
        cols, rows = float(self.cols), float(self.rows)
        line = self.floor(self.divide(self.add(frame, 0.5), cols))  # unwrapped row
        col = self.subtract(frame, self.multiply(line, cols))
        row = self.subtract(line, self.multiply(self.floor(self.divide(line + 0.5, rows)), rows))
        local = self.add(self.multiply(corner, self.float2(1.0, -1.0)), 0.5)
        uv = self.divide(self.add(self.float2(col, row), local), self.float2(self.cols, self.rows))
        return self.sample_texture("diffuseMap", uv, "linear", "linear", "clamp")


def _split_params(params: Mapping[str, Any] | None, shader: js.Shader) -> dict[str, Any]:
    return canonical_params(params, shader.parameters)


# --------------------------------------------------------------------------------------
# spritesheet


class Spritesheet(_SheetMixin, Effect):
    """Minko's SpritesheetShader: one camera-facing billboard playing a spritesheet.

    Args:
        rows, cols: the sheet's grid (Minko's literals: 5 x 5, 25 frames).
        texture: (H, W, 4) RGBA sheet; default the project's procedural explosion
            (`effects/assets/explosion.png`, 512 x 512, see `effects._assets`).
        blending: the pass's blending (default "additive", Minko 2012's SRC_ALPHA | ONE;
            the April 2012 example used "opaque").

    Named parameters:

    - ``frame`` (float, 0): the frame id (Minko's ``spritesheetFrameId``, whose shader
      default was 1; 0 here, so that `time` alone plays frames 0 to 24).
    - ``frame rate`` (float, 25): frames per second added by `time`. The frame shown is
      floor(frame + frame rate * time) modulo rows * cols, so with frame 0 it is
      floor(fractional(time) * 25), Minko's timeline (frames 0 to 24 over one second);
      with time 0 it is the ``frame`` parameter. `render_scene` sets the rate to 0 when
      ``frame`` is given without ``frame rate`` (a given frame id stays put). Any frame id
      outside the sheet wraps modulo rows * cols (-1 is the last frame).
    - ``size`` (float, 1): the billboard's edge in view-space units (Minko: 1, the XY
      corners added unscaled).

    The sheet uv is `sheet_uv`: (offset + (0.5 + x, 0.5 - y)) / (cols, rows), sampled
    LINEAR, mip LINEAR, CLAMP as Minko's ``diffuseMap``.
    """

    description = "Minko's SpritesheetShader: a camera-facing billboard playing a 5x5 spritesheet"
    animated = True
    culling = "none"

    def __init__(self, rows: int = 5, cols: int = 5, texture=None, blending="additive"):
        self.rows, self.cols = _check_grid(rows, cols)
        self.texture = texture
        self.blending = blending
        _ = self.program  # built outside any jax trace (see MultiPassEffect.build_programs)

    def __repr__(self) -> str:
        return f"Spritesheet(rows={self.rows}, cols={self.cols}, blending={self.blending!r})"

    def output_position(self):
        # var xy : SFloat = getVertexAttribute(VertexComponent.XY);
        xy = self.get_vertex_attribute("XY")
        self._corner = xy
        size = self.get_named_parameter("size", 1.0)
        # var p : SFloat = localToView(float4(0, 0, 0, 1)); p.incrementBy(float4(xy.xy, 0, 0));
        p = self.multiply4x4(self.float4(0.0, 0.0, 0.0, 1.0), self.local_to_view_matrix)
        p = self.add(p, self.float4(self.multiply(xy, size), 0.0, 0.0))
        # return multiply4x4(p, projectionMatrix);
        return self.multiply4x4(p, self.projection_matrix)

    def output_color(self):
        # var frameId : SFloat = floor(meshBindings.getParameter("spritesheetFrameId", 1));
        frame = self.get_named_parameter("frame", 0.0)
        rate = self.get_named_parameter("frame rate", 25.0)
        frame = self.floor(self.add(frame, self.multiply(rate, self.time)))
        # offset = float2(modulo(frameId, 5), floor(frameId / 5)); uv = (offset + uv) / 5
        return self.sheet_sample(frame, self.interpolate(self._corner))

    def sheet(self) -> np.ndarray:
        """The spritesheet texture (the explosion asset unless one was given)."""
        return _assets.load_explosion() if self.texture is None else np.asarray(self.texture)

    def default_mesh(self) -> js.Mesh:
        """One billboard quad (`billboards(1)`)."""
        return billboards(1)

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """Billboard meshes (with an ``ID`` attribute) as they are; any other mesh is
        replaced by one billboard (the shader only reads the XY corners)."""
        return mesh if "ID" in mesh.components() else billboards(1)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """1.6 units in front of the billboard: it fills about 70% of the view."""
        return js.Camera.look_at(eye=(0.0, 0.0, 1.6), aspect=aspect)

    def render_kwargs(self) -> dict:
        """A near-black background and the sheet as ``diffuseMap``."""
        return {"background": (0.02, 0.02, 0.04, 1.0), "textures": {"diffuseMap": self.sheet()}}

    def render_scene(self, size, params=None, mesh=None, time=0.0):
        """The billboard drawn with `blending` (one pass) over the background."""
        p = _split_params(params, self)
        if "frame" in p and "frame_rate" not in p:
            p["frame_rate"] = 0.0
        mesh = self.default_mesh() if mesh is None else mesh
        kw = self.render_kwargs()
        cam = self.default_camera(aspect=size[0] / size[1])
        n = int(mesh.num_triangles) // 2
        draw = js.Pass(self, mesh, cam, params=p, blending=self.blending, depth_write=False,
                       culling="none", max_layers=max(n, 1), antialias=False)  # fmt: skip
        return js.render_passes([draw], size, kw["background"], kw["textures"], time=time)


# --------------------------------------------------------------------------------------
# particles


def particle_mesh(
    offsets,
    *,
    velocities=None,
    sizes=None,
    frames=None,
    phases=None,
    colors=None,
) -> js.Mesh:
    """A billboard mesh of N particles (Minko's BillboardsGeometry plus attributes).

    Args (N rows each; NumPy arrays):
        offsets: (N, 3) particle centres at age 0, in object space.
        velocities: (N, 3) units per second (default 0).
        sizes: (N,) billboard edge in view units (default 1).
        frames: (N,) start frame id in the sheet (default 0).
        phases: (N,) life phase in [0, 1): age = lifetime * fractional(time / lifetime +
            phase) (default 0).
        colors: (N, 4) RGBA multiplied with the texel; alpha is the particle's opacity
            (default white, opaque).

    Returns a Mesh with 4N vertices: positions (x, y, 0) corners, colours RGBA, and the
    attributes ``ID``, ``offset``, ``velocity``, ``size``, ``frame``, ``phase`` repeated
    over each quad's 4 vertices; triangles in particle order (`sort_back_to_front`
    reorders them).
    """
    offsets = np.asarray(offsets, np.float32).reshape(-1, 3)
    n = offsets.shape[0]

    def col(x, k, default):
        a = np.full((n, k), default, np.float32) if x is None else np.asarray(x, np.float32)
        return np.repeat(a.reshape(n, k), 4, axis=0)

    base = billboards(n)
    return js.Mesh(
        base.positions,
        base.triangles,
        colors=col(colors, 4, 1.0),
        attributes={
            "ID": base.attributes["ID"],
            "offset": col(offsets, 3, 0.0),
            "velocity": col(velocities, 3, 0.0),
            "size": col(sizes, 1, 1.0),
            "frame": col(frames, 1, 0.0),
            "phase": col(phases, 1, 0.0),
        },
    )


def _traced(*xs) -> bool:
    """Whether any of `xs` is a JAX tracer (under jit, vmap or grad): jax.numpy then;
    NumPy otherwise, since each eager jax.numpy op compiles a small XLA program of its
    own (the particles' scene set-up spent about 1 s of a first frame there)."""
    return any(isinstance(x, Tracer) for x in xs)


def particle_centres(mesh: js.Mesh, time, lifetime):
    """(N, 3) centre of each particle of `mesh` at `time` (traceable; NumPy for concrete
    input): the same motion as the particle shader, offset + velocity * age."""
    xp = jnp if _traced(time, lifetime, *mesh.attributes.values()) else np
    offset = xp.asarray(mesh.attributes["offset"])[::4]
    velocity = xp.asarray(mesh.attributes["velocity"])[::4]
    phase = xp.asarray(mesh.attributes["phase"])[::4, 0]
    lifetime = xp.asarray(lifetime, np.float32).reshape(())
    age = lifetime * xp.mod(xp.asarray(time, np.float32) / lifetime + phase, 1.0)
    return offset + velocity * age[:, None]


def sort_back_to_front(mesh: js.Mesh, camera: js.Camera, centres=None, transform=None):
    """The particle mesh with its quads reordered farthest first (by view depth).

    `centres` (N, 3) are the object-space centres of particles 0..N-1 (default: the
    ``offset`` attribute); `transform` the (4, 4) local-to-world matrix. The mesh's
    triangles come in pairs, one pair a particle, in any order (particle k owns the
    vertices 4k..4k+3, as `particle_mesh` builds them). The sort is `jnp.argsort`
    of the view-space z (the camera looks down -z, so the most negative is farthest),
    stable, so it works under `jax.jit` and `jax.vmap` (the triangle array becomes a JAX
    array). Only the triangle order (the submission order) changes.
    """
    if centres is None:
        centres = mesh.attributes["offset"][::4]
    if _traced(centres, transform, camera.eye, camera.target, mesh.triangles):
        centres = jnp.asarray(centres, jnp.float32)
        model = jnp.eye(4) if transform is None else jnp.asarray(transform, jnp.float32)
        view = camera.view_matrix() @ model
        z = centres @ view[2, :3] + view[2, 3]
        xp = jnp
    else:  # the view-space z of each centre: minus its distance along the view direction
        c = np.asarray(centres, np.float64)
        if transform is not None:
            m = np.asarray(transform, np.float64)
            c = c @ m[:3, :3].T + m[:3, 3]
        eye = np.asarray(camera.eye, np.float64)
        f = np.asarray(camera.target, np.float64) - eye
        z = -((c - eye) @ (f / np.linalg.norm(f)))
        xp = np
    tri = xp.asarray(mesh.triangles).reshape(-1, 2, 3)
    quad = tri[:, 0, 0] // 4  # the particle each triangle pair draws (4 vertices each)
    order = xp.argsort(z[quad], stable=True)  # most negative (farthest) first
    return mesh.replace(triangles=tri[order].reshape(-1, 3))


class ParticleEffect(_SheetMixin, Effect):
    """Camera-facing particle billboards, each with its own frame, size, colour, alpha.

    The mesh is a `particle_mesh`; per vertex the shader reads the corner XY, ``offset``,
    ``velocity``, ``size``, ``frame``, ``phase`` and the RGBA colour. Per particle:

        a = fractional(time / lifetime + phase),  age = lifetime a
        centre = offset + velocity age
        edge = size * size scale * (1 + growth a)
        frame = floor(frame + frame rate * age), wrapped modulo rows * cols
        alpha = colour.a * opacity * smoothstep(0, fade, a) * smoothstep(1, 1 - fade, a)

    and the billboard is Minko's: the centre in view space plus the corner times the edge,
    then projected. The texel of the frame (`sheet_uv`) is multiplied by the colour.

    Args:
        count: number of particles of `default_mesh()`.
        blending: "alpha" (sorted back to front, Minko's ALPHA) or "additive" (order-free)
            or any blending of `jaxshade.Pass`.
        sort: sort back to front each frame (default: when blending is not additive).
        rows, cols: the sheet grid; texture: (H, W, 4) sheet (default per subclass).
        seed: the particle layout's random seed.
        max_fragments: the pass's fragment budget (default 64 per pixel; raise it for
            many large overlapping particles: the draw raises rather than drop any).

    Named parameters (defaults per subclass, see `PARAMS`): ``size scale``, ``growth``,
    ``frame rate`` (frames per second of age), ``lifetime`` (s), ``fade`` (fraction of
    the life spent fading in and out), ``opacity``.
    """

    description = "camera-facing particle billboards"
    animated = True
    culling = "none"
    sequential_frames = True  # `jaxshade.animate`: lax.map over frames, not vmap
    PARAMS = {"size scale": 1.0, "growth": 0.0, "frame rate": 0.0, "lifetime": 2.0,
              "fade": 0.2, "opacity": 1.0}  # fmt: skip
    COUNT = 32
    GRID = (5, 5)
    BLENDING = "alpha"
    BACKGROUND = (0.03, 0.03, 0.06, 1.0)

    def __init__(self, count: int | None = None, blending=None, sort: bool | None = None,
                 rows: int | None = None, cols: int | None = None, texture=None,
                 seed: int = 0, max_fragments: int | None = None):  # fmt: skip
        self.count = int(self.COUNT if count is None else count)
        self.max_fragments = max_fragments
        if self.count < 1:
            raise ValueError(f"{type(self).__name__}: `count` must be >= 1, got {count!r}")
        self.blending = self.BLENDING if blending is None else blending
        additive = self.blending == "additive"
        self.sort = (not additive) if sort is None else bool(sort)
        self.rows, self.cols = _check_grid(rows or self.GRID[0], cols or self.GRID[1])
        self.texture = texture
        self.seed = int(seed)
        _ = self.program  # built outside any jax trace (see MultiPassEffect.build_programs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(count={self.count}, blending={self.blending!r})"

    def _p(self, name: str):
        """The named parameter `name` with this class's default (`PARAMS`)."""
        return self.get_named_parameter(name, self.PARAMS[name])

    def output_position(self):
        corner = self.get_vertex_attribute("XY")
        offset = self.get_vertex_attribute("offset", 3)
        velocity = self.get_vertex_attribute("velocity", 3)
        size = self.get_vertex_attribute("size", 1)
        frame0 = self.get_vertex_attribute("frame", 1)
        phase = self.get_vertex_attribute("phase", 1)
        lifetime = self._p("lifetime")
        a = self.fractional(self.add(self.divide(self.time, lifetime), phase))
        age = self.multiply(lifetime, a)
        centre = self.add(offset, self.multiply(velocity, age))
        edge = size * self._p("size scale") * (1.0 + self._p("growth") * a)
        p = self.multiply4x4(self.float4(centre, 1.0), self.local_to_view_matrix)
        p = self.add(p, self.float4(self.multiply(corner, edge), 0.0, 0.0))
        fade = self.max(self._p("fade"), 1e-4)
        life = self.smoothstep(0.0, fade, a) * self.smoothstep(1.0, 1.0 - fade, a)
        color = self.vertex_rgba
        self._color = self.float4(color.rgb, color.a * life * self._p("opacity"))
        self._frame = self.floor(self.add(frame0, self.multiply(self._p("frame rate"), age)))
        self._corner = corner
        return self.multiply4x4(p, self.projection_matrix)

    def output_color(self):
        # the frame id is constant over a quad: round away the interpolation's rounding
        frame = self.floor(self.add(self.interpolate(self._frame), 0.5))
        texel = self.sheet_sample(frame, self.interpolate(self._corner))
        return self.multiply(texel, self.interpolate(self._color))

    # -- the particle layout -------------------------------------------------------------
    def spawn(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Per-particle arrays for `particle_mesh` (override in subclasses)."""
        raise NotImplementedError

    def sheet(self) -> np.ndarray:
        """The spritesheet texture (default: the explosion asset)."""
        return _assets.load_explosion() if self.texture is None else np.asarray(self.texture)

    def default_mesh(self) -> js.Mesh:
        """`count` particles laid out by `spawn` with the seeded generator."""
        return particle_mesh(**self.spawn(np.random.default_rng(self.seed), self.count))

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """Particle meshes as they are; any other mesh becomes one particle at each of its
        vertices (at most 512, evenly subsampled), with this effect's other attributes."""
        if all(a in mesh.components() for a in PARTICLE_ATTRIBUTES):
            return mesh
        pts = np.asarray(mesh.positions, np.float32)
        pts = pts[np.linspace(0, len(pts) - 1, min(len(pts), 512)).astype(int)]
        fields = self.spawn(np.random.default_rng(self.seed), len(pts))
        fields["offsets"] = pts
        fields["velocities"] = np.zeros_like(pts)
        return particle_mesh(**fields)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return js.Camera.look_at(eye=(0.0, 0.6, 5.0), target=(0.0, 0.3, 0.0), aspect=aspect)

    def render_kwargs(self) -> dict:
        return {"background": self.BACKGROUND, "textures": {"diffuseMap": self.sheet()}}

    def passes(self, mesh: js.Mesh, camera: js.Camera, params=None, time=0.0) -> list[js.Pass]:
        """The particle pass (sorted back to front at `time` when `sort`)."""
        p = _split_params(params, self)
        if self.sort:
            lifetime = p.get("lifetime", self.parameters["lifetime"])
            mesh = sort_back_to_front(mesh, camera, particle_centres(mesh, time, lifetime))
        n = int(mesh.num_triangles) // 2
        return [js.Pass(self, mesh, camera, params=p, blending=self.blending,
                        depth_write=False, culling="none", max_layers=max(n, 1),
                        max_fragments=self.max_fragments, antialias=False)]  # fmt: skip

    def render_scene(self, size, params=None, mesh=None, time=0.0):
        """All particles in one blended pass, composited in submission order in one
        pass over their covered tiles (`max_layers` = particle count is the bound when
        the blend is peeled instead: a quad's two triangles never overlap)."""
        mesh = self.prepare_mesh(self.default_mesh() if mesh is None else mesh)
        kw = self.render_kwargs()
        cam = self.default_camera(aspect=size[0] / size[1])
        return js.render_passes(self.passes(mesh, cam, params, time), size, kw["background"],
                                kw["textures"], time=time)  # fmt: skip


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _hsv(h, s, v) -> np.ndarray:
    k = np.mod(np.stack([5.0 + h * 6, 3.0 + h * 6, 1.0 + h * 6], -1), 6.0)
    return v[..., None] - v[..., None] * s[..., None] * np.clip(np.minimum(k, 4 - k), 0, 1)


class Particles(ParticleEffect):
    """A fountain of sparks: each particle its own sheet frame (animated at 12 frames a
    second), size, hue and opacity; alpha-blended, sorted back to front every frame.

    Defaults: 32 particles over the explosion sheet; ``size scale`` 1, ``growth`` 0.3,
    ``frame rate`` 12, ``lifetime`` 2.5 s, ``fade`` 0.2, ``opacity`` 1. Options as
    `ParticleEffect`.
    """

    description = "particle billboards: own frame, size, colour and alpha each, alpha-blended"
    PARAMS = {"size scale": 1.0, "growth": 0.3, "frame rate": 12.0, "lifetime": 2.5,
              "fade": 0.2, "opacity": 1.0}  # fmt: skip

    def spawn(self, rng, n):
        angle = rng.uniform(0, 2 * math.pi, n)
        spread = rng.uniform(0.15, 0.55, n)
        up = rng.uniform(0.9, 1.5, n)
        vel = np.stack([spread * np.cos(angle), up, spread * np.sin(angle)], 1)
        rgb = _hsv(rng.uniform(0, 1, n), rng.uniform(0.35, 0.8, n), np.ones(n))
        start = np.stack([rng.normal(0, 0.08, n), np.full(n, -1.2), rng.normal(0, 0.08, n)], 1)
        return {
            "offsets": start,
            "velocities": vel,
            "sizes": rng.uniform(0.45, 1.1, n),
            "frames": rng.integers(0, 12, n).astype(np.float32),
            "phases": rng.uniform(0, 1, n),
            "colors": np.concatenate([rgb, rng.uniform(0.55, 1.0, (n, 1))], 1),
        }


class Explosion(ParticleEffect):
    """An explosion: particles playing the explosion spritesheet over their life,
    additive (Minko 2012's SRC_ALPHA | ONE, order-free: no sort).

    Each particle plays the 25 frames once per ``lifetime`` (1 s, Minko's timeline, at
    ``frame rate`` 25), starting at frame 0, bursting outward from the centre with a
    random delay (``phase``), growing by ``growth`` 0.8. Defaults: 14 particles, ``size
    scale`` 1, ``fade`` 0.05, ``opacity`` 1.
    """

    description = "an explosion: spritesheet particles bursting outward, additive blending"
    PARAMS = {"size scale": 1.0, "growth": 0.8, "frame rate": 25.0, "lifetime": 1.0,
              "fade": 0.05, "opacity": 1.0}  # fmt: skip
    COUNT = 14
    BLENDING = "additive"
    BACKGROUND = (0.02, 0.02, 0.03, 1.0)

    def spawn(self, rng, n):
        d = _unit_vectors(rng, n)
        d[0] = 0.0  # the main fireball stays put
        speed = rng.uniform(0.4, 1.1, n)
        tint = np.concatenate([np.ones((n, 3)), rng.uniform(0.7, 1.0, (n, 1))], 1)
        sizes = rng.uniform(0.9, 1.6, n)
        sizes[0] = 2.2
        phases = -rng.uniform(0.0, 0.25, n)  # later starts: negative phase
        phases[0] = 0.0
        return {
            "offsets": d * 0.15,
            "velocities": d * speed[:, None],
            "sizes": sizes,
            "frames": np.zeros(n),
            "phases": np.mod(phases, 1.0),
            "colors": tint,
        }

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return js.Camera.look_at(eye=(0.0, 0.0, 4.0), aspect=aspect)


class Fog(ParticleEffect):
    """Clouds (or fog): many large soft alpha-blended puffs drifting in the wind, a
    procedural soft texture (`_assets.soft_puff`: radial falloff times fbm, 1 x 1 grid),
    sorted back to front every frame.

    Defaults: 28 particles in a 6 x 1.2 x 4 box, drifting +x at 0.12-0.25 units/s,
    ``size scale`` 1, ``growth`` 0.25, ``lifetime`` 12 s, ``fade`` 0.3, ``opacity`` 0.8.
    """

    description = "clouds: large soft alpha-blended particles with a procedural texture, sorted"
    PARAMS = {"size scale": 1.0, "growth": 0.25, "frame rate": 0.0, "lifetime": 12.0,
              "fade": 0.3, "opacity": 0.8}  # fmt: skip
    COUNT = 28
    GRID = (1, 1)
    BACKGROUND = (0.36, 0.56, 0.82, 1.0)

    def sheet(self) -> np.ndarray:
        return _assets.soft_puff(64) if self.texture is None else np.asarray(self.texture)

    def spawn(self, rng, n):
        pos = np.stack([rng.uniform(-3.5, 2.0, n), rng.uniform(-0.5, 0.7, n),
                        rng.uniform(-3.0, 1.0, n)], 1)  # fmt: skip
        vel = np.stack([rng.uniform(0.12, 0.25, n), rng.uniform(-0.01, 0.02, n), np.zeros(n)], 1)
        grey = rng.uniform(0.85, 1.0, n)
        colors = np.stack([grey, grey, np.minimum(grey + 0.04, 1.0), rng.uniform(0.5, 0.85, n)], 1)
        return {
            "offsets": pos,
            "velocities": vel,
            "sizes": rng.uniform(1.6, 2.8, n),
            "frames": np.zeros(n),
            "phases": rng.uniform(0, 1, n),
            "colors": colors,
        }

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        return js.Camera.look_at(eye=(0.0, 0.2, 4.5), target=(0.0, 0.1, -1.0), aspect=aspect)


register("spritesheet", Spritesheet)
register("particles", Particles)
register("explosion", Explosion)
register("fog", Fog)
