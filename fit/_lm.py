"""Levenberg-Marquardt with Marquardt's scaling, as an optimistix least-squares solver.

`LevenbergMarquardt` minimises 0.5 |r(y)|^2 like `optimistix.LevenbergMarquardt` and runs
under `optimistix.least_squares` (or stepped by hand with `init`, `step`, `terminate`, as
`fit` does), with four differences that matter when one evaluation of r is a render:

- **Jacobians are computed only when needed.** r is linearised at every trial
  (`jax.linearize`: the forward evaluation); the k tangents that make the exact
  Jacobian are computed at the next step, only when that step asks for them, from the
  linearisation kept for the accepted point. A rejected trial costs one evaluation.
  (optimistix's solver re-materialises the Jacobian of its accepted point in every step.)
- **Broyden's secant update** (`broyden=True`; after Transtrum & Sethna, "Improvements to
  the Levenberg-Marquardt algorithm for nonlinear least-squares minimization", 2012):
  after an accepted step delta whose actual reduction is at least `secant_rho` of the
  predicted one (rho > `secant_rho`; a larger gain than predicted counts as good) and
  that lowered the loss by more than `secant_gain` (relative), the next Jacobian is
  J + (r_new - r - J delta) (D delta)^T / (delta^T D delta): exact along delta,
  unchanged across it, and, in the metric D, independent of the units of y. That step
  then costs one evaluation, not 1 + k. The exact Jacobian is computed again after an
  accepted step that does not qualify, and after a trial rejected on a secant Jacobian,
  which leaves the damping as it was (the model, not the step's length, is suspect; a
  trial rejected on an exact Jacobian grows the damping and keeps the Jacobian). D is
  updated from exact Jacobians only. The solve only ends (the test below) on an exact
  Jacobian. With `broyden=False` every accepted point gets its exact Jacobian, once.
- **Marquardt's scaling.** The damped system is (J^T J + lambda D) delta = -J^T r with
  D = diag(J^T J) (its running maximum, Moré 1978), so the damping is relative to each
  variable's curvature whatever its units; lambda starts at `tau` and follows Nielsen's
  update (Madsen, Nielsen & Tingleff, "Methods for non-linear least squares problems",
  2004): times max(`shrink`, 1 - (2 rho - 1)^3) after an accepted step (`shrink` 1/3
  in Nielsen's rule), times 2, 4, 8... after rejected ones. rho is the actual over the
  predicted reduction; a trial is accepted when rho > `accept`.
- **An evaluated start can be handed in** (`seed`): a caller that has already computed
  the residuals and the Jacobian at y0 (to check the start) does not pay for them twice.
  And the step computes that Jacobian itself (`probe`: after a first step has evaluated
  y0, the next step only takes its k tangents), so such a caller needs no Jacobian
  program beside the step: one compile of r's derivative, not two.

It ends (`terminate`) after an accepted step that moves y by no more than
atol + rtol |y| and r by no more than atol + rtol |r| (each in `norm`, as optimistix's
Cauchy test). A trial whose residuals are not finite (a step out of the function's
domain) is rejected like a poor one (the damping grows, or on a secant Jacobian the
Jacobian is renewed); a non-finite trial point (a
NaN or infinite derivative) or a non-finite start ends the solve with
`optimistix.RESULTS.nonfinite`.

Shapes: y is any pytree of float arrays (raveled to k scalars), r any pytree of arrays
(raveled to n). The state keeps the (n,) residuals, the (n, k) Jacobian (exact or
secant) and the linearisation at the accepted point; `tangents` says how many Jacobian
columns the last step computed (k or 0), `step_exact` whether its step was taken on an
exact Jacobian, `accepted` whether its trial was accepted.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jax.flatten_util import ravel_pytree


__all__ = ["LevenbergMarquardt"]


class _State(eqx.Module):
    first_step: jax.Array  # () bool: y has not been evaluated yet
    y_eval: Any  # the last trial point (y's structure)
    residual: jax.Array  # (n,) residuals at the accepted y
    lin: lx.FunctionLinearOperator  # the linearisation of r at the accepted y
    jac: jax.Array  # (n, k) the Jacobian (exact or secant) at the accepted y; after an
    # accepted step that asks for `refresh`, still the previous point's until then
    exact: jax.Array  # () bool: `jac` is the exact Jacobian at the accepted y
    refresh: jax.Array  # () bool: the next step computes the exact Jacobian first
    diag: jax.Array  # (k,) running maximum of diag(J^T J): Marquardt's D
    damping: jax.Array  # () lambda
    nu: jax.Array  # () Nielsen's growth factor for the next rejection
    aux: Any
    trial_loss: jax.Array  # () |r(y_eval)|^2 of the last trial (inf before any)
    tangents: jax.Array  # () int32: tangents (Jacobian columns) computed by the last step
    step_exact: jax.Array  # () bool: the last step was taken on an exact Jacobian
    accepted: jax.Array  # () bool: the last trial was accepted
    probe: jax.Array  # () bool: the next step only computes the exact Jacobian (`probe`)
    terminate: jax.Array  # () bool
    result: optx.RESULTS


_DAMPING_MIN, _DAMPING_MAX = 1e-12, 1e20
"""The range of lambda (relative to the curvature D)."""


def _flat_fn(fn, y, args):
    """fn on a flat (k,) vector, returning flat (n,) residuals and aux."""
    _, unravel = ravel_pytree(y)

    def flat(x):
        out, aux = fn(unravel(x), args)
        return ravel_pytree(out)[0], aux

    return flat


def _linearise(fn, y, args):
    x, _ = ravel_pytree(y)
    r, lin_fn, aux = jax.linearize(_flat_fn(fn, y, args), x, has_aux=True)
    return r, lx.FunctionLinearOperator(lin_fn, jax.eval_shape(lambda: x)), aux


def _zeros_like(struct):
    """Zero arrays in place of the `jax.ShapeDtypeStruct` leaves of `struct`."""
    is_struct = lambda t: isinstance(t, jax.ShapeDtypeStruct)  # noqa: E731
    return jax.tree_util.tree_map(
        lambda t: jnp.zeros(t.shape, t.dtype) if is_struct(t) else t, struct, is_leaf=is_struct
    )


def _select(pred, a, b):
    """`a` where `pred`, else `b`, leaf by leaf over the arrays (the rest is `a`'s)."""
    da, static = eqx.partition(a, eqx.is_array)
    db, _ = eqx.partition(b, eqx.is_array)
    return eqx.combine(jax.tree_util.tree_map(lambda u, v: jnp.where(pred, u, v), da, db), static)


class LevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt with Marquardt's scaling, Jacobians computed only when needed
    and, optionally, Broyden's secant updates (see the module docstring). `rtol`, `atol`,
    `norm`: the termination test, as optimistix's solvers; `tau`: the first damping,
    relative to each variable's curvature; `accept`: the smallest ratio of actual to
    predicted reduction accepted; `shrink`: the smallest factor by which one accepted
    step divides the damping; `broyden`: secant updates in place of exact Jacobians
    after well-predicted steps (`secant_rho`: the smallest rho, `secant_gain`: the
    smallest relative reduction of the loss, for the next Jacobian to be a secant one)."""

    rtol: float
    atol: float
    norm: Callable = optx.max_norm
    tau: float = 0.1
    accept: float = 1e-4
    shrink: float = 1.0 / 3.0
    broyden: bool = False
    secant_rho: float = 0.25
    secant_gain: float = 0.01

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        del options, f_struct, tags
        x, _ = ravel_pytree(y)
        r_struct, lin_struct, _ = eqx.filter_eval_shape(_linearise, fn, y, args)
        k, n, dt = x.size, r_struct.size, x.dtype
        lin = _zeros_like(lin_struct)
        return _State(
            first_step=jnp.array(True),
            y_eval=y,
            residual=jnp.zeros((n,), r_struct.dtype),
            lin=lin,
            jac=jnp.zeros((n, k), r_struct.dtype),
            exact=jnp.array(False),
            refresh=jnp.array(True),
            diag=jnp.zeros((k,), dt),
            damping=jnp.asarray(self.tau, dt),
            nu=jnp.asarray(2.0, dt),
            aux=_zeros_like(aux_struct),
            trial_loss=jnp.asarray(jnp.inf, r_struct.dtype),
            tangents=jnp.array(0, jnp.int32),
            step_exact=jnp.array(False),
            accepted=jnp.array(False),
            probe=jnp.array(False),
            terminate=jnp.array(False),
            result=optx.RESULTS.successful,
        )

    def seed(self, state: _State, residual, jacobian) -> _State:
        """`state` (from `init` at y) with y already evaluated: `residual` (n,) and
        `jacobian` (n, k) at y. The first step then takes a Marquardt step at once."""
        residual, jacobian = jnp.asarray(residual), jnp.asarray(jacobian)
        if residual.shape != state.residual.shape or jacobian.shape != state.jac.shape:
            raise ValueError(
                f"seed: expected residual {state.residual.shape} and jacobian "
                f"{state.jac.shape}, got {residual.shape} and {jacobian.shape}"
            )
        return eqx.tree_at(
            lambda s: (s.first_step, s.residual, s.jac, s.exact, s.refresh, s.diag, s.trial_loss),
            state,
            (
                jnp.array(False),
                residual.astype(state.residual.dtype),
                jacobian.astype(state.jac.dtype),
                jnp.array(True),
                jnp.array(False),
                jnp.sum(jacobian**2, axis=0).astype(state.diag.dtype),
                jnp.sum(residual**2).astype(state.trial_loss.dtype),
            ),
        )

    def probe(self, state: _State) -> _State:
        """`state` (after a step has evaluated its point y) set so that the next step
        only computes the exact Jacobian at y (its k tangents, from the linearisation
        kept) and evaluates nothing: y, the residuals and the damping stay. What a caller
        that wants r(y) and its Jacobian runs through the compiled step it already has
        (`fit` checks its start so: one compile for the check and the solve)."""
        return eqx.tree_at(lambda s: s.probe, state, jnp.array(True))

    def step(self, fn, y, args, options, state: _State, tags):
        del options, tags
        x, unravel = ravel_pytree(y)
        k = x.size
        # The exact Jacobian of the accepted point, when asked for: its k tangents.
        need = state.refresh & ~state.first_step
        jac = jax.lax.cond(need, lambda: state.lin.as_matrix(), lambda: state.jac)
        exact = state.exact | need
        diag = jnp.where(need, jnp.maximum(state.diag, jnp.sum(jac**2, axis=0)), state.diag)
        diag = diag.astype(state.diag.dtype)
        # Marquardt's step, by QR of the column-scaled system [J / s; sqrt(lambda) I]
        # (s = sqrt(D); zero columns keep s = 1, so the system stays regular).
        s = jnp.sqrt(jnp.where(diag > 0, diag, 1.0))
        aug = jnp.concatenate([jac / s, jnp.sqrt(state.damping) * jnp.eye(k, dtype=jac.dtype)])
        q, rr = jnp.linalg.qr(aug)
        rhs = q.T @ jnp.concatenate([-state.residual, jnp.zeros((k,), jac.dtype)])
        still = state.first_step | state.probe  # no step: evaluate y, or only its Jacobian
        delta = jnp.where(still, 0.0, jax.scipy.linalg.solve_triangular(rr, rhs) / s)
        delta = delta.astype(x.dtype)  # y keeps its dtype whatever the residuals'
        # The trial: one evaluation (the forward pass of its linearisation); a probe
        # evaluates nothing (its branch keeps the accepted point's values).
        x_eval = x + delta
        arrays, treedef = jax.tree_util.tree_flatten(eqx.filter(state.lin, eqx.is_array))

        def evaluate():
            r, lin, aux = _linearise(fn, unravel(x_eval), args)
            return r, jax.tree_util.tree_leaves(eqx.filter(lin, eqx.is_array)), aux

        keep = lambda: (state.residual, arrays, state.aux)  # noqa: E731
        r_eval, leaves, aux_eval = jax.lax.cond(state.probe, keep, evaluate)
        lin_eval = eqx.combine(  # the jaxpr of `init`, so the state keeps one structure
            jax.tree_util.tree_unflatten(treedef, leaves),
            eqx.filter(state.lin, eqx.is_array, inverse=True),
        )
        loss = jnp.sum(state.residual**2)
        trial_loss = jnp.sum(r_eval**2)
        # The reduction the linear model predicts for delta: |r|^2 - |r + J delta|^2,
        # which for the solution of the damped system is |J delta|^2 + 2 lambda |s delta|^2
        # (positive, and without the cancellation of a difference of two sums).
        predicted = jnp.sum((jac @ delta) ** 2) + 2.0 * state.damping * jnp.sum((s * delta) ** 2)
        rho = (loss - trial_loss) / jnp.where(predicted > 0, predicted, 1.0)
        # A trial whose residuals are not finite (outside the function's domain) is
        # rejected like a poor one; a non-finite point (a NaN or infinite derivative) or a
        # non-finite start ends the solve. A step too small to change y in its precision
        # (a zero gradient, or the damping at its largest) is accepted: it is the same
        # point, and the test below then ends the solve.
        finite = jnp.isfinite(trial_loss)
        same = jnp.all(x_eval == x)
        gain = (predicted > 0) & (rho > self.accept)
        accept = ~state.probe & finite & (state.first_step | same | gain)
        broken = ~jnp.all(jnp.isfinite(x_eval)) | (state.first_step & ~finite)
        # Nielsen's damping update, kept within [_DAMPING_MIN, _DAMPING_MAX] so that it
        # neither underflows (zero columns need it > 0) nor overflows after many rejections.
        shrink = jnp.maximum(self.shrink, 1.0 - (2.0 * rho - 1.0) ** 3)
        damping = jnp.where(state.first_step, state.damping, state.damping * shrink)
        damping = jnp.where(accept, damping, state.damping * state.nu)
        damping = jnp.clip(damping, _DAMPING_MIN, _DAMPING_MAX)
        nu = jnp.where(accept, 2.0, jnp.minimum(2.0 * state.nu, _DAMPING_MAX))
        # A trial rejected on a secant Jacobian blames the model, not the step's length:
        # the damping stays, and the next step recomputes the Jacobian and tries again.
        blame_model = ~accept & ~exact
        damping = jnp.where(blame_model | state.probe, state.damping, damping)
        nu = jnp.where(blame_model | state.probe, state.nu, nu)
        # Termination: optimistix's Cauchy test (y and r both move by less than the
        # tolerances), on an accepted step after the first.
        step = x_eval - x  # delta as it is represented (0 for `same`): r_eval's step
        moved = jnp.abs(step)
        y_small = self.norm(moved / (self.atol + self.rtol * jnp.abs(x))) < 1
        f_diff = jnp.abs(r_eval - state.residual)
        f_small = self.norm(f_diff / (self.atol + self.rtol * jnp.abs(state.residual))) < 1
        small = accept & ~state.first_step & y_small & f_small
        done = small & exact  # a secant Jacobian is checked before the solve ends on it
        # The Jacobian at the new point: Broyden's update of `jac` (exact along delta,
        # unchanged across it, in the metric D so that it is unit-free) when the model
        # predicted this step well; else its k tangents at the next step.
        dr = r_eval - state.residual - jac @ step
        w = s**2 * step
        secant = jac + jnp.outer(dr, w) / jnp.where(step @ w > 0, step @ w, 1.0)
        gained = loss - trial_loss > self.secant_gain * loss
        trusted = accept & ~state.first_step & ~same & (rho > self.secant_rho) & gained
        use_secant = self.broyden & trusted & ~small
        y_new = unravel(jnp.where(accept, x_eval, x))
        new = _State(
            first_step=jnp.array(False),
            y_eval=unravel(x_eval),
            residual=jnp.where(accept, r_eval, state.residual),
            lin=_select(accept, lin_eval, state.lin),
            jac=jnp.where(use_secant, secant, jac).astype(state.jac.dtype),
            exact=exact & ~accept,
            refresh=jnp.where(accept, ~use_secant, ~exact),
            diag=diag,
            damping=damping.astype(state.damping.dtype),
            nu=nu.astype(state.nu.dtype),
            aux=_select(accept, aux_eval, state.aux),
            trial_loss=trial_loss,
            tangents=jnp.where(need, k, 0).astype(jnp.int32),
            step_exact=exact & ~state.first_step,
            accepted=accept,
            probe=jnp.array(False),
            terminate=done | broken,
            result=optx.RESULTS.where(broken, optx.RESULTS.nonfinite, optx.RESULTS.successful),
        )
        return y_new, new, new.aux

    def terminate(self, fn, y, args, options, state: _State, tags):
        del fn, y, args, options, tags
        return state.terminate, state.result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        del fn, aux, args, options, tags, result
        return y, state.aux, {}
