"""OpenGL reference through moderngl, headless (EGL, e.g. Mesa llvmpipe), for the tests.

A real GPU pipeline following the same conventions as jaxshade: clip space as OpenGL,
counter-clockwise front faces, depth test LESS with depth write, depth cleared to 1.0,
depth range [0, 1] (window depth = z_ndc/2 + 1/2). Images come back with row 0 on TOP
(GL's row 0 is the bottom: rows are flipped on readback). GL differs from the conventions
only in details the tests tolerate: llvmpipe snaps to 1/256 pixel (not 1/16), its own fill
rule decides pixels exactly on edges, and it clips against the far plane geometrically.

- `gl_available()`, `gl_unavailable_reason()`: whether a context can be created, and why not.
- `gl_info()`: {"renderer", "vendor", "version", "backend"}, or None when unavailable.
- `render_gl(pos, tri, size, attrs, fragment_glsl, culling)`: general renderer.
- `rasterize_gl(pos, tri, size, culling)`: tri_id / bary / depth like the NumPy reference.

Everything that renders raises `GLUnavailable` (with the reason) when there is no context.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class GLUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created (moderngl missing, no EGL, no driver)."""


def _context_module():
    """benchmarks/gl_lambert.py, which owns the process-wide context (one piece of code
    opens it for the benchmark and the tests; the rendering here is independent)."""
    import importlib.util
    import pathlib
    import sys

    name = "_jaxshade_tests_gl_context"
    if name not in sys.modules:
        path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "gl_lambert.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None, path
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def get_context():
    """The shared standalone moderngl context (EGL first, then the default backend)."""
    try:
        return _context_module().gl_context()
    except RuntimeError as exc:
        raise GLUnavailable(str(exc)) from None


def gl_unavailable_reason() -> str | None:
    """None when OpenGL works, else a sentence saying why not (for pytest skip reasons)."""
    try:
        get_context()
    except GLUnavailable as exc:
        return f"OpenGL reference unavailable: {exc}"
    return None


def gl_available() -> bool:
    return gl_unavailable_reason() is None


def gl_info() -> dict | None:
    """Renderer information (e.g. renderer "llvmpipe (LLVM 15.0.6, 256 bits)"), None if no GL."""
    return _context_module().gl_info() if gl_available() else None


_VERTEX = """#version 330
in vec4 in_pos;
{inputs}
{outputs}
void main() {{
    gl_Position = in_pos;
{copies}
}}
"""

_FRAGMENT = """#version 330
{inputs}
out vec4 frag_color;
{body}
"""


