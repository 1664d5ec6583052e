"""Texture sampling: nearest / bilinear / trilinear filtering, repeat / clamp wrapping, mipmaps.

Pure JAX and free of the shader language: `texture` works under `jax.jit`, `jax.grad`,
`jax.jacfwd` and `jax.vmap`, on a single uv of shape (2,) as well as on any batch of them.
The modes mirror Minko's samplers (filtering NEAREST/LINEAR, mipmapping
DISABLE/NEAREST/LINEAR, wrapping CLAMP/REPEAT).

All mip levels are packed into one flat texel table (an "atlas") so that a per-sample level
chosen at run time costs one gather per tap, whatever the number of levels.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float


__all__ = ["FILTERS", "MIPS", "WRAPS", "construct_mip", "mip_shapes", "texture"]

FILTERS = ("nearest", "linear")
MIPS = ("none", "nearest", "linear")
WRAPS = ("repeat", "clamp")

# Floor applied to rho**2 before the logarithm: keeps log2 and its derivative finite when
# the uv derivatives are zero (rho = 1e-10 means lod = -33, clamped to level 0 anyway).
_RHO2_EPS = 1e-20


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------


def _check_option(name: str, value: object, valid: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in valid:
        options = ", ".join(repr(v) for v in valid)
        raise ValueError(f"unknown {name}={value!r}; valid options are {options}")
    return value


def _as_texels(tex: ArrayLike) -> jax.Array:
    tex = jnp.asarray(tex)
    if tex.ndim != 3:
        raise ValueError(
            f"tex must have shape (H, W, C) (3-D: rows, columns, channels), got shape "
            f"{tuple(tex.shape)}"
        )
    if not jnp.issubdtype(tex.dtype, jnp.inexact):
        tex = tex.astype(jnp.float32)
    return tex


def _as_coords(name: str, value: ArrayLike, n: int, meaning: str) -> jax.Array:
    value = jnp.asarray(value)
    if value.ndim < 1 or value.shape[-1] != n:
        raise ValueError(
            f"{name} must have shape (..., {n}) ({meaning}), got shape {tuple(value.shape)}"
        )
    if not jnp.issubdtype(value.dtype, jnp.inexact):
        value = value.astype(jnp.float32)
    return value


# ---------------------------------------------------------------------------------------
# Mipmaps
# ---------------------------------------------------------------------------------------


def mip_shapes(height: int, width: int) -> tuple[tuple[int, int], ...]:
    """Return the (rows, columns) of every mip level of a `height` x `width` texture.

    Level k is ``max(1, height >> k) x max(1, width >> k)``; the chain ends at 1 x 1, so it
    has ``floor(log2(max(height, width))) + 1`` levels.
    """
    shapes = [(height, width)]
    while shapes[-1] != (1, 1):
        h, w = shapes[-1]
        shapes.append((max(1, h // 2), max(1, w // 2)))
    return tuple(shapes)


def _pair_slices(size: int, new_size: int) -> tuple[slice, slice]:
    """Slices picking source indices 2i and 2i+1 (clamped to size-1) for i < new_size."""
    if size == 1:  # new_size == 1: the single index, twice
        return slice(0, 1), slice(0, 1)
    return slice(0, 2 * new_size, 2), slice(1, 2 * new_size, 2)


def _downsample(level: jax.Array, new_h: int, new_w: int) -> jax.Array:
    """One 2x2 box-filter reduction of an (h, w, C) level to (new_h, new_w, C)."""
    r0, r1 = _pair_slices(level.shape[0], new_h)
    c0, c1 = _pair_slices(level.shape[1], new_w)
    top, bottom = level[r0], level[r1]
    return 0.25 * ((top[:, c0] + top[:, c1]) + (bottom[:, c0] + bottom[:, c1]))


def construct_mip(tex: Float[ArrayLike, "H W C"]) -> tuple[Float[Array, "h w C"], ...]:
    """Build the mip chain of a texture by repeated 2x2 box filtering.

    Args:
        tex: (H, W, C) float texels, row 0 at the top of the image.

    Returns:
        A tuple of (H_k, W_k, C) arrays of tex's dtype, level 0 being `tex` itself and
        level k of size ``max(1, H >> k) x max(1, W >> k)``, down to 1 x 1. Texel (i, j) of
        level k+1 is the mean of texels (2i + a, 2j + b), a, b in {0, 1}, of level k, each
        index clamped to the last row/column of level k. For an even size this is the
        plain 2x2 box filter; a dimension that is already 1 averages its single row (or
        column) with itself; for an odd size > 1 the last row (or column) of level k does
        not contribute to level k+1.

    Differentiable with respect to `tex` (each level is linear in it).
    """
    return _construct_mip(_as_texels(tex))


@jax.jit
def _construct_mip(tex: jax.Array) -> tuple[jax.Array, ...]:
    levels = [tex]
    for new_h, new_w in mip_shapes(tex.shape[0], tex.shape[1])[1:]:
        levels.append(_downsample(levels[-1], new_h, new_w))
    return tuple(levels)


def _check_levels(tex: jax.Array, mip_levels: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
    expected = mip_shapes(tex.shape[0], tex.shape[1])
    levels = tuple(jnp.asarray(level) for level in mip_levels)
    got = tuple(tuple(level.shape) for level in levels)
    want = tuple((h, w, tex.shape[2]) for h, w in expected)
    if got != want:
        raise ValueError(
            f"mip_levels must be construct_mip(tex): {len(want)} levels of shapes {want}, "
            f"got {len(got)} levels of shapes {got}"
        )
    return levels


# ---------------------------------------------------------------------------------------
# Sampling one level of a packed atlas
# ---------------------------------------------------------------------------------------


class _Atlas(NamedTuple):
    """Mip levels packed into one table.

    texels: (sum_k H_k * W_k, C) texels, level after level, each row-major.
    offset, height, width: (n_levels,) int32, where each level starts and its size.
    """

    texels: jax.Array
    offset: jax.Array
    height: jax.Array
    width: jax.Array


def _pack(levels: tuple[jax.Array, ...]) -> _Atlas:
    sizes = [(int(level.shape[0]), int(level.shape[1])) for level in levels]
    offsets = np.cumsum([0] + [h * w for h, w in sizes[:-1]])
    flat = [level.reshape(-1, level.shape[-1]) for level in levels]
    texels = flat[0] if len(flat) == 1 else jnp.concatenate(flat, axis=0)
    return _Atlas(
        texels=texels,
        offset=jnp.asarray(offsets, jnp.int32),
        height=jnp.asarray([h for h, _ in sizes], jnp.int32),
        width=jnp.asarray([w for _, w in sizes], jnp.int32),
    )


def _wrap_index(index: jax.Array, size: jax.Array, wrap: str) -> jax.Array:
    """Float texel index (integer-valued) -> int32 index in [0, size), by repeat or clamp."""
    size_f = size.astype(index.dtype)
    if wrap == "repeat":
        index = jnp.mod(index, size_f)
    else:
        index = jnp.clip(index, 0, size_f - 1)
    return jnp.clip(index.astype(jnp.int32), 0, size - 1)


def _fetch(atlas: _Atlas, level: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Texels at int (row, col) of `level`, all broadcast to shape (...) -> (..., C)."""
    flat = atlas.offset[level] + row * atlas.width[level] + col
    return jnp.take(atlas.texels, flat, axis=0, mode="clip")


