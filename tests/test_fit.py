"""`jaxshade.fit`: round trips (hidden values recovered from a perturbed start), every
error message, non-finite and insensitive cases, the report PNG, the CLI, and Nelder-Mead
against Levenberg-Marquardt.

CPU-sized: images <= 48 x 48. Most of the time is XLA compiling each fit's programs
(solver init, solver step, which the start and end checks run too; integer scans);
tests that share a structure share them.
"""

import numpy as np
import pytest
from jaxshade.fit import (  # pyright: ignore[reportMissingImports]
    _integers,
    _problem,
    _solve,
    cel,
    waves,
    wireframe,
)
from shaders import Lambert

import jaxshade as js
from jaxshade import effects, fit
from jaxshade._cli import main as cli


class Probe(js.Shader):
    """A flat quad whose colour is `color` times a saturated `gain` (2: clamped, so its
    derivative is exactly zero) plus sqrt(`root`) and log(`logp`) terms (NaN and infinite
    values on demand)."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        c = self.param("color", (0.5, 0.5, 0.5))
        g = self.saturate(self.param("gain", 2.0))
        extra = self.sqrt(self.param("root", 1.0)) * 0.1 + self.log(self.param("logp", 1.0)) * 0.1
        return self.float4(c * g + extra, 1.0)


PROBE = Probe()
QUAD = js.meshes.quad()
PROBE_PARAMS = ["color", "gain", "logp", "root"]  # one structure: one compilation
PROBE_TARGET = fit.render_target(PROBE, QUAD, None, (8, 8), {"color": (0.2, 0.6, 0.3)})


def probe_fit(**init):
    return fit.fit(PROBE, QUAD, None, PROBE_TARGET, params=PROBE_PARAMS, init=init,
                   progress=False)  # fmt: skip


@pytest.fixture(scope="module")
def probe_result():
    return probe_fit(gain=2.0)


# --------------------------------------------------------------------------------------
# Round trips


def test_cel_round_trip_recovers_thickness_levels_light_and_ambient(monkeypatch):
    solve_level, solves = _solve._Session._solve_level, []

    def spy(self, z0, tf, size, label, coarse=False, start=None):
        solves.append((label.split(",")[0], tuple(size), coarse))
        return solve_level(self, z0, tf, size, label, coarse=coarse, start=start)

    scan, scans = _solve._Session.scan, []

    def scan_spy(self, z, tf, name, values, size=None):
        scans.append((name, None if size is None else tuple(size), len(values)))
        return scan(self, z, tf, name, values, size)

    monkeypatch.setattr(_solve._Session, "_solve_level", spy)
    monkeypatch.setattr(_solve._Session, "scan", scan_spy)
    out = cel.round_trip(size=48, supersample=2)
    res, err = out["result"], out["errors"]
    # The relaxed solve runs on the coarse levels only (12², 24²), each ending early;
    # then the integers are searched on the last of them, near the relaxed values (a
    # window of 5, widened while its best is on an edge), the solve with them fixed
    # runs at full size, and a scan there of every candidate in [1, 32] checks them.
    relaxed = [("relaxed integers", (n, n), True) for n in (12, 24)]
    assert solves[:3] == [*relaxed, ("integers fixed", (48, 48), False)], solves
    local = [n for name, size, n in scans if (name, size) == ("levels", (24, 24))]
    assert scans[: len(local) + 1] == [
        *[("levels", (24, 24), n) for n in local],
        ("levels", None, 32),
    ], scans
    assert local[0] == 5 and sum(local) < 32, scans
    assert res.success, res.status
    assert isinstance(res.params["levels"], int)
    assert err["levels"] == 0, res.params
    assert err["thickness"] < 0.02, res.params
    assert err["light_direction"] < 1.0, res.params
    assert err["ambient"] < 0.01, res.params
    assert res.history[-1] < 1e-3 * res.history[0]
    assert res.forward == "derivative"  # thickness moves the outline's vertices


def test_wireframe_round_trip_recovers_line_width():
    out = wireframe.round_trip(size=48)
    assert out["result"].success, out["result"].status
    # The wire width moves no vertex: no silhouette derivative (fit's default forward).
    assert out["result"].forward == "off"
    assert out["error"] < 0.03, out["result"].params
    # Marquardt's scaling (fit/_lm.py): at the float32 floor (1e-8 of the first loss) in 4
    # steps here; optimistix's own LM, whose first damping of 1 made the first steps short
    # gradient steps, took 13. The steps after that, until the stopping rule is satisfied
    # at the floor, depend on round-off (2 or 5 seen with different XLA flags).
    hist = out["result"].history
    floor_at = next(i for i, h in enumerate(hist) if h < 1e-8 * hist[0])
    assert floor_at <= 6, hist
    assert out["result"].steps <= floor_at + 6, out["result"].steps


def test_wireframe_round_trip_recovers_line_width_and_colours():
    out = wireframe.round_trip(size=48, colors=True)
    res = out["result"]
    assert res.success, res.status
    assert set(res.params) == {"wire_width", "wire_color", "surface_color"}
    assert out["error"] < 0.03, res.params
    for name, hidden in wireframe.HIDDEN_COLORS.items():
        np.testing.assert_allclose(res.params[name], hidden, atol=0.01)
    # Renders per step: 1 for a trial, plus k = 9 when the step computed the Jacobian of
    # the point accepted before it; the first step's Jacobian is the start check's.
    steps = np.diff(res.render_counts)
    assert res.render_counts[0] == 10 and steps[0] == 1, res.render_counts
    assert set(steps.tolist()) == {1, 10}, res.render_counts


def test_a_coarse_level_ends_when_its_steps_stop_gaining(monkeypatch):
    cams = [js.Camera.look_at(eye=(0.0, 0.0, 3.0))]
    hidden = {"color": (0.2, 0.6, 0.3)}
    targets = [fit.render_target(PROBE, QUAD, cams[0], (8, 8), hidden)]
    kw = dict(params=["color"], cameras=cams, targets=targets, pyramid=2, progress=False,
              init={"color": (0.9, 0.1, 0.8)})  # fmt: skip
    solve_level, coarse_steps = _solve._Session._solve_level, []

    def spy(self, *args, coarse=False, **kwargs):
        before = self.steps
        out = solve_level(self, *args, coarse=coarse, **kwargs)
        if coarse:
            coarse_steps.append(self.steps - before)
        return out

    monkeypatch.setattr(_solve._Session, "_solve_level", spy)
    for rtol in (0.0, 1.0):
        monkeypatch.setattr(_solve, "COARSE_RTOL", rtol)
        res = fit.fit(PROBE, QUAD, None, None, **kw)
        assert res.success and res.loss < 1e-9, res.status
    # rtol 0: the coarse level runs until the solver's tolerances (or the stall rule of
    # Levenberg-Marquardt) end it; rtol 1: it ends at its first step that lowers the loss
    # (the first: the start, evaluated by the start check, seeds the solver).
    assert coarse_steps[1] == 1 < coarse_steps[0], coarse_steps


@pytest.mark.parametrize("real_steps", [2, 0])
def test_levenberg_marquardt_ends_after_steps_without_gain(monkeypatch, real_steps):
    """At a loss floor (simulated: after `real_steps` true steps every step reports the
    last true loss) the solve ends as converged after `STALL_STEPS` flat steps, but only
    once a step has lowered the loss: flat from the start (as if every trial were
    rejected) it goes on to the solver's own test."""
    step, seen, jacobian = _solve._solver_step, [], _solve._Session.jacobian

    def start(self, *args, **kwargs):  # the start check: its loss is the first floor
        out = jacobian(self, *args, **kwargs)
        seen.append(out.loss)
        return out

    def floor(*args):
        y, dynamic, loss, ok = step(*args)
        seen.append(loss)
        return y, dynamic, seen[min(len(seen), real_steps + 1) - 1], ok

    monkeypatch.setattr(_solve._Session, "jacobian", start)
    monkeypatch.setattr(_solve, "_solver_step", floor)
    # The solver's own test never passes (as at a floor that it cannot see), so only the
    # stall rule or max_steps can end the solve.
    terminate = _solve._solver_terminate
    monkeypatch.setattr(_solve, "_solver_terminate", lambda *a: (False, terminate(*a)[1]))
    res = fit.fit(PROBE, QUAD, None, PROBE_TARGET, params=["color"], progress=False,
                  init={"color": (0.9, 0.1, 0.8)}, rtol=1e-9, atol=1e-12, max_steps=12)  # fmt: skip
    assert res.success == bool(real_steps), res.status
    if real_steps:
        assert "in a row" in res.status, res.status
        assert res.steps == real_steps + _solve.STALL_STEPS
    else:  # never stalled: it ran to max_steps
        assert "in a row" not in res.status and res.steps == 12, res.status


