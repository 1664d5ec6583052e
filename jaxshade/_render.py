"""`render`: where the compiled shader graph meets the rasterizer.

One draw is: uniform stage (once) -> vertex stage (`jax.vmap` over vertices) -> binned
rasterization (which triangle is visible at each pixel; not differentiable) ->
differentiable perspective-correct barycentrics recomputed from the clip positions ->
fragment stage (`jax.vmap` over pixels) -> kill and compositing over the background ->
analytic edge antialiasing (silhouette and occlusion gradients).

The whole draw is one cached `jax.jit` keyed by the program's structure, the image size
and the render states; parameter values, meshes, cameras and textures are inputs, so a
new value never retraces.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _compile
from ._antialias import antialias
from ._camera import Camera
from ._compile import FragmentContext, Program, eval_fragment, eval_uniforms, eval_vertex
from ._ops import canonical_name
from ._raster import CULLING_MODES, barycentrics, check_size, pixel_ndc, rasterize
from ._texture import construct_mip, texture


TRACES = {"render": 0}  # incremented each time the draw is traced (tests count retraces)


def _program(shader) -> Program:
    if isinstance(shader, Program):
        return shader
    prog = getattr(shader, "program", None)
    if not isinstance(prog, Program):
        raise TypeError(
            f"`shader` must be a jaxshade.Shader instance, got {type(shader).__name__}; "
            "instantiate the class (MyShader()) or use jaxshade.effects.get(name)"
        )
    return prog


def check_params(prog: Program, params: Mapping[str, Any] | None) -> dict[str, jax.Array]:
    """Validate `params` against the program; return {name: flat float32 array} for all."""
    infos = {p.name: p for p in prog.params}
    given = {}
    for raw, value in (params or {}).items():
        name = canonical_name(str(raw))
        if name not in infos:
            valid = ", ".join(sorted(infos)) or "(this shader has none)"
            raise ValueError(f"unknown parameter {raw!r}; valid parameters: {valid}")
        given[name] = value
    out = {}
    for name, info in infos.items():
        if name not in given:
            out[name] = jnp.asarray(np.array(info.default, np.float32))
            continue
        try:
            arr = jnp.asarray(given[name], jnp.float32)
        except (TypeError, ValueError):
            raise ValueError(
                f"parameter {name!r} must be numbers of shape {info.shape or '()'}, "
                f"got {given[name]!r}"
            ) from None
        if arr.size != info.size:
            raise ValueError(
                f"parameter {name!r} must have {info.size} component(s) (shape "
                f"{info.shape or '()'}), got shape {tuple(arr.shape)}"
            )
        out[name] = arr.reshape(-1)
    return out


def _check_textures(prog: Program, textures: Mapping[str, Any] | None):
    textures = dict(textures or {})
    unknown = sorted(set(textures) - set(prog.textures))
    if unknown:
        valid = ", ".join(prog.textures) or "(this shader samples none)"
        raise ValueError(f"unknown texture(s) {unknown}; the shader samples: {valid}")
    missing = [t for t in prog.textures if t not in textures]
    if missing:
        raise ValueError(
            f"the shader samples texture(s) {missing} but `textures` does not give them; "
            f"pass textures={{{', '.join(repr(m) + ': array' for m in missing)}}}"
        )
    out = {}
    for name, tex in textures.items():
        arr = jnp.asarray(tex, jnp.float32)
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.ndim != 3 or not 1 <= arr.shape[-1] <= 4 or 0 in arr.shape:
            raise ValueError(
                f"texture {name!r} must have shape (H, W, C) with C in 1..4, got {arr.shape}"
            )
        if arr.shape[-1] == 1:
            arr = jnp.concatenate([arr, arr, arr, jnp.ones_like(arr)], axis=-1)
        elif arr.shape[-1] == 2:
            arr = jnp.concatenate([arr[..., :1]] * 3 + [arr[..., 1:]], axis=-1)
        elif arr.shape[-1] == 3:
            arr = jnp.concatenate([arr, jnp.ones_like(arr[..., :1])], axis=-1)
        out[name] = arr
    return out


def mesh_inputs(prog: Program, mesh) -> tuple[dict[str, jax.Array], jax.Array]:
    """The vertex attributes the program reads, {component: (V, k)}, and triangles."""
    for attr in ("triangles", "component", "components"):
        if not hasattr(mesh, attr):
            raise TypeError(
                f"`mesh` must be a jaxshade.Mesh (or built-in mesh), got {type(mesh).__name__}"
            )
    available = mesh.components()
    attrs = {}
    for name, _size, _pad in prog.attributes:
        if name not in available:
            have = ", ".join(sorted(available))
            raise ValueError(
                f"the shader reads vertex attribute {name!r} but the mesh has only: {have}; "
                f"give the mesh that component (e.g. Mesh(..., attributes={{{name!r}: ...}}))"
            )
        attrs[name] = jnp.asarray(mesh.component(name), jnp.float32)
    if not attrs:  # the vertex count must still be known
        attrs["XYZ"] = jnp.asarray(mesh.component("XYZ"), jnp.float32)
    return attrs, jnp.asarray(mesh.triangles, jnp.int32)


def _builtins(cam: Camera, transform: jax.Array, size, time) -> dict[str, jax.Array]:
    model = transform
    view = cam.view_matrix()
    proj = cam.projection_matrix()
    inv_model = jnp.linalg.inv(model)
    eye4 = jnp.concatenate([cam.eye, jnp.ones((1,))])
    # Built-in matrices use Minko's row-vector convention: the transposes.
    mats = {
        "local_to_screen_matrix": proj @ view @ model,
        "local_to_world_matrix": model,
        "world_to_local_matrix": inv_model,
        "world_to_screen_matrix": proj @ view,
        "world_to_view_matrix": view,
        "local_to_view_matrix": view @ model,
        "projection_matrix": proj,
    }
    out = {k: m.T.reshape(-1) for k, m in mats.items()}
    out["camera_position"] = eye4
    out["camera_local_position"] = inv_model @ eye4
    out["camera_direction"] = cam.direction
    out["camera_near"] = cam.near.reshape(1)
    out["camera_far"] = cam.far.reshape(1)
    out["viewport_size"] = jnp.array([float(size[0]), float(size[1])])
    out["time"] = jnp.asarray(time, jnp.float32).reshape(1)
    return out


# --------------------------------------------------------------------------------------
# Per-pixel hooks used by the fragment evaluator


def persp_bary(p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Barycentrics at NDC point p (2,) of the triangle with clip vertices v (3, 4).

    Returns (perspective-correct (3,), window-linear (3,)).
    """
    q = jnp.concatenate([p, jnp.ones((1,), p.dtype)])
    h = v[:, jnp.array([0, 1, 3])]
    beta = jnp.stack([jnp.dot(q, jnp.cross(h[(i + 1) % 3], h[(i + 2) % 3])) for i in range(3)])
    total = jnp.sum(beta)
    b = beta / jnp.where(total != 0, total, 1.0)
    bw = b * v[:, 3]
    lin = bw / jnp.where(jnp.sum(bw) != 0, jnp.sum(bw), 1.0)
    return b, lin