def _snap_fraction(frac: jax.Array, pos: jax.Array) -> jax.Array:
    """Round a bilinear fraction within 2 ulps of `pos` of 0 or 1 to exactly 0 or 1.

    uv = (j + 0.5) / W rarely maps back to exactly j + 0.5 in floating point (rounding of
    the division, fused multiply-adds under jit), which would blend in a hair of the
    neighbour. Snapping makes a sample at a texel centre return that texel exactly. Only
    the value is snapped: the derivative stays that of `frac`.
    """
    tol = 2 * jnp.finfo(frac.dtype).eps * jnp.maximum(jnp.abs(pos), 1.0)
    target = jnp.where(frac < tol, 0.0, jnp.where(frac > 1 - tol, 1.0, frac))
    return frac + jax.lax.stop_gradient(target - frac)


def _sample_level(
    atlas: _Atlas, level: jax.Array, uv: jax.Array, filter: str, wrap: str
) -> jax.Array:
    """Sample mip `level` ((...) int32) at uv (..., 2) with one filter -> (..., C)."""
    h, w = atlas.height[level], atlas.width[level]
    u, v = uv[..., 0], uv[..., 1]
    if wrap == "repeat":  # uv modulo 1, done first for precision with large coordinates
        u, v = u - jnp.floor(u), v - jnp.floor(v)
    x, y = u * w.astype(u.dtype), v * h.astype(v.dtype)
    if filter == "nearest":
        row, col = _wrap_index(jnp.floor(y), h, wrap), _wrap_index(jnp.floor(x), w, wrap)
        return _fetch(atlas, level, row, col)
    x, y = x - 0.5, y - 0.5  # relative to texel centres
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = _snap_fraction(x - x0, x)[..., None], _snap_fraction(y - y0, y)[..., None]
    c0, c1 = _wrap_index(x0, w, wrap), _wrap_index(x0 + 1, w, wrap)
    r0, r1 = _wrap_index(y0, h, wrap), _wrap_index(y0 + 1, h, wrap)
    top = (1 - fx) * _fetch(atlas, level, r0, c0) + fx * _fetch(atlas, level, r0, c1)
    bottom = (1 - fx) * _fetch(atlas, level, r1, c0) + fx * _fetch(atlas, level, r1, c1)
    return (1 - fy) * top + fy * bottom


