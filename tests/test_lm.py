"""`jaxshade.fit.LevenbergMarquardt` (fit/_lm.py) on small least-squares problems,
without pixels: it solves them under `optimistix.least_squares` as optimistix's own LM
does, its iterates do not depend on the variables' units (Marquardt's scaling), each
accepted point's Jacobian is computed once (a rejected trial costs one evaluation), an
evaluated start can be handed in, the damping follows Nielsen's rule, a trial out of the
function's domain is rejected, and a non-finite point ends the solve."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from jaxshade.fit import LevenbergMarquardt  # pyright: ignore[reportMissingImports]


T = jnp.linspace(0.0, 3.0, 40)
TRUE = jnp.array([2.0, -1.3, 0.5])


def curve(p):
    return p[0] * jnp.exp(p[1] * T) + p[2]


def residuals(p, args):
    return curve(p) - curve(TRUE), None


def run_by_hand(solver, fn, y, steps, args=None, state=None):
    """(states after each step, accepted y after each step), stepping as `jaxshade.fit`
    does (from `state` when given, else from `init`)."""
    if state is None:
        f_struct, aux_struct = jax.eval_shape(lambda: fn(y, args))
        state = solver.init(fn, y, args, {}, f_struct, aux_struct, frozenset())
    step = eqx.filter_jit(lambda y, s: solver.step(fn, y, args, {}, s, frozenset())[:2])
    states, ys = [], []
    for _ in range(steps):
        y, state = step(y, state)
        states.append(state)
        ys.append(y)
        if bool(state.terminate):
            break
    return states, ys


def jacobian(p):
    return jax.jacfwd(lambda q: residuals(q, None)[0])(p)


def test_solves_a_curve_fit_under_optimistix_least_squares_like_optimistix_lm():
    y0 = jnp.array([1.0, -0.5, 0.0])
    ours = optx.least_squares(residuals, LevenbergMarquardt(rtol=1e-8, atol=1e-10), y0,
                              max_steps=100)  # fmt: skip
    theirs = optx.least_squares(residuals, optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10), y0,
                                max_steps=100)  # fmt: skip
    np.testing.assert_allclose(ours.value, TRUE, rtol=1e-4)
    np.testing.assert_allclose(ours.value, theirs.value, rtol=1e-4)


def test_pytree_variables_and_residuals():
    def fn(p, args):
        return {"a": p["x"] ** 2 - 4.0, "b": p["y"] - jnp.array([1.0, -2.0])}, None

    y0 = {"x": jnp.array(3.0), "y": jnp.array([0.0, 5.0])}
    sol = optx.least_squares(fn, LevenbergMarquardt(rtol=1e-8, atol=1e-10), y0, max_steps=100)
    np.testing.assert_allclose(sol.value["x"], 2.0, rtol=1e-5)
    np.testing.assert_allclose(sol.value["y"], [1.0, -2.0], atol=1e-5)


@pytest.mark.parametrize("broyden", [False, True])
def test_iterates_do_not_depend_on_the_units_of_the_variables(broyden):
    """Marquardt's scaling: the damping is relative to each variable's curvature, so a
    variable measured in units 1000x smaller takes the same steps (in its own units).
    With a damping of lambda times the identity instead, the scaled variable's steps
    would be damped a million times more. Broyden's update, in the metric D, keeps it."""
    # In float64: in float32 the iterates part at the round-off floor (a residual of
    # 1e-7 after 6 steps), which is not what this checks.
    with jax.enable_x64(True):
        units = jnp.array([1.0, 1e-3, 1.0], jnp.float64)
        solver = LevenbergMarquardt(rtol=0.0, atol=0.0, broyden=broyden)
        y0 = jnp.array([1.0, -0.5, 0.0], jnp.float64)
        a, _ = run_by_hand(solver, residuals, y0, 10)
        b, _ = run_by_hand(solver, lambda q, args: residuals(q * units, args), y0 / units, 10)
        la = np.array([float(jnp.sum(s.residual**2)) for s in a])
        lb = np.array([float(jnp.sum(s.residual**2)) for s in b])
    assert a[-1].residual.dtype == jnp.float64
    informative = la > 1e-20 * la[0]  # above float64 round-off of the residual
    assert informative[:6].all(), la
    np.testing.assert_allclose(lb[informative], la[informative], rtol=1e-6)
    assert la[-1] < 1e-6 * la[0]


