"""`fit`: recover shader parameters from target images with optimistix.

The objective is the pixel residual r = sqrt(w) * (render(x(z)) - target), stacked over
every view (camera, time) and every used channel (RGB for an (H, W, 3) target, RGBA for
(H, W, 4)), with weights w = mask / (sum(mask) * channels * views), so that
sum(r^2) is the mean squared error over the used pixels: the reported `loss`.

Solvers (`SOLVERS`), all stepped by hand (`solver.init`, `solver.step`,
`solver.terminate`, each one compiled `equinox.filter_jit`) so that the progress bar,
the loss history and the render count are kept:

- "levenberg-marquardt" (default): `optimistix.LevenbergMarquardt` on r, as
  `optimistix.least_squares` would run it; the Jacobian is forward mode (`jax.linearize`).
- "bfgs": `optimistix.BFGS` on the loss, as `optimistix.minimise` would.
- "nelder-mead": `optimistix.NelderMead` on the loss, the derivative-free baseline.

Counting renders (`FitResult.renders`): a render is one forward image evaluation of
every view; forward-mode derivatives over k scalars add k (a Jacobian is its forward
plus k tangents), one reverse-mode gradient adds 1. So a Levenberg-Marquardt step costs
1 + k, a BFGS step 2, a Nelder-Mead step 2 (reflection and the expansion or contraction
it leads to) plus k + 1 when it shrinks the simplex (its first step evaluates the k + 1
starting vertices). The start check (a Jacobian: 1 + k), the integer scans (one per
candidate) and the final loss (1) are counted too. Linear solves that reuse a Jacobian
are not renders.
"""

from __future__ import annotations

import math
import os
import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import jaxshade as js
from jaxshade._compile import Program

from ._params import Packing, Transform, canonical, check_names, pack, resolve_bounds


__all__ = ["SOLVERS", "FitResult", "fit"]

SOLVERS = ("levenberg-marquardt", "bfgs", "nelder-mead")
"""The solver names `fit` accepts."""

_RENDER_KWARGS = ("textures", "time", "transform", "culling", "antialias")
_TAGS: frozenset = frozenset()
_SHORT_SOLVE = 10  # steps of the continuous solve that precedes an integer scan
_SCAN_CHUNK = 16  # integer candidates evaluated per vmap (padded: one compile)
_MAX_CANDIDATES = 64  # above this, integers are scanned coarse to fine


