"""The problem `fit` solves: its inputs checked, its data, its residuals.

The objective is the pixel residual r = sqrt(w) * (render(x(z)) - target), stacked over
every view (camera, time) and every used channel (RGB for an (H, W, 3) target, RGBA for
(H, W, 4)), with weights w = mask / (sum(mask) * channels * views), so that sum(r^2) is
the mean squared error over the used pixels: the reported `loss`. `z` is the flat
unconstrained vector of `_params.py` (bounds by a change of variables).

What is compiled is `_Problem` (static: the program, the layout of z, the image size,
the render states) applied to `_Data` (a pytree of arrays: the fixed parameters, the
bounds transform, the mesh, the views of one pyramid level). Every pyramid level is the
same `_Problem`: a level is data (its box filters and its targets, padded to full size).

- The objective: `_MeshData`, `_View`, `_Data`, `_Problem` (`images`, `residuals`,
  `loss`), and the solver-facing wrappers `_ResidualFn`, `_LossFn`.
- Images: `downsample`, `render_target` (public), the level filters and `_views`.
- Input checks, each raising ValueError or TypeError that names the argument and the
  fix: `_views_input`, `_check_size`, `_check_mask`, `_starts`, `_check_starts`, and
  `_base_data`, the arrays every level shares.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxshade as js
from jaxshade._compile import Program

from ._params import Packing, Transform, check_names, resolve_bounds
from ._result import _fmt, _value
from ._scene import Scene


__all__ = ["downsample", "render_target"]


# --------------------------------------------------------------------------------------
# The objective: a static description (hashable) and its data (a pytree of arrays)


class _Triangles:
    """(T, 3) int32 NumPy triangles, hashable by value: a static part of the problem."""

    def __init__(self, tri):
        self.array = np.ascontiguousarray(np.asarray(tri, np.int32))
        self._key = (self.array.shape, self.array.tobytes())

    def __hash__(self) -> int:
        return hash(self._key)

    def __eq__(self, other) -> bool:
        return isinstance(other, _Triangles) and self._key == other._key


class _MeshData(eqx.Module):
    """A mesh as (treedef, leaves, triangles): its structure (which optional arrays and
    attributes it has) and its triangles are static parts of the compiled problem, its
    float arrays are data. Static triangles keep the mesh's edge topology (for the
    antialiasing pass) a NumPy constant computed once, not a sort in every render."""

    treedef: Any = eqx.field(static=True)
    triangles: _Triangles = eqx.field(static=True)
    leaves: tuple[jax.Array, ...]

    @classmethod
    def of(cls, mesh) -> _MeshData:
        children, aux = mesh.tree_flatten()
        tri = _Triangles(children[1])
        children = (children[0], None, *children[2:])
        leaves, treedef = jax.tree_util.tree_flatten(type(mesh).tree_unflatten(aux, children))
        return cls(treedef, tri, tuple(jnp.asarray(x) for x in leaves))

    def mesh(self):
        m = jax.tree_util.tree_unflatten(self.treedef, self.leaves)
        m.triangles = self.triangles.array
        return m


class _View(eqx.Module):
    camera: js.Camera
    time: jax.Array  # () float32
    target: jax.Array  # (H, W, C) float32: the level's target, zero beyond its size
    sqrt_weight: jax.Array  # (H, W, 1) float32: its weights, zero beyond its size


class _Data(eqx.Module):
    fixed: dict[str, jax.Array]  # every parameter not in z, flat float32
    tf: Transform
    mesh: _MeshData
    views: tuple[_View, ...]
    down_y: jax.Array  # (max(1, H // 2), H) float32: a coarse level's row box filter,
    # zero rows beyond it (`_level_filters`; zeros at full size)
    down_x: jax.Array  # (max(1, W // 2), W) float32: its column box filter, likewise
    full: jax.Array  # () bool: the level is the full size (no filter)
    textures: dict[str, jax.Array]
    background: jax.Array
    transform: jax.Array | None


class _Problem(eqx.Module):
    """What is compiled: the program, the layout of z, the image size, the states.

    Every pyramid level is the same problem: the render stays at full size and the
    level is data (box filters and targets padded to full size), so one compiled solver
    step serves all levels."""

    prog: Program = eqx.field(static=True)
    packing: Packing = eqx.field(static=True)
    size: tuple[int, int] = eqx.field(static=True)
    channels: int = eqx.field(static=True)
    culling: str = eqx.field(static=True)
    antialias: str = eqx.field(static=True)
    supersample: int = eqx.field(static=True)
    # A `jaxshade._shard.device_mesh` to shard the views' renders over, or None (one
    # device, or one view: the views are rendered one after the other).
    views_mesh: Any = eqx.field(static=True, default=None)
    # The fitted scene variables (`fit._scene`): their values in `params` go into the
    # mesh, camera, textures and transform of each render.
    scene: Scene = eqx.field(static=True, default=Scene())

    def params(self, z: jax.Array, data: _Data) -> dict[str, jax.Array]:
        return {**data.fixed, **self.packing.from_z(z, data.tf)}

    def _render(self, p, data: _Data, camera, time) -> jax.Array:
        """One view's (H, W, 4) float32 render (box-filtered from s x s samples)."""
        (w, h), s = self.size, self.supersample
        p, scene = self.scene.split(p)
        mesh, camera, textures, transform = self.scene.apply(
            scene, data.mesh.mesh(), camera, data.textures, data.transform
        )
        img = js.render(
            self.prog,
            mesh,
            camera,
            (w * s, h * s),
            p,
            textures,
            data.background,
            time=cast(Any, time),
            transform=transform,
            culling=self.culling,
            antialias=self.antialias,
        )
        return img if s == 1 else img.reshape(h, s, w, s, 4).mean(axis=(1, 3))

    def images(self, z: jax.Array, data: _Data) -> list[jax.Array]:
        """One (H, W, 4) float32 render per view (box-filtered from s x s samples).

        With `views_mesh` the views are one batch (padded to a multiple of the device
        count) sharded over its devices: each device renders its views under `jax.vmap`
        (`jaxshade._shard.shard_vmap`), inside the compiled step and its Jacobian (views
        mixing perspective and orthographic cameras are rendered one after another)."""
        p, views = self.params(z, data), list(data.views)
        if self.views_mesh is None or len(views) < 2 or len({v.camera.ortho for v in views}) > 1:
            return [self._render(p, data, v.camera, v.time) for v in views]
        from jaxshade import _shard

        n = len(views)
        views += [views[-1]] * (_shard.padded_length(n, self.views_mesh) - n)
        batch = (
            jax.tree_util.tree_map(lambda *c: jnp.stack(c), *[v.camera for v in views]),
            jnp.stack([v.time for v in views]),
        )
        one = lambda item, sh: self._render(sh[0], sh[1], *item)
        shared = (p, eqx.tree_at(lambda d: d.views, data, ()))  # every device: all but views
        imgs = _shard.shard_vmap(one, batch, shared, mesh=self.views_mesh)
        return [imgs[i] for i in range(n)]

    def residuals(self, z: jax.Array, data: _Data) -> jax.Array:
        """(n,) float32 weighted residuals; their sum of squares is the loss.

        At a coarse level each (H, W) render is box-filtered to the level's size (the
        top-left block of an (H, W) array) before it is compared; at full size it is
        compared as it is. Why the `cond` and the half-size filters: as two (H, H) and
        (W, W) matrix products the filter took O(H W (H + W)), 14 ms a view at 512²,
        as long as the render itself (and once more per tangent in a Jacobian); at
        full size, where a fit takes most of its steps, it was the identity. A coarse
        level is at most half the size: (H / 2, H) and (W / 2, W) products, 3/8 of
        that."""
        imgs = self.images(z, data)
        h, w = self.size[1], self.size[0]

        def filtered(img):  # (H, W, C) -> the level, zero-padded to (H, W, C)
            level = jnp.einsum("ih,hwc,jw->ijc", data.down_y, img, data.down_x)
            return jnp.pad(level, ((0, h - level.shape[0]), (0, w - level.shape[1]), (0, 0)))

        parts = []
        for img, v in zip(imgs, data.views, strict=True):
            level = jax.lax.cond(data.full, lambda a: a, filtered, img[..., : self.channels])
            parts.append((v.sqrt_weight * (level - v.target)).reshape(-1))
        return jnp.concatenate(parts)

    def loss(self, z: jax.Array, data: _Data) -> jax.Array:
        r = self.residuals(z, data)
        return jnp.sum(r * r)