def test_waves_round_trip_recovers_three_amplitudes():
    out = waves.round_trip(size=48)
    assert out["result"].success, out["result"].status
    assert len(out["errors"]) == 3
    assert np.all(out["errors"] < 0.03), out["result"].params


def test_a_new_start_reuses_the_compiled_fit(probe_result):
    before = dict(js._render.TRACES)
    res = probe_fit(gain=2.0, color=(0.9, 0.1, 0.4))
    assert res.success, res.status
    assert js._render.TRACES == before  # no retrace of the render for new values


def test_the_start_check_runs_through_the_solvers_own_step(monkeypatch):
    """Levenberg-Marquardt's start check (r and its Jacobian at the start) runs through
    the solve's compiled step, a first step then a probe, not through a Jacobian program
    of its own (one compile of the render's derivative less per fit); it costs 1 + k
    renders and seeds the first step."""
    monkeypatch.setattr(_solve, "_jacobian", lambda *a: pytest.fail("a Jacobian program ran"))
    probes, step = [], _solve._evaluate_step

    def spy(*args):
        probes.append(bool(args[4].probe))
        return step(*args)

    monkeypatch.setattr(_solve, "_evaluate_step", spy)
    res = fit.fit(PROBE, QUAD, None, PROBE_TARGET, params=["color"], pyramid=1,
                  init={"color": (0.9, 0.1, 0.8), "gain": 1.0}, progress=False)  # fmt: skip
    assert res.success and res.loss < 1e-10, res.status
    np.testing.assert_allclose(res.params["color"], (0.2, 0.6, 0.3), atol=1e-4)
    assert probes == [False, True]  # evaluated, then its tangents; the solve's loss is known
    assert res.render_counts[0] == 1 + 3 and res.history[0] > 0.01  # the start: 1 + k