@dataclass
class FitResult:
    """What `fit` found.

    - `params`: {name: value} of the fitted parameters: a float, a tuple of floats, or an
      int for an integer parameter.
    - `loss`: the final mean squared error over the used pixels (float; NaN or inf only
      when `success` is False).
    - `steps`: solver steps taken, every phase and pyramid level together.
    - `success`: optimistix reported success for the last solve AND the loss is finite.
    - `history`: the loss after each step (index 0: the start); losses of a coarse
      pyramid level are those of that level's images.
    - `renders`: forward image evaluations, derivatives included (see the module doc).
    - `status`: a readable sentence: how the fit ended.
    - `insensitive`: fitted parameters whose derivative was exactly zero at every pixel
      at the start; they keep their start values and the solve goes on without them.
    - `start`: {name: value} of every shader parameter at the start (init and defaults).
    - `seconds`: wall time of the fit, compilation included.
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
    seconds: float = 0.0

    def all_params(self) -> dict[str, Any]:
        """{name: value} of every shader parameter: the start values, then the fitted."""
        return {**self.start, **self.params}

    def __str__(self) -> str:
        vals = ", ".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        return (
            f"FitResult({vals}; loss={self.loss:.3g}, steps={self.steps}, "
            f"renders={self.renders}, success={self.success}: {self.status})"
        )


def _fmt(v) -> str:
    if isinstance(v, tuple):
        return "(" + ", ".join(f"{x:.5g}" for x in v) + ")"
    return f"{v:.5g}" if isinstance(v, float) else str(v)


# --------------------------------------------------------------------------------------
# The objective: a static description (hashable) plus its data (a pytree of arrays)


class _View(eqx.Module):
    camera: js.Camera
    time: jax.Array
    target: jax.Array  # (H, W, C) float32
    sqrt_weight: jax.Array  # (H, W, 1) float32


class _Data(eqx.Module):
    fixed: dict[str, jax.Array]  # every parameter not in z (integers included), flat
    transform_z: Transform
    mesh: Any
    views: tuple[_View, ...]
    textures: dict[str, jax.Array]
    background: jax.Array
    transform: jax.Array | None


class _Problem(eqx.Module):
    """What is compiled: the program, the layout of z, the image size, the states."""

    prog: Program = eqx.field(static=True)
    packing: Packing = eqx.field(static=True)
    size: tuple[int, int] = eqx.field(static=True)
    channels: int = eqx.field(static=True)
    culling: str = eqx.field(static=True)
    antialias: bool = eqx.field(static=True)

    def params(self, z: jax.Array, data: _Data) -> dict[str, jax.Array]:
        return {**data.fixed, **self.packing.from_z(z, data.transform_z)}

    def images(self, z: jax.Array, data: _Data) -> list[jax.Array]:
        """One (H, W, 4) float32 render per view."""
        p = self.params(z, data)
        return [
            js.render(
                self.prog, data.mesh, v.camera, self.size, p, data.textures, data.background,
                time=v.time, transform=data.transform, culling=self.culling,
                antialias=self.antialias,
            )  # fmt: skip
            for v in data.views
        ]

    def residuals(self, z: jax.Array, data: _Data) -> jax.Array:
        """(n,) float32 weighted residuals; their sum of squares is the loss."""
        imgs = self.images(z, data)
        parts = [
            (v.sqrt_weight * (img[..., : self.channels] - v.target)).reshape(-1)
            for img, v in zip(imgs, data.views, strict=True)
        ]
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
        return self.problem.loss(z, data), None


# --------------------------------------------------------------------------------------
# Compiled pieces (module level: cached across calls of `fit`)


@eqx.filter_jit
def _jacobian(problem: _Problem, z, data):
    """(residuals (n,), Jacobian (n, k)) by forward mode: 1 + k renders."""
    f = lambda zz: (problem.residuals(zz, data),) * 2
    jac, r = jax.jacfwd(f, has_aux=True)(z)
    return r, jac


@eqx.filter_jit
def _loss(problem: _Problem, z, data):
    return problem.loss(z, data)


@eqx.filter_jit
def _scan_losses(problem: _Problem, z, data, name: str, values):
    """Loss for each value (m,) of the integer parameter `name`: one vmap."""

    def one(v):
        fixed = {**data.fixed, name: jnp.reshape(v, (1,))}
        return problem.loss(z, eqx.tree_at(lambda d: d.fixed, data, fixed))

    return jax.vmap(one)(values)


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
    result = optx.RESULTS.where(jnp.all(jnp.isfinite(y)), result, optx.RESULTS.nonfinite)
    return done, result


def _state_loss(state) -> jax.Array:
    """The loss at the solver's current (accepted) iterate, read from its state."""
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
    """False when the point the solver will evaluate next is not finite."""
    trial = getattr(state, "y_eval", None)
    if trial is None:
        trial = getattr(state, "simplex", None)
    return jnp.all(jnp.isfinite(trial)) if trial is not None else jnp.array(True)


def _make_solver(name: str, rtol: float, atol: float):
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    return optx.NelderMead(rtol=rtol, atol=atol)


# --------------------------------------------------------------------------------------
# One continuous solve


@dataclass
class _Log:
    """What the phases accumulate: steps, renders, the loss history, the last status."""

    history: list[float]
    steps: int = 0
    renders: int = 0
    bar: Any = None


@dataclass
class _Solved:
    z: np.ndarray
    success: bool
    status: str
    finite: bool