class _ResidualFn(eqx.Module):
    problem: _Problem

    def __call__(self, z, data):
        return self.problem.residuals(z, data), None


class _LossFn(eqx.Module):
    problem: _Problem

    def __call__(self, z, data):
        return self.problem.loss(_vector(z), data), None


def _views_mesh(fn):
    """The device mesh the views of `fn` (a `_ResidualFn` or `_LossFn`) are sharded
    over (`_Problem.views_mesh`), or None."""
    return getattr(getattr(fn, "problem", None), "views_mesh", None)


def _replicate(tree, fn):
    """`tree` (host or device arrays: an iterate, a solver's state) replicated on every
    device of the mesh `fn`'s views are sharded over (`_Problem.views_mesh`), as the
    compiled step takes and returns them (`_keep_replicated`); unchanged on one device.
    A jit specialises on its inputs' shardings: a step first fed single-device arrays,
    then its own outputs, spread over the devices, compiled two or three times (2-3 s
    each at 16²)."""
    mesh = _views_mesh(fn)
    if mesh is None:
        return tree
    from jaxshade import _shard

    return _shard.place(tree, mesh, _shard.P())


def _keep_replicated(tree, fn):
    """Inside a compiled step: `tree` constrained to be replicated on `fn`'s views mesh
    (the per-view residuals come out of `shard_map` split over it), as `_replicate`
    placed the step's inputs; unchanged on one device."""
    mesh = _views_mesh(fn)
    if mesh is None:
        return tree
    from jaxshade import _shard

    return jax.lax.with_sharding_constraint(tree, _shard.NamedSharding(mesh, _shard.P()))