def _edge_distance(size):
    w_img, h_img = size

    def f(p, v, bary):
        q = jnp.concatenate([p, jnp.ones((1,), p.dtype)])
        h = v[:, jnp.array([0, 1, 3])]
        out = []
        for i in range(3):
            c = jnp.cross(h[(i + 1) % 3], h[(i + 2) % 3])  # edge line in homogeneous NDC
            grad = jnp.stack([2.0 * c[0] / w_img, 2.0 * c[1] / h_img])
            out.append(jnp.abs(jnp.dot(q, c)) / jnp.maximum(jnp.linalg.norm(grad), 1e-20))
        return jnp.stack(out)

    return f


def _fragment_position(size):
    w_img, h_img = size

    def f(p, v, bary):
        b = bary[0]
        z = jnp.dot(b, v[:, 2])
        w = jnp.dot(b, v[:, 3])
        x_win = (p[0] + 1.0) * 0.5 * w_img
        y_win = (1.0 - p[1]) * 0.5 * h_img
        return jnp.stack([x_win, y_win, (z / w) * 0.5 + 0.5, 1.0 / w])

    return f


def _texture_hook(textures: dict, mips: dict):
    def f(name, uv, uv_da, filt, mip, wrap):
        return texture(
            textures[name], uv, filter=filt, mip=mip, wrap=wrap, uv_da=uv_da,
            mip_levels=mips.get(name),
        )  # fmt: skip

    return f


# --------------------------------------------------------------------------------------
# The draw


def draw(prog: Program, size, culling: str, params, attrs, tri, cam, textures, time, transform):
    """Run one draw, traced (no validation). Returns (rgba (H,W,4), alive-mask (H,W),
    rast, clip positions (V,4))."""
    TRACES["render"] += 1
    w_img, h_img = size
    uni = eval_uniforms(prog, params, _builtins(cam, transform, size, time))
    n_vert = next(iter(attrs.values())).shape[0]
    clip, vary = jax.vmap(lambda a, i: eval_vertex(prog, uni, a, i))(
        attrs, jnp.arange(n_vert, dtype=jnp.int32)
    )
    rast = rasterize(clip, tri, size, culling=culling)
    covered = rast.tri_id >= 0
    t = jnp.where(covered, rast.tri_id, 0).reshape(-1)
    tri_clip = clip[tri[t]] if tri.shape[0] else jnp.zeros((t.shape[0], 3, 4))
    tri_vary = vary[tri[t]] if tri.shape[0] else jnp.zeros((t.shape[0], 3, vary.shape[-1]))
    mips = {
        ins.attrs[0]: construct_mip(textures[ins.attrs[0]])
        for ins in prog.instrs
        if ins.op == "sample_texture" and ins.attrs[2] != "none"
    }
    hooks = {
        "bary": persp_bary,
        "edge_distance": _edge_distance(size),
        "fragment_position": _fragment_position(size),
        "texture": _texture_hook(textures, mips),
    }

    def shade(p, tc, tv):
        ctx = FragmentContext(prog, uni, tc, tv, size, textures, hooks)
        return eval_fragment(ctx, p)

    p = pixel_ndc(size).reshape(-1, 2)
    rgba, alive = jax.vmap(shade)(p, tri_clip, tri_vary)
    rgba = jnp.where(covered.reshape(-1, 1), rgba, 0.0).reshape(h_img, w_img, 4)
    alive = jnp.where(covered.reshape(-1), alive, 0.0).reshape(h_img, w_img)
    return rgba, alive, rast, clip


