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

import functools
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array, Float
from numpy.typing import ArrayLike

from ._antialias import antialias, edge_line, neighbours
from ._cache import ensure_default_cache
from ._camera import Camera
from ._checks import MESSAGES, error_if, outputs_of, raise_for
from ._compile import FragmentContext, Program, eval_fragment, eval_uniforms, eval_vertex
from ._members import any_member
from ._ops import canonical_name
from ._raster import (
    _SELECT,
    CULLING_MODES,
    TILE,
    Rast,
    _bin,
    _chunk_coverage,
    _Mode,
    check_size,
    depth_at,
    next_after,
    pixel_ndc_at,
    pixel_ndc_rows,
    raster_keys,
)
from ._segscan import compact, segmented_compose
from ._shader import program_of as _program  # a shader's own errors pass unchanged
from ._states import States, blend, blend_affine, is_affine, make_states
from ._texture import construct_mip, texture
from ._tiered import TieredJit


TRACES = {"render": 0}  # incremented each time the draw is traced (tests count retraces)


def _xp(*xs):
    """NumPy for concrete host data, jax.numpy as soon as one input is a JAX array.

    Argument preparation runs eagerly before the compiled draw: each jax.numpy op there
    compiles and dispatches a small XLA computation of its own (about 1.3 s of a new
    process's first render went to that), while NumPy costs microseconds. JAX arrays
    (tracers under grad, vmap or jit included) keep jax.numpy, so they stay on their
    device and differentiable."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


def check_params(prog: Program, params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validate `params` against the program; return {name: flat float32 array} for all
    (NumPy for host values, JAX arrays as given: see `_xp`)."""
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
            out[name] = np.array(info.default, np.float32)
            continue
        try:
            arr = _xp(given[name]).asarray(given[name], np.float32)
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


def _check_textures(needed: tuple[str, ...], textures: Mapping[str, Any] | None):
    """Validate {name: (H, W, C) array} against the texture names a shader samples."""
    textures = dict(textures or {})
    unknown = sorted(set(textures) - set(needed))
    if unknown:
        valid = ", ".join(needed) or "(this shader samples none)"
        raise ValueError(f"unknown texture(s) {unknown}; the shader samples: {valid}")
    missing = [t for t in needed if t not in textures]
    if missing:
        raise ValueError(
            f"the shader samples texture(s) {missing} but `textures` does not give them; "
            f"pass textures={{{', '.join(repr(m) + ': array' for m in missing)}}}"
        )
    out = {}
    for name, tex in textures.items():
        xp = _xp(tex)
        arr = xp.asarray(tex, np.float32)
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.ndim != 3 or not 1 <= arr.shape[-1] <= 4 or 0 in arr.shape:
            raise ValueError(
                f"texture {name!r} must have shape (H, W, C) with C in 1..4, got {arr.shape}"
            )
        if arr.shape[-1] == 1:
            arr = xp.concatenate([arr, arr, arr, xp.ones_like(arr)], axis=-1)
        elif arr.shape[-1] == 2:
            arr = xp.concatenate([arr[..., :1]] * 3 + [arr[..., 1:]], axis=-1)
        elif arr.shape[-1] == 3:
            arr = xp.concatenate([arr, xp.ones_like(arr[..., :1])], axis=-1)
        out[name] = arr
    return out


def size_class(n: int) -> int:
    """The padded length of `n` vertices or triangles: the smallest of 16, 24, 32, 48,
    64, 96, ... (2^k and 1.5 x 2^k) at or above it; 0 stays 0.

    Draws compile per array shape: padding to these classes makes meshes of nearby
    sizes share one compiled draw (a folder of assets compiles a handful of times, not
    once per asset), for at most 50% more vertex and set-up work (no pixel work)."""
    if n <= 0:
        return 0
    c = 16
    while c < n:
        c = c * 3 // 2 if c & (c - 1) == 0 else c // 3 * 4  # 2^k -> 1.5 * 2^k -> 2^(k+1)
    return c


def pad_mesh(attrs: dict[str, Any], tri: Any) -> tuple[dict[str, Any], Any]:
    """`attrs` {component: (V, k)} and `tri` (T, 3) padded to their size classes.

    Padded vertices repeat the last vertex (finite values: nothing NaN reaches a
    gradient); padded triangles are (0, 0, 0), degenerate, which the rasterizer skips, so
    no pixel, gradient or error sees them. Triangle and vertex indices are unchanged."""
    n_vert = next(iter(attrs.values())).shape[0]
    n_tri = tri.shape[0]
    pv, pt = size_class(n_vert) - n_vert, size_class(n_tri) - n_tri
    if n_vert and pv:
        attrs = {
            k: _xp(a).concatenate([a, _xp(a).repeat(a[-1:], pv, axis=0)]) for k, a in attrs.items()
        }
    if n_tri and pt:
        tri = _xp(tri).concatenate([tri, _xp(tri).zeros((pt, 3), tri.dtype)])
    return attrs, tri


def mesh_inputs(prog: Program, mesh, pad: bool = True) -> tuple[dict[str, Any], Any]:
    """The vertex attributes the program reads, {component: (V', k)}, and triangles
    (T', 3), padded to their size classes (`pad_mesh`) unless `pad` is False."""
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
        a = mesh.component(name)
        attrs[name] = _xp(a).asarray(a, np.float32)
    if not attrs:  # the vertex count must still be known
        a = mesh.component("XYZ")
        attrs["XYZ"] = _xp(a).asarray(a, np.float32)
    tri = _xp(mesh.triangles).asarray(mesh.triangles, np.int32)
    return pad_mesh(attrs, tri) if pad else (attrs, tri)


_TOPOLOGY: dict[tuple, Any] = {}


def mesh_topology(mesh) -> Any:
    """(T', 3) int32 edge neighbours of a concrete mesh (cached; padded as `mesh_inputs`
    pads the triangles, with -1), None if it is traced."""
    try:
        tri = np.asarray(mesh.triangles, np.int32)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None  # traced triangles: the topology is computed inside the draw
    key = (tri.shape, hash(tri.tobytes()))
    nbr = _TOPOLOGY.get(key)
    if nbr is None:
        if len(_TOPOLOGY) > 64:
            _TOPOLOGY.clear()
        nbr = neighbours(tri)
        pad = size_class(tri.shape[0]) - tri.shape[0]
        nbr = _TOPOLOGY[key] = np.concatenate([nbr, np.full((pad, 3), -1, np.int32)])
    return nbr


