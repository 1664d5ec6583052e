"""`fit`: recover shader parameters from target images with optimistix.

The objective is the pixel residual r = sqrt(w) * (render(x(z)) - target), stacked over
every view (camera, time) and every used channel (RGB for an (H, W, 3) target, RGBA for
(H, W, 4)), with weights w = mask / (sum(mask) * channels * views), so that sum(r^2) is
the mean squared error over the used pixels: the reported `loss`. `z` is the flat
unconstrained vector of `_params.py` (bounds by a change of variables).

Solvers (`SOLVERS`), stepped by hand (`solver.init`, `solver.step`, `solver.terminate`,
each compiled once with `equinox.filter_jit`, at module level so later fits of the same
structure reuse them) to drive the progress bar, keep the loss history and count renders:

- "levenberg-marquardt" (default): `fit._lm.LevenbergMarquardt` on r, an optimistix
  least-squares solver (it runs under `optimistix.least_squares` too) written for
  residuals that cost a render: Marquardt's scaling (the damping relative to each
  variable's curvature, from `_LM_TAU`), Broyden's secant update of the Jacobian after
  a step its model predicted well (1 render) and a forward-mode Jacobian (1 + k
  renders) only after one it predicted badly, a rejected trial, or before it ends; the
  start check's Jacobian is handed in as its first point (`seed`), so the start is not
  evaluated twice. It also ends, as converged, after `STALL_STEPS` trials in a row that
  are rejected or gain no more than `rtol` (relative), once a step has lowered the loss.
- "bfgs": `optimistix.BFGS` on the loss, as `optimistix.minimise` runs it.
- "nelder-mead": `optimistix.NelderMead` on the loss, the derivative-free baseline.

Counting renders (`FitResult.renders`): a render is one forward image evaluation (of
every view, whatever `supersample`). A forward-mode derivative over k scalars adds k (a
Jacobian counts as its forward plus k tangents), a reverse-mode gradient adds 1. So a
Levenberg-Marquardt step costs 1 (its trial) plus k when it computes the exact Jacobian
of its point (a secant update costs nothing); a BFGS step 2; a Nelder-Mead step 2 (the
reflection, then the expansion or contraction it leads to) plus k + 1 when it shrinks
the simplex (its first step evaluates the k + 1 starting vertices). The start check (a
Jacobian: 1 + k, at the first pyramid level; at full size too when a column is zero
there), the end check (1 + k, when the last solve does not know its loss at full size)
and the integer scans (1 per candidate) count too;
linear solves that reuse a Jacobian do not. k counts every component of z, frozen ones
included (their tangents are computed, and are zero).
"""

from __future__ import annotations

import math
import os
import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import jaxshade as js
from jaxshade._compile import Program
from jaxshade._shader import program_of
from jaxshade._states import antialias_mode

from ._lm import LevenbergMarquardt, _State as _LMState
from ._params import Packing, Transform, check_names, pack, resolve_bounds


__all__ = ["SOLVERS", "FitResult", "downsample", "fit", "render_target"]

SOLVERS = ("levenberg-marquardt", "bfgs", "nelder-mead")
"""The solver names `fit` accepts."""

_RENDER_KWARGS = ("textures", "time", "transform", "culling", "antialias")
_TAGS: frozenset = frozenset()
_MAX_CANDIDATES = 64  # above this many, an integer is scanned coarse to fine
_WINDOW = 2  # the local integer search: the rounded relaxed value +- this, widened by it


@dataclass
class FitResult:
    """What `fit` found.

    - `params`: {name: value} of the fitted parameters: a float, a tuple of floats, or an
      int for an integer parameter.
    - `loss`: the final mean squared error over the used pixels (a float; NaN or inf
      only when `success` is False).
    - `steps`: solver steps taken, every phase and pyramid level together.
    - `success`: optimistix reported success for the last solve AND the loss is finite.
    - `history`: the loss after each step (index 0: the start). A coarse pyramid level
      logs the loss of its own (box-filtered) images.
    - `renders`: image evaluations, derivatives included (see the module docstring).
    - `render_counts`: the cumulative `renders` at each `history` entry.
    - `history_sizes`: the (W, H) pyramid level of each `history` entry (losses of
      different levels are of differently filtered images: compare full-size ones).
    - `status`: a readable sentence saying how the fit ended.
    - `insensitive`: fitted parameters whose derivative was exactly zero at every pixel
      at the start; they keep their start values and the solve goes on without them.
    - `start`: {name: value} of every shader parameter at the start (init over defaults).
    - `seconds`: wall time of the fit, compilation included.
    - `forward`: the image the loss compared, `render`'s `antialias` mode: "derivative"
      (the default: the aliased image a GPU draws, the target's kind, with silhouette
      derivatives), "blend" (antialiased images) or "off".
    """

    params: dict[str, Any]
    loss: float
    steps: int
    success: bool
    history: list[float]
    renders: int
    status: str
    insensitive: list[str] = field(default_factory=list)
    start: dict[str, Any] = field(default_factory=dict)
    render_counts: list[int] = field(default_factory=list)
    seconds: float = 0.0
    history_sizes: list[tuple[int, int]] = field(default_factory=list)
    forward: str = "derivative"

    def all_params(self) -> dict[str, Any]:
        """{name: value} of every shader parameter: the start values, then the fitted."""
        return {**self.start, **self.params}

    def __str__(self) -> str:
        vals = ", ".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        return (
            f"FitResult({vals}; loss={self.loss:.3g}, steps={self.steps}, "
            f"renders={self.renders}, success={self.success}, forward={self.forward}: "
            f"{self.status})"
        )


