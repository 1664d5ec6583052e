"""The solve: compiled solver steps, the pyramid's levels, one fit's session, its phases.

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
  evaluated twice. The start and end checks run through the solve's own compiled step
  (`_Session.evaluate`: a first step, then a `probe` for the Jacobian), so a fit
  compiles the render's derivative once, not twice (a first cel-shading fit at 48²:
  18-19 s, not 26-27). It also ends, as converged, after `STALL_STEPS` trials in a row
  that are rejected or gain no more than `rtol` (relative), once a step has lowered the
  loss.
- "bfgs": `optimistix.BFGS` on the loss, as `optimistix.minimise` runs it.
- "nelder-mead": `optimistix.NelderMead` on the loss, the derivative-free baseline.
- "adam": optax's Adam through `optimistix.OptaxMinimiser`, for many variables (a
  texture, a mesh), optionally on a new sampled view each step (`fit._firstorder`).
- "auto": Levenberg-Marquardt for at most `AUTO_LM_MAX` fitted scalars, else "adam"
  (`resolve_solver`).

Counting renders (`FitResult.renders`): a render is one forward image evaluation (of
every view, whatever `supersample`). A forward-mode derivative over k scalars adds k (a
Jacobian counts as its forward plus k tangents), a reverse-mode gradient adds 1. So a
Levenberg-Marquardt step costs 1 (its trial) plus k when it computes the exact Jacobian
of its point (a secant update costs nothing); a BFGS step 2; a Nelder-Mead step 2 (the
reflection, then the expansion or contraction it leads to) plus k + 1 when it shrinks
the simplex (its first step evaluates the k + 1 starting vertices). The start check (a
Jacobian: 1 + k, at the first pyramid level; at full size too when a column is zero
there), the end check (when the last solve does not know its loss at full size: 1 for
Levenberg-Marquardt, 1 + k for the others) and the integer scans (1 per candidate) count
too;
linear solves that reuse a Jacobian do not. k counts every component of z, frozen ones
included (their tangents are computed, and are zero).

The pieces, in the order a fit meets them:

- `_level_sizes` (`pyramid_levels`): the pyramid's levels, coarse to fine;
- `_Session`: one call of `fit`: its problem and data per level, `jacobian` (the start
  and end checks), `scan` (integer candidates), `solve` through the levels and
  `_solve_level`, the hand-stepped solver loop and its stopping rules; the history;
- `_run`: the phases: the start check, insensitive parameters frozen, then the solve,
  or `_integers._integer_phase` when integers are searched.

Measurements behind the constants: BENCHMARKS.md, "Fits side by side".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._integers import _freeze_integers, _integer_phase, polish
from ._lm import LevenbergMarquardt, _State as _LMState
from ._params import Packing, Transform
from ._problem import (
    _Data,
    _keep_replicated,
    _level_filters,
    _LossFn,
    _Problem,
    _replicate,
    _ResidualFn,
    _vector,
    _View,
)
from ._scene import Scene


__all__ = ["COARSEST", "SOLVERS", "pyramid_levels"]

SOLVERS = ("auto", "levenberg-marquardt", "bfgs", "nelder-mead", "adam")
"""The solver names `fit` accepts."""

AUTO_LM_MAX = 64
"""solver="auto" picks Levenberg-Marquardt for at most this many fitted scalars (k),
"adam" above. An exact Jacobian costs 1 + k renders (forward mode) where a first-order
step costs 2, so LM's few, sure steps win for a pose or a handful of shader numbers and
lose for a texture or a mesh (docs/fitting.md, "Fitting the scene")."""


def resolve_solver(solver: str, k: int, sampled: bool) -> str:
    """The solver `fit` runs: `solver`, or for "auto" Levenberg-Marquardt when k <=
    `AUTO_LM_MAX` and no view sampler is given (`sampled`), else "adam"."""
    if solver != "auto":
        return solver
    return "adam" if sampled or k > AUTO_LM_MAX else "levenberg-marquardt"


_TAGS: frozenset = frozenset()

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
steps are short gradient steps.)"""

_LM_SHRINK = 0.1
"""The most the damping shrinks after one accepted step (Nielsen's rule caps it at 1/3):
the damping makes convergence linear with a ratio of about the damping, so after good
steps it should fall fast."""

_LM_BROYDEN = True
"""Levenberg-Marquardt takes secant (Broyden) Jacobians after well-predicted steps (see
`fit._lm`): 1 render a step instead of 1 + k."""


# --------------------------------------------------------------------------------------
# Compiled pieces (module level: cached across calls of `fit`)