def test_several_views_and_times_with_a_mask_and_a_pyramid():
    cams = [js.Camera.look_at(eye=(0.0, 0.0, 3.0)), js.Camera.look_at(eye=(0.8, 0.3, 2.8))]
    hidden = {"color": (0.2, 0.6, 0.3)}
    targets = [fit.render_target(PROBE, QUAD, c, (8, 8), hidden) for c in cams]
    mask = np.ones((8, 8), np.float32)
    mask[:, :3] = 0.0  # junk there: the fit must not see it
    for t in targets:
        t[:, :3] = np.random.default_rng(0).uniform(size=(8, 3, 4))
    kw = dict(params=["color"], cameras=cams, targets=targets, times=[0.0, 1.0], mask=mask,
              progress=False)  # fmt: skip
    assert fit.fit(PROBE, QUAD, None, None, pyramid=1, **kw).success
    before = dict(js._render.TRACES)
    res = fit.fit(PROBE, QUAD, None, None, pyramid=2, **kw)
    assert js._render.TRACES == before  # the 4x4 level reuses the full-size compiled step
    assert res.success, res.status
    assert "pyramid level 2/2, 8x8" in res.status
    sizes = res.history_sizes
    # The start check (at the first level), the 4x4 level's steps, then the 8x8 level's.
    assert len(sizes) == len(res.history) and sizes[0] == (4, 4) and sizes[-1] == (8, 8)
    coarse = [i for i, at in enumerate(sizes) if at == (4, 4)]
    assert len(coarse) > 1 and coarse == list(range(len(coarse)))
    np.testing.assert_allclose(res.params["color"], hidden["color"], atol=1e-4)
    assert res.loss < 1e-9