def _fmt(v) -> str:
    if isinstance(v, tuple):
        return "(" + ", ".join(f"{x:.5g}" for x in v) + ")"
    return f"{v:.5g}" if isinstance(v, float) else str(v)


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
    down_y: jax.Array  # (H, H) float32: the level's row box filter, zero rows beyond it
    down_x: jax.Array  # (W, W) float32: the level's column box filter, likewise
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

    def params(self, z: jax.Array, data: _Data) -> dict[str, jax.Array]:
        return {**data.fixed, **self.packing.from_z(z, data.tf)}

    def images(self, z: jax.Array, data: _Data) -> list[jax.Array]:
        """One (H, W, 4) float32 render per view (box-filtered from s x s samples)."""
        p, s = self.params(z, data), self.supersample
        (w, h), mesh = self.size, data.mesh.mesh()
        out = []
        for v in data.views:
            img = js.render(
                self.prog,
                mesh,
                v.camera,
                (w * s, h * s),
                p,
                data.textures,
                data.background,
                time=cast(Any, v.time),
                transform=data.transform,
                culling=self.culling,
                antialias=self.antialias,
            )
            out.append(img if s == 1 else img.reshape(h, s, w, s, 4).mean(axis=(1, 3)))
        return out

    def residuals(self, z: jax.Array, data: _Data) -> jax.Array:
        """(n,) float32 weighted residuals; their sum of squares is the loss.

        Each (H, W) render is box-filtered to the level's size (the top-left block of
        an (H, W) array; the identity at full size) before it is compared."""
        imgs = self.images(z, data)
        parts = []
        for img, v in zip(imgs, data.views, strict=True):
            level = jnp.einsum("ih,hwc,jw->ijc", data.down_y, img[..., : self.channels],
                               data.down_x)  # fmt: skip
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


def _vector(y) -> jax.Array:
    """z as one (k,) array. Nelder-Mead is given z as a tuple of k scalars: optimistix
    0.1.0 builds a degenerate starting simplex for a vector leaf (it perturbs rows 0 and
    1 of the (k + 1, k) simplex instead of its diagonal), but a correct one for scalars."""
    return jnp.stack(y) if isinstance(y, tuple | list) else y


# --------------------------------------------------------------------------------------
# Compiled pieces (module level: cached across calls of `fit`)


@eqx.filter_jit
def _jacobian(problem: _Problem, z, data):
    """(residuals (n,), their Jacobian (n, k)) by forward mode: 1 + k renders."""
    f = lambda zz: (problem.residuals(zz, data),) * 2
    jac, r = jax.jacfwd(f, has_aux=True)(z)
    return r, jac


@eqx.filter_jit
def _scan_loss(problem: _Problem, z, data, start: int, stop: int, value):
    """The loss () with z's components start:stop frozen at `value` (): one render.
    (One compiled call per candidate: batching candidates with `lax.map` measured no
    faster on this CPU, and vmapping the rasterizer costs more to compile than it saves.)"""
    tf = data.tf.freeze(slice(start, stop), value)
    return problem.loss(z, eqx.tree_at(lambda d: d.tf, data, tf))


@eqx.filter_jit
def _solver_init(solver, fn, y, data, f_struct):
    return solver.init(fn, y, data, {}, f_struct, None, _TAGS)


@eqx.filter_jit
def _solver_step(solver, fn, y, data, dynamic, static):
    state = eqx.combine(dynamic, static)
    y, state, _ = solver.step(fn, y, data, {}, state, _TAGS)
    dynamic, _ = eqx.partition(state, eqx.is_array)
    return y, dynamic, _state_loss(state), _trial_finite(state)


@eqx.filter_jit
def _solver_terminate(solver, fn, y, data, dynamic, static):
    state = eqx.combine(dynamic, static)
    done, result = solver.terminate(fn, y, data, {}, state, _TAGS)
    finite = jnp.all(jnp.isfinite(_vector(y)))
    result = optx.RESULTS.where(finite, result, optx.RESULTS.nonfinite)
    return done, result


def _state_loss(state) -> jax.Array:
    """The loss at the solver's current (accepted) iterate, read from its state."""
    if isinstance(state, _LMState):
        return jnp.sum(state.residual**2)
    f_info = getattr(state, "f_info", None)
    if f_info is not None and hasattr(f_info, "residual"):
        return jnp.sum(f_info.residual**2)
    if f_info is not None and hasattr(f_info, "f"):
        return jnp.asarray(f_info.f)
    best = getattr(state, "best", None)  # Nelder-Mead: (f_best, y_best, index)
    if best is not None:
        return jnp.asarray(best[0])
    raise TypeError(f"cannot read the loss from a {type(state).__name__}")