# ---------------------------------------------------------------------------------------
# Level of detail
# ---------------------------------------------------------------------------------------


def _level_of_detail(
    uv_da: jax.Array, height: int, width: int, n_levels: int, lod_bias: float | jax.Array
) -> jax.Array:
    """(..., 4) uv derivatives -> (...) lod, log2(rho) + lod_bias clamped to [0, n_levels-1].

    rho**2 is floored at a tiny epsilon before the logarithm, so the value and every
    derivative stay finite when the uv derivatives vanish.
    """
    dudx, dvdx = uv_da[..., 0] * width, uv_da[..., 1] * height
    dudy, dvdy = uv_da[..., 2] * width, uv_da[..., 3] * height
    rho2 = jnp.maximum(dudx * dudx + dvdx * dvdx, dudy * dudy + dvdy * dvdy)
    lod = 0.5 * jnp.log2(jnp.maximum(rho2, _RHO2_EPS)) + lod_bias
    return jnp.clip(lod, 0.0, n_levels - 1.0)


def _sample_mipmapped(
    atlas: _Atlas, lod: jax.Array, uv: jax.Array, filter: str, mip: str, wrap: str
) -> jax.Array:
    n_levels = atlas.offset.shape[0]
    if mip == "nearest":  # round half up
        level = jnp.clip(jnp.floor(lod + 0.5).astype(jnp.int32), 0, n_levels - 1)
        return _sample_level(atlas, level, uv, filter, wrap)
    low = jnp.floor(lod)
    t = (lod - low)[..., None]
    level0 = jnp.clip(low.astype(jnp.int32), 0, n_levels - 1)
    level1 = jnp.minimum(level0 + 1, n_levels - 1)
    a = _sample_level(atlas, level0, uv, filter, wrap)
    b = _sample_level(atlas, level1, uv, filter, wrap)
    return (1 - t) * a + t * b


# ---------------------------------------------------------------------------------------
# Public entry point
# ---------------------------------------------------------------------------------------