class _ScanTable:
    """A stand-in for the fit's session: the loss of each integer candidate from a table,
    every candidate scored counted."""

    def __init__(self, losses: dict[int, float]):
        self.losses, self.scored, self.logged = losses, [], []

    def scan(self, z, tf, name, values, size=None):
        self.scored += [int(v) for v in values]
        return np.array([self.losses[int(v)] for v in values])

    def log(self, loss, size=None, *point, **where):  # (z, tf, phase, frozen): unused here
        self.logged.append(loss)


# The 64² scan of the 128² cel round trip (losses relative to the best, hidden 4 bands):
# a sharp minimum at 4, shallower ones at its multiples 8 and 12, then a slow rise.
CEL_SCAN = {1: 197, 2: 30, 3: 12.8, 4: 1, 5: 4.9, 6: 3.8, 7: 4.07, 8: 2.98, 9: 4.3, 10: 4.4,
            11: 4.7, 12: 4.5} | {v: 5 + 0.07 * (v - 13) for v in range(13, 33)}  # fmt: skip


R32 = range(1, 33)


@pytest.mark.parametrize(
    ("table", "bounds", "near", "found", "scored"),
    [
        (CEL_SCAN, (1, 32), None, 4, R32),  # global: every candidate, the true minimum
        (CEL_SCAN, (1, 32), 5.0, 4, range(3, 8)),  # local: the window 3..7 holds it
        (CEL_SCAN, (1, 32), 9.0, 8, range(7, 12)),  # local: the window 7..11 keeps the dip at 8
        # Falling to the lower bound: widened from 8..12 by 2 at a time, each scored once.
        ({v: float(v) for v in R32}, (1, 32), 10.0, 1, [*range(8, 13), 6, 7, 4, 5, 2, 3, 1]),
        ({v: -float(v) for v in R32}, (1, 32), 30.0, 32, range(28, 33)),  # to the upper one
        ({v: float(v) for v in R32}, (1, 32), 1.0, 1, range(1, 4)),  # at a bound: 3 candidates
        ({v: 1.0 for v in R32}, (1, 32), 20.0, 20, range(18, 23)),  # ties: the nearest
        ({v: 1.0 for v in R32}, (1, 32), None, 1, R32),  # ties, global: the smallest
        # A non-finite loss never wins; ties at equal distance: the smallest.
        ({v: abs(v - 5.0) if v != 5 else np.nan for v in R32}, (1, 32), 5.0, 4, range(3, 8)),
        ({1: 3.0, 2: 2.0, 3: 1.0}, (0.5, 3.7), 3.4, 3, [1, 2, 3]),  # non-integral bounds
        # More than 64 candidates: every 4th, then the best's neighbours not yet scored.
        ({v: abs(v - 137.0) for v in range(201)}, (0, 200), None, 137,
         [*range(0, 201, 4), 133, 134, 135, 137, 138, 139]),
        # A long local walk (the loss falls all the way to 1000) turns global at 64.
        ({v: -float(v) for v in range(1, 1001)}, (1, 1000), 10.0, 1000, None),
    ],
)  # fmt: skip
def test_integer_search_global_and_local(table, bounds, near, found, scored):
    sess = _ScanTable(table)
    best = _integers._search_integer(sess, None, None, "levels", *bounds, None, near)  # pyright: ignore[reportArgumentType]
    assert best == found and isinstance(best, float)
    assert len(set(sess.scored)) == len(sess.scored)  # no candidate rendered twice
    if scored is not None:
        assert sess.scored == list(scored)
    else:
        assert len(sess.scored) < 2 * 64 + 2 * 16, len(sess.scored)  # not 990 renders
    assert sess.logged == [table[found]]  # the chosen candidate's loss joins the history