def test_each_jacobian_is_computed_once_and_rejected_trials_cost_one_evaluation():
    """A first damping far too small (tau 1e-6: a Gauss-Newton step from far away) makes
    trials get rejected; the tangents are computed in the step after an accepted
    point's evaluation only, and the Jacobian kept equals jacfwd at that point."""
    solver = LevenbergMarquardt(rtol=1e-8, atol=1e-10, tau=1e-6)
    y = jnp.array([0.3, 0.8, -1.0])
    states, ys = run_by_hand(solver, residuals, y, 40)
    accepted = [bool(s.accepted) for s in states]
    tangents = [int(s.tangents) for s in states]
    assert not all(accepted[1:]), "this start was meant to give rejected trials"
    assert tangents[0] == 0  # the first step evaluates the start only
    for i in range(1, len(states)):
        assert tangents[i] == (3 if accepted[i - 1] else 0), (i, accepted, tangents)
        # The Jacobian the step used is that of the accepted point it started from.
        np.testing.assert_allclose(states[i].jac, jacobian(ys[i - 1]), rtol=1e-4, atol=1e-5)


def test_a_seeded_start_skips_its_evaluation():
    solver = LevenbergMarquardt(rtol=1e-8, atol=1e-10)
    y0 = jnp.array([1.0, -0.5, 0.0])
    plain, _ = run_by_hand(solver, residuals, y0, 3)
    f_struct = jax.eval_shape(lambda: residuals(y0, None)[0])
    state = solver.init(residuals, y0, None, {}, f_struct, None, frozenset())
    r0 = residuals(y0, None)[0]
    state = solver.seed(state, r0, jacobian(y0))
    seeded, _ = run_by_hand(solver, residuals, y0, 2, state=state)
    # Its first step is the plain run's second (the first trial), and so on.
    np.testing.assert_allclose(seeded[0].y_eval, plain[1].y_eval, rtol=1e-5)
    np.testing.assert_allclose(seeded[1].y_eval, plain[2].y_eval, rtol=1e-5)
    assert int(seeded[0].tangents) == 0  # the seed's Jacobian is used as given
    with pytest.raises(ValueError, match=r"seed: expected residual \(40,\)"):
        solver.seed(state, r0[:3], jnp.zeros((40, 3)))