@eqx.filter_jit
def _jacobian(problem: _Problem, z, data):
    """(residuals (n,), their Jacobian (n, k)) by forward mode: 1 + k renders."""
    f = lambda zz: (problem.residuals(zz, data),) * 2
    jac, r = jax.jacfwd(f, has_aux=True)(z)
    return r, jac


@eqx.filter_jit
def _loss_at(problem: _Problem, z, data):
    """The loss () at z: one render."""
    return problem.loss(z, data)


@eqx.filter_jit
def _scan_loss(problem: _Problem, z, data, start: int, stop: int, value):
    """The loss () with z's components start:stop frozen at `value` (): one render,
    one compiled call per candidate (BENCHMARKS.md: batching them was no faster)."""
    tf = data.tf.freeze(slice(start, stop), value)
    return problem.loss(z, eqx.tree_at(lambda d: d.tf, data, tf))


@eqx.filter_jit
def _scan_sharded(problem: _Problem, z, data, start: int, stop: int, values, mesh):
    """`_scan_loss` at each of `values` (m,) (m a multiple of the device count; `scan`
    gives one per device), the candidates sharded over `mesh`'s devices: each device
    scores its m / D candidates one after another (`lax.map`: under `vmap` the
    rasterizer's loops would run to the slowest candidate). Returns (m,) losses."""
    from jaxshade import _shard

    one = lambda v, sh: _scan_loss(sh[0], sh[1], sh[2], start, stop, v)
    return _shard.shard_vmap(one, values, (problem, z, data), mesh=mesh, sequential=True)


@eqx.filter_jit
def _solver_init(solver, fn, y, data, f_struct):
    return solver.init(fn, y, data, {}, f_struct, None, _TAGS)


@eqx.filter_jit
def _solver_step(solver, fn, y, data, dynamic, static):
    state = eqx.combine(dynamic, static)
    y, state, _ = solver.step(fn, y, data, {}, state, _TAGS)
    dynamic, _ = eqx.partition(state, eqx.is_array)
    return _keep_replicated((y, dynamic, _state_loss(state), _trial_finite(state)), fn)


_evaluate_step = _solver_step
"""The same compiled step, under a second name: the start and end checks of a
Levenberg-Marquardt fit evaluate through it (`_Session.evaluate`), so that one compile
serves the checks and the solve (tests that stand in for `_solver_step` leave it)."""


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


def _make_lm(rtol: float, atol: float) -> LevenbergMarquardt:
    return LevenbergMarquardt(
        rtol=rtol, atol=atol, tau=_LM_TAU, shrink=_LM_SHRINK, broyden=_LM_BROYDEN
    )


def _make_solver(name: str, rtol: float, atol: float):
    if name == "levenberg-marquardt":
        return _make_lm(rtol, atol)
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
# Pyramid levels


COARSEST = 12
"""The smallest side, in pixels, of the coarsest level that `pyramid="auto"` makes."""


def pyramid_levels(size: tuple[int, int], coarsest: int = COARSEST) -> int:
    """Number of pyramid levels whose coarsest level's smaller side is at least
    `coarsest` pixels (and less than twice that, when the image is large enough):
    1 + floor(log2(min(W, H) / coarsest)), at least 1. 48² gives 3 (12²), 128² gives 4
    (16²). (BENCHMARKS.md: why 12.)"""
    return 1 + max(0, math.floor(math.log2(min(size) / coarsest)))