def _vector(y) -> jax.Array:
    """z as one (k,) array. Nelder-Mead is given z as a tuple of k scalars: optimistix
    0.1.0 builds a degenerate starting simplex for a vector leaf (it perturbs rows 0 and
    1 of the (k + 1, k) simplex instead of its diagonal), but a correct one for scalars."""
    return jnp.stack(y) if isinstance(y, tuple | list) else y


# --------------------------------------------------------------------------------------
# Images: box filters, targets, the views of a pyramid level


def _box_matrix(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) area-weighted box resampling: output cell i averages the input over
    [i n_in / n_out, (i + 1) n_in / n_out)."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def downsample(img, size: tuple[int, int]) -> np.ndarray:
    """Box-filter `img` (H, W, ...) to `size` (W', H'): exact block means when H and W
    are multiples of H' and W', area-weighted otherwise. Returns float32 NumPy."""
    img = np.asarray(img, np.float64)
    ry, rx = _box_matrix(size[1], img.shape[0]), _box_matrix(size[0], img.shape[1])
    # Rows, then columns: two matrix products, O(H' H W + H' W W'). (One three-operand
    # `np.einsum` has no contraction order: a loop over (H', H, W, W'), 19 s at 192².)
    rows = np.tensordot(ry, img, axes=(1, 0))  # (H', W, ...)
    return np.swapaxes(np.tensordot(rx, rows, axes=(1, 1)), 0, 1).astype(np.float32)


def render_target(
    shader, mesh, camera, size, params=None, supersample: int = 1, **render_kwargs
) -> np.ndarray:
    """`jaxshade.render` at `supersample` x `supersample` samples per pixel, box-filtered
    to `size` (W, H): the image `fit(..., supersample=s)` compares with its target.
    Returns (H, W, 4) float32 NumPy."""
    w, h = size
    s = int(supersample)
    img = np.array(js.render(shader, mesh, camera, (w * s, h * s), params=params, **render_kwargs))
    return img.reshape(h, s, w, s, 4).mean(axis=(1, 3)) if s > 1 else img


def _padded(a: np.ndarray, shape: tuple[int, ...]) -> jax.Array:
    """`a` in the top-left corner of zeros of `shape`, as float32."""
    out = np.zeros(shape, np.float32)
    out[tuple(slice(0, n) for n in a.shape)] = a
    return jnp.asarray(out)