def test_pyramid_levels_stop_near_12_pixels():
    assert [fit.pyramid_levels((n, n)) for n in (8, 12, 23, 24, 48, 128, 256)] == [
        1, 1, 1, 2, 3, 4, 5]  # fmt: skip
    assert fit.pyramid_levels((128, 40)) == 2  # the smaller side decides
    sizes = _solve._level_sizes((128, 128), "auto")
    assert sizes[0] == (16, 16) and sizes[-1] == (128, 128) and len(sizes) == 4


def test_downsample_is_a_box_filter():
    img = np.arange(4 * 6 * 2, dtype=np.float32).reshape(4, 6, 2)
    out = fit.downsample(img, (3, 2))
    np.testing.assert_allclose(out, img.reshape(2, 2, 3, 2, 2).mean(axis=(1, 3)))
    assert fit.downsample(img, (4, 3)).shape == (3, 4, 2)  # area-weighted when not a multiple
    np.testing.assert_allclose(fit.downsample(np.ones((5, 7)), (3, 2)), 1.0, rtol=1e-6)


def box_by_loops(img: np.ndarray, w_out: int, h_out: int) -> np.ndarray:
    """Area-weighted box filter of img (H, W, C) to (h_out, w_out, C), pixel by pixel:
    each output pixel is the mean of the input over its footprint."""
    h, w = img.shape[:2]
    out = np.zeros((h_out, w_out, img.shape[2]))
    for i in range(h_out):
        y0, y1 = i * h / h_out, (i + 1) * h / h_out
        for j in range(w_out):
            x0, x1 = j * w / w_out, (j + 1) * w / w_out
            for y in range(h):
                for x in range(w):
                    a = max(0.0, min(y1, y + 1) - max(y0, y)) * max(
                        0.0, min(x1, x + 1) - max(x0, x)
                    )
                    out[i, j] += a * img[y, x]
            out[i, j] /= (y1 - y0) * (x1 - x0)
    return out


def test_each_pyramid_level_compares_the_box_filtered_images():
    """The loss a fit reports at a coarse level is the mean squared difference of the
    render and the target, both box-filtered to the level (area-weighted: 10 x 7 to 5 x
    3); at full size, of the images as they are."""
    cam = js.Camera.look_at(eye=(0.6, 0.4, 2.2))
    hidden, start = {"color": (0.2, 0.6, 0.3)}, {"color": (0.9, 0.1, 0.8), "gain": 1.0}
    target = fit.render_target(PROBE, QUAD, cam, (10, 7), hidden)
    seen = []
    kw = dict(params=["color"], init=start, progress=False, pyramid=2)
    fit.fit(PROBE, QUAD, cam, target, callback=lambda p: seen.append(p) or True, **kw)
    img = np.asarray(js.render(PROBE, QUAD, cam, (10, 7), start), np.float64)
    assert seen[0].level == (5, 3) and seen[0].phase == "start"
    level = box_by_loops(img, 5, 3) - box_by_loops(target.astype(np.float64), 5, 3)
    assert np.ptp(box_by_loops(img, 5, 3)[..., 0]) > 0.1  # the quad's edge is in view
    np.testing.assert_allclose(seen[0].loss, np.mean(level**2), rtol=1e-5)
    full = []
    res = fit.fit(PROBE, QUAD, cam, target, callback=lambda p: full.append(p) or True,
                  **{**kw, "pyramid": 1})  # fmt: skip
    assert full[0].level == (10, 7) and res.history[0] == full[0].loss
    np.testing.assert_allclose(full[0].loss, np.mean((img - target) ** 2), rtol=1e-5)


# --------------------------------------------------------------------------------------
# Insensitive and non-finite


def test_insensitive_parameter_is_reported_and_the_others_fitted(probe_result):
    res = probe_result
    assert res.insensitive == ["gain"]
    assert "insensitive" in res.status and "gain" in res.status
    assert res.params["gain"] == 2.0  # kept at its start
    assert res.success and res.loss < 1e-10


def test_non_finite_loss_at_the_start_stops_without_success():
    res = probe_fit(gain=2.0, logp=-1.0)  # log(-1): NaN everywhere
    assert not res.success
    assert "non-finite" in res.status
    assert not np.isfinite(res.loss)
    assert np.all(np.isfinite(res.params["color"]))