def _render_impl(prog, size, culling, aa, params, attrs, tri, cam, textures, bg, time, xf):
    rgba, alive, rast, clip = draw(prog, size, culling, params, attrs, tri, cam, textures, time, xf)
    img = bg + alive[..., None] * (rgba - bg)
    if aa:
        img = antialias(img, rast, clip, tri)
    return img


_render_jit = jax.jit(_render_impl, static_argnums=(0, 1, 2, 3))


def render(
    shader,
    mesh,
    camera: Camera | None = None,
    size: tuple[int, int] = (256, 256),
    params: Mapping[str, Any] | None = None,
    textures: Mapping[str, Any] | None = None,
    background=(0.0, 0.0, 0.0, 1.0),
    *,
    time=0.0,
    transform=None,
    culling: str | None = None,
    antialias: bool = True,
) -> jax.Array:
    """Render `mesh` with `shader` seen by `camera` into an (H, W, 4) float32 image.

    **Arguments:**

    - `shader`: a `jaxshade.Shader` instance (its graph is compiled once and cached).
    - `mesh`: a `jaxshade.Mesh` (or any built-in from `jaxshade.meshes`).
    - `camera`: a `jaxshade.Camera`; default `Camera.look_at()` (eye (0, 0, 3)).
    - `size`: (W, H) in pixels.
    - `params`: {name: value} overriding the shader's named parameters (names with
      spaces or underscores both match). Values may be JAX tracers: `render` works
      under `jax.jit`, `jax.grad`, `jax.jacfwd` and `jax.vmap` with respect to them.
    - `textures`: {name: (H, W, C) float array in [0, 1]} for `sample_texture`.
    - `background`: RGBA (4,) behind the mesh and where fragments are killed.
    - `time`: the `time` built-in, in seconds.
    - `transform`: (4, 4) local-to-world matrix of the mesh (column-vector convention);
      default identity.
    - `culling`: override the shader's culling ("back", "front", "none").
    - `antialias`: run the analytic edge-antialiasing pass (needed for gradients at
      silhouettes; off gives the exact aliased image).

    **Returns:** (H, W, 4) float32 RGBA, row 0 at the top.
    """
    prog = _program(shader)
    w_img, h_img = check_size(size)
    culling = getattr(shader, "culling", "back") if culling is None else culling
    if culling not in CULLING_MODES:
        raise ValueError(f"`culling` must be one of {CULLING_MODES}, got {culling!r}")
    camera = Camera.look_at() if camera is None else camera
    if not isinstance(camera, Camera):
        raise TypeError(f"`camera` must be a jaxshade.Camera, got {type(camera).__name__}")
    pvals = check_params(prog, params)
    tex = _check_textures(prog, textures)
    attrs, tri = mesh_inputs(prog, mesh)
    bg = jnp.asarray(background, jnp.float32)
    if bg.shape == (3,):
        bg = jnp.concatenate([bg, jnp.ones((1,))])
    if bg.shape != (4,):
        raise ValueError(f"`background` must be RGBA (4 numbers), got shape {bg.shape}")
    xf = jnp.eye(4, dtype=jnp.float32) if transform is None else jnp.asarray(transform, jnp.float32)
    if xf.shape != (4, 4):
        raise ValueError(f"`transform` must be a (4, 4) matrix, got shape {xf.shape}")
    return _render_jit(
        prog, (w_img, h_img), culling, bool(antialias), pvals, attrs, tri, camera, tex, bg,
        jnp.asarray(time, jnp.float32), xf,
    )  # fmt: skip


_ = (_compile, barycentrics)


def evaluate_vertices(
    shader, mesh, camera: Camera | None = None, params=None, *, time=0.0, transform=None
) -> dict[str, jax.Array]:
    """Run only the vertex stage (for debugging and tests): no pixels are computed.

    **Returns:** {"position": (V, 4) clip positions, "varyings": (V, K) the concatenated
    varyings in the order of `shader.program.varyings`} as float32 arrays.
    """
    prog = _program(shader)
    camera = Camera.look_at() if camera is None else camera
    pvals = check_params(prog, params)
    attrs, _ = mesh_inputs(prog, mesh)
    xf = jnp.eye(4, dtype=jnp.float32) if transform is None else jnp.asarray(transform, jnp.float32)
    uni = eval_uniforms(prog, pvals, _builtins(camera, xf, (1, 1), time))
    n_vert = next(iter(attrs.values())).shape[0]
    clip, vary = jax.vmap(lambda a, i: eval_vertex(prog, uni, a, i))(
        attrs, jnp.arange(n_vert, dtype=jnp.int32)
    )
    return {"position": clip, "varyings": vary}