def _level_filters(size, full) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(max(1, H // 2), H) and (max(1, W // 2), W): the box filters from the full size
    (W, H) to the coarse level `size` (`_box_matrix`), padded with zero rows, and ()
    bool: whether `size` is the full size (then the filters are zeros, unused; a
    coarse level is at most half the full size, `_solve._level_sizes`)."""
    (w, h), (fw, fh) = tuple(size), tuple(full)
    shape_y, shape_x = (max(1, fh // 2), fh), (max(1, fw // 2), fw)
    if (w, h) == (fw, fh):
        return jnp.zeros(shape_y), jnp.zeros(shape_x), jnp.array(True)
    if h > shape_y[0] or w > shape_x[0]:
        raise ValueError(f"a coarse pyramid level {size} must be at most half of {full}")
    fy, fx = _padded(_box_matrix(h, fh), shape_y), _padded(_box_matrix(w, fw), shape_x)
    return fy, fx, jnp.array(False)


def _views(cameras, targets, times, mask, size, full, channels) -> tuple[_View, ...]:
    """The views of the pyramid level `size`: targets and weights box-filtered to it and
    padded to the `full` size, weights normalised so the loss is the level's MSE."""
    m = downsample(mask[..., None], size)[..., 0]
    total = float(m.sum()) * channels * len(targets)
    shape = (full[1], full[0])
    sw = _padded(np.sqrt(m / total)[..., None], (*shape, 1))
    return tuple(
        _View(
            c,
            jnp.asarray(t, jnp.float32),
            _padded(downsample(tg[..., :channels], size), (*shape, channels)),
            sw,
        )  # fmt: skip
        for c, tg, t in zip(cameras, targets, times, strict=True)
    )


# --------------------------------------------------------------------------------------
# Input checks


def _load_target(t, what: str) -> np.ndarray:
    if isinstance(t, str | os.PathLike):
        t = js.load_image(t)
    arr = np.asarray(t, np.float32)
    if arr.ndim != 3 or arr.shape[-1] not in (3, 4) or 0 in arr.shape:
        raise ValueError(f"{what} must have shape (H, W, 3) or (H, W, 4), got {arr.shape}")
    bad = int(np.sum(~np.isfinite(arr)))
    if bad:
        raise ValueError(
            f"{what} contains {bad} NaN or infinite value(s); targets must be finite "
            "(give `mask` weights of 0 to leave pixels out, and finite values there)"
        )
    return arr


def _views_input(camera, target, cameras, targets, times, kwargs):
    """(cameras, targets, times): lists of one entry per view, validated."""
    if targets is not None:
        if target is not None:
            raise ValueError("give either `target` or `targets`, not both")
        targets = list(targets)
        if not targets:
            raise ValueError("`targets` is empty")
    elif target is None:
        raise ValueError("`target` is missing: give the image to fit (an array or a path)")
    else:
        targets = [target]
    n = len(targets)
    if cameras is not None:
        cameras = list(cameras)
        if camera is not None:
            raise ValueError("give either `camera` or `cameras`, not both")
        if len(cameras) != n:
            raise ValueError(f"`cameras` has {len(cameras)} entries but there are {n} target(s)")
    else:
        cameras = [js.Camera.look_at() if camera is None else camera] * n
    for c in cameras:
        if not isinstance(c, js.Camera):
            raise TypeError(f"cameras must be jaxshade.Camera objects, got {type(c).__name__}")
    if times is not None:
        times = [float(t) for t in times]
        if "time" in kwargs:
            raise ValueError("give either `time` or `times`, not both")
        if len(times) != n:
            raise ValueError(f"`times` has {len(times)} entries but there are {n} target(s)")
    else:
        times = [float(kwargs.get("time", 0.0))] * n
    names = [f"target {i}" if n > 1 else "target" for i in range(n)]
    return cameras, [_load_target(t, w) for t, w in zip(targets, names, strict=True)], times


def _check_size(size, targets: list[np.ndarray]) -> tuple[int, int]:
    h, w = targets[0].shape[:2]
    for i, t in enumerate(targets[1:], 1):
        if t.shape != targets[0].shape:
            raise ValueError(
                f"all targets must have one shape; target 0 is {targets[0].shape}, "
                f"target {i} is {t.shape}"
            )
    if size is None:
        return w, h
    sw, sh = (int(s) for s in size)
    if (sw, sh) != (w, h):
        raise ValueError(
            f"the target is {w}x{h} (W x H) but the render size is {sw}x{sh}; pass "
            "size=None to use the target's size, or resize the target"
        )
    return sw, sh


def _check_mask(mask, h: int, w: int) -> np.ndarray:
    if mask is None:
        return np.ones((h, w), np.float32)
    m = np.asarray(mask, np.float32)
    if m.ndim == 3 and m.shape[-1] == 1:
        m = m[..., 0]
    if m.shape != (h, w):
        raise ValueError(f"`mask` must have shape (H, W) = ({h}, {w}), got {m.shape}")
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise ValueError("`mask` weights must be finite and >= 0")
    if not np.any(m > 0):
        raise ValueError("`mask` is zero everywhere: no pixel is left to fit")
    return m


def _starts(prog: Program, init: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
    """{name: flat float64} of every parameter: `init` over the defaults (validated)."""
    infos = {p.name: p for p in prog.params}
    init = dict(init or {})
    given = dict(zip(check_names(list(init), infos, "`init`"), init.values(), strict=True))
    checked = js._render.check_params(prog, given)  # shapes, with the core's messages
    out = {}
    for name, info in infos.items():
        arr = np.asarray(given[name] if name in given else checked[name], np.float64)
        arr = arr.reshape(-1)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"`init` of {name!r} must be finite, got {given[name]!r}")
        out[name] = np.round(arr) if info.integer else arr
    return out


def _check_starts(names, starts, bnds, infos) -> None:
    for n in names:
        lo, hi = bnds[n]
        if np.any(starts[n] < lo) or np.any(starts[n] > hi):
            raise ValueError(
                f"the start of {n!r} ({_fmt(_value(starts[n], infos[n]))}) is outside its "
                f"bounds [{lo:g}, {hi:g}]; give an `init` inside them or change `bounds`"
            )
        if infos[n].integer and not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(
                f"integer parameter {n!r} needs finite bounds to be searched, got "
                f"[{lo:g}, {hi:g}]; pass bounds={{{n!r}: (lo, hi)}}"
            )


def _fitted(prog: Program, params, init, bounds):
    """(names, starts, bounds) of a fit: the canonical names to fit (`params`: a list,
    one comma-separated string, or None for every parameter), {name: flat float64} start
    of every parameter (`_starts`), {name: (lo, hi)} of each fitted one (the caller's
    `bounds` over the shader's), all validated."""
    infos = {p.name: p for p in prog.params}
    if isinstance(params, str):
        params = [p for p in params.split(",") if p.strip()]
    names = list(
        dict.fromkeys(check_names(list(infos if params is None else params), infos, "`params`"))
    )
    if not names:
        raise ValueError(f"`params` is empty; valid parameters: {', '.join(sorted(infos))}")
    bounds = dict(bounds or {})
    user_bounds = dict(
        zip(check_names(list(bounds), infos, "`bounds`"), bounds.values(), strict=True)
    )
    starts = _starts(prog, init)
    bnds = {n: resolve_bounds(infos[n], user_bounds.get(n)) for n in names}
    _check_starts(names, starts, bnds, infos)
    return names, starts, bnds


def _base_data(starts, names, mesh, background, render_kwargs) -> dict[str, Any]:
    """The arrays every pyramid level shares (the fields of `_Data` but the level's):
    `fixed` {name: flat float32} of every parameter not fitted, `mesh` (`_MeshData`),
    `textures` {name: float32 array}, `background` (4,) float32 RGBA (an RGB one gets
    alpha 1), `transform` (4, 4) float32 or None."""
    bg = jnp.asarray(background, jnp.float32)
    bg = jnp.concatenate([bg, jnp.ones((1,))]) if bg.shape == (3,) else bg
    xf = render_kwargs.get("transform")
    return dict(
        fixed={n: jnp.asarray(v, jnp.float32) for n, v in starts.items() if n not in names},
        mesh=_MeshData.of(mesh),
        textures={
            k: jnp.asarray(v, jnp.float32) for k, v in (render_kwargs.get("textures") or {}).items()
        },
        background=bg,
        transform=None if xf is None else jnp.asarray(xf, jnp.float32),
    )


def _target_variance(targets: list[np.ndarray], mask: np.ndarray, channels: int) -> float:
    """The targets' variance as the loss weighs it: per view and channel, the
    mask-weighted mean squared difference of the used pixels from their weighted mean,
    averaged over channels and views (the loss of a render that matched only the mean
    colour of each view). `targets`: (H, W, C) float32 each; `mask`: (H, W) weights."""
    w = mask[..., None].astype(np.float64) / float(mask.sum())
    out = []
    for t in targets:
        t = t[..., :channels].astype(np.float64)
        mean = (w * t).sum(axis=(0, 1))
        out.append(float((w * (t - mean) ** 2).sum(axis=(0, 1)).mean()))
    return float(np.mean(out))


def _shift_loss(targets: list[np.ndarray], mask: np.ndarray, channels: int) -> float:
    """The loss, weighted as `fit`'s is, between the targets and themselves moved half
    a pixel (the mean of a move along x and along y, each by linear interpolation): the
    loss of a render whose every edge is half a pixel out of place. It scales with the
    edges an image has per pixel, so it sets how far a good fit's loss can be from 0
    (edges a fraction of a pixel off, aliased pixels flipped) at any image size.
    `targets`: (H, W, C) float32 each; `mask`: (H, W) weights (a pair counts with the
    product of its two weights)."""
    m = mask.astype(np.float64)
    out = []
    for t in targets:
        t = t[..., :channels].astype(np.float64)
        parts = []
        for d, w in (
            (t[:, 1:] - t[:, :-1], m[:, 1:] * m[:, :-1]),
            (t[1:] - t[:-1], m[1:] * m[:-1]),
        ):
            total = float(w.sum())
            parts.append(float((w[..., None] * (0.5 * d) ** 2).sum() / (total * channels))
                         if total > 0 else 0.0)  # fmt: skip
        out.append(0.5 * sum(parts))
    return float(np.mean(out))