def _level_sizes(size: tuple[int, int], pyramid) -> list[tuple[int, int]]:
    """Coarse to fine: size / 2^(pyramid - 1), ..., size / 2, size ("auto": see
    `pyramid_levels`)."""
    w, h = size
    if pyramid == "auto":
        pyramid = pyramid_levels(size)
    return [(max(1, w // 2**j), max(1, h // 2**j)) for j in reversed(range(pyramid))]


# --------------------------------------------------------------------------------------
# The fitting session: solves, scans, the history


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
        views_mesh=None,
        scene: Scene | None = None,
        candidates_mesh=None,
        tracker=None,
    ):
        self.prog, self.packing, self.base, self.views_of = prog, packing, base, views_of
        self.full, self.solver, self.rtol, self.atol = full, solver, rtol, atol
        self.max_steps, self.bar = max_steps, bar
        self.statics = (channels, culling, antialias, supersample, views_mesh)
        # Devices the integer candidates' scores split over (None: one after another).
        self.candidates_mesh = candidates_mesh
        self.scene = Scene() if scene is None else scene  # fitted scene variables
        self.history: list[float] = []
        self.render_counts: list[int] = []
        self.history_sizes: list[tuple[int, int]] = []
        self.steps = 0
        self.renders = 0
        # The success floor (`fit._result._floor`): a fit above it retries its integers.
        self.floor = math.inf
        # `fit`'s callback (`fit._progress._Tracker`), told of every history entry.
        self.tracker = tracker
        self.phase = "solve"  # what `solve` is running, for the callback
        # Per pyramid level: its views, its box filters and whether it is the full size.
        self._levels: dict[
            tuple[int, int], tuple[tuple[_View, ...], jax.Array, jax.Array, jax.Array]
        ] = {}

    def log(
        self,
        loss: float,
        size: tuple[int, int] | None,
        z,
        tf: Transform,
        phase: str | None = None,
        frozen: tuple[str, float] | None = None,
    ) -> None:
        """Append a history entry: the loss at z (under `tf`, with the integer `frozen` =
        (name, value) fixed at that value when given) at pyramid level `size` (full
        size: None) during `phase` (default: the current solve's), and tell the
        callback (`fit._progress`; it may raise `Stopped`)."""
        self.history.append(loss)
        self.render_counts.append(self.renders)
        w, h = self.full if size is None else size
        self.history_sizes.append((int(w), int(h)))
        if self.tracker is not None:
            if frozen is not None:
                tf = tf.freeze(self.packing.slices()[frozen[0]], float(frozen[1]))
            self.tracker.log(self, loss, (w, h), z, tf, self.phase if phase is None else phase)

    @property
    def lm(self) -> bool:
        """Whether the fit's solver is Levenberg-Marquardt, whose compiled step also
        serves the start and end checks (`evaluate`)."""
        return self.solver == "levenberg-marquardt"

    def loss(self, z, tf) -> float:
        """The loss at z at full size: one render (no derivative)."""
        if self.lm:
            return self.evaluate(z, tf, None, jacobian=False).loss
        self.renders += 1
        return float(_loss_at(self.problem(), jnp.asarray(z), self.data(self.full, tf)))

    def full_loss(self, z, tf) -> float:
        """The loss at z at full size, through a program the fit has compiled already:
        Levenberg-Marquardt's step (one render), else the start check's Jacobian (1 + k
        renders; a loss-only program would be one more compile)."""
        if self.lm:
            return self.loss(z, tf)
        return self.jacobian(z, tf).loss

    def problem(self) -> _Problem:
        return _Problem(self.prog, self.packing, tuple(self.full), *self.statics, scene=self.scene)

    def data(self, size, tf: Transform) -> _Data:
        """The data of pyramid level `size` (targets, weights, filters) under `tf`."""
        if size not in self._levels:
            self._levels[size] = (self.views_of(size), *_level_filters(size, self.full))
        b = self.base
        views, down_y, down_x, at_full = self._levels[size]
        return _Data(
            b["fixed"],
            tf,
            b["mesh"],
            views,
            down_y,
            down_x,
            at_full,
            b["textures"],
            b["background"],
            b["transform"],
        )

    def jacobian(self, z, tf, size=None) -> _Start:
        """The residuals and Jacobian at z at pyramid level `size` (full size: None):
        1 + k renders."""
        if self.lm:
            return self.evaluate(z, tf, size, jacobian=True)
        size = self.full if size is None else tuple(size)
        r, jac = _jacobian(self.problem(), jnp.asarray(z), self.data(size, tf))
        self.renders += 1 + self.packing.size
        r, jac = np.asarray(r), np.asarray(jac)
        return _Start(np.asarray(z), size, float(np.sum(np.square(r, dtype=np.float64))), r, jac)

    def _lm(self, size, tf):
        """(solver, residual function, data, residuals' struct) of a Levenberg-Marquardt
        solve at pyramid level `size`."""
        problem, data, solver = self.problem(), self.data(size, tf), _make_lm(self.rtol, self.atol)
        n = sum(int(np.prod(v.target.shape)) for v in data.views)
        return solver, _ResidualFn(problem), data, jax.ShapeDtypeStruct((n,), jnp.float32)

    def evaluate(self, z, tf, size=None, jacobian: bool = True) -> _Start:
        """Levenberg-Marquardt: the residuals at z at pyramid level `size` (full size:
        None), and with `jacobian` their Jacobian, through the solve's own compiled step
        (`_evaluate_step`): a first step evaluates z (one render), a probe then takes its
        k tangents (`LevenbergMarquardt.probe`). A separate Jacobian program would cost a
        second compile of the render's derivative (cel shading at 48²: 3-4 s of a 17 s
        first fit). Where r(z) is not finite, the loss is that value and the Jacobian NaN."""
        size = self.full if size is None else tuple(size)
        solver, fn, data, f_struct = self._lm(size, tf)
        y = jnp.asarray(np.asarray(z, np.float32))
        state = _solver_init(solver, fn, y, data, f_struct)
        dynamic, static = eqx.partition(state, eqx.is_array)
        y, dynamic = _replicate((y, dynamic), fn)
        _, dynamic, _, _ = _evaluate_step(solver, fn, y, data, dynamic, static)
        self.renders += 1
        k = self.packing.size
        if not bool(dynamic.accepted):  # r(z) not finite: nothing to differentiate
            n = int(f_struct.shape[0])
            loss = float(dynamic.trial_loss)
            nan = np.full((n,), np.nan, np.float32)
            return _Start(np.asarray(z), size, loss, nan, np.full((n, k), np.nan, np.float32))
        if jacobian:
            dynamic = _replicate(solver.probe(dynamic), fn)
            _, dynamic, _, _ = _evaluate_step(solver, fn, y, data, dynamic, static)
            self.renders += k
        r = np.asarray(dynamic.residual)
        jac = np.asarray(dynamic.jac) if jacobian else np.zeros((0, k))  # read only if taken
        loss = float(np.sum(np.square(r, dtype=np.float64)))
        return _Start(np.asarray(z), size, loss, r, jac)

    def scan(self, z, tf, name: str, values: np.ndarray, size=None) -> np.ndarray:
        """Loss (m,) at pyramid level `size` (full size: None) for each of the m `values`
        of the integer `name`, z otherwise as is: one render each."""
        sl = self.packing.slices()[name]
        problem, zz = self.problem(), jnp.asarray(z)
        data = self.data(self.full if size is None else tuple(size), tf)
        # Dispatched one after another, read back together (a device need not wait).
        mesh = self.candidates_mesh
        if mesh is not None and len(values) > 1:  # several devices: the candidates split
            from jaxshade import _shard

            # One candidate per device a call, so that every scan (8 candidates or 32)
            # is the same program: one compile, not one per candidate count.
            d = mesh.devices.size
            n = _shard.padded_length(len(values), mesh)
            padded = _shard.pad_batch(np.asarray(values, np.float32), n)
            calls = [  # each device its own candidate
                _scan_sharded(problem, zz, data, sl.start, sl.stop,
                              _shard.place(padded[i : i + d], mesh, _shard.P(_shard.AXIS)), mesh)
                for i in range(0, n, d)
            ]  # fmt: skip
            out = list(np.concatenate([np.asarray(_shard.gather(x)) for x in calls])[: len(values)])
        else:
            out = [_scan_loss(problem, zz, data, sl.start, sl.stop, jnp.float32(v))
                   for v in values]  # fmt: skip
        self.renders += len(out)
        return np.array([float(x) for x in out], np.float64)

    def solve(
        self, z, tf, sizes, label: str, rough: bool = False, start: _Start | None = None
    ) -> _Solved:
        """The continuous solve through the pyramid `sizes`, each level from the last.
        `rough`: the last level too ends early, as a coarse level does. `start`: the
        residuals and Jacobian already evaluated at z (at `sizes[0]`), for the first level."""
        solved = _Solved(np.asarray(z), True, "")
        self.phase = label.rstrip(", ") or "solve"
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
        k, lm = self.packing.size, self.lm
        if lm:
            solver, fn, data, f_struct = self._lm(size, tf)
        else:
            problem, data = self.problem(), self.data(size, tf)
            solver = _make_solver(self.solver, self.rtol, self.atol)
            fn, f_struct = _LossFn(problem), jax.ShapeDtypeStruct((), jnp.float32)
        y = jnp.asarray(np.asarray(z0, np.float32))
        if self.solver == "nelder-mead":
            y = tuple(y)
        state = _solver_init(solver, fn, y, data, f_struct)
        prev, loss = math.inf, None  # loss: at the accepted point, once known
        if isinstance(solver, LevenbergMarquardt) and start is not None and start.matches(z0, size):
            state, prev = solver.seed(state, start.residual, start.jac), start.loss
            loss = prev
        dynamic, static = eqx.partition(state, eqx.is_array)
        y, dynamic = _replicate((y, dynamic), fn)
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
            self.log(loss, size, last_good, tf)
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


# --------------------------------------------------------------------------------------
# The phases of a fit


def _insensitive(packing: Packing, jac: np.ndarray) -> list[str]:
    """Names whose Jacobian columns are exactly zero at every pixel."""
    return [n for n, sl in packing.slices().items() if not np.any(jac[:, sl] != 0)]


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
    sess.log(start_loss, sizes[0], z, tf, "start")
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
        solved = polish(sess, sess.solve(z, tf, sizes, "", start=start), tf)
        z = solved.z
    return z, tf, solved.ok, "; ".join([solved.status] + notes), insensitive, solved.loss
