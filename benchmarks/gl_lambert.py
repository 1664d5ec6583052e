"""The OpenGL peer of the benchmark: per-pixel Lambert through moderngl (Mesa llvmpipe, EGL).

The same scene as jaxshade's benchmark Lambert shader (`jaxshade._bench.Lambert`): vertex
positions transformed by the camera's `world_to_clip()` matrix (the mesh is in world
space), the normal interpolated perspective-correctly and normalized per pixel, and

    colour = diffuse.rgb * saturate(-dot(normalize(light), n)),   alpha = diffuse.a

written in GLSL 330. Render states follow jaxshade's defaults: counter-clockwise front
faces, back faces culled, depth test LESS with depth write, depth cleared to 1.0.

The mesh, program, vertex array and framebuffer are created once (as a real application
would); one timed *frame* is clear + draw + `fbo.read` of the whole RGBA float32 colour
buffer (the same data jaxshade returns), so the readback forces the draw to finish.

    from benchmarks.gl_lambert import GLLambert, gl_unavailable_reason
    if gl_unavailable_reason() is None:
        with GLLambert(positions, normals, triangles, (512, 512)) as gl:
            img = gl.render(camera.world_to_clip(), light=(1, -1, -1), diffuse=(1, .8, .6, 1))
            seconds = gl.time_frame(mvp, light, diffuse)

Images come back with row 0 on top, like jaxshade's.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


_VERTEX_SHADER = """#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec3 in_normal;
out vec3 v_normal;
void main() {
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    v_normal = in_normal;
}
"""

_FRAGMENT_SHADER = """#version 330
uniform vec3 u_light;
uniform vec4 u_diffuse;
in vec3 v_normal;
out vec4 frag_color;
void main() {
    vec3 n = normalize(v_normal);
    vec3 l = normalize(u_light);
    float lambert = clamp(-dot(l, n), 0.0, 1.0);
    frag_color = vec4(u_diffuse.rgb * lambert, u_diffuse.a);
}
"""

_CTX: Any = None
_CTX_BACKEND: str | None = None
_CTX_ERROR: str | None = None


def gl_context():
    """The process-wide standalone moderngl context (EGL first, then the default backend).

    Raises `RuntimeError` with the reason when no OpenGL 3.3 context can be created.
    """
    global _CTX, _CTX_BACKEND, _CTX_ERROR
    if _CTX is None and _CTX_ERROR is None:
        try:
            import moderngl
        except Exception as exc:  # ImportError, or a broken binary module
            _CTX_ERROR = f"moderngl is not importable ({exc})"
        else:
            errors = []
            for backend in ("egl", None):
                kwargs: dict[str, Any] = {"backend": backend} if backend else {}
                try:
                    _CTX = moderngl.create_standalone_context(require=330, **kwargs)
                    _CTX_BACKEND = backend or "default"
                    break
                except Exception as exc:
                    errors.append(f"{backend or 'default'} backend: {exc}")
            if _CTX is None:
                _CTX_ERROR = "no OpenGL 3.3 context (" + "; ".join(errors) + ")"
    if _CTX is None:
        raise RuntimeError(_CTX_ERROR)
    return _CTX


def gl_unavailable_reason() -> str | None:
    """None when an OpenGL context works, else a sentence saying why not."""
    try:
        gl_context()
    except RuntimeError as exc:
        return str(exc)
    return None


def gl_info() -> dict[str, str] | None:
    """{"renderer", "vendor", "version", "backend"} of the context, None without OpenGL."""
    if gl_unavailable_reason() is not None:
        return None
    ctx = gl_context()
    return {
        "renderer": str(ctx.info["GL_RENDERER"]),
        "vendor": str(ctx.info["GL_VENDOR"]),
        "version": str(ctx.info["GL_VERSION"]),
        "backend": str(_CTX_BACKEND),
    }


class GLLambert:
    """A persistent OpenGL Lambert renderer for one mesh at one image size.

    **Arguments:**

    - `positions`: (V, 3) world-space vertex positions.
    - `normals`: (V, 3) vertex normals (interpolated, then normalized per pixel).
    - `triangles`: (T, 3) vertex indices, counter-clockwise = front facing.
    - `size`: (W, H) in pixels.
    - `culling`: "back" (default, jaxshade's), "front" or "none".

    Use as a context manager (or call `release()`) to free the GL objects.
    """

    def __init__(self, positions, normals, triangles, size, culling: str = "back") -> None:
        if culling not in ("back", "front", "none"):
            raise ValueError(f"culling must be 'back', 'front' or 'none', not {culling!r}")
        import moderngl

        self._mgl = moderngl
        self.ctx = ctx = gl_context()
        self.size = (int(size[0]), int(size[1]))
        self.culling = culling
        pos = np.asarray(positions, np.float32).reshape(-1, 3)
        nrm = np.asarray(normals, np.float32).reshape(-1, 3)
        tri = np.asarray(triangles, np.int32).reshape(-1, 3)
        self.num_triangles = len(tri)
        vertices = np.ascontiguousarray(np.concatenate([pos, nrm], axis=1), np.float32)
        self.prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.vbo = ctx.buffer(vertices.tobytes())
        self.ibo = ctx.buffer(np.ascontiguousarray(tri, np.int32).tobytes())
        self.vao = ctx.vertex_array(
            self.prog, [(self.vbo, "3f 3f", "in_pos", "in_normal")], index_buffer=self.ibo
        )
        self.color = ctx.texture(self.size, 4, dtype="f4")
        self.depth = ctx.depth_texture(self.size)
        self.fbo = ctx.framebuffer(color_attachments=[self.color], depth_attachment=self.depth)

    # ---------------------------------------------------------------------------------
    def _draw(self, mvp, light, diffuse) -> None:
        mgl, ctx = self._mgl, self.ctx
        self.fbo.use()
        ctx.viewport = (0, 0, *self.size)
        ctx.disable(mgl.BLEND)
        ctx.front_face = "ccw"
        if self.culling == "none":
            ctx.disable(mgl.CULL_FACE)
        else:
            ctx.enable(mgl.CULL_FACE)
            ctx.cull_face = self.culling
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        # GL reads matrices column-major: the bytes of the transpose of a row-major array.
        m = np.asarray(mvp, np.float32).reshape(4, 4)
        uniforms: Any = self.prog  # moderngl's members are Uniform | Attribute | ...
        uniforms["u_mvp"].write(np.ascontiguousarray(m.T).tobytes())
        uniforms["u_light"].value = tuple(float(x) for x in np.ravel(light)[:3])
        uniforms["u_diffuse"].value = tuple(float(x) for x in np.ravel(diffuse)[:4])
        self.fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self.vao.render(mgl.TRIANGLES)

    def frame(self, mvp, light, diffuse) -> bytes:
        """One benchmark frame: clear, draw and read the RGBA float32 buffer back."""
        self._draw(mvp, light, diffuse)
        return self.fbo.read(components=4, dtype="f4")

    def render(self, mvp, light=(1.0, -1.0, -1.0), diffuse=(1.0, 0.8, 0.6, 1.0)) -> np.ndarray:
        """Render and return the (H, W, 4) float32 image, row 0 on top, black background.

        `mvp`: (4, 4) world -> clip matrix in the column-vector convention (e.g.
        `camera.world_to_clip()`); `light`: the direction the light travels (normalized in
        the shader); `diffuse`: RGBA diffuse colour.
        """
        w, h = self.size
        data = self.frame(mvp, light, diffuse)
        return np.frombuffer(data, np.float32).reshape(h, w, 4)[::-1].copy()

    def time_frame(self, mvp, light=(1.0, -1.0, -1.0), diffuse=(1.0, 0.8, 0.6, 1.0)) -> float:
        """Wall-clock seconds of one `frame` (draw + readback)."""
        t0 = time.perf_counter()
        self.frame(mvp, light, diffuse)
        return time.perf_counter() - t0

    # ---------------------------------------------------------------------------------
    def release(self) -> None:
        """Free the GL objects (the shared context stays)."""
        for name in ("fbo", "color", "depth", "vao", "ibo", "vbo", "prog"):
            obj = self.__dict__.pop(name, None)
            if obj is not None:
                obj.release()

    def __enter__(self) -> GLLambert:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