def inverse4(m: jax.Array) -> jax.Array:
    """Inverse of a (4, 4) float32 matrix by cofactors (inf / NaN where it is singular).

    Why not `jnp.linalg.inv`: its LU decomposition lowers to a LAPACK call whose lowering
    (0.3 s: it loads the LAPACK bindings) and compile every first render paid, for one
    4x4 matrix. The cofactors: 2x2 minors of rows 0-1 (s) and of rows 2-3 (c)."""
    a = [[m[i, j] for j in range(4)] for i in range(4)]
    s0, s1, s2 = (a[0][0] * a[1][k] - a[1][0] * a[0][k] for k in (1, 2, 3))
    s3 = a[0][1] * a[1][2] - a[1][1] * a[0][2]
    s4 = a[0][1] * a[1][3] - a[1][1] * a[0][3]
    s5 = a[0][2] * a[1][3] - a[1][2] * a[0][3]
    c5 = a[2][2] * a[3][3] - a[3][2] * a[2][3]
    c4 = a[2][1] * a[3][3] - a[3][1] * a[2][3]
    c3 = a[2][1] * a[3][2] - a[3][1] * a[2][2]
    c2 = a[2][0] * a[3][3] - a[3][0] * a[2][3]
    c1 = a[2][0] * a[3][2] - a[3][0] * a[2][2]
    c0 = a[2][0] * a[3][1] - a[3][0] * a[2][1]
    det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    rows = [
        [a[1][1] * c5 - a[1][2] * c4 + a[1][3] * c3, -a[0][1] * c5 + a[0][2] * c4 - a[0][3] * c3,
         a[3][1] * s5 - a[3][2] * s4 + a[3][3] * s3, -a[2][1] * s5 + a[2][2] * s4 - a[2][3] * s3],
        [-a[1][0] * c5 + a[1][2] * c2 - a[1][3] * c1, a[0][0] * c5 - a[0][2] * c2 + a[0][3] * c1,
         -a[3][0] * s5 + a[3][2] * s2 - a[3][3] * s1, a[2][0] * s5 - a[2][2] * s2 + a[2][3] * s1],
        [a[1][0] * c4 - a[1][1] * c2 + a[1][3] * c0, -a[0][0] * c4 + a[0][1] * c2 - a[0][3] * c0,
         a[3][0] * s4 - a[3][1] * s2 + a[3][3] * s0, -a[2][0] * s4 + a[2][1] * s2 - a[2][3] * s0],
        [-a[1][0] * c3 + a[1][1] * c1 - a[1][2] * c0, a[0][0] * c3 - a[0][1] * c1 + a[0][2] * c0,
         -a[3][0] * s3 + a[3][1] * s1 - a[3][2] * s0, a[2][0] * s3 - a[2][1] * s1 + a[2][2] * s0],
    ]  # fmt: skip
    return jnp.stack([jnp.stack(r) for r in rows]) / det


def _builtins(cam: Camera, transform: Any, size, time) -> dict[str, jax.Array]:
    model = transform
    view = cam.view_matrix()
    proj = cam.projection_matrix()
    inv_model = inverse4(model)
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


def _dense_jvp(f):
    """`f(p (2,), v (3, 4)) -> array or tuple of arrays`, differentiated through its dense
    Jacobians: the tangent is `sum(J_p * dp) + sum(J_v * dv)`, with J from `jax.jacfwd`.

    Why: per fragment, f reads v component by component; the transpose of each read is a
    pad, and XLA's CPU loop emitter evaluates the whole chain of padded partial cotangents
    once per output element (12 per fragment; for the barycentrics that chain was 1/3 of
    cel shading's gradient, see `_bary_jvp`). Through J the cotangent of v is one
    multiply and a 3- or 6-term sum per element. A zero tangent (the pixel position under
    `grad`, the geometry under the screen-derivative `jacfwd`) costs nothing.
    """
    g = jax.custom_jvp(f)

    def rule(primals, tangents):
        out = f(*primals)
        t_out = jax.tree.map(jnp.zeros_like, out)
        for i, t in enumerate(tangents):
            if isinstance(t, SymbolicZero):
                continue
            axes = tuple(range(-t.ndim, 0))
            jac = jax.jacfwd(f, argnums=i)(*primals)  # leaves: out shape + arg shape
            t_out = jax.tree.map(lambda acc, j, t=t, axes=axes: acc + jnp.sum(j * t, axes),
                                 t_out, jac)  # fmt: skip
        return out, t_out

    g.defjvp(rule, symbolic_zeros=True)
    return g


def _lines(p: jax.Array, v: jax.Array) -> list[jax.Array]:
    """e_i = det(p~, v_j, v_k) for i = 0, 1, 2: the homogeneous edge functions at NDC
    point p (2,) of the triangle with clip vertices v (3, 4); component by component."""
    x, y, w = v[:, 0], v[:, 1], v[:, 3]
    out = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        out.append(edge_line(x[j], y[j], w[j], x[k], y[k], w[k]))
    return out


def _bary_parts(p: jax.Array, v: jax.Array):
    """The barycentrics and what their derivative reuses: (edge lines `_lines`, the sum
    of the edge functions and that of b w (each 1 where 0), b (3,), bw (3,))."""
    lines = _lines(p, v)
    beta = jnp.stack([c[0] * p[0] + c[1] * p[1] + c[2] for c in lines])
    total = beta[0] + beta[1] + beta[2]
    total = jnp.where(total != 0, total, 1.0)
    b = beta / total
    y = b * v[:, 3]
    sw = y[0] + y[1] + y[2]
    sw = jnp.where(sw != 0, sw, 1.0)
    return lines, total, sw, b, y / sw