def test_a_probe_computes_the_jacobian_and_evaluates_nothing():
    """A first step evaluates y0; a probe then takes the exact Jacobian there (its k
    tangents) and nothing else: y, the residuals, the damping and the trial stay, and
    the next step is the one a plain run takes (the probe's Jacobian is used, not
    recomputed)."""
    solver = LevenbergMarquardt(rtol=1e-8, atol=1e-10)
    y0 = jnp.array([1.0, -0.5, 0.0])
    plain, _ = run_by_hand(solver, residuals, y0, 3)
    evaluated, _ = run_by_hand(solver, residuals, y0, 1)
    calls = []

    def counted(p, args):  # counts the evaluations that run (a callback in the program)
        jax.debug.callback(lambda: calls.append(1))
        return residuals(p, args)

    step = eqx.filter_jit(lambda y, s: solver.step(counted, y, None, {}, s, frozenset())[:2])
    step(y0, evaluated[0])  # a plain step evaluates its trial...
    assert len(calls) == 1
    y1, probed = step(y0, solver.probe(evaluated[0]))  # ...a probe, through its branch, not
    assert len(calls) == 1
    np.testing.assert_array_equal(y1, y0)
    np.testing.assert_array_equal(probed.residual, evaluated[0].residual)
    np.testing.assert_array_equal(probed.y_eval, y0)
    assert float(probed.damping) == float(evaluated[0].damping) and not bool(probed.probe)
    assert int(probed.tangents) == 3 and bool(probed.exact) and not bool(probed.refresh)
    assert not bool(probed.accepted) and not bool(probed.terminate)
    np.testing.assert_allclose(probed.jac, jacobian(y0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(probed.trial_loss, evaluated[0].trial_loss, rtol=1e-6)
    # The step after the probe is the plain run's second step: no tangents computed.
    nxt, _ = run_by_hand(solver, residuals, y0, 1, state=probed)
    np.testing.assert_allclose(nxt[0].y_eval, plain[1].y_eval, rtol=1e-6)
    assert int(nxt[0].tangents) == 0


def test_a_trial_out_of_the_domain_is_rejected_and_the_solve_recovers():
    """sqrt(p0 - 0.5) - 0.2: from p0 = 2 the first (near Gauss-Newton) step lands below
    0.5, a NaN loss; it is rejected like a poor trial and the damped steps reach 0.54."""

    def fn(p, args):
        return jnp.sqrt(p[0] - 0.5) - 0.2 + 0.0 * p, None

    solver = LevenbergMarquardt(rtol=1e-6, atol=1e-9, tau=1e-6)
    states, ys = run_by_hand(solver, fn, jnp.array([2.0, 1.0]), 60)
    assert not np.isfinite(float(states[1].trial_loss)) and not bool(states[1].accepted)
    assert states[-1].result == optx.RESULTS.successful and bool(states[-1].terminate)
    np.testing.assert_allclose(ys[-1][0], 0.54, rtol=1e-4)


def test_a_non_finite_point_or_start_ends_the_solve_as_nonfinite():
    def fn(p, args):  # an infinite derivative at p = 0: the next point is NaN
        return jnp.sqrt(jnp.abs(p)) - 1.0, None

    solver = LevenbergMarquardt(rtol=1e-8, atol=1e-10)
    states, ys = run_by_hand(solver, fn, jnp.array([0.0]), 10)
    assert bool(states[-1].terminate) and states[-1].result == optx.RESULTS.nonfinite
    assert np.all(np.isfinite(np.asarray(ys[-1])))  # the accepted point stays finite
    states, _ = run_by_hand(solver, lambda p, a: (jnp.log(p - 5.0), None), jnp.array([1.0]), 5)
    assert len(states) == 1 and states[0].result == optx.RESULTS.nonfinite


def test_damping_follows_nielsens_rule():
    """On a linear problem the model is exact (rho = 1), so each accepted step divides
    the damping by the most allowed, 1 / `shrink`; a run of rejections (a problem the
    first damping overshoots) multiplies it by 2, then 4, 8."""
    a = jnp.array([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5]])
    b = jnp.array([1.0, 2.0, 3.0])
    solver = LevenbergMarquardt(rtol=0.0, atol=0.0, tau=0.5, shrink=0.1)
    states, _ = run_by_hand(solver, lambda p, args: (a @ p - b, None), jnp.zeros(2), 4)
    damping = [float(s.damping) for s in states]
    np.testing.assert_allclose(damping, [0.5, 0.05, 0.005, 0.0005], rtol=1e-4)
    # arctan(1e3 (p - 1)) from p = 1.01: Gauss-Newton overshoots far past 1.
    solver = LevenbergMarquardt(rtol=1e-6, atol=1e-9, tau=1e-6)
    fn = lambda p, args: (jnp.arctan(1e3 * (p - 1.0)), None)  # noqa: E731
    states, _ = run_by_hand(solver, fn, jnp.array([1.01]), 6)
    rejected = [i for i in range(1, 4) if not bool(states[i].accepted)]
    assert rejected == [1, 2, 3], [bool(s.accepted) for s in states]
    np.testing.assert_allclose(
        [float(states[i].damping) for i in (1, 2, 3)], [2e-6, 8e-6, 6.4e-5], rtol=1e-4
    )


def test_broyden_steps_cost_one_evaluation_and_meet_the_secant_condition():
    """broyden=True: after a well-predicted accepted step delta the next Jacobian is a
    secant one, computed without tangents: J_new delta = r_new - r_old exactly, J_new u =
    J_old u for every u with u^T D delta = 0, and the solve still reaches the answer
    with fewer evaluations (trials plus tangents) than with exact Jacobians."""
    y0 = jnp.array([1.0, -0.5, 0.0])
    exact, _ = run_by_hand(LevenbergMarquardt(rtol=1e-6, atol=1e-9), residuals, y0, 60)
    secant, ys = run_by_hand(
        LevenbergMarquardt(rtol=1e-6, atol=1e-9, broyden=True), residuals, y0, 60
    )
    cost = lambda states: sum(1 + int(s.tangents) for s in states)  # noqa: E731
    np.testing.assert_allclose(ys[-1], TRUE, rtol=1e-4)
    assert bool(secant[-1].terminate) and secant[-1].result == optx.RESULTS.successful
    assert cost(secant) < cost(exact), (cost(secant), cost(exact))
    checked = 0
    for i in range(1, len(secant)):
        before, after = secant[i - 1], secant[i]
        if not bool(after.accepted) or bool(after.refresh):
            continue  # the next Jacobian is the exact one, not a secant one
        # Step i started from ys[i - 1] with j_old (the kept Jacobian, or the exact one
        # when it computed tangents) and stores j_new, its secant update, for ys[i].
        j_old = before.jac if int(after.tangents) == 0 else jacobian(ys[i - 1])
        j_new, delta = after.jac, ys[i] - ys[i - 1]
        np.testing.assert_allclose(
            j_new @ delta, after.residual - before.residual, rtol=1e-3, atol=1e-6
        )
        d = jnp.where(after.diag > 0, after.diag, 1.0)
        u = jnp.cross(d * delta, jnp.array([0.3, -0.2, 1.0]))  # u^T D delta = 0
        np.testing.assert_allclose(j_new @ u, j_old @ u, rtol=1e-3, atol=1e-5)
        if i + 1 < len(secant):  # the next step uses it as it is: no tangents
            assert int(secant[i + 1].tangents) == 0 and not bool(secant[i + 1].step_exact)
        checked += 1
    assert checked >= 2, "no secant steps were taken"


def test_a_trial_rejected_on_a_secant_jacobian_renews_it_and_keeps_the_damping():
    """A secant Jacobian is only trusted until it fails: the step after a rejection on
    it computes the exact Jacobian (k tangents) at the same damping; a rejection on an
    exact Jacobian grows the damping as Nielsen's rule does. The solve ends on an exact
    Jacobian."""
    solver = LevenbergMarquardt(rtol=1e-6, atol=1e-9, tau=1e-6, broyden=True)
    states, ys = run_by_hand(solver, residuals, jnp.array([3.0, -0.2, -1.0]), 80)
    on_secant = [
        i
        for i in range(1, len(states) - 1)
        if not bool(states[i].accepted) and not bool(states[i].step_exact)
    ]
    on_exact = [
        i
        for i in range(1, len(states) - 1)
        if not bool(states[i].accepted) and bool(states[i].step_exact)
    ]
    assert on_secant and on_exact, "this start was meant to reject trials of both kinds"
    for i in on_secant:
        assert int(states[i + 1].tangents) == 3 and bool(states[i + 1].step_exact)
        assert float(states[i].damping) == float(states[i - 1].damping)
    for i in on_exact:
        assert float(states[i].damping) > float(states[i - 1].damping)
    assert bool(states[-1].terminate) and bool(states[-1].step_exact)
    np.testing.assert_allclose(ys[-1], TRUE, rtol=1e-4)


@pytest.mark.parametrize("broyden", [False, True])
@pytest.mark.parametrize("y_dtype, r_dtype", [("float64", "float32"), ("float32", "float64")])
def test_variables_and_residuals_of_different_precisions(broyden, y_dtype, r_dtype):
    """y keeps its dtype and the state its structure when r has another precision
    (float64 variables with float32 residuals, and the reverse), under
    `optimistix.least_squares`, whose loop requires both."""
    with jax.enable_x64(True):
        t = jnp.linspace(0.0, 3.0, 40, dtype=r_dtype)
        true = jnp.asarray(TRUE, r_dtype)

        def fn(p, args):
            p = p.astype(r_dtype)
            return p[0] * jnp.exp(p[1] * t) + p[2] - (
                true[0] * jnp.exp(true[1] * t) + true[2]
            ), None

        y0 = jnp.array([1.0, -0.5, 0.0], y_dtype)
        solver = LevenbergMarquardt(rtol=1e-6, atol=1e-9, broyden=broyden)
        sol = optx.least_squares(fn, solver, y0, max_steps=100)
        assert sol.value.dtype == jnp.dtype(y_dtype)
        np.testing.assert_allclose(sol.value, TRUE, rtol=1e-4)
