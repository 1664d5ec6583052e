"""First-order fitting: optax's Adam through `optimistix.OptaxMinimiser`, for variables
too large for Levenberg-Marquardt (a texture, thousands of vertices).

A Levenberg-Marquardt step needs a Jacobian, 1 + k renders in forward mode for k
fitted scalars; a first-order step needs one reverse-mode gradient of the loss, whatever
k. `run` steps `optimistix.OptaxMinimiser` by hand (`solver.init`, then `solver.step`
`steps` times, the step compiled once with `equinox.filter_jit`), handing each step its
own data: with a view sampler (`sampler`), every step sees a new view (camera and target),
as nvdiffrast's samples train. The view is an input of the compiled step, never a
constant, so new cameras never retrace it (`TRACES` counts its traces).

OptaxMinimiser can take new data each step because its state holds only optax's state,
the step count and the last loss; the step function closes over nothing of the view.
Its Cauchy termination test compares losses of different views when they change, so
`run` ignores it and runs the given number of steps (a first-order solve has no
convergence test worth the name on a stochastic loss; the user picks `steps`).

The loss of a step (`history`) is the loss of that step's view at the point the step
started from (optimistix evaluates f before the update).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import jaxshade as js

from ._problem import _keep_replicated, _replicate


__all__ = [
    "DEFAULT_LEARNING_RATE",
    "DEFAULT_STEPS",
    "TRACES",
    "Adam",
    "make_optimiser",
    "run",
    "sampler",
]

DEFAULT_LEARNING_RATE = 0.05
"""Adam's step size in z, the unconstrained variables (`fit._params`): a unit of z is
about 100% of a variable's start magnitude, or, for a bounded one (colours, texels),
the logit of its place in the bounds."""

DEFAULT_STEPS = 200
"""First-order steps when `steps` is not given."""


@dataclass(frozen=True)
class Adam:
    """`fit`'s first-order solver and its options: `fit.fit(..., solver=fit.Adam(...))`.

    optax's Adam through `optimistix.OptaxMinimiser`, for variables too large for
    Levenberg-Marquardt's Jacobians (a texture, a mesh): each step costs 2 renders (the
    image and its reverse-mode gradient) whatever the number of fitted scalars.
    `solver="adam"` is `Adam()`; `solver="auto"` runs `Adam()` above `AUTO_LM_MAX`
    fitted scalars.

    - `steps`: int >= 1, the number of steps; None: `DEFAULT_STEPS` = 200. (The
      second-order solvers' `max_steps` does not apply: a stochastic loss has no
      convergence test, so Adam runs all its steps.)
    - `learning_rate`: the step size in z, the unconstrained variables (a float > 0 or
      an optax schedule, a function step -> rate); None: `DEFAULT_LEARNING_RATE` = 0.05.
    - `seed`: int, seeds the `view_sampler`'s keys.
    - `view_sampler`: a new view every step, as nvdiffrast's samples train: a callable
      (step: int, key: a JAX PRNG key) -> (camera, target (H, W, C)), called with
      `jax.random.fold_in(PRNGKey(seed), step)`, or a sequence of (camera, target)
      pairs drawn at random (`sampler`). Then `fit` takes no `target`/`targets`/
      `cameras`, and its start and final losses are the mean over `EVAL_VIEWS` held-out
      sampled views.
    - `optimiser`: an `optax.GradientTransformation` to run in Adam's place (say
      `optax.sgd(0.1)`; it carries its own rate, so `learning_rate` must stay None);
      None: `optax.adam(learning_rate)`. (An optax transformation passed as `fit`'s
      `solver` is `Adam(optimiser=it)`.)

    **Raises:** `ValueError` (or `TypeError`) naming the field, for a `steps` that is not
    an int >= 1, a `learning_rate` that is neither a positive float nor callable, a
    non-integer `seed`, or a `learning_rate` given with an `optimiser`.
    """

    steps: int | None = None
    learning_rate: Any = None
    seed: int = 0
    view_sampler: Any = None
    optimiser: Any = None

    def __post_init__(self):
        n = self.steps
        if n is not None and (isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1):
            raise ValueError(f"fit.Adam(steps=...) must be an integer >= 1 or None, got {n!r}")
        lr = self.learning_rate
        if lr is not None and not callable(lr):
            ok = isinstance(lr, int | float | np.floating | np.integer) and not isinstance(lr, bool)
            if not ok or not (math.isfinite(float(lr)) and float(lr) > 0):
                raise ValueError(
                    "fit.Adam(learning_rate=...) must be a float > 0 or an optax schedule "
                    f"(a function step -> rate), got {lr!r}"
                )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise TypeError(f"fit.Adam(seed=...) must be an integer, got {self.seed!r}")
        opt = self.optimiser
        if opt is not None:
            if not (hasattr(opt, "init") and hasattr(opt, "update")):
                raise TypeError(
                    "fit.Adam(optimiser=...) must be an optax.GradientTransformation, got a "
                    f"{type(opt).__name__}"
                )
            if lr is not None:
                raise ValueError(
                    "fit.Adam(learning_rate=...) is for optax.adam: an `optimiser` carries its "
                    "own rate (e.g. optax.sgd(0.1)); leave learning_rate None"
                )

    @property
    def n_steps(self) -> int:
        """`steps`, or `DEFAULT_STEPS` when None."""
        return DEFAULT_STEPS if self.steps is None else int(self.steps)

    @property
    def rate(self) -> Any:
        """`learning_rate`, or `DEFAULT_LEARNING_RATE` when None."""
        return DEFAULT_LEARNING_RATE if self.learning_rate is None else self.learning_rate

    @property
    def name(self) -> str:
        """ "adam", or "optax" with an `optimiser`."""
        return "adam" if self.optimiser is None else "optax"


TRACES = {"step": 0}
"""Incremented each time the first-order step is traced (tests count retraces)."""

_TAGS: frozenset = frozenset()


def make_optimiser(solver, learning_rate) -> optx.OptaxMinimiser:
    """`optimistix.OptaxMinimiser` of `solver`: "adam" (optax.adam at `learning_rate`, a
    float or an optax schedule) or any `optax.GradientTransformation`."""
    try:
        import optax
    except ImportError:  # pragma: no cover - optax is a dependency of the fit extra
        raise ImportError(
            "the first-order solver needs optax: pip install 'jaxshade[fit]' (or optax)"
        ) from None
    if isinstance(solver, str):
        optim = optax.adam(learning_rate)
    else:
        optim = solver
    # rtol = atol = 0: the Cauchy test never passes; `run` runs its `steps`.
    return optx.OptaxMinimiser(optim, rtol=0.0, atol=0.0)


class _Frozen:
    """The static (non-array) part of a solver, hashed once and interned.

    `eqx.filter_jit` hashes and compares its static arguments on every call, and
    `optimistix.OptaxMinimiser` holds optax's functions as equinox closures whose hash and
    equality read their source (`inspect.getsource`, 32 reads a call): 20 ms of every
    step of a 16² fit, 40% of its time. A `_Frozen` is hashed once; an equal solver in a
    later fit gets the same object back (`of`), so its identity is its equality and the
    compiled step is reused."""

    _interned: dict[int, list[_Frozen]] = {}
    _LIMIT = 64  # the newest kept: a dropped one costs a retrace if it comes back

    def __init__(self, static: Any, key: tuple, digest: int):
        self.static, self._key, self._hash = static, key, digest

    @classmethod
    def of(cls, solver: Any) -> tuple[_Frozen, Any]:
        """(the interned static part of `solver`, its arrays) for `_init` and `_step`."""
        dynamic, static = eqx.partition(solver, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(static)
        key = (treedef, tuple(leaves))
        digest = hash(key)
        bucket = cls._interned.setdefault(digest, [])
        for frozen in bucket:
            if frozen._key == key:
                return frozen, dynamic
        frozen = cls(static, key, digest)
        bucket.append(frozen)
        if sum(map(len, cls._interned.values())) > cls._LIMIT:
            cls._interned.pop(next(iter(cls._interned)))
        return frozen, dynamic

    def solver(self, dynamic: Any) -> Any:
        return eqx.combine(dynamic, self.static)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return self is other  # interned: equal parts are one object


@eqx.filter_jit
def _init(frozen: _Frozen, dynamic, fn, y, data):
    solver = frozen.solver(dynamic)
    return solver.init(fn, y, data, {}, jax.ShapeDtypeStruct((), jnp.float32), None, _TAGS)


@eqx.filter_jit
def _step(frozen: _Frozen, dynamic, fn, y, data, state):
    TRACES["step"] += 1
    y, state, _ = frozen.solver(dynamic).step(fn, y, data, {}, state, _TAGS)
    finite = jnp.all(jnp.isfinite(y))
    return _keep_replicated((y, state, state.f, finite), fn)


@dataclass
class FirstOrder:
    """What `run` did: `z` (k,) float32 NumPy, the last point (after the last step), or
    when `nonfinite` (a loss or a point became NaN or infinite) the last point whose
    loss was finite; `history` the loss of each step's view at the point it started
    from; `steps` taken (a step whose loss was not finite counts, and is not in
    `history`); `status`."""

    z: np.ndarray
    history: list[float] = field(default_factory=list)
    steps: int = 0
    status: str = ""
    nonfinite: bool = False


def run(
    fn: Callable[[jax.Array, Any], tuple[jax.Array, Any]],
    z0,
    data_at: Callable[[int], Any],
    steps: int,
    *,
    solver: Any = "adam",
    learning_rate: Any = DEFAULT_LEARNING_RATE,
    on_step: Callable[[int, float, np.ndarray], None] | None = None,
) -> FirstOrder:
    """Minimise `fn(z, data)[0]` from `z0` (k,) by `steps` first-order steps.

    - `fn`: an `equinox.Module` (or any hashable callable) (z, data) -> (loss (), aux).
    - `data_at(i)`: the data (a pytree of arrays, one structure for every i) of step i.
    - `solver`, `learning_rate`: see `make_optimiser`.
    - `on_step(i, loss, z)`: called after each step with its loss and the point (k,)
      float32 NumPy it was evaluated at (the point the step started from).
    """
    frozen, dynamic = _Frozen.of(make_optimiser(solver, learning_rate))
    y = jnp.asarray(np.asarray(z0, np.float32))
    y, state = _replicate((y, _init(frozen, dynamic, fn, y, data_at(0))), fn)
    out = FirstOrder(np.asarray(y))
    for i in range(int(steps)):
        y_new, state, loss, finite = _step(frozen, dynamic, fn, y, data_at(i), state)
        loss = float(loss)
        out.steps += 1
        if not math.isfinite(loss):  # at y: back to the last point whose loss was finite
            out.status = f"stopped at step {i + 1}: non-finite value: the loss became {loss}"
            out.nonfinite = True
            return out
        out.z = np.asarray(y)  # its loss is finite
        out.history.append(loss)
        if on_step is not None:
            on_step(i, loss, out.z)
        if not bool(finite):
            out.status = (
                f"stopped at step {i + 1}: non-finite value: the next point is not finite "
                "(a NaN or infinite derivative?)"
            )
            out.nonfinite = True
            return out
        y = y_new
    out.z = np.asarray(y)
    name = solver if isinstance(solver, str) else type(solver).__name__
    out.status = f"ran {out.steps} steps ({name}, learning_rate={_lr(learning_rate)})"
    return out


def _lr(lr) -> str:
    return f"{lr:g}" if isinstance(lr, int | float) else "a schedule"


def sampler(
    view_sampler, seed: int = 0
) -> tuple[Callable[[int], tuple[js.Camera, np.ndarray]], tuple[int, ...]]:
    """(a function step -> (camera, target (H, W, C) float32), the target's shape) of
    `view_sampler`: a callable (step: int, key: jax PRNG key) -> (camera, target), called
    with `jax.random.fold_in(PRNGKey(seed), step)`, or a sequence of (camera, target)
    pairs, one drawn at random per step. Every view must have the first's target shape
    and camera kind (perspective or orthographic): they are inputs of one compiled step.
    """
    base = jax.random.PRNGKey(seed)
    if callable(view_sampler):
        draw = view_sampler
    else:
        pairs = list(view_sampler)
        if not pairs:
            raise ValueError("`view_sampler` is an empty sequence; give (camera, target) pairs")
        for p in pairs:
            if not (isinstance(p, Sequence) and len(p) == 2):
                raise TypeError(
                    "`view_sampler` must be a callable (step, key) -> (camera, target) or a "
                    f"sequence of (camera, target) pairs; got an entry {type(p).__name__}"
                )
        n = len(pairs)
        draw = lambda step, key: pairs[int(jax.random.randint(key, (), 0, n))]
    first: dict[str, Any] = {}

    def at(step: int) -> tuple[js.Camera, np.ndarray]:
        if step == 0 and "view" in first:
            return first.pop("view")  # drawn once for the shape: not drawn twice
        got = draw(step, jax.random.fold_in(base, step))
        if not (isinstance(got, tuple | list) and len(got) == 2):
            raise TypeError(
                f"`view_sampler` must return (camera, target), got {type(got).__name__}"
            )
        cam, tgt = got
        if not isinstance(cam, js.Camera):
            raise TypeError(
                f"`view_sampler` returned a {type(cam).__name__} as camera; expected a "
                "jaxshade.Camera"
            )
        tgt = np.asarray(tgt, np.float32)
        if tgt.ndim != 3 or tgt.shape[-1] not in (3, 4):
            raise ValueError(
                f"`view_sampler`'s target must have shape (H, W, 3) or (H, W, 4), got {tgt.shape}"
            )
        if not np.all(np.isfinite(tgt)):
            raise ValueError(f"`view_sampler`'s target at step {step} has NaN or infinite values")
        if not first:
            first.update(shape=tgt.shape, ortho=cam.ortho)
        elif tgt.shape != first["shape"] or cam.ortho != first["ortho"]:
            raise ValueError(
                f"`view_sampler` gave at step {step} a target of shape {tgt.shape} "
                f"(orthographic {cam.ortho}); every view must match the first "
                f"({first['shape']}, orthographic {first['ortho']})"
            )
        return cam, tgt

    view = at(0)
    first["view"] = view
    return at, view[1].shape


@eqx.filter_jit
def _loss(fn, z, data):
    return fn(z, data)[0]


EVAL_VIEWS = 4
"""With a view sampler and no targets, the start and final losses are the mean over
this many held-out views (the sampler's views after the last step's)."""


def solve(sess, z, tf, *, steps: int, solver, learning_rate, sample=None) -> tuple:
    """The first-order phase of `fit`: `steps` steps of `solver` on the session's loss.

    - `sess`: the `fit._solve._Session` (its problem, data, history and counts).
    - `sample`: None (every step sees every view of `sess`) or a function step ->
      (camera, target) (`sampler`); the session's single view then only supplies the
      time and the weights, and each step puts its own camera and target in.

    The start and final `loss` are of the session's views, or with `sample` the mean over
    `EVAL_VIEWS` held-out sampled views. Counts: a step is 2 renders (the forward image
    and its reverse-mode gradient), a loss evaluation 1. Returns (z, success, status,
    loss): success when the final loss is finite and below the start's.
    """
    from ._problem import _LossFn

    problem, data = sess.problem(), sess.data(sess.full, tf)
    fn = _LossFn(problem)
    channels = sess.statics[0]

    def with_view(cam, tgt):
        view = data.views[0]
        new = eqx.tree_at(lambda v: (v.camera, v.target), view,
                          (cam, jnp.asarray(tgt[..., :channels], jnp.float32)))  # fmt: skip
        return eqx.tree_at(lambda d: d.views, data, (new,))

    if sample is None:
        data_at = lambda i: data
        evals = [data]
    else:
        data_at = lambda i: with_view(*sample(i))
        evals = [with_view(*sample(int(steps) + j)) for j in range(EVAL_VIEWS)]

    def evaluate(zz) -> float:
        sess.renders += len(evals)
        vals = [float(_loss(fn, jnp.asarray(zz), d)) for d in evals]
        return float(np.mean(vals))

    start = evaluate(z)
    phase = solver if isinstance(solver, str) else "optax"
    sess.log(start, None, z, tf, "start")
    if not math.isfinite(start):
        status = (
            f"stopped at the start: non-finite loss ({start}) at the start values; check "
            "`init`, `bounds` and the target"
        )
        return z, False, status, start

    logged = [0]

    def on_step(i, loss, zi):
        logged[0] += 1
        sess.steps += 1
        sess.renders += 2
        sess.log(loss, None, zi, tf, phase)
        sess.bar.update(1)
        sess.bar.set_postfix(loss=f"{loss:.3e}")

    sess.bar.set_description(f"fit ({phase})")
    out = run(fn, z, data_at, steps, solver=solver, learning_rate=learning_rate,
              on_step=on_step)  # fmt: skip
    sess.steps += out.steps - logged[0]  # a step whose loss was not finite: not logged
    sess.renders += 2 * (out.steps - logged[0])
    loss = evaluate(out.z)
    where = (
        f"the mean over {EVAL_VIEWS} held-out sampled views" if sample is not None else "all views"
    )
    status = f"{out.status}; loss of {where}: {start:.3g} at the start, {loss:.3g} at the end"
    success = (not out.nonfinite) and math.isfinite(loss) and loss < start
    if not out.nonfinite and not loss < start:
        status += " (no lower than the start: lower `learning_rate` or check the views)"
    return out.z, success, status, loss