def _solve(problem: _Problem, data: _Data, z0: np.ndarray, solver_name: str, rtol, atol,
           max_steps: int, log: _Log, label: str) -> _Solved:  # fmt: skip
    """Run one solver from z0 for at most `max_steps` steps; log steps and losses."""
    k = problem.packing.size
    solver = _make_solver(solver_name, rtol, atol)
    if solver_name == "levenberg-marquardt":
        fn = _ResidualFn(problem)
        n = sum(int(np.prod(v.target.shape[:2])) * problem.channels for v in data.views)
        f_struct = jax.ShapeDtypeStruct((n,), jnp.float32)
    else:
        fn = _LossFn(problem)
        f_struct = jax.ShapeDtypeStruct((), jnp.float32)
    y = jnp.asarray(z0, jnp.float32)
    state = _solver_init(solver, fn, y, data, f_struct)
    dynamic, static = eqx.partition(state, eqx.is_array)
    done, result = _solver_terminate(solver, fn, y, data, dynamic, static)
    last_good, shrinks = np.asarray(y), _shrinks(dynamic)
    if log.bar is not None:
        log.bar.set_description(f"fit {label}")
    for i in range(max_steps):
        if bool(done) or result != optx.RESULTS.successful:
            break
        y, dynamic, loss, trial_ok = _solver_step(solver, fn, y, data, dynamic, static)
        log.steps += 1
        log.renders += _step_renders(solver_name, k, i, shrinks, _shrinks(dynamic))
        shrinks = _shrinks(dynamic)
        loss = float(loss)
        if not math.isfinite(loss) or not bool(trial_ok):
            what = f"the loss became {loss}" if not math.isfinite(loss) else (
                "the solver's next point became non-finite (a NaN or infinite derivative?)"
            )  # fmt: skip
            status = f"stopped at step {log.steps} ({label}): non-finite value: {what}"
            return _Solved(last_good, False, status, False)
        last_good = np.asarray(y)
        log.history.append(loss)
        if log.bar is not None:
            log.bar.update(1)
            log.bar.set_postfix(loss=f"{loss:.3e}")
        done, result = _solver_terminate(solver, fn, y, data, dynamic, static)
    ok = bool(done) and result == optx.RESULTS.successful
    if ok:
        status = f"converged ({label}, {solver_name}: rtol={rtol:g}, atol={atol:g} reached)"
    elif result != optx.RESULTS.successful:
        status = f"stopped ({label}): optimistix: {optx.RESULTS[result]}"
    else:
        status = (f"stopped after max_steps={max_steps} steps ({label}) before the "
                  f"tolerances rtol={rtol:g}, atol={atol:g} were reached")  # fmt: skip
    finite = bool(np.all(np.isfinite(last_good)))
    return _Solved(last_good, ok and finite, status, finite)


def _shrinks(dynamic) -> int:
    stats = getattr(dynamic, "stats", None)
    n = getattr(stats, "n_shrink", None)
    return int(n) if n is not None else 0


def _step_renders(solver_name: str, k: int, i: int, before: int, after: int) -> int:
    if solver_name == "levenberg-marquardt":
        return 1 + k
    if solver_name == "bfgs":
        return 2
    if i == 0:  # the first Nelder-Mead step evaluates the k + 1 starting vertices
        return k + 1
    return 2 + (k + 1) * max(after - before, 0)


# --------------------------------------------------------------------------------------
# Input checks


def _program_of(shader) -> Program:
    prog = shader if isinstance(shader, Program) else getattr(shader, "program", None)
    if not isinstance(prog, Program):
        raise TypeError(
            f"`shader` must be a jaxshade.Shader instance, got {type(shader).__name__}"
        )
    return prog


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
            "(use `mask` to leave pixels out)"
        )
    return arr


def _views_input(camera, target, cameras, targets, times, kwargs) -> tuple[list, list, list]:
    if targets is not None:
        if target is not None:
            raise ValueError("give either `target` or `targets`, not both")
        targets = list(targets)
        if not targets:
            raise ValueError("`targets` is empty")
    elif target is None:
        raise ValueError("`target` is missing: give the image to fit (array or path)")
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
    if times is not None:
        times = [float(t) for t in times]
        if "time" in kwargs:
            raise ValueError("give either `time` or `times`, not both")
        if len(times) != n:
            raise ValueError(f"`times` has {len(times)} entries but there are {n} target(s)")
    else:
        times = [float(kwargs.get("time", 0.0))] * n
    for c in cameras:
        if not isinstance(c, js.Camera):
            raise TypeError(f"cameras must be jaxshade.Camera objects, got {type(c).__name__}")
    return cameras, [_load_target(t, f"target {i}" if n > 1 else "target")
                     for i, t in enumerate(targets)], times  # fmt: skip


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
            f"the target is {w}x{h} (W x H) but the render size is {sw}x{sh}; "
            "pass size=None to use the target's size, or resize the target"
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