def test_non_finite_derivative_during_the_fit_stops_without_success():
    res = probe_fit(gain=2.0, root=0.0)  # d sqrt(x)/dx is infinite at 0
    assert not res.success
    assert "non-finite" in res.status and "step" in res.status
    assert all(np.all(np.isfinite(v)) for v in res.params.values())
    assert np.isfinite(res.history).all()


# --------------------------------------------------------------------------------------
# Bad input: every message


CEL = effects.get("cel-shading")
SMALL = np.zeros((8, 8, 4), np.float32)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"params": ["thicknes"]}, ValueError,
         r"unknown parameter 'thicknes' in `params`; valid parameters: ambient, diffuse_color"),
        ({"params": ["ambient"], "init": {"ambiant": 1.0}}, ValueError,
         r"unknown parameter 'ambiant' in `init`; valid parameters: "),
        ({"params": ["ambient"], "bounds": {"colour": (0, 1)}}, ValueError,
         r"unknown parameter 'colour' in `bounds`"),
        ({"params": []}, ValueError, r"`params` is empty; valid parameters: ambient"),
        ({"params": ["ambient"], "size": (16, 8)}, ValueError,
         r"the target is 8x8 \(W x H\) but the render size is 16x8"),
        ({"params": ["ambient"], "solver": "sgd"}, ValueError,
         r"unknown solver 'sgd'; valid solvers: auto, levenberg-marquardt, bfgs, nelder-mead, "
         r"adam"),
        ({"params": ["ambient"], "mask": np.ones((4, 4))}, ValueError,
         r"`mask` must have shape \(H, W\) = \(8, 8\), got \(4, 4\)"),
        ({"params": ["ambient"], "mask": np.zeros((8, 8))}, ValueError, r"`mask` is zero"),
        ({"params": ["ambient"], "mask": -np.ones((8, 8))}, ValueError, r">= 0"),
        ({"params": ["thickness"], "bounds": {"thickness": (0.1, None)}}, ValueError,
         r"the start of 'thickness' \(0.04\) is outside its bounds \[0.1, inf\]"),
        ({"params": ["levels"], "bounds": {"levels": (1, None)}}, ValueError,
         r"integer parameter 'levels' needs finite bounds"),
        ({"params": ["ambient"], "bounds": {"ambient": (1, 0)}}, ValueError, r"lo < hi"),
        ({"params": ["ambient"], "init": {"ambient": (1, 2)}}, ValueError,
         r"parameter 'ambient' must have 1 component"),
        ({"params": ["ambient"], "integer_search": "grid"}, ValueError, r"'auto' or 'fixed'"),
        ({"params": ["ambient"], "supersample": 0}, ValueError, r"`supersample` must be"),
        ({"params": ["ambient"], "pyramid": 0}, ValueError, r"`pyramid` must be"),
        ({"params": ["ambient"], "targets": [SMALL]}, ValueError,
         r"either `target` or `targets`"),
        ({"params": ["ambient"], "times": [0.0, 1.0]}, ValueError,
         r"`times` has 2 entries but there are 1 target"),
        ({"params": ["ambient"], "blend": "alpha"}, TypeError,
         r"unexpected keyword argument\(s\) \['blend'\]"),
    ],
)  # fmt: skip
def test_bad_input_messages(kwargs, error, match):
    with pytest.raises(error, match=match):
        fit.fit(CEL, QUAD, None, SMALL, progress=False, **kwargs)


def test_target_with_nan_is_rejected():
    bad = SMALL.copy()
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"target contains 1 NaN or infinite value\(s\)"):
        fit.fit(CEL, QUAD, None, bad, params=["ambient"], progress=False)


def test_target_of_the_wrong_shape_and_a_missing_target_are_rejected():
    with pytest.raises(ValueError, match=r"target must have shape \(H, W, 3\) or \(H, W, 4\)"):
        fit.fit(CEL, QUAD, None, np.zeros((8, 8)), params=["ambient"], progress=False)
    with pytest.raises(ValueError, match=r"`target` is missing"):
        fit.fit(CEL, QUAD, None, None, params=["ambient"], progress=False)