def render_gl(
    pos,
    tri,
    size,
    attrs=None,
    fragment_glsl: str | None = None,
    culling: str = "back",
    *,
    interpolation: str = "smooth",
    depth_test: bool = True,
    background=(0.0, 0.0, 0.0, 0.0),
    return_depth: bool = False,
):
    """Draw an indexed triangle mesh with OpenGL into a float32 RGBA target.

    pos: (V, 4) clip-space positions, passed straight to gl_Position. tri: (T, 3) indices,
    drawn in order (triangles with a non-finite coordinate are left out). size: (W, H).

    attrs: (V, k) float32 per-vertex attributes, or None. They reach the fragment shader as
    `in vec4 v_attr0, v_attr1, ...`: columns 4i..4i+3 go to v_attr{i}, the last one padded
    with zeros. Every varying has the qualifier `interpolation` ("smooth" = perspective
    correct, "noperspective" = window linear, "flat" = provoking vertex, i.e. the last one).

    fragment_glsl: GLSL 330 statements placed inside `void main() { ... }`, writing
    `vec4 frag_color` (also available: gl_FragCoord, gl_FrontFacing, gl_PrimitiveID). If
    the text contains "void main" it is used as is after the declarations, so it may declare
    helper functions. Default: `frag_color = v_attr0;` with attrs, else opaque white.

    culling: "back", "front" or "none" (front faces are counter-clockwise in NDC).
    Depth test LESS with write (unless depth_test=False), depth cleared to 1.0, colour cleared
    to `background`; no blending. Returns (H, W, 4) float32 with row 0 on top, and also the
    (H, W) float32 window depth if return_depth.
    """
    if culling not in ("back", "front", "none"):
        raise ValueError(f"culling must be 'back', 'front' or 'none', not {culling!r}")
    if interpolation not in ("smooth", "flat", "noperspective"):
        raise ValueError(f"unknown interpolation {interpolation!r}")
    ctx = get_context()  # raises GLUnavailable first
    import moderngl

    W, H = (int(s) for s in size)
    pos = np.asarray(pos, np.float32).reshape(-1, 4)
    tri = np.asarray(tri, np.int64).reshape(-1, 3)
    tri = tri[np.all(np.isfinite(pos[tri]), axis=(1, 2))] if len(tri) else tri

    # De-index: one vertex per triangle corner, position then the attribute vec4s.
    n_attr = 0
    data = [pos[tri.reshape(-1)]]
    if attrs is not None:
        attrs = np.asarray(attrs, np.float32).reshape(len(pos), -1)
        n_attr = -(-attrs.shape[1] // 4)
        padded = np.zeros((len(pos), 4 * n_attr), np.float32)
        padded[:, : attrs.shape[1]] = attrs
        data.append(padded[tri.reshape(-1)])
    vertices = np.ascontiguousarray(np.concatenate(data, axis=1), np.float32)

    q = interpolation
    vs = _VERTEX.format(
        inputs="\n".join(f"in vec4 in_attr{i};" for i in range(n_attr)),
        outputs="\n".join(f"{q} out vec4 v_attr{i};" for i in range(n_attr)),
        copies="\n".join(f"    v_attr{i} = in_attr{i};" for i in range(n_attr)),
    )
    if fragment_glsl is None:
        fragment_glsl = "frag_color = v_attr0;" if n_attr else "frag_color = vec4(1.0);"
    body = fragment_glsl if "void main" in fragment_glsl else f"void main() {{\n{fragment_glsl}\n}}"
    fs = _FRAGMENT.format(
        inputs="\n".join(f"{q} in vec4 v_attr{i};" for i in range(n_attr)), body=body
    )

    color = ctx.texture((W, H), 4, dtype="f4")
    depth = ctx.depth_texture((W, H))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    objects = [fbo, color, depth]
    try:
        fbo.use()
        ctx.viewport = (0, 0, W, H)
        ctx.disable(moderngl.BLEND)
        ctx.front_face = "ccw"
        if culling == "none":
            ctx.disable(moderngl.CULL_FACE)
        else:
            ctx.enable(moderngl.CULL_FACE)
            ctx.cull_face = culling
        if depth_test:
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
        else:
            ctx.disable(moderngl.DEPTH_TEST)
        fbo.clear(*background, depth=1.0)
        if len(tri):
            prog = ctx.program(vertex_shader=vs, fragment_shader=fs)
            vbo = ctx.buffer(vertices.tobytes())
            objects += [prog, vbo]
            # Attributes the compiler optimised away are skipped in the buffer layout.
            fmt, names = ["4f" if "in_pos" in prog else "16x"], ["in_pos"][: "in_pos" in prog]
            for i in range(n_attr):
                used = f"in_attr{i}" in prog
                fmt.append("4f" if used else "16x")
                names += [f"in_attr{i}"] if used else []
            vao = ctx.vertex_array(prog, [(vbo, " ".join(fmt), *names)])
            objects.append(vao)
            vao.render(moderngl.TRIANGLES)
        ctx.finish()
        img = np.frombuffer(color.read(), np.float32).reshape(H, W, 4)[::-1].copy()
        if not return_depth:
            return img
        z = np.frombuffer(depth.read(), np.float32).reshape(H, W)[::-1].copy()
        return img, z
    finally:
        for obj in objects[::-1]:
            obj.release()


class GLRast(NamedTuple):
    tri_id: np.ndarray  # (H, W) int32, -1 where uncovered
    bary: np.ndarray  # (H, W, 3) float32 perspective-correct barycentrics, zeros where uncovered
    depth: np.ndarray  # (H, W) float32 window depth, 1.0 where uncovered


def rasterize_gl(pos, tri, size, culling="back") -> GLRast:
    """tri_id, bary and depth as OpenGL produces them (same layout as reference.rasterize_ref).

    The mesh is de-indexed; each corner carries (triangle index, one-hot corner) so that the
    fragment writes its triangle's index (constant over the triangle) and the perspective
    correct barycentrics.
    """
    pos = np.asarray(pos, np.float32).reshape(-1, 4)
    tri = np.asarray(tri, np.int64).reshape(-1, 3)
    T = len(tri)
    corners = pos[tri.reshape(-1)] if T else np.zeros((0, 4), np.float32)
    attrs = np.zeros((3 * T, 4), np.float32)
    attrs[:, 0] = np.repeat(np.arange(T), 3)
    attrs[:, 1:] = np.tile(np.eye(3, dtype=np.float32), (T, 1))
    img, z = render_gl(
        corners,
        np.arange(3 * T).reshape(T, 3),
        size,
        attrs,
        "frag_color = vec4(v_attr0.x + 1.0, v_attr0.yzw);",
        culling,
        return_depth=True,
    )
    tri_id = np.rint(img[..., 0]).astype(np.int32) - 1
    bary = np.where(tri_id[..., None] >= 0, img[..., 1:], 0).astype(np.float32)
    return GLRast(tri_id, bary, z)