def _check_kwargs(kwargs: Mapping[str, Any]) -> None:
    bad = sorted(set(kwargs) - set(_RENDER_KWARGS))
    if bad:
        raise TypeError(
            f"fit() got unexpected keyword argument(s) {bad}; render keywords that pass "
            f"through: {', '.join(_RENDER_KWARGS)}"
        )


def _starts(prog: Program, init: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
    """{name: flat float64} of every parameter: `init` over the defaults (validated)."""
    infos = {p.name: p for p in prog.params}
    given = {}
    for name, raw in zip(check_names(list(init or {}), infos, "`init`"), (init or {}).values(),
                         strict=True):  # fmt: skip
        given[name] = raw
    js_params = js._render.check_params(prog, given)  # shape checks and messages
    out = {}
    for name, info in infos.items():
        if name in given:
            arr = np.asarray(given[name], np.float64).reshape(-1)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"`init` of {name!r} must be finite, got {given[name]!r}")
        else:
            arr = np.asarray(js_params[name], np.float64).reshape(-1)
        out[name] = np.round(arr) if info.integer else arr
    return out


def _value(arr: np.ndarray, info) -> Any:
    flat = np.asarray(arr, np.float64).reshape(-1)
    if info.integer:
        return int(round(float(flat[0])))
    return float(flat[0]) if info.size == 1 and not info.shape else tuple(float(v) for v in flat)


# --------------------------------------------------------------------------------------
# Pyramid levels


def _box_matrix(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) area-weighted box resampling: output cell i averages the input over
    [i n_in / n_out, (i + 1) n_in / n_out)."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def downsample(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Box-filter `img` (H, W, ...) to `size` (W', H') (exact block means when divisible)."""
    ry, rx = _box_matrix(size[1], img.shape[0]), _box_matrix(size[0], img.shape[1])
    return np.einsum("ih,hw...,jw->ij...", ry, img, rx).astype(np.float32)