def test_target_path_is_loaded_and_its_size_checked(tmp_path):
    path = tmp_path / "t.png"
    js.save_image(np.zeros((6, 10, 4), np.float32), path)
    with pytest.raises(ValueError, match=r"the target is 10x6 \(W x H\) but the render size"):
        fit.fit(CEL, QUAD, None, str(path), params=["ambient"], size=(6, 10), progress=False)


# --------------------------------------------------------------------------------------
# Report and CLI


def test_report_image_writes_five_panels(tmp_path, probe_result):
    path = tmp_path / "report.png"
    out = fit.report_image(probe_result, PROBE, QUAD, None, PROBE_TARGET, path, min_panel=64)
    img = js.load_image(path)
    assert img.shape[:2] == out.shape[:2]
    panel, gap, title = 64, 6, 18  # 8 px images scaled x8; the layout of _report.py
    assert img.shape[1] == 5 * panel + 6 * gap and img.shape[0] == panel + title + 2 * gap
    tops = [gap + i * (panel + gap) for i in range(5)]
    cells = [img[gap + title : gap + title + panel, x : x + panel, :3] for x in tops]
    target_cell = np.repeat(np.repeat(PROBE_TARGET[..., :3], 8, 0), 8, 1)
    np.testing.assert_allclose(cells[0], target_cell, atol=1 / 255 + 1e-6)  # the target
    np.testing.assert_allclose(cells[2], target_cell, atol=2 / 255 + 1e-6)  # the result
    assert np.abs(cells[1] - cells[0]).max() > 0.1  # the start differs
    assert cells[3].max() < 0.05  # no difference left (gain 1: nothing to amplify)
    assert cells[4].std() > 0.01  # a curve is drawn


def test_fit_writes_the_report_when_asked(tmp_path):
    path = tmp_path / "r.png"
    res = fit.fit(PROBE, QUAD, None, PROBE_TARGET, params=PROBE_PARAMS, init={"gain": 2.0},
                  progress=False, report=path)  # fmt: skip
    assert res.success and path.exists()


def _wire_target_png(tmp_path):
    shader = effects.get("wireframe")
    img = fit.render_target(shader, js.meshes.icosphere(2), shader.default_camera(), (48, 48),
                            wireframe.HIDDEN, **shader.render_kwargs())  # fmt: skip
    path = tmp_path / "wire.png"
    js.save_image(img, path)
    return path