def _trial_finite(state) -> jax.Array:
    """False when the point the solver evaluates next (Levenberg-Marquardt: the trial it
    has just evaluated) is not finite. (A finite trial whose loss is not finite is
    rejected by Levenberg-Marquardt, and its damping grows.)"""
    trial = getattr(state, "y_eval", None)
    if trial is None:
        trial = getattr(state, "simplex", None)
    leaves = jax.tree_util.tree_leaves(trial)
    if not leaves:
        return jnp.array(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _make_solver(name: str, rtol: float, atol: float):
    if name == "levenberg-marquardt":
        return LevenbergMarquardt(
            rtol=rtol, atol=atol, tau=_LM_TAU, shrink=_LM_SHRINK, broyden=_LM_BROYDEN
        )
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    return optx.NelderMead(rtol=rtol, atol=atol)


def _step_renders(solver_name: str, k: int, first: bool, new_shrinks: int, dynamic) -> int:
    if solver_name == "levenberg-marquardt":  # its trial, and the tangents it computed
        return 1 + int(dynamic.tangents)
    if solver_name == "bfgs":
        return 2
    if first:  # the first Nelder-Mead step evaluates the k + 1 starting vertices
        return k + 1
    return 2 + (k + 1) * new_shrinks


def _shrinks(dynamic) -> int:
    n = getattr(getattr(dynamic, "stats", None), "n_shrink", None)
    return int(n) if n is not None else 0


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


def _check_options(solver, integer_search, supersample, pyramid, max_steps, kwargs) -> None:
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; valid solvers: {', '.join(SOLVERS)}")
    if integer_search not in ("auto", "fixed"):
        raise ValueError(f"`integer_search` must be 'auto' or 'fixed', got {integer_search!r}")
    if pyramid == "auto":
        pyramid = 1
    for name, v, least in (
        ("supersample", supersample, 1),
        ("pyramid", pyramid, 1),
        ("max_steps", max_steps, 0),
    ):
        if not isinstance(v, int | np.integer) or v < least:
            also = ' or "auto"' if name == "pyramid" else ""
            raise ValueError(f"`{name}` must be an integer >= {least}{also}, got {v!r}")
    bad = sorted(set(kwargs) - set(_RENDER_KWARGS))
    if bad:
        raise TypeError(
            f"fit() got unexpected keyword argument(s) {bad}; the render keywords that "
            f"pass through are: {', '.join(_RENDER_KWARGS)}"
        )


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


def _value(arr, info) -> Any:
    """A flat array as the user sees the parameter: int, float or tuple of floats."""
    flat = np.asarray(arr, np.float64).reshape(-1)
    if info.integer:
        return int(round(float(flat[0])))
    return float(flat[0]) if info.size == 1 and not info.shape else tuple(float(v) for v in flat)


# --------------------------------------------------------------------------------------
# Pyramid levels and views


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
    return np.einsum("ih,hw...,jw->ij...", ry, img, rx).astype(np.float32)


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


COARSEST = 12
"""The smallest side, in pixels, of the coarsest level that `pyramid="auto"` makes."""


def pyramid_levels(size: tuple[int, int], coarsest: int = COARSEST) -> int:
    """Number of pyramid levels whose coarsest level's smaller side is at least
    `coarsest` pixels (and less than twice that, when the image is large enough):
    1 + floor(log2(min(W, H) / coarsest)), at least 1. 48² gives 3 (12²), 128² gives 4
    (16²). The cel round trip at 128² stalls with a 32² coarsest level (the light
    direction trades against the number of bands) and converges with 16²."""
    return 1 + max(0, math.floor(math.log2(min(size) / coarsest)))


def _level_sizes(size: tuple[int, int], pyramid) -> list[tuple[int, int]]:
    """Coarse to fine: size / 2^(pyramid - 1), ..., size / 2, size ("auto": see
    `pyramid_levels`)."""
    w, h = size
    if pyramid == "auto":
        pyramid = pyramid_levels(size)
    return [(max(1, w // 2**j), max(1, h // 2**j)) for j in reversed(range(pyramid))]


def _padded(a: np.ndarray, shape: tuple[int, ...]) -> jax.Array:
    """`a` in the top-left corner of zeros of `shape`, as float32."""
    out = np.zeros(shape, np.float32)
    out[tuple(slice(0, n) for n in a.shape)] = a
    return jnp.asarray(out)


def _level_filters(size, full) -> tuple[jax.Array, jax.Array]:
    """(H, H) and (W, W): the box filters from the full size to the level `size`
    (`_box_matrix`), padded with zero rows to the full size."""
    (w, h), (fw, fh) = size, full
    return _padded(_box_matrix(h, fh), (fh, fh)), _padded(_box_matrix(w, fw), (fw, fw))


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
# The fitting session: phases, solves, scans


@dataclass
class _Solved:
    z: np.ndarray
    ok: bool  # optimistix success and finite
    status: str
    nonfinite: bool = False
    loss: float | None = None  # the loss at z at full size, when the solve knows it


@dataclass
class _Start:
    """The residuals (n,) and Jacobian (n, k) at z, at pyramid level `size`; `loss` is
    the sum of the squared residuals."""

    z: np.ndarray
    size: tuple[int, int]
    loss: float
    residual: np.ndarray
    jac: np.ndarray

    def matches(self, z, size) -> bool:
        return tuple(size) == tuple(self.size) and np.array_equal(np.asarray(z), self.z)


class _Session:
    """One call of `fit`: builds problems per level, runs solves and scans, logs."""

    def __init__(
        self,
        prog,
        packing,
        base,
        views_of,
        full,
        solver,
        rtol,
        atol,
        max_steps,
        channels,
        culling,
        antialias,
        supersample,
        bar,
    ):
        self.prog, self.packing, self.base, self.views_of = prog, packing, base, views_of
        self.full, self.solver, self.rtol, self.atol = full, solver, rtol, atol
        self.max_steps, self.bar = max_steps, bar
        self.statics = (channels, culling, antialias, supersample)
        self.history: list[float] = []
        self.render_counts: list[int] = []
        self.history_sizes: list[tuple[int, int]] = []
        self.steps = 0
        self.renders = 0
        # Per pyramid level: its views and its (H, H), (W, W) box filters.
        self._levels: dict[tuple[int, int], tuple[tuple[_View, ...], jax.Array, jax.Array]] = {}

    def log(self, loss: float, size: tuple[int, int] | None = None) -> None:
        self.history.append(loss)
        self.render_counts.append(self.renders)
        w, h = self.full if size is None else size
        self.history_sizes.append((int(w), int(h)))

    def problem(self) -> _Problem:
        return _Problem(self.prog, self.packing, tuple(self.full), *self.statics)

    def data(self, size, tf: Transform) -> _Data:
        """The data of pyramid level `size` (targets, weights, filters) under `tf`."""
        if size not in self._levels:
            self._levels[size] = (self.views_of(size), *_level_filters(size, self.full))
        b = self.base
        views, down_y, down_x = self._levels[size]
        return _Data(
            b["fixed"],
            tf,
            b["mesh"],
            views,
            down_y,
            down_x,
            b["textures"],
            b["background"],
            b["transform"],
        )

    def jacobian(self, z, tf, size=None) -> _Start:
        """The residuals and Jacobian at z at pyramid level `size` (full size: None)."""
        size = self.full if size is None else tuple(size)
        r, jac = _jacobian(self.problem(), jnp.asarray(z), self.data(size, tf))
        self.renders += 1 + self.packing.size
        r, jac = np.asarray(r), np.asarray(jac)
        return _Start(np.asarray(z), size, float(np.sum(np.square(r, dtype=np.float64))), r, jac)

    def scan(self, z, tf, name: str, values: np.ndarray, size=None) -> np.ndarray:
        """Loss (m,) at pyramid level `size` (full size: None) for each of the m `values`
        of the integer `name`, z otherwise as is: one render each."""
        sl = self.packing.slices()[name]
        problem, zz = self.problem(), jnp.asarray(z)
        data = self.data(self.full if size is None else tuple(size), tf)
        # Dispatched one after another, read back together (a device need not wait).
        out = [_scan_loss(problem, zz, data, sl.start, sl.stop, jnp.float32(v)) for v in values]
        self.renders += len(out)
        return np.array([float(x) for x in out], np.float64)

    def solve(
        self, z, tf, sizes, label: str, rough: bool = False, start: _Start | None = None
    ) -> _Solved:
        """The continuous solve through the pyramid `sizes`, each level from the last.
        `rough`: the last level too ends early, as a coarse level does. `start`: the
        residuals and Jacobian already evaluated at z (at `sizes[0]`), for the first level."""
        solved = _Solved(np.asarray(z), True, "")
        for j, size in enumerate(sizes):
            level = f"pyramid level {j + 1}/{len(sizes)}, " if len(sizes) > 1 else ""
            tag = f"{label}{level}{size[0]}x{size[1]}"
            coarse = rough or j < len(sizes) - 1
            seed = start if j == 0 else None
            solved = self._solve_level(solved.z, tf, size, tag, coarse=coarse, start=seed)
            if solved.nonfinite:
                break
        return solved

    def _solve_level(
        self, z0, tf, size, label: str, coarse: bool = False, start: _Start | None = None
    ) -> _Solved:
        """One continuous solve at pyramid level `size`. A `coarse` level (not the last)
        only starts the next one: it also ends after an accepted step that lowers its
        loss by less than `COARSE_RTOL` (relative; for Levenberg-Marquardt a step taken on
        an exact Jacobian: a secant step's small gain says the model is stale, and the
        solver renews it). Levenberg-Marquardt also ends, as
        converged, after `STALL_STEPS` trials in a row that are rejected or lower the loss
        by no more than `rtol` (relative), counted from its first step that lowered the
        loss: at the loss's float32 floor its damping otherwise grows through many
        rejected trials before the tolerance test passes. `start` (Levenberg-Marquardt):
        the residuals and Jacobian at z0 at this level, so its first step is a step."""
        problem, data, k = self.problem(), self.data(size, tf), self.packing.size
        solver = _make_solver(self.solver, self.rtol, self.atol)
        lm = isinstance(solver, LevenbergMarquardt)
        if lm:
            fn = _ResidualFn(problem)
            n = sum(int(np.prod(v.target.shape)) for v in data.views)
            f_struct = jax.ShapeDtypeStruct((n,), jnp.float32)
        else:
            fn = _LossFn(problem)
            f_struct = jax.ShapeDtypeStruct((), jnp.float32)
        y = jnp.asarray(np.asarray(z0, np.float32))
        if self.solver == "nelder-mead":
            y = tuple(y)
        state = _solver_init(solver, fn, y, data, f_struct)
        prev, loss = math.inf, None  # loss: at the accepted point, once known
        if lm and start is not None and start.matches(z0, size):
            state, prev = solver.seed(state, start.residual, start.jac), start.loss
            loss = prev
        dynamic, static = eqx.partition(state, eqx.is_array)
        done, result = _solver_terminate(solver, fn, y, data, dynamic, static)
        last_good, shrinks = np.asarray(_vector(y)), _shrinks(dynamic)
        self.bar.set_description(f"fit ({label})")
        full = tuple(size) == tuple(self.full)

        def solved(ok: bool, status: str, nonfinite: bool = False) -> _Solved:
            known = loss if lm and full else None  # the end check is skipped when known
            return _Solved(last_good, ok, status, nonfinite=nonfinite, loss=known)

        stalled, improved = 0, False
        for i in range(self.max_steps):
            if bool(done) or result != optx.RESULTS.successful:
                break
            y, dynamic, step_loss, trial_ok = _solver_step(solver, fn, y, data, dynamic, static)
            self.steps += 1
            self.renders += _step_renders(
                self.solver, k, i == 0, _shrinks(dynamic) - shrinks, dynamic
            )
            shrinks, step_loss = _shrinks(dynamic), float(step_loss)
            if not math.isfinite(step_loss) or not bool(trial_ok):
                what = (
                    f"the loss became {step_loss}"
                    if not math.isfinite(step_loss)
                    else "the solver's next point is not finite (a NaN or infinite derivative?)"
                )
                status = f"stopped at step {self.steps} ({label}): non-finite value: {what}"
                return solved(False, status, nonfinite=True)
            last_good, loss = np.asarray(_vector(y)), step_loss
            self.log(loss, size)
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{loss:.3e}")
            done, result = _solver_terminate(solver, fn, y, data, dynamic, static)
            going = bool(result == optx.RESULTS.successful)
            # (A secant step's small gain may mean a stale model: the solver renews it.)
            gain_small = (
                loss < prev < math.inf
                and prev - loss <= COARSE_RTOL * prev
                and (not lm or bool(dynamic.step_exact))
            )
            if coarse and gain_small and going:
                return solved(True, f"coarse level done ({label})")
            if lm and not bool(done) and going:
                # Counted only after a step that did lower the loss, so trials rejected
                # right after the start (a first damping too small) never end it.
                flat = prev < math.inf and loss >= prev * (1 - self.rtol)
                stalled = stalled + 1 if flat and improved else 0
                improved = improved or (loss < prev < math.inf)
                if stalled >= STALL_STEPS:
                    status = (
                        f"converged ({label}; {self.solver}: {STALL_STEPS} trials in a row "
                        f"were rejected or lowered the loss by no more than rtol={self.rtol:g})"
                    )
                    return solved(True, status)
            prev = min(prev, loss)  # the solvers' losses only fall; min keeps that explicit
        ok = bool(done) and bool(result == optx.RESULTS.successful)
        if ok:
            status = f"converged ({label}; {self.solver}, rtol={self.rtol:g}, atol={self.atol:g})"
        elif result != optx.RESULTS.successful:
            status = f"stopped ({label}): optimistix: {optx.RESULTS[result]}"
            return solved(False, status, nonfinite=bool(result == optx.RESULTS.nonfinite))
        else:
            status = (
                f"stopped after max_steps={self.max_steps} steps ({label}) before "
                f"reaching rtol={self.rtol:g}, atol={self.atol:g}"
            )
        return solved(ok, status)


def _candidates(lo: float, hi: float) -> np.ndarray:
    return np.arange(math.ceil(lo), math.floor(hi) + 1, dtype=np.float64)


def _search_integer(sess: _Session, z, tf, name, lo, hi, size=None, near=None) -> float:
    """The best integer value of `name` in [lo, hi] at z. Global (`near` None): every
    candidate, or coarse to fine (64 spread candidates, then the neighbourhood of the
    best) when there are more; ties: the smallest. Local (`near`, a value in [lo, hi]):
    the candidates within `_WINDOW` of `near` rounded (c), the window then widened by
    `_WINDOW` towards the best while the best lies on its edge (inside the bounds), and
    searched globally once it holds more than `_MAX_CANDIDATES`; ties: the nearest to
    c, then the smallest. No candidate is rendered twice."""
    losses: dict[float, float] = {}
    cand = _candidates(lo, hi)
    first, last = cand[0], cand[-1]
    c = first if near is None else float(np.clip(np.round(near), first, last))

    def score(values: np.ndarray) -> float:
        """Render the `values` not scored yet; the best of all scored so far."""
        new = np.array([v for v in values if v not in losses])
        scored = _finite(sess.scan(z, tf, name, new, size))
        losses.update(zip(new.tolist(), scored.tolist(), strict=True))
        return min(losses, key=lambda v: (losses[v], abs(v - c), v))

    if near is not None:
        a, b = max(first, c - _WINDOW), min(last, c + _WINDOW)
        best = score(cand[(cand >= a) & (cand <= b)])
        while (best == a and a > first) or (best == b and b < last):
            a, b = (max(first, a - _WINDOW), b) if best == a else (a, min(last, b + _WINDOW))
            if b - a + 1 > _MAX_CANDIDATES:
                near = None  # a long walk: the global search costs less
                break
            best = score(cand[(cand >= a) & (cand <= b)])
    if near is None:
        if len(cand) > _MAX_CANDIDATES:
            stride = math.ceil(len(cand) / _MAX_CANDIDATES)
            best = score(cand[::stride])
            cand = cand[(cand >= best - stride) & (cand <= best + stride)]
        best = score(cand)
    if math.isfinite(losses[best]):  # a point of the fit: in the history
        sess.log(losses[best], size)
    return best


def _finite(x: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(x), x, np.inf)


def _integer_phase(sess: _Session, z, tf, ints, bnds, sizes, start: _Start | None = None):
    """Relaxed solve, scans, final solve (see `fit`). Returns (z, tf, solved)."""
    # With a pyramid, on the coarse levels only, each ending early; else at full size.
    rough = len(sizes) > 1
    rsizes = sizes[:-1] if rough else sizes
    relaxed = sess.solve(z, tf, rsizes, "relaxed integers, ", rough=rough, start=start)
    if relaxed.nonfinite:
        return relaxed.z, tf, relaxed
    z = relaxed.z
    # Scored where the relaxed values were solved: at full size, band edges a little out
    # of place favour finer quantisations (more, closer edges) over the right one. Near
    # the relaxed values: this only picks the start of the next solve; the scan after it,
    # over every candidate, is the global one.
    tf = _freeze_integers(sess, z, tf, ints, bnds, rsizes[-1], local=True)
    solved = sess.solve(z, tf, [sess.full], "integers fixed, ")
    if solved.nonfinite:
        return solved.z, tf, solved
    tf2 = _freeze_integers(sess, solved.z, tf, ints, bnds)
    if not np.array_equal(np.asarray(tf2.value), np.asarray(tf.value)):
        solved = sess.solve(solved.z, tf2, [sess.full], "after an integer rescan, ")
        tf = tf2
    return solved.z, tf, solved


def _freeze_integers(
    sess: _Session, z, tf, ints, bnds, size=None, local: bool = False
) -> Transform:
    """Search each integer in turn at z (others frozen at their current rounding), at
    pyramid level `size` (full size: None): over every candidate, or (`local`) near its
    current value (`_search_integer`)."""
    slices = sess.packing.slices()
    current = sess.packing.from_z(jnp.asarray(z), tf)
    near = {}
    for n in ints:  # start from the current values rounded to the integers in the bounds
        lo, hi = bnds[n]
        near[n] = float(np.clip(np.round(np.asarray(current[n])[0]), math.ceil(lo), math.floor(hi)))
        tf = tf.freeze(slices[n], near[n])
    for n in ints:
        at = near[n] if local else None
        tf = tf.freeze(slices[n], _search_integer(sess, z, tf, n, *bnds[n], size=size, near=at))
    return tf


COARSE_RTOL = 1e-2
"""A coarse pyramid level ends once an accepted step gains less than this (relative)."""

STALL_STEPS = 4
"""Levenberg-Marquardt ends after this many steps in a row without a gain above rtol
(rejected trials included), once a step has lowered the loss."""

_LM_TAU = 0.01
"""Levenberg-Marquardt's first damping, relative to each variable's curvature: its first
step is 1 / (1 + tau) of the Gauss-Newton step along each variable; a rejected trial
costs one render, so starting near Gauss-Newton is cheap when it overshoots.
(optimistix's own LM starts at a damping of 1 whatever the problem's scale; on a
mean-squared-error loss over many pixels the curvature is often 1e-3..1e-1, so its first
steps were short gradient steps: the 1-parameter wireframe fit spent 5 of 13 steps so.)"""

_LM_SHRINK = 0.1
"""The most the damping shrinks after one accepted step (Nielsen's rule caps it at 1/3):
the damping makes convergence linear with a ratio of about the damping, so after good
steps it should fall fast. Measured at 128² (renders to the side-by-side loss, wireframe
width / waves): tau 0.1 and 1/3: 9 / -; tau 0.1 and 1/10: 9 / 17; tau 0.01 and 1/10
(these values): 7 / 13; tau 0.001: 7 / 13."""

_LM_BROYDEN = True
"""Levenberg-Marquardt takes secant (Broyden) Jacobians after well-predicted steps (see
`fit._lm`): 1 render a step instead of 1 + k. Measured at 128² (renders to the
side-by-side loss / total renders, exact Jacobians -> secant ones): wireframe width
7 / 9 -> 6 / 9, with colours 21 / 51 -> 12 / 29, waves 13 / 32 -> 8 / 20, cel 98 / 176
-> 85 / 146 (cel with a first integer scan over every candidate; 58 / 119 with the
local one)."""


def _insensitive(packing: Packing, jac: np.ndarray) -> list[str]:
    """Names whose Jacobian columns are exactly zero at every pixel."""
    return [n for n, sl in packing.slices().items() if not np.any(jac[:, sl] != 0)]


# --------------------------------------------------------------------------------------
# fit


def fit(
    shader,
    mesh,
    camera: js.Camera | None = None,
    target=None,
    params: Sequence[str] | str | None = None,
    init: Mapping[str, Any] | None = None,
    size: tuple[int, int] | None = None,
    background=(0.0, 0.0, 0.0, 1.0),
    *,
    solver: str = "levenberg-marquardt",
    bounds: Mapping[str, tuple] | None = None,
    mask=None,
    pyramid: int | str = 1,
    cameras: Sequence[js.Camera] | None = None,
    targets: Sequence[Any] | None = None,
    times: Sequence[float] | None = None,
    max_steps: int = 100,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    integer_search: str = "auto",
    supersample: int = 1,
    progress: bool = True,
    report: str | os.PathLike | None = None,
    **render_kwargs,
) -> FitResult:
    """Fit named parameters of `shader` so that its renders match target images.

    **Arguments:**

    - `shader`: a `jaxshade.Shader` instance (e.g. `jaxshade.effects.get("cel-shading")`).
    - `mesh`, `camera`: as for `jaxshade.render` (`camera` None: `Camera.look_at()`).
    - `target`: (H, W, 4) or (H, W, 3) float array in [0, 1], or an image path (read with
      `jaxshade.load_image`). A 3-channel target compares RGB only.
    - `params`: the names to fit (a list, or one string of comma-separated names);
      default every parameter of the shader.
    - `init`: {name: value} start values; names not given start at the shader's
      defaults. Parameters not fitted stay fixed at their `init` (or default).
    - `size`: (W, H); default the target's. A different size is an error.
    - `background`: RGBA behind the mesh, as for `render`.
    - `solver`: one of `SOLVERS` (see the module docstring).
    - `bounds`: {name: (lo, hi)} (None for an open side), replacing the shader's declared
      bounds. They hold by a smooth change of variables (`jaxshade.fit._params`), so the
      solvers stay unconstrained. An integer parameter without bounds is searched in
      `DEFAULT_INTEGER_BOUNDS` = [1, 32].
    - `mask`: (H, W) float weights >= 0 on the pixel residuals (0 leaves a pixel out).
    - `pyramid`: number of coarse-to-fine levels: level j compares the render
      box-filtered to size / 2^j with the targets (and mask) box-filtered the same way;
      each level's result starts the next, ending at full size. Every level renders at
      full size, so the levels share one compiled solver step (a coarse level's step
      costs a full render; its loss is smoother, not cheaper). "auto": levels down to
      about `COARSEST` = 12 pixels (`pyramid_levels`). A level before the last also
      ends after an accepted step that gains less than `COARSE_RTOL` = 1e-2 (relative;
      Levenberg-Marquardt: a step on an exact Jacobian).
    - `cameras`, `targets`, `times`: several views fitted at once (their residuals are
      stacked): `targets` has one image per view, `cameras` one camera per view (default
      `camera` for all) and `times` one time per view (default the `time` keyword).
    - `max_steps`: the most steps of each continuous solve (per pyramid level and phase).
    - `rtol`, `atol`: the solver's termination tolerances.
    - `integer_search`: "auto" (integer parameters are searched, see below) or "fixed"
      (they keep their `init`, rounded).
    - `supersample`: s >= 1 renders each image at s x s samples per pixel and box-filters
      it down. Step-like ops (an outline mask, cel bands) are exact per sample while their
      derivative is that of the pixel-area average (`jaxshade._lower`), so at s = 1 the
      loss is a staircase where such an edge moves less than a pixel and a Gauss-Newton
      step can stall on a stair; s = 2 already makes the loss follow the derivative.
      Render the target the same way (a real photograph is area-sampled too).
    - `progress`: show a tqdm progress bar (on stderr).
    - `report`: also write `report_image(...)` of the result to this PNG path.
    - `render_kwargs`: `textures`, `time`, `transform`, `culling`, `antialias`, passed
      to `render`.

    Integer parameters (`ParamInfo.integer`, e.g. cel shading's `levels`), with
    integer_search="auto", in three phases: (1) a relaxed solve, where each integer is a
    continuous value in its bounds, solved with the others (a shader's integer is a
    float uniform, and the step-like ops it feeds have surrogate derivatives): with a
    pyramid on its coarse levels only, every one ending as a coarse level does (a
    relaxed solution only has to bring the integers' search near; a fractional band
    count is not an image the target can match, so solving it to the end at full size
    cost most of the 128² cel fit for a 0.6% gain); without one, at full size; (2) a
    local search at the last level of the relaxed solve: each integer in turn is set
    to the candidates within 2 of its rounded relaxed value (the window widened by 2
    towards the best while the best lies on its edge; past 64 candidates, searched as
    the scan below is) and the loss at the relaxed solution is scored on that level's
    filtered images; the best is kept (scored at full size instead, band edges a little
    out of place favour a finer quantisation: from the 128² cel round trip's relaxed
    solution, 7 bands scored 0.5% better than the right 4 at full size and 2% worse on
    the 64² level); (3) the continuous solve
    at full size with the integers fixed, then a scan there, at full size, of every
    candidate in the bounds (coarse to fine beyond 64 candidates), and, if it moves an
    integer, one more solve. The local search only picks where the full-size solve
    starts; the last scan, at the solved values, is the global one (from 8 random cel
    starts, a first scan over every candidate ended at the same values, 25 to 28
    renders later). Cost: one render per candidate scored (up to 5 at first, more if
    the window widens; then every candidate) and up to three solves. The result's
    integers are always integral. The search is global in the integers at the solved
    values but local in the continuous values (benchmarks/cel_starts.py).

    **Returns:** a `FitResult`.

    **Raises:** `ValueError` for an unknown parameter or solver name (the message lists
    the valid ones), a target whose size differs from `size` (it says both), a target
    with NaN values, a mask of the wrong shape, or a start outside its bounds; `TypeError`
    for an unknown keyword.
    """
    t_start = _time.perf_counter()
    prog = program_of(shader)  # a shader's own graph-build errors reach the user as they are
    infos = {p.name: p for p in prog.params}
    _check_options(solver, integer_search, supersample, pyramid, max_steps, render_kwargs)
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
    cameras, targets, times = _views_input(camera, target, cameras, targets, times, render_kwargs)
    full = _check_size(size, targets)
    mask_arr = _check_mask(mask, full[1], full[0])
    channels = targets[0].shape[-1]
    bg = jnp.asarray(background, jnp.float32)
    bg = jnp.concatenate([bg, jnp.ones((1,))]) if bg.shape == (3,) else bg
    xf = render_kwargs.get("transform")
    base = dict(
        fixed={n: jnp.asarray(v, jnp.float32) for n, v in starts.items() if n not in names},
        mesh=_MeshData.of(mesh),
        textures={
            k: jnp.asarray(v, jnp.float32) for k, v in (render_kwargs.get("textures") or {}).items()
        },
        background=bg,
        transform=None if xf is None else jnp.asarray(xf, jnp.float32),
    )
    packing, tf, z = pack({n: starts[n] for n in names}, bnds)
    culling = render_kwargs.get("culling") or getattr(shader, "culling", "back")

    from tqdm.auto import tqdm

    bar = tqdm(total=None, disable=not progress, unit="step", leave=False)
    sess = _Session(
        prog,
        packing,
        base,
        lambda s: _views(cameras, targets, times, mask_arr, s, full, channels),
        full,
        solver,
        rtol,
        atol,
        max_steps,
        channels,
        culling,
        antialias_mode(render_kwargs.get("antialias", True)),
        supersample,
        bar,
    )
    try:
        ints = [n for n in names if infos[n].integer]
        z, tf, success, status, insensitive, loss = _run(
            sess, z, tf, ints, bnds, integer_search, _level_sizes(full, pyramid)
        )
        if loss is None:  # the end check: the loss at full size
            loss = sess.jacobian(z, tf).loss
    finally:
        bar.close()
    values = {n: np.asarray(v) for n, v in packing.from_z(jnp.asarray(z), tf).items()}
    if not math.isfinite(loss):
        success = False
        if "non-finite" not in status:
            status = f"{status}; the final loss is not finite ({loss})"
    res = FitResult(
        params={n: _value(values[n], infos[n]) for n in names},
        loss=loss,
        steps=sess.steps,
        success=bool(success),
        history=sess.history,
        renders=sess.renders,
        status=status,
        insensitive=insensitive,
        start={n: _value(starts[n], infos[n]) for n in infos},
        render_counts=sess.render_counts,
        seconds=_time.perf_counter() - t_start,
        history_sizes=sess.history_sizes,
        forward=sess.statics[2],
    )
    if report is not None:
        from ._report import report_image

        kw = {k: v for k, v in render_kwargs.items() if k != "time"}
        report_image(
            res,
            shader,
            mesh,
            cameras[0],
            targets[0],
            report,
            background=background,
            time=times[0],
            supersample=supersample,
            **kw,
        )
    return res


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


def _run(sess: _Session, z, tf, ints, bnds, integer_search, sizes):
    """The phases of a fit. Returns (z, tf, success, status, insensitive names, the loss
    at z at full size when the last solve knows it, else None)."""
    slices = sess.packing.slices()
    if integer_search == "fixed":
        for n in ints:
            tf = tf.freeze(slices[n], float(sess.packing.from_z(jnp.asarray(z), tf)[n][0]))
    # The start, evaluated at the first pyramid level (it seeds the first solve there).
    # A derivative that is zero at every pixel of a filtered image may not be zero at
    # full size (an edge moving inside one block), so zero columns are confirmed there.
    start = sess.jacobian(z, tf, sizes[0])
    start_loss = start.loss
    sess.log(start_loss, sizes[0])
    frozen = np.asarray(tf.frozen)
    zero = _insensitive(sess.packing, start.jac)
    insensitive = [n for n in zero if not np.all(frozen[slices[n]])]
    if insensitive and tuple(sizes[0]) != tuple(sess.full):
        full_jac = sess.jacobian(z, tf).jac
        insensitive = [n for n in insensitive if n in _insensitive(sess.packing, full_jac)]
    for n in insensitive:
        tf = tf.freeze(slices[n], sess.packing.from_z(jnp.asarray(z), tf)[n])
    notes = (
        [
            f"insensitive at the start (derivative exactly zero, kept at their start): "
            f"{', '.join(insensitive)}"
        ]
        if insensitive
        else []
    )
    if not math.isfinite(start_loss):
        status = (
            f"stopped at the start: non-finite loss ({start_loss}) at the start "
            "values; check `init`, `bounds` and the target"
        )
        return z, tf, False, status, insensitive, None
    searching = [n for n in ints if n not in insensitive and integer_search == "auto"]
    free = [n for n in sess.packing.names if n not in insensitive and n not in ints]
    if not free and not searching:
        status = "nothing was fitted: every fitted parameter is insensitive or fixed"
        return z, tf, False, "; ".join([status] + notes), insensitive, None
    if not free:  # integers only: the scan is the whole search
        tf = _freeze_integers(sess, z, tf, searching, bnds)
        status = "; ".join(["integer search over every candidate"] + notes)
        return z, tf, True, status, insensitive, None
    if searching:
        z, tf, solved = _integer_phase(sess, z, tf, searching, bnds, sizes, start)
    else:
        solved = sess.solve(z, tf, sizes, "", start=start)
        z = solved.z
    return z, tf, solved.ok, "; ".join([solved.status] + notes), insensitive, solved.loss


def round_trip_fit(shader, mesh, size: int, hidden, start, *, supersample: int = 1, **fit_kw):
    """Render a size x size target with the `hidden` values, fit from `start`.

    The shared body of the round-trip scripts (fit/cel.py, fit/wireframe.py,
    fit/waves.py): camera and render keywords are the effect's defaults; `fit_kw` go to
    `fit` (solver, max_steps, bounds, pyramid, progress, report). Returns (the
    `FitResult`, the fit's wall seconds, not counting the target).
    """
    camera = shader.default_camera()
    kw = shader.render_kwargs()
    target = render_target(shader, mesh, camera, (size, size), hidden, supersample, **kw)
    t0 = _time.perf_counter()
    res = fit(shader, mesh, camera, target, params=list(hidden), init=start,
              supersample=supersample, **fit_kw, **kw)  # fmt: skip
    return res, _time.perf_counter() - t0