def texture(
    tex: Float[ArrayLike, "H W C"],
    uv: Float[ArrayLike, "*batch 2"],
    *,
    filter: str = "linear",
    mip: str = "none",
    wrap: str = "repeat",
    uv_da: Float[ArrayLike, "*batch 4"] | None = None,
    mip_levels: tuple[Float[Array, "h w C"], ...] | None = None,
    lod_bias: float | jax.Array = 0.0,
) -> Float[Array, "*batch C"]:
    """Sample a 2-D texture at texture coordinates `uv`.

    Convention: `tex` row 0 is the TOP of the image. uv (0, 0) is the top-left corner of
    texel (0, 0); u grows along the columns (x), v grows down the rows; texel (row i,
    column j) has its centre at uv ((j + 0.5) / W, (i + 0.5) / H). This is the convention
    of Stage3D and Direct3D, and that of OpenGL when a top-row-first array is uploaded.

    Args:
        tex: (H, W, C) float32 texels (integer input is converted to float32).
        uv: (..., 2) float32 texture coordinates (u, v); any leading batch shape, none
            included (a single uv of shape (2,) returns (C,)).
        filter: "nearest" (the texel containing uv) or "linear" (bilinear blend of the 4
            nearest texel centres).
        mip: "none" (always level 0), "nearest" (level round(lod), halves rounded up) or
            "linear" (blend of levels floor(lod) and floor(lod) + 1; with
            filter="linear" this is trilinear filtering).
        wrap: "repeat" (uv taken modulo 1; bilinear neighbours wrap around the opposite
            edge) or "clamp" (texel indices clamped, so samples beyond the border and
            bilinear taps across it use the edge texels).
        uv_da: (..., 4) float32 (du/dx, dv/dx, du/dy, dv/dy), the screen-space derivatives
            of uv in uv units per window pixel, broadcastable against uv's batch shape.
            With mipmapping, rho = max(|(du/dx * W, dv/dx * H)|, |(du/dy * W, dv/dy * H)|)
            and lod = log2(rho) + lod_bias, clamped to [0, n_levels - 1]. None selects
            level 0. Ignored when mip="none".
        mip_levels: the tuple returned by `construct_mip(tex)` (or any chain of the same
            shapes); built here when None. Pass it to reuse one chain across calls.
            Ignored when mip="none" or uv_da is None.
        lod_bias: float added to the level of detail before clamping.

    Returns:
        (..., C) sampled values, of the floating dtype tex and uv promote to; the batch
        shape is uv's (broadcast with uv_da's when mipmapping).

    Differentiability: linear in the texel values in every mode (gradients flow to `tex`
    and through `mip_levels`). With filter="linear" the result is continuous and piecewise
    bilinear in uv, and its derivative is finite everywhere, texel centres included (on a
    line through texel centres it is the one-sided derivative of an adjacent cell, as a
    bilinear kink has no derivative there). filter="nearest"
    is piecewise constant: its derivative with respect to uv is zero. With mip="linear"
    the derivative with respect to uv_da and lod_bias is that of the level blend; it is
    zero where the lod is clamped and for mip="nearest".

    Raises:
        ValueError: unknown filter, mip or wrap (the message lists the valid options);
            tex not 3-D, uv's last dimension not 2, uv_da's not 4, or mip_levels not
            shaped as construct_mip(tex).
    """
    filter = _check_option("filter", filter, FILTERS)
    mip = _check_option("mip", mip, MIPS)
    wrap = _check_option("wrap", wrap, WRAPS)
    tex = _as_texels(tex)
    uv = _as_coords("uv", uv, 2, "texture coordinates (u, v)")
    if uv_da is not None:
        uv_da = _as_coords("uv_da", uv_da, 4, "(du/dx, dv/dx, du/dy, dv/dy)")
    if mip == "none" or uv_da is None:
        return _sample_base(tex, uv, filter=filter, wrap=wrap)
    levels = _construct_mip(tex) if mip_levels is None else _check_levels(tex, mip_levels)
    return _sample_mip(levels, uv, uv_da, lod_bias, filter=filter, mip=mip, wrap=wrap)


# The sampling cores are jit-compiled (strings static) so that eager calls compile once per
# configuration rather than primitive by primitive; under an outer jit they are inlined.


@partial(jax.jit, static_argnames=("filter", "wrap"))
def _sample_base(tex: jax.Array, uv: jax.Array, *, filter: str, wrap: str) -> jax.Array:
    level = jnp.zeros(uv.shape[:-1], jnp.int32)
    return _sample_level(_pack((tex,)), level, uv, filter, wrap)


@partial(jax.jit, static_argnames=("filter", "mip", "wrap"))
def _sample_mip(
    levels: tuple[jax.Array, ...],
    uv: jax.Array,
    uv_da: jax.Array,
    lod_bias: float | jax.Array,
    *,
    filter: str,
    mip: str,
    wrap: str,
) -> jax.Array:
    height, width = levels[0].shape[0], levels[0].shape[1]
    lod = _level_of_detail(uv_da, height, width, len(levels), lod_bias)
    return _sample_mipmapped(_pack(levels), lod, uv, filter, mip, wrap)