def test_cli_fits_a_target_png(tmp_path, capsys):
    target, report = _wire_target_png(tmp_path), tmp_path / "report.png"
    argv = ["fit", "wireframe", str(target), "--fit", "wire width", "--init", "wire_width=0.9",
            "--mesh", "icosphere", "--max-steps", "60", "--report", str(report)]  # fmt: skip
    assert cli(argv) == 0
    out = capsys.readouterr().out
    width = float(out.split("wire_width = ")[1].split()[0])
    assert abs(width / wireframe.HIDDEN["wire_width"] - 1) < 0.03  # through a uint8 PNG
    for word in ("loss = ", "steps = ", "renders = ", "time = ", "status: converged"):
        assert word in out
    assert report.exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--fit", "wire_widht"], "unknown parameter 'wire_widht'; valid parameters: "
                                  "surface_color, wire_color, wire_width"),
        (["--fit", "wire_width", "--solver", "sgd"], "unknown solver 'sgd'; valid solvers: "),
        (["--fit", "wire_width", "--init", "colour=1"], "unknown parameter 'colour'"),
        (["--fit", "wire_width", "--mesh", "tepot"], "unknown mesh 'tepot'; valid meshes: "),
        (["--fit", "wire_width", "--supersample", "0"], "`supersample` must be an integer >= 1"),
        (["--fit", "wire_width", "--pyramid", "two"], "`--pyramid` must be an integer >= 1 or"),
        (["--fit", "wire_width", "--pyramid", "0"], '`pyramid` must be an integer >= 1 or "auto"'),
    ],
)  # fmt: skip
def test_cli_bad_names_exit_2_listing_the_valid_ones(tmp_path, capsys, extra, message):
    path = tmp_path / "t.png"
    js.save_image(SMALL, path)
    assert cli(["fit", "wireframe", str(path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_cli_unknown_effect_exits_2(tmp_path, capsys):
    assert cli(["fit", "wirefram", str(tmp_path / "t.png"), "--fit", "x"]) == 2
    assert "unknown effect 'wirefram'; valid effects: " in capsys.readouterr().err


# --------------------------------------------------------------------------------------
# Solvers


def test_levenberg_marquardt_needs_5x_fewer_renders_than_nelder_mead():
    shader, mesh, cam = Lambert(), js.meshes.icosphere(2), js.Camera.look_at()
    hidden = {"ambient": 0.3, "diffuse_color": (0.9, 0.5, 0.3, 1.0)}
    start = {"ambient": 0.18, "diffuse_color": (0.6, 0.7, 0.45, 1.0)}
    target = fit.render_target(shader, mesh, cam, (12, 12), hidden)
    # Levenberg-Marquardt, stopped by the callback once the loss is at 1e-7.
    res = fit.fit(shader, mesh, cam, target, params=list(hidden), init=start, max_steps=100,
                  rtol=1e-7, atol=1e-9, progress=False,
                  callback=lambda p: p.loss <= 1e-7)  # fmt: skip
    hits = [n for loss, n in zip(res.history, res.render_counts, strict=True) if loss <= 1e-7]
    assert hits, f"Levenberg-Marquardt never reached a loss of 1e-7: {res}"
    assert len(res.render_counts) == len(res.history) and res.renders >= hits[0]
    budget = 5 * hits[0]
    # Nelder-Mead (about 650 renders to 1e-7), stopped once it has spent 5x as many
    # renders: it must not reach 1e-7 within them (nor stop early, short of the budget).
    res = fit.fit(shader, mesh, cam, target, params=list(hidden), init=start, max_steps=600,
                  solver="nelder-mead", rtol=1e-7, atol=1e-9, progress=False,
                  callback=lambda p: p.loss <= 1e-7 or p.renders >= budget)  # fmt: skip
    assert res.renders >= budget and res.status.startswith("stopped by the callback"), res
    early = [loss for loss, n in zip(res.history, res.render_counts, strict=True) if n < budget]
    assert min(early) > 1e-7, (min(early), budget)


def test_round_trip_script_command_line(capsys):
    """`python -m jaxshade.fit.wireframe` (shared parser: fit/_cli.round_trip_main)."""
    # The defaults (48², subdivisions 2) of the round trip above: its compiled fit is reused.
    code = wireframe.main(["--max-steps", "3"])
    out = capsys.readouterr().out
    assert code in (0, 1)
    assert "wire_width: fitted " in out and "relative error" in out
    assert " renders, " in out and " steps, " in out
    # --colors: the 9-number fit of the test above (its compiled fit is reused).
    wireframe.main(["--colors", "--max-steps", "2"])
    assert "colours: largest component error " in capsys.readouterr().out


def test_fit_problem_keeps_triangles_static_so_topology_is_computed_once():
    """Inside the compiled objective the mesh's triangles are NumPy constants, so the
    antialiasing pass gets its edge topology from the host cache, not a sort per render."""
    import jax

    from jaxshade import _render
    from jaxshade._antialias import neighbours

    mesh = js.meshes.icosphere(1)
    data = _problem._MeshData.of(mesh)
    seen = []

    @jax.jit
    def inside(d):
        seen.append(_render.mesh_topology(d.mesh()))
        return d.mesh().positions.sum()

    inside(data)
    assert isinstance(seen[0], np.ndarray)
    n_tri = mesh.triangles.shape[0]  # the draw pads triangles to a size class: with -1
    np.testing.assert_array_equal(seen[0][:n_tri], neighbours(np.asarray(mesh.triangles)))
    assert (seen[0][n_tri:] == -1).all()
    rebuilt = _problem._MeshData.of(mesh).mesh()  # a second fit of the same mesh: same static key
    assert _problem._MeshData.of(rebuilt).triangles == data.triangles