def _persp_bary(p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    return _bary_parts(p, v)[3:]


@jax.custom_jvp
def persp_bary(p: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Barycentrics at NDC point p (2,) of the triangle with clip vertices v (3, 4).

    Returns (perspective-correct (3,), window-linear (3,)). Differentiated through its
    closed-form Jacobians (`_bary_jvp`)."""
    return _persp_bary(p, v)


@functools.partial(persp_bary.defjvp, symbolic_zeros=True)
def _bary_jvp(primals, tangents):
    """The tangent of (b, bw), written as the linear map it is, from materialised terms.

    beta_i = p~ . (u_j x u_k) with u the (x, y, w) columns of v and p~ = (p, 1), so
    d beta_i = du_j . (u_k x p~) - du_k . (u_j x p~) + dp . (a_i, b_i), with (a_i, b_i)
    the edge line's first coefficients; b = beta / sum(beta) and bw = b w / sum(b w)
    follow by the quotient rule. The shared terms (the three u_m x p~, b, bw and both
    sums' reciprocals) are materialised once (`optimization_barrier`), and kept finite.

    Why this form: forward mode (`jvp`, `jacfwd`) then costs a few products per tangent
    and fragment, and reverse mode's transpose is as small: each vertex's cotangent is
    one product of a materialised term and a scalar per element. Forming the (3, 3, 3)
    Jacobians per fragment and contracting them with every tangent made cel shading's
    `jacfwd` (1,280 triangles, 1024²) 1.1x slower; through JAX's differentiation of the
    formula, the reverse pass re-evaluated a chain of padded partial sums for each of
    v's 12 elements per fragment (a third of cel shading's gradient)."""
    p, v = primals
    dp, dv = tangents
    u = jnp.stack([v[:, 0], v[:, 1], v[:, 3]], axis=1)  # (3 vertices, (x, y, w))
    pt = jnp.stack([p[0], p[1], jnp.ones_like(p[0])])
    lines, total, sw, b, bw = _bary_parts(p, v)
    out = (b, bw)
    zero = (jnp.zeros((3,)), jnp.zeros((3,)))
    if isinstance(dv, SymbolicZero) and isinstance(dp, SymbolicZero):
        return out, zero
    ab = jnp.stack([jnp.stack([cl[0], cl[1]]) for cl in lines])  # (3, 2)
    terms = (b, bw, 1.0 / total, 1.0 / sw, ab, u[:, 2])
    d_beta = [jnp.zeros_like(total) for _ in range(3)]
    dw = [jnp.zeros_like(total) for _ in range(3)]
    if isinstance(dv, SymbolicZero):  # only the pixel moves: screen derivatives
        b, bw, inv_total, inv_sw, ab, w = jax.lax.optimization_barrier(terms)
    else:
        # A fragment of triangle 0 standing in for an uncovered pixel (masked, zero
        # cotangent) can be far outside it, where the sums vanish: no infinite term may
        # meet that zero in reverse mode (a NaN), so the terms are kept finite.
        # c[m] = u_m x p~, (3, 3).
        fin = tuple(jnp.where(jnp.isfinite(x), x, 0.0) for x in (*terms, jnp.cross(u, pt)))
        b, bw, inv_total, inv_sw, ab, w, c = jax.lax.optimization_barrier(fin)
        du = [[dv[m, 0], dv[m, 1], dv[m, 3]] for m in range(3)]
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            for q in range(3):
                d_beta[i] = d_beta[i] + du[j][q] * c[k, q] - du[k][q] * c[j, q]
        dw = [du[m][2] for m in range(3)]
    if not isinstance(dp, SymbolicZero):
        for i in range(3):
            d_beta[i] = d_beta[i] + dp[0] * ab[i, 0] + dp[1] * ab[i, 1]
    s_beta = d_beta[0] + d_beta[1] + d_beta[2]
    db = [(d_beta[i] - b[i] * s_beta) * inv_total for i in range(3)]
    dy = [w[i] * db[i] + b[i] * dw[i] for i in range(3)]
    s_y = dy[0] + dy[1] + dy[2]
    dbw = [(dy[i] - bw[i] * s_y) * inv_sw for i in range(3)]
    return out, (jnp.stack(db), jnp.stack(dbw))


def _edge_distance(size):
    w_img, h_img = size

    def f(p, v):
        # Distance in window pixels to each edge line (the line through the projected
        # edge, which stays right for clipped triangles): |e_i| / |grad_window e_i|.
        out = []
        for cx, cy, cw in _lines(p, v):
            gx, gy = 2.0 * cx / w_img, 2.0 * cy / h_img
            norm = jnp.sqrt(jnp.maximum(gx * gx + gy * gy, 1e-30))
            out.append(jnp.abs(cx * p[0] + cy * p[1] + cw) / norm)
        return jnp.stack(out)

    g = _dense_jvp(f)
    return lambda p, v, bary: g(p, v)


def _fragment_position(size):
    w_img, h_img = size

    def f(p, v):
        b = _persp_bary(p, v)[0]
        z = b[0] * v[0, 2] + b[1] * v[1, 2] + b[2] * v[2, 2]
        w = b[0] * v[0, 3] + b[1] * v[1, 3] + b[2] * v[2, 3]
        x_win = (p[0] + 1.0) * 0.5 * w_img
        y_win = (1.0 - p[1]) * 0.5 * h_img
        return jnp.stack([x_win, y_win, (z / w) * 0.5 + 0.5, 1.0 / w])

    g = _dense_jvp(f)
    return lambda p, v, bary: g(p, v)


def _texture_hook(textures: dict, mips: dict):
    def f(name, uv, uv_da, filt, mip, wrap):
        return texture(
            textures[name], uv, filter=filt, mip=mip, wrap=wrap, uv_da=uv_da,
            mip_levels=mips.get(name),
        )  # fmt: skip

    return f


# --------------------------------------------------------------------------------------
# The draw


# Clip coordinates (w = 1) of the triangle that uncovered pixels are shaded on, and its
# centroid in NDC: see `_Draw.shade_at`.
_STAND_IN = np.array([[-1.0, -1.0, 0.5, 1.0], [1.0, -1.0, 0.5, 1.0], [-1.0, 1.0, 0.5, 1.0]],
                     np.float32)  # fmt: skip
_STAND_IN_CENTROID = np.array([-1.0 / 3.0, -1.0 / 3.0], np.float32)


def _hooks(size, textures: dict, mips: dict) -> dict:
    """The fragment evaluator's per-pixel hooks (`FragmentContext.hooks`)."""
    return {
        "bary": persp_bary,
        "edge_distance": _edge_distance(size),
        "fragment_position": _fragment_position(size),
        "texture": _texture_hook(textures, mips),
    }


def _zero_tangent(x: jax.Array):
    """A zero tangent for `x`: float0 for an integer or bool output (a draw's flags)."""
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)


def _jvp_of_live(f, primals, tangents, jvp):
    """`jvp(g, live primals, live tangents)` for `f(*primals)` as a function `g` of only
    the inputs whose tangent is not a `SymbolicZero` (the others stay constants: a dense
    zero tangent for the mesh, the textures or the topology would be carried through
    every stage). Custom JVP rules with `symbolic_zeros=True` call it."""
    leaves, tree = jax.tree.flatten(primals)
    t_leaves = jax.tree.leaves(tangents, is_leaf=lambda t: isinstance(t, SymbolicZero))
    live = [i for i, t in enumerate(t_leaves) if not isinstance(t, SymbolicZero)]
    if not live:
        out = f(*primals)
        return out, jax.tree.map(_zero_tangent, out)

    def of_live(*xs):
        full = list(leaves)
        for i, x in zip(live, xs, strict=True):
            full[i] = x
        return f(*jax.tree.unflatten(tree, full))

    return jvp(of_live, [leaves[i] for i in live], [t_leaves[i] for i in live])


@functools.lru_cache(maxsize=64)
def _fragments(prog: Program, size):
    """The fragment stage for N fragments: `f(p (2, N), tri_clip (3, 4, N), tri_vary
    (3, K, N), uniforms, textures, mips) -> (rgba (4, N), alive (N,))`, one pixel's
    program under `jax.vmap` with the batch on the last axis (structure of arrays: see
    `jaxshade._lower`).

    Its derivative is the program's own, taken through `jax.linearize` with the
    residuals (the per-fragment values that the tangent reads) materialised first: they
    leave a `lax.cond`. Why: XLA's CPU loop emitter computes each element of a fused
    result on its own, so in one fusion the tangent recomputed, for every colour
    component and every tangent direction, the primal chain under it (the light level,
    the step surrogates' widths fwidth). Cel shading's `jacfwd` over 3 parameters, 1,280
    triangles, 1024²: that fusion took 109 of 306 ms. A `lax.cond`'s results are
    buffers, so the tangent's fusion reads them; `optimization_barrier` does not do it
    on the CPU, where XLA removes it before fusing.
    """

    def f(pt, tc, tv, uni, textures, mips):
        hooks = _hooks(size, textures, mips)

        def one(p, tc, tv):
            ctx = FragmentContext(prog, uni, tc, tv, size, textures, hooks)
            return eval_fragment(ctx, p)

        return jax.vmap(one, in_axes=-1, out_axes=-1)(pt, tc, tv)

    g = jax.custom_jvp(f)

    def rule(primals, tangents):
        pt = primals[0]
        n = pt.shape[-1]

        def linearized(h, xs, ts):
            out, lin = jax.linearize(h, *xs)
            res, tree = jax.tree.flatten(lin)
            per_fragment = [i for i, r in enumerate(res) if n and n in r.shape]
            # NaN is the one value unequal to itself: a pixel centre is never NaN, and
            # both branches give `res` anyway. The centre's y, as the x of a chunk of
            # whole rows is a constant (`pixel_ndc_rows`), and XLA would fold the cond.
            kept = _materialise([res[i] for i in per_fragment], pt[1, 0] == pt[1, 0])
            for i, r in zip(per_fragment, kept, strict=True):
                res[i] = r
            return out, jax.tree.unflatten(tree, res)(*ts)

        return _jvp_of_live(f, primals, tangents, linearized)

    g.defjvp(rule, symbolic_zeros=True)
    return g


def _materialise(xs: list, true: jax.Array) -> list:
    """`xs` unchanged, as the results of a `lax.cond`: buffers, which XLA does not fuse
    into their readers. `true` () bool must hold but not be a constant (XLA would fold
    the `cond`); `any_member` keeps it unbatched under `jax.vmap` (a batched `cond` is a
    `select`). The other branch is not the identity, or JAX would forward the operands
    past the `cond`."""
    if not xs:
        return xs
    return jax.lax.cond(any_member(true), lambda r: r, jax.lax.optimization_barrier, xs)


class _Draw:
    """One draw's vertex stage, rasterization and fragment stage, traced (no validation)."""

    def __init__(self, prog: Program, size, states: States, params, attrs, tri, cam, textures,
                 time, transform, nbr=None):  # fmt: skip
        TRACES["render"] += 1
        self.nbr = nbr  # (T, 3) mesh topology for antialiasing, or None
        tri = jnp.asarray(tri)  # traced inside the jit; NumPy only when built eagerly (tests)
        self.prog, self.size, self.st, self.tri, self.textures = prog, size, states, tri, textures
        self.uni = eval_uniforms(prog, params, _builtins(cam, transform, size, time))
        n_vert = next(iter(attrs.values())).shape[0]
        self.clip, self.vary = vertex_stage(prog, self.uni, attrs, n_vert)
        self.mips = {
            ins.attrs[0]: construct_mip(textures[ins.attrs[0]])
            for ins in prog.instrs
            if ins.op == "sample_texture" and ins.attrs[2] != "none"
        }

    def raster(self, depth=None, after=None, order_only=False):
        """(tri_id (H, W), depth (H, W), keys) of the fragments this draw keeps."""
        st = self.st
        primary, order = ("none", "first") if order_only else _SELECT[st.depth_test]
        tri_id, dep, keys = raster_keys(
            self.clip, self.tri, self.size, st.culling, primary, order, depth, st.depth_test,
            after, 4, 8192,
        )  # fmt: skip
        if dep is None:
            dep = depth_at(jax.lax.stop_gradient(self.clip), self.tri, tri_id)
        return tri_id, dep, keys

    def shade(self, tri_id, over=None):
        """(rgba (H, W, 4), alive (H, W)) of the fragments of `tri_id` (0 where none);
        with `over` (4,), a uniform target colour, rgba is that target with the covered
        pixels written (`write`), composited chunk by chunk.

        Why `over`: the chunks' stacked output is then the image itself, not a 16 MB
        temporary at 1024² beside the target; at 80k triangles, 1024², that kept a frame's
        XLA temporaries (41.8 MB) over glibc's 32 MB `mmap` ceiling, so every frame
        page-faulted them afresh (10,705 faults; 31.7 MB and none with it).

        In chunks of `SHADE_CHUNK` pixels; a chunk that no triangle covers is skipped."""
        w_img, h_img = self.size
        covered = (tri_id >= 0).reshape(-1)
        t = jnp.where(covered, tri_id.reshape(-1), 0)
        n, c = t.shape[0], SHADE_CHUNK

        def finish(rgba, alive, ck):
            if over is None:
                return jnp.where(ck[:, None], rgba, 0.0), jnp.where(ck, alive, 0.0)
            dst = jnp.broadcast_to(over, rgba.shape)
            return jnp.where(ck[:, None], self.write(rgba, dst), dst), jnp.where(ck, alive, 0.0)

        if n > c:  # in chunks of whole rows, about SHADE_CHUNK pixels: see SHADE_CHUNK
            rows = max(1, c // w_img)
            c = rows * w_img
            m = -(-h_img // rows)
            tp = jnp.concatenate([t, jnp.zeros((m * c - n,), t.dtype)]).reshape(m, c)
            cp = jnp.concatenate([covered, jnp.zeros((m * c - n,), bool)]).reshape(m, c)

            def chunk(a):
                k, tk, ck = a
                empty = lambda: finish(jnp.zeros((c, 4)), jnp.zeros((c,)), ck)
                # Pixel centres of the chunk's rows, not sliced from an (H*W, 2) table
                # (80k triangles at 1024²: 6 ms to build and stack that table).
                p = pixel_ndc_rows(k * rows, rows, self.size)
                # Skipped unless some batch member covers the chunk (jaxshade._members).
                shade = lambda: finish(*self.shade_at(tk, p, ck), ck)
                return jax.lax.cond(any_member(ck), shade, empty)

            ks = jnp.arange(m, dtype=jnp.int32)
            rgba, alive = jax.lax.map(jax.checkpoint(chunk), (ks, tp, cp))
            rgba, alive = rgba.reshape(-1, 4)[:n], alive.reshape(-1)[:n]
        else:
            p = pixel_ndc_at(jnp.arange(n, dtype=jnp.int32), self.size)
            rgba, alive = finish(*self.shade_at(t, p, covered), covered)
        return rgba.reshape(h_img, w_img, 4), alive.reshape(h_img, w_img)

    def shade_at(self, t, p, covered=None):
        """(rgba (N, 4), alive (N,)) of triangles t (N,) int32 (valid indices) at NDC
        points p (N, 2): the fragment stage for any list of fragments.

        With `covered` (N,) bool, the fragments where it is False are stand-ins whose
        values are discarded (the pixels no triangle covers): they are shaded with
        triangle t's varyings at the centroid of a fixed, well-shaped triangle
        (`_STAND_IN`), not at a pixel outside triangle t, where its perspective could
        make them infinite. An infinity there met the zero cotangent of the discarded
        value as a NaN (0 x inf) in every parameter's gradient, which sums over pixels."""
        prog, uni, tri = self.prog, self.uni, self.tri
        tri_clip = self.clip[tri[t]] if tri.shape[0] else jnp.zeros((t.shape[0], 3, 4))
        if covered is not None:
            tri_clip = jnp.where(covered[:, None, None], tri_clip, _STAND_IN)
            p = jnp.where(covered[:, None], p, _STAND_IN_CENTROID)
        k = self.vary.shape[-1]
        tri_vary = self.vary[tri[t]] if tri.shape[0] else jnp.zeros((t.shape[0], 3, k))

        args = (p.T, jnp.moveaxis(tri_clip, 0, -1), jnp.moveaxis(tri_vary, 0, -1), uni,
                self.textures, self.mips)  # fmt: skip
        rgba, alive = _fragments(prog, self.size)(*args)
        return rgba.T, alive

    def write(self, new, old):
        mask = jnp.array(self.st.color_mask)
        return jnp.where(mask, new, old)


def draw_into(d: _Draw, color: jax.Array, depth: jax.Array | None, background=None):
    """Composite one draw into a target: (color (H, W, 4), depth (H, W)) -> new pair.
    `depth` None is a cleared depth buffer (1.0 everywhere); `background` (4,), when
    given, says that `color` is that one colour everywhere (a fresh target).

    Opaque draws without `kill` keep one fragment per pixel (chosen by the depth test).
    Draws that blend, or that kill fragments, are peeled into layers: blended fragments
    are composited in primitive submission order, as a GPU does; killed fragments reveal
    what is behind them (front-to-back, so the forward image is exact and the kill's
    surrogate derivative flows). Peeling runs at most `max_layers` layers; more raises.
    """
    st = d.st
    cleared = depth is None  # a fresh target: every depth test passes against 1.0 (far)
    if cleared:
        depth = jnp.ones(color.shape[:2], jnp.float32)
    if st.opaque and not d.prog.kills:
        # Against a cleared buffer these tests pass wherever the rasterizer's own depth < 1
        # does: no depth buffer to gather per fragment.
        implied = cleared and st.depth_test in ("less", "less_equal", "not_equal", "always")
        tri_id, dep, _ = d.raster(depth=None if implied else depth)
        covered = (tri_id >= 0)[..., None]
        if background is not None:  # `color` is that (4,) colour everywhere: see `shade`
            out, _ = d.shade(tri_id, over=background)
        else:
            rgba, _ = d.shade(tri_id)
            out = jnp.where(covered, d.write(rgba, color), color)
        if st.antialias != "off":  # "derivative": exact image, silhouette derivatives
            rast = Rast(tri_id, jnp.zeros(tri_id.shape + (3,)), dep)
            forward = "blend" if st.antialias == "blend" else "exact"
            out = antialias(out, rast, d.clip, d.tri, nbr=d.nbr, behind=color, forward=forward)
        new_depth = jnp.where(covered[..., 0] & st.depth_write, dep, depth)
        return out, new_depth
    if st.opaque:
        return _peel_front_to_back(d, color, depth)
    if not st.depth_write and is_affine(st.blending):
        return _composite_tiles(d, color, depth), depth
    return _peel_in_order(d, color, depth)


SHADE_CHUNK = 16384
"""Pixels shaded per step of the fragment stage's `lax.map`, rounded down to whole image
rows (at least one); an image of at most this many pixels is shaded at once. Under
`jax.vmap` over cameras or parameters every intermediate of the fragment stage grows by
the batch: one (B, H*W) pass over a 512² image streamed about 100 MB per
gathered table through the cache and made a batch of 8 views 1.35x slower than 8 calls;
chunks keep each step's working set near one unbatched frame's."""
_CHUNK = 4096  # (triangle, tile) pairs composited per step by `_composite_tiles`


def _composite_tiles(d: _Draw, color, depth):
    """Blended draw without depth writes, in one pass: composite every fragment in
    submission order, however many overlap.

    Each fragment maps its pixel's colour dst -> A · dst + B (`blend_affine`, with the
    kill's alive flag as coverage), and such maps compose associatively. The draw's
    (triangle, tile) pairs are enumerated in submission order and taken `_CHUNK` at a
    time, in order: a chunk's pairs are stable-sorted by tile, shaded, each tile's maps
    are composed by a segmented scan (`jaxshade._segscan.segmented_compose`: loops of 64
    steps, where `lax.associative_scan` compiled for 3 s in every blended draw), and the
    composition is applied to the target once. So the cost is the covered tiles, not the
    depth of the overlap. The chunks are a bounded `lax.scan` of `lax.cond`s (reverse-
    and forward-mode AD work; chunks past the last pair cost one test). More pairs than
    the draw's budget (`max_fragments`, 64 per pixel by default, counted as 16 per pair)
    raises: nothing is dropped.
    """
    st, (w_img, h_img), tri = d.st, d.size, d.tri
    n_pix, ntx = w_img * h_img, -(-w_img // TILE)
    n_tiles = ntx * -(-h_img // TILE)
    budget = st.max_fragments or 64 * n_pix
    # A triangle's <= 2 pieces touch each tile at most once each: never more pairs than
    # 2 T n_tiles, so small draws get a short loop (and cannot overflow).
    pairs = min(-(-budget // (TILE * TILE)), 2 * tri.shape[0] * n_tiles)
    n_chunks = -(-pairs // _CHUNK)
    if tri.shape[0] == 0:
        return color
    flat = color.reshape(-1, 4)
    clip = jax.lax.stop_gradient(d.clip)
    ftab, itab, [(_, starts, ends)] = _bin(clip, tri, d.size, st.culling, st.depth_test, TILE)
    mode = _Mode("none", "first", st.depth_test, jnp.concatenate([depth.reshape(-1), jnp.ones(1)]))
    off = jnp.arange(TILE * TILE, dtype=jnp.int32)
    mask = jnp.array(st.color_mask)

    def run(flat, k):
        args = (k * _CHUNK, ftab, itab, starts, ends, d.size, TILE, _CHUNK, mode)
        inside, _, _, t, tile_id = _chunk_coverage(*args)
        # Group the chunk by tile, submission order kept within a tile (window space).
        tile_id = jnp.where(tile_id >= 0, tile_id, n_tiles)
        tile_id, order = jax.lax.sort((tile_id, jnp.arange(_CHUNK)), is_stable=True)
        inside, t = inside[order], t[order, 0]
        px = (tile_id % ntx)[:, None] * TILE + off % TILE  # (C, 16) window pixel
        py = (tile_id // ntx)[:, None] * TILE + off // TILE
        in_window = (px < w_img) & (py < h_img) & (tile_id < n_tiles)[:, None]
        pix = jnp.where(in_window, py * w_img + px, n_pix)  # the tile's pixels, all
        # Outside the window: never covered (any centre will do).
        ndc = pixel_ndc_at(jnp.minimum(pix, n_pix - 1).reshape(-1), d.size)
        rgba, alive = _shade_covered(d, jnp.repeat(t, TILE * TILE), ndc, inside.reshape(-1))
        rgba = rgba.reshape(_CHUNK, TILE * TILE, 4)
        alive = jnp.where(inside, alive.reshape(_CHUNK, TILE * TILE), 0.0)[..., None]
        a, b = blend_affine(rgba, st.blending)
        a = jnp.where(mask, 1.0 + alive * (a - 1.0), 1.0)  # killed / uncovered: identity
        b = jnp.where(mask, alive * b, 0.0)
        first = jnp.concatenate([jnp.ones((1,), bool), tile_id[1:] != tile_id[:-1]])
        a, b = segmented_compose(a, b, first)  # each tile's maps, in order
        last = jnp.concatenate([tile_id[1:] != tile_id[:-1], jnp.ones((1,), bool)])
        dst = flat[jnp.minimum(pix, n_pix - 1)]
        write = jnp.where(last[:, None], pix, n_pix).reshape(-1)
        return flat.at[write].set((a * dst + b).reshape(-1, 4), mode="drop")

    def body(flat, k):
        return jax.lax.cond(k * _CHUNK < ends[-1], run, lambda f, _: f, flat, k), None

    # Checked before the loop (the pair count is known after setup): fail fast.
    flat = error_if(flat, ends[-1] > pairs, _TOO_MANY_FRAGMENTS.format(budget, pairs))
    flat, _ = jax.lax.scan(body, flat, jnp.arange(n_chunks))
    return flat.reshape(h_img, w_img, 4)


def _shade_covered(d: _Draw, t, ndc, covered):
    """`d.shade_at(t, ndc)` (N fragments) where `covered` (N,) bool; zeros elsewhere.

    The covered fragments are moved to the front and shaded in two halves, the second
    only when more than half are covered (a triangle's bounding box is usually at least
    twice its area): one copy of the fragment stage in the program (a `lax.map` of a
    `lax.cond`), where a choice between a compacted and a full batch compiled it twice.
    """
    n = t.shape[0]
    half = -(-n // 2)
    idx = compact(covered, 2 * half, n - 1)  # covered first
    count = jnp.sum(covered)

    def one(k):
        i = jax.lax.dynamic_slice(idx, (k * half,), (half,))
        empty = lambda: (jnp.zeros((half, 4)), jnp.zeros((half,)))
        shade = lambda: d.shade_at(t[i], ndc[i], covered[i])  # fill slots: stand-ins
        return jax.lax.cond(any_member(k * half < count), shade, empty)  # see _members

    rgba, alive = jax.lax.map(one, jnp.arange(2))
    keep = jnp.arange(2 * half) < count  # the fill slots repeat the last fragment: drop them
    dest = jnp.where(keep, idx, n)
    rgba = jnp.zeros((n, 4)).at[dest].set(rgba.reshape(-1, 4), mode="drop")
    return rgba, jnp.zeros((n,)).at[dest].set(alive.reshape(-1), mode="drop")


_TOO_MANY_FRAGMENTS = (
    "a blended draw covers more than max_fragments={} fragments (counted as 16 per 4x4 "
    "tile that a triangle's bounding box touches: more than {} tiles); raise "
    "`max_fragments` of the pass (nothing was dropped: this is an error, not a truncation)"
)


def _layers(d: _Draw, step, carry, depth_of):
    """Run `carry = step(carry, tri_id, dep)` over successive layers of fragments.

    A bounded `lax.scan` (so reverse-mode AD works) whose layers stop costing once no
    pixel has a fragment left (`lax.cond`). `depth_of(carry)` is the depth buffer the
    layer's fragments are tested against. Raises if fragments remain after `max_layers`.
    """
    n_pix = d.size[0] * d.size[1]
    order_only = not d.st.opaque  # blending: submission order; opaque kill: nearest first
    with jax.enable_x64(True):
        after0 = jnp.zeros((n_pix,), jnp.uint64)

    last = d.st.max_layers  # layer index `last` only checks that nothing is left

    def layer(args):
        carry, after, k = args
        tri_id, dep, keys = d.raster(depth=depth_of(carry), after=after, order_only=order_only)
        found = jnp.any(tri_id >= 0)
        carry = jax.lax.cond(k < last, lambda c: step(c, tri_id, dep), lambda c: c, carry)
        return carry, next_after(keys), found, found & (k == last)

    def body(state, k):
        carry, after, live, overflow = state
        skip = lambda a: (a[0], a[1], jnp.bool_(False), jnp.bool_(False))
        carry, after, live, over = jax.lax.cond(live, layer, skip, (carry, after, k))
        return (carry, after, live, overflow | over), None

    init = (carry, after0, jnp.bool_(True), jnp.bool_(False))
    (carry, _, _, overflow), _ = jax.lax.scan(body, init, jnp.arange(last + 1))
    return error_if(carry, overflow, _TOO_MANY_LAYERS.format(d.st.max_layers))


_TOO_MANY_LAYERS = (
    "a draw has more than max_layers={} overlapping fragments at some pixel; raise "
    "`max_layers` of the pass (nothing was dropped: this is an error, not a truncation)"
)


def _peel_in_order(d: _Draw, color, depth):
    """Blended draw: composite every fragment in submission order."""

    def step(carry, tri_id, dep):
        color, depth = carry
        rgba, alive = d.shade(tri_id)
        covered = (tri_id >= 0)[..., None]
        blended = d.write(blend(rgba, color, d.st.blending), color)
        color = jnp.where(covered, color + alive[..., None] * (blended - color), color)
        keep = (tri_id >= 0) & (alive > 0.5) & d.st.depth_write
        return color, jnp.where(keep, dep, depth)

    return _layers(d, step, (color, depth), lambda c: c[1])


def _peel_front_to_back(d: _Draw, color, depth):
    """Opaque draw with kill: the nearest surviving fragment, composited front to back
    with the alive flag as coverage (exact forward, surrogate derivative of the kill)."""

    def step(carry, tri_id, dep):
        acc, trans, best = carry
        rgba, alive = d.shade(tri_id)
        covered = tri_id >= 0
        a = jnp.where(covered, alive, 0.0)
        acc = acc + (trans * a)[..., None] * d.write(rgba, color)
        best = jnp.where(covered & (alive > 0.5) & (trans > 0.5), dep, best)
        return acc, trans * (1.0 - a), best

    init = (jnp.zeros_like(color), jnp.ones(depth.shape, jnp.float32), depth)
    acc, trans, best = _layers(d, step, init, lambda c: depth)
    return acc + trans[..., None] * color, (best if d.st.depth_write else depth)


def _draw_image(prog, size, states, params, attrs, tri, cam, textures, bg, time, xf, nbr):
    """(image (H, W, 4), flags (k,) bool): the draw, and its layer-count checks as outputs
    (`jaxshade._checks`: not host callbacks, so the program can be persistently cached;
    the caller raises them, `raise_for` with the key (prog, size, states))."""
    statics = (prog, size, states)
    rest = (params, attrs, tri, cam, textures, bg, time, xf, nbr)
    return outputs_of(statics, _draw_one, *statics, *rest)


def _draw_one(prog, size, states, params, attrs, tri, cam, textures, bg, time, xf, nbr):
    d = _Draw(prog, size, states, params, attrs, tri, cam, textures, time, xf, nbr)
    w_img, h_img = size
    color = jnp.broadcast_to(bg, (h_img, w_img, 4))
    img, _ = draw_into(d, color, None, background=jnp.asarray(bg, jnp.float32))
    return img


@functools.lru_cache(maxsize=64)
def _member_by_member(statics):
    """`_draw_image` for fixed statics, whose undifferentiated `jax.vmap` runs the batch
    member by member (`sequential_vmap`: a `lax.map`) and whose derivatives are those of
    the plain draw (custom JVP; `sequential_vmap` has no reverse mode).

    Why: batched, the draw's data-dependent structure (the raster loop, skipped shading
    chunks, the silhouette chunks) turns into selects that run for every member."""
    fn = functools.partial(_draw_image, *statics)
    seq = jax.custom_jvp(jax.custom_batching.sequential_vmap(fn))

    def rule(primals, tangents):
        return _jvp_of_live(fn, primals, tangents, jax.jvp)

    seq.defjvp(rule, symbolic_zeros=True)
    return seq


def _render_impl(prog, size, states, params, attrs, tri, cam, textures, bg, time, xf, nbr):
    """(image (H, W, 4), flags (k,) bool): see `_draw_image`."""
    return _member_by_member((prog, size, states))(params, attrs, tri, cam, textures, bg,
                                                   time, xf, nbr)  # fmt: skip


def _render_image(prog, size, states, *args):
    """`_render_impl`'s image, its checks raised from inside the program (`error_if`):
    for callers that trace it into a program of their own (`render_batch`)."""
    img, flags = _render_impl(prog, size, states, *args)
    return raise_for((prog, size, states), img, flags, args)


try:  # JAX's forward-mode and linearize tracers (private names; without them, the jit)
    from jax._src.interpreters.ad import JVPTracer as _JVP, LinearizeTracer as _LIN

    _DIFFERENTIATING: tuple[type, ...] = (_JVP, _LIN)
except ImportError:  # pragma: no cover - depends on the JAX version
    _DIFFERENTIATING = ()


# The draw differentiated directly: the plain draw in a jit of its own, whose traced
# program JAX then differentiates as a program (see `_render_traced`).
_render_differentiated = jax.jit(_draw_image, static_argnums=(0, 1, 2))


def _render_traced(*args):
    """`render`'s draw called under a trace: `_render_impl`'s jit, or, when `grad`, `jvp`
    or `jacfwd` differentiate it directly (a JVP or linearize tracer among its inputs),
    the plain draw's (`_render_differentiated`).

    Why: `_render_impl`'s custom JVP (`_member_by_member`, there for `vmap`) traces the
    draw once for its value, and its rule traces it again in Python under `jax.jvp`;
    the plain draw is traced once and JAX differentiates the traced program, which costs
    less than our Python code's second run: cel shading's `value_and_grad` at 32², 2.40
    -> 2.12 s of tracing, its `jacfwd` 3.28 -> 2.76 s, Lambert's `jacfwd` 1.75 -> 1.49 s
    (the same program: equal values). Both stay jits, so a loss that renders several
    views of one size traces the draw once."""
    leaves = jax.tree.leaves(args[3:])
    if _DIFFERENTIATING and any(isinstance(x, _DIFFERENTIATING) for x in leaves):
        return _render_differentiated(*args)
    return _render_jit.jit(*args)


# Compiled in tiers on the CPU (a quick first compile, the optimised one in the
# background from the second call on): see `jaxshade._tiered`. Under a trace,
# `_render_traced`.
_render_jit = TieredJit(_render_impl, (0, 1, 2), traced=_render_traced, state=MESSAGES)


def render(
    shader,
    mesh,
    camera: Camera | None = None,
    size: tuple[int, int] = (256, 256),
    params: Mapping[str, Any] | None = None,
    textures: Mapping[str, Float[ArrayLike, "h w c"]] | None = None,
    background: Float[ArrayLike, "4"] = (0.0, 0.0, 0.0, 1.0),
    *,
    time: Float[ArrayLike, ""] = 0.0,
    transform: Float[ArrayLike, "4 4"] | None = None,
    culling: str | None = None,
    antialias: bool | str = True,
) -> Float[Array, "H W 4"]:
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
    - `antialias`: silhouette derivatives. True (or "derivative", the default): the image
      is the aliased one a GPU draws, point-sampled at pixel centres, and the analytic
      edge antialiasing shapes only its derivatives (silhouette and occlusion gradients,
      in forward and reverse mode); a render that is not differentiated does none of
      that work. "blend": the forward value is the antialiased image too (nvdiffrast's
      `antialias`). False (or "off"): no silhouette derivatives. See
      docs/differentiability.md.

    **Returns:** (H, W, 4) float32 RGBA, row 0 at the top.
    """
    args = render_args(shader, mesh, camera, size, params, textures, background, time,
                       transform, culling, antialias)  # fmt: skip
    img, flags = _render_jit(*args)
    return raise_for(args[:3], img, flags, args[3:])


def render_args(shader, mesh, camera, size, params, textures, background, time, transform,
                culling, antialias) -> tuple:  # fmt: skip
    """`render`'s arguments validated into those of the compiled draw `_render_impl`:
    (prog, (W, H), states, params {name: flat float32}, attrs {component: (V', k)},
    triangles (T', 3) int32, camera, textures {name: (H, W, 4)}, background (4,),
    time (), transform (4, 4), edge neighbours (T', 3) int32 or None). The first three
    are static; `render_batch` gives the rest a batch axis where they vary."""
    ensure_default_cache()
    prog = _program(shader)
    w_img, h_img = check_size(size)
    culling = getattr(shader, "culling", "back") if culling is None else culling
    if culling not in CULLING_MODES:
        raise ValueError(f"`culling` must be one of {CULLING_MODES}, got {culling!r}")
    camera = Camera.look_at() if camera is None else camera
    if not isinstance(camera, Camera):
        raise TypeError(f"`camera` must be a jaxshade.Camera, got {type(camera).__name__}")
    pvals = check_params(prog, params)
    tex = _check_textures(prog.textures, textures)
    attrs, tri = mesh_inputs(prog, mesh)
    bg = check_rgba(background, "`background`")
    xf = check_transform(transform)
    states = make_states(culling=culling, antialias=antialias)
    nbr = mesh_topology(mesh) if states.antialias != "off" else None
    return (
        prog, (w_img, h_img), states, pvals, attrs, tri, camera, tex, bg,
        _xp(time).asarray(time, np.float32), xf, nbr,
    )  # fmt: skip


def check_rgba(x, what: str):
    """(4,) float32 RGBA from 4 numbers, or 3 (alpha 1); `what` names the argument."""
    arr = _xp(x).asarray(x, np.float32)
    if arr.shape == (3,):
        arr = _xp(arr).concatenate([arr, np.ones((1,), np.float32)])
    if arr.shape != (4,):
        raise ValueError(f"{what} must be RGBA (4 numbers), got shape {arr.shape}")
    return arr


def check_transform(transform):
    """The (4, 4) float32 local-to-world matrix (identity for None), checked."""
    xf = np.eye(4, dtype=np.float32) if transform is None else transform
    xf = _xp(xf).asarray(xf, np.float32)
    if xf.shape != (4, 4):
        raise ValueError(f"`transform` must be a (4, 4) matrix, got shape {xf.shape}")
    return xf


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
    attrs, _ = mesh_inputs(prog, mesh, pad=False)  # no draw: nothing to share compiles with
    xf = check_transform(transform)
    uni = eval_uniforms(prog, pvals, _builtins(camera, xf, (1, 1), time))
    n_vert = next(iter(attrs.values())).shape[0]
    clip, vary = vertex_stage(prog, uni, attrs, n_vert)
    return {"position": clip, "varyings": vary}


def vertex_stage(prog: Program, uni, attrs: dict, n_vert: int):
    """The vertex stage over all vertices: (clip (V, 4), varyings (V, K)).

    One vertex at a time under `jax.vmap`, batch on the last axis (see `jaxshade._lower`).
    """
    soa = {k: jnp.asarray(v).T for k, v in attrs.items()}
    clip, vary = jax.vmap(lambda a, i: eval_vertex(prog, uni, a, i), in_axes=-1, out_axes=-1)(
        soa, jnp.arange(n_vert, dtype=jnp.int32)
    )
    return clip.T, vary.T