def _level_sizes(size: tuple[int, int], pyramid: int) -> list[tuple[int, int]]:
    w, h = size
    out = []
    for j in reversed(range(pyramid)):
        f = 2**j
        out.append((max(1, w // f), max(1, h // f)))
    return out


def _views(cameras, targets, times, mask, size, channels) -> tuple[_View, ...]:
    masks = [downsample(mask[..., None], size)[..., 0] for _ in targets]
    total = sum(float(m.sum()) for m in masks) * channels
    out = []
    for cam, t, tm, m in zip(cameras, targets, times, masks, strict=True):
        tgt = downsample(t[..., :channels], size)
        sw = np.sqrt(m / total)[..., None].astype(np.float32)
        out.append(_View(cam, jnp.asarray(tm, jnp.float32), jnp.asarray(tgt), jnp.asarray(sw)))
    return tuple(out)


# --------------------------------------------------------------------------------------
# Integer search


def _candidates(lo: float, hi: float) -> np.ndarray:
    return np.arange(math.ceil(lo), math.floor(hi) + 1, dtype=np.float64)


def _scan(problem, z, data, name, values, log: _Log) -> tuple[float, float]:
    """(best value, its loss) over `values`, vmapped in padded chunks of _SCAN_CHUNK."""
    losses = []
    for i in range(0, len(values), _SCAN_CHUNK):
        chunk = values[i : i + _SCAN_CHUNK]
        padded = np.concatenate([chunk, np.full(_SCAN_CHUNK - len(chunk), chunk[-1])])
        out = _scan_losses(problem, jnp.asarray(z), data, name, jnp.asarray(padded, jnp.float32))
        losses.append(np.asarray(out)[: len(chunk)])
        log.renders += len(chunk)
    all_losses = np.concatenate(losses)
    finite = np.where(np.isfinite(all_losses), all_losses, np.inf)
    best = int(np.argmin(finite))
    return float(values[best]), float(finite[best])


def _search_integer(problem, z, data, name, lo, hi, log: _Log) -> tuple[float, float]:
    """All candidates in [lo, hi]; coarse to fine when there are more than 64."""
    cand = _candidates(lo, hi)
    if len(cand) <= _MAX_CANDIDATES:
        return _scan(problem, z, data, name, cand, log)
    stride = math.ceil(len(cand) / _MAX_CANDIDATES)
    best, _ = _scan(problem, z, data, name, cand[::stride], log)
    fine = cand[(cand >= best - stride) & (cand <= best + stride)]
    return _scan(problem, z, data, name, fine, log)


def _with_fixed(data: _Data, name: str, value: float) -> _Data:
    fixed = {**data.fixed, name: jnp.asarray([value], jnp.float32)}
    return eqx.tree_at(lambda d: d.fixed, data, fixed)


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
    pyramid: int = 1,
    cameras: Sequence[js.Camera] | None = None,
    targets: Sequence[Any] | None = None,
    times: Sequence[float] | None = None,
    max_steps: int = 100,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    integer_search: str = "auto",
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
      defaults. Values of parameters not fitted stay fixed at their `init`.
    - `size`: (W, H); default the target's. A different size is an error.
    - `background`: RGBA behind the mesh, as for `render`.
    - `solver`: one of `SOLVERS` (module docstring).
    - `bounds`: {name: (lo, hi)} (None for an open side), over the shader's declared
      bounds. Bounds are enforced by a smooth change of variables (`fit._params`), so the
      solvers are unconstrained. An integer parameter without bounds is searched in
      [1, 32].
    - `mask`: (H, W) float weights >= 0 on the pixel residuals (0 leaves a pixel out).
    - `pyramid`: number of coarse-to-fine levels: level j renders at size / 2^j and
      compares with the box-downsampled targets (and mask); each level's result starts
      the next, ending at full size.
    - `cameras`, `targets`, `times`: several views fitted at once (their residuals are
      stacked): `targets` one image per view, with `cameras` (one per view; default
      `camera` for all) and/or `times` (one per view; default the `time` keyword).
    - `max_steps`: steps per continuous solve (per pyramid level and search phase).
    - `rtol`, `atol`: the solver's termination tolerances.
    - `integer_search`: "auto" (integer parameters are searched discretely, see below)
      or "fixed" (they keep their `init`).
    - `progress`: show a tqdm progress bar (on stderr).
    - `report`: write `report_image` of the result to this PNG path.
    - `render_kwargs`: `textures`, `time`, `transform`, `culling`, `antialias` pass
      through to `render`.

    Integer parameters (`ParamInfo.integer`, e.g. cel shading's `levels`), with
    integer_search="auto": (1) a short continuous solve (10 steps, every pyramid level)
    with the integers at their start; (2) every integer candidate in the bounds is
    scored by the loss at that solution, one `jax.vmap` per 16 candidates (coarse to
    fine above 64 candidates; several integer parameters are scanned one after the
    other); the best is kept; (3) the full continuous solve with the integers fixed;
    (4) the scan is repeated once at the new solution and, if it finds a better
    integer, step (3) runs again. Cost: about 2 x (number of candidates) renders plus
    up to three solves.

    **Returns:** a `FitResult`.

    **Raises:** `ValueError` for an unknown parameter or solver name (listing the valid
    ones), a target whose size differs from `size` (saying both), a target with NaN
    values, a mask of the wrong shape, or start values outside their bounds.
    """
    t_start = _time.perf_counter()
    prog = _program_of(shader)
    infos = {p.name: p for p in prog.params}
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; valid solvers: {', '.join(SOLVERS)}")
    if integer_search not in ("auto", "fixed"):
        raise ValueError(f"`integer_search` must be 'auto' or 'fixed', got {integer_search!r}")
    if int(pyramid) < 1 or int(max_steps) < 0:
        raise ValueError(f"`pyramid` must be >= 1 and `max_steps` >= 0, got {pyramid}, {max_steps}")
    _check_kwargs(render_kwargs)
    if isinstance(params, str):
        params = [p for p in params.split(",") if p.strip()]
    names = list(dict.fromkeys(check_names(list(params or infos), infos, "`params`")))
    if not names:
        raise ValueError(f"`params` is empty; valid parameters: {', '.join(sorted(infos))}")
    user_bounds = dict(zip(check_names(list(bounds or {}), infos, "`bounds`"),
                           (bounds or {}).values(), strict=True))  # fmt: skip
    starts = _starts(prog, init)
    bnds = {n: resolve_bounds(infos[n], user_bounds.get(n)) for n in names}
    for n in names:
        lo, hi = bnds[n]
        x = starts[n]
        if np.any(x < lo) or np.any(x > hi):
            raise ValueError(
                f"the start of {n!r} ({_fmt(_value(x, infos[n]))}) is outside its bounds "
                f"[{lo:g}, {hi:g}]; give `init` inside them or change `bounds`"
            )
    cameras, targets, times = _views_input(camera, target, cameras, targets, times, render_kwargs)
    full = _check_size(size, targets)
    mask_arr = _check_mask(mask, full[1], full[0])
    channels = targets[0].shape[-1]
    culling = render_kwargs.get("culling") or getattr(shader, "culling", "back")
    bg = jnp.asarray(background, jnp.float32)
    if bg.shape == (3,):
        bg = jnp.concatenate([bg, jnp.ones((1,))])
    ints = [n for n in names if infos[n].integer and integer_search == "auto"]
    conts = [n for n in names if not infos[n].integer]
    packing, tf, z = pack({n: starts[n] for n in conts}, bnds)
    fixed = {n: jnp.asarray(v, jnp.float32) for n, v in starts.items() if n not in conts}
    base = dict(
        fixed=fixed, transform_z=tf, mesh=mesh,
        textures={k: jnp.asarray(v, jnp.float32) for k, v in (render_kwargs.get("textures")
                                                             or {}).items()},
        background=bg,
        transform=None if render_kwargs.get("transform") is None
        else jnp.asarray(render_kwargs["transform"], jnp.float32),
    )  # fmt: skip

    def level(size_j, packing_j):
        problem = _Problem(prog, packing_j, size_j, channels, culling,
                           bool(render_kwargs.get("antialias", True)))  # fmt: skip
        views = _views(cameras, targets, times, mask_arr, size_j, channels)
        return problem, _Data(views=views, **base)

    log = _Log(history=[])
    from tqdm.auto import tqdm

    log.bar = tqdm(total=None, disable=not progress, unit="step", leave=False)
    try:
        result = _run(prog, infos, names, ints, bnds, packing, z, level, full, int(pyramid),
                      solver, rtol, atol, int(max_steps), log)  # fmt: skip
    finally:
        log.bar.close()
    params_out, insensitive, loss, success, status, fixed_final = result
    res = FitResult(
        params=params_out, loss=loss, steps=log.steps, success=success, history=log.history,
        renders=log.renders, status=status, insensitive=insensitive,
        start={n: _value(starts[n], infos[n]) for n in infos},
        seconds=_time.perf_counter() - t_start,
    )  # fmt: skip
    del fixed_final
    if report is not None:
        from ._report import report_image

        report_image(res, shader, mesh, cameras[0], targets[0], report, background=background,
                     time=times[0], **{k: v for k, v in render_kwargs.items() if k != "time"})  # fmt: skip
    return res


def _run(prog, infos, names, ints, bnds, packing, z, level, full, pyramid, solver, rtol,
         atol, max_steps, log: _Log):  # fmt: skip
    """The phases of a fit: start check, (integer scans and) continuous solves."""
    problem, data = level(full, packing)
    r0, jac = _jacobian(problem, jnp.asarray(z), data)
    log.renders += 1 + packing.size
    start_loss = float(jnp.sum(r0 * r0))
    log.history.append(start_loss)
    insensitive = _insensitive(packing, np.asarray(jac))
    out_names = list(names)

    def finish(z_final, data_final, packing_final, success, status):
        p, d = level(full, packing_final)
        del p
        data_final = eqx.tree_at(lambda dd: dd.fixed, d, data_final.fixed)
        loss = float(_loss(level(full, packing_final)[0], jnp.asarray(z_final), data_final))
        log.renders += 1
        values = {**{n: np.asarray(v) for n, v in data_final.fixed.items()},
                  **{n: np.asarray(v) for n, v in
                     packing_final.from_z(jnp.asarray(z_final), data_final.transform_z).items()}}  # fmt: skip
        params_out = {n: _value(values[n], infos[n]) for n in out_names}
        if not math.isfinite(loss):
            success = False
            status = f"{status}; the final loss is not finite ({loss})"
        return params_out, insensitive, loss, bool(success), status, data_final.fixed

    if not math.isfinite(start_loss):
        return finish(z, data, packing, False,
                      f"stopped at the start: non-finite loss ({start_loss}) at the start "
                      "values; check `init` and `bounds`")  # fmt: skip
    if insensitive:
        keep_z = np.concatenate([np.asarray(z)[sl] for n, sl in packing.slices().items()
                                 if n not in insensitive] or [np.zeros(0, np.float32)])  # fmt: skip
        tf_keep = _sub_transform(packing, data.transform_z, insensitive)
        fixed = dict(data.fixed)
        for n, v in packing.from_z(jnp.asarray(z), data.transform_z).items():
            if n in insensitive:
                fixed[n] = v
        packing = packing.without(insensitive)
        z = keep_z
        base_fixed, base_tf = fixed, tf_keep
    else:
        base_fixed, base_tf = dict(data.fixed), data.transform_z

    def level_data(size_j):
        p, d = level(size_j, packing)
        d = eqx.tree_at(lambda dd: (dd.fixed, dd.transform_z), d, (base_fixed, base_tf))
        return p, d

    notes = []
    if insensitive:
        notes.append(f"insensitive (derivative exactly zero at the start, kept fixed): "
                     f"{', '.join(insensitive)}")  # fmt: skip
    if packing.size == 0 and not ints:
        status = "nothing to fit: every fitted parameter is insensitive at the start"
        return finish(z, level_data(full)[1], packing, False, "; ".join([status] + notes[:0]))

    def continuous(z_in, steps, levels_sizes, label):
        solved = None
        for j, size_j in enumerate(levels_sizes):
            p, d = level_data(size_j)
            d = eqx.tree_at(lambda dd: dd.fixed, d, current_fixed)
            tag = f"{label}level {j + 1}/{len(levels_sizes)} {size_j[0]}x{size_j[1]}"
            solved = _solve(p, d, z_in, solver, rtol, atol, steps, log, tag)
            z_in = solved.z
            if not solved.finite or "non-finite" in solved.status:
                return solved
        return solved

    current_fixed = dict(base_fixed)
    sizes = _level_sizes(full, pyramid)
    solved = None
    if packing.size and ints:
        solved = continuous(z, min(_SHORT_SOLVE, max_steps), sizes, "warm-up, ")
        z = solved.z
    if ints:
        changed = _scan_all(ints, bnds, level_data, full, z, current_fixed, log)
        del changed
    if packing.size:
        solved = continuous(z, max_steps, sizes if not ints else [full], "")
        z = solved.z
        if ints and solved.finite:
            if _scan_all(ints, bnds, level_data, full, z, current_fixed, log):
                solved = continuous(z, max_steps, [full], "after the integer rescan, ")
                z = solved.z
        success, status = solved.success, solved.status
    else:
        success, status = True, "integer search only: the best candidate was kept"
    p, d = level_data(full)
    d = eqx.tree_at(lambda dd: dd.fixed, d, current_fixed)
    return finish(z, d, packing, success, "; ".join([status] + notes))


def _scan_all(ints, bnds, level_data, full, z, current_fixed: dict, log: _Log) -> bool:
    """Scan each integer parameter in turn (updating `current_fixed`); True if any moved."""
    changed = False
    for n in ints:
        p, d = level_data(full)
        d = eqx.tree_at(lambda dd: dd.fixed, d, dict(current_fixed))
        best, _ = _search_integer(p, z, d, n, *bnds[n], log)
        old = float(np.asarray(current_fixed[n]).reshape(-1)[0])
        if best != old:
            changed = True
            current_fixed[n] = jnp.asarray([best], jnp.float32)
    return changed


def _insensitive(packing: Packing, jac: np.ndarray) -> list[str]:
    """Names whose Jacobian columns are exactly zero (or not finite: no usable slope)."""
    out = []
    for name, sl in packing.slices().items():
        cols = jac[:, sl]
        if not np.any(cols != 0):
            out.append(name)
    return out


def _sub_transform(packing: Packing, tf: Transform, drop: Sequence[str]) -> Transform:
    idx = np.concatenate(
        [np.arange(sl.start, sl.stop) for n, sl in packing.slices().items() if n not in drop]
        or [np.zeros(0, np.int64)]
    ).astype(np.int64)
    return Transform(tf.lo[idx], tf.hi[idx], tf.scale[idx])


_ = canonical
