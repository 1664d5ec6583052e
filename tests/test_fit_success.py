"""`fit`'s honest `success` and its defaults (issue 17).

A fit that converges in a local minimum (cel shading: 12 bands for the hidden 4, the
light direction traded against them) is not a success: its loss is above the floor the
image allows, and the status says so and what to try. A plain `fit` call (the effect's
defaults as the start, no options) recovers the hidden values, retrying the integer of
a stuck fit. The floor's pieces are checked against NumPy computations written here.

CPU-sized: one cel structure at 48² (both fits share its compilation).
"""

import math

import numpy as np
import pytest
from jaxshade.fit import _integers, _problem, _result, cel  # pyright: ignore[reportMissingImports]

import jaxshade as js
from jaxshade import effects, fit


# Hidden values as far from the effect's defaults (thickness 0.04, 6 bands, light
# (1, -1, 0)) as the round trips' starts; from the defaults, a fit without retries ends
# at 12 bands (benchmarks/fit_defaults.py, seed 3: at 96² too, with one pyramid level).
HIDDEN = {"thickness": 0.0539, "levels": 4, "light_direction": (0.8086, -1.0324, 0.5294)}
SIZE = 48


@pytest.fixture(scope="module")
def cel_problem():
    shader = effects.get("cel-shading")
    mesh, cam, kw = js.meshes.icosphere(3), shader.default_camera(), shader.render_kwargs()
    target = fit.render_target(shader, mesh, cam, (SIZE, SIZE), HIDDEN, **kw)
    return shader, mesh, cam, target, kw


def numpy_shift_loss(t: np.ndarray) -> float:
    """The loss between `t` (H, W, C) and `t` moved half a pixel, by explicit loops: the
    mean over the x and y moves of the mean squared half-difference of neighbours."""
    h, w, c = t.shape
    sx = sum(((t[i, j + 1] - t[i, j]) / 2) ** 2 for i in range(h) for j in range(w - 1))
    sy = sum(((t[i + 1, j] - t[i, j]) / 2) ** 2 for i in range(h - 1) for j in range(w))
    return 0.5 * (float(np.sum(sx)) / (h * (w - 1) * c) + float(np.sum(sy)) / ((h - 1) * w * c))


def test_a_fit_stuck_in_a_wrong_band_count_is_not_a_success(cel_problem, monkeypatch):
    shader, mesh, cam, target, kw = cel_problem
    monkeypatch.setattr(_integers, "RETRIES", 0)  # the old fit: no retry of a stuck integer
    res = fit.fit(shader, mesh, cam, target, params=list(HIDDEN), pyramid="auto",
                  progress=False, **kw)  # fmt: skip
    assert res.params["levels"] >= 8, res  # the minimum (12; 11 at XLA's O0)
    assert cel.angle_degrees(res.params["light_direction"], HIDDEN["light_direction"]) > 2
    assert res.converged and not res.success, res.status
    assert res.status.startswith("stuck in a local minimum"), res.status
    # the minimum tests/test_fit_starts.py's 16 starts recover from; one start scores none
    assert res.start_losses == [] and res.start_index == 0
    assert "pyramid='auto'" in res.status and "converged" in res.status
    floor = _result.FLOOR_RTOL * numpy_shift_loss(target.astype(np.float64))
    np.testing.assert_allclose(res.floor, floor, rtol=1e-5)
    assert res.loss > res.floor
    np.testing.assert_allclose(res.variance, target.astype(np.float64).var(axis=(0, 1)).mean(),
                               rtol=1e-5)  # fmt: skip


def test_a_plain_fit_recovers_hidden_cel_values_from_the_defaults(cel_problem):
    shader, mesh, cam, target, kw = cel_problem
    res = fit.fit(shader, mesh, cam, target, params=list(HIDDEN), progress=False, **kw)
    assert res.success and res.converged, res.status
    assert res.params["levels"] == HIDDEN["levels"], res
    assert cel.angle_degrees(res.params["light_direction"], HIDDEN["light_direction"]) < 1.0
    assert abs(res.params["thickness"] / HIDDEN["thickness"] - 1) < 0.02, res
    assert res.loss <= res.floor


def test_the_floor_pieces_match_numpy():
    rng = np.random.default_rng(0)
    t = rng.uniform(size=(5, 7, 3)).astype(np.float32)
    ones = np.ones((5, 7), np.float32)
    np.testing.assert_allclose(_problem._shift_loss([t], ones, 3), numpy_shift_loss(t),
                               rtol=1e-6)  # fmt: skip
    # Two views: the mean of their values; a mask leaves pixels (and their pairs) out.
    t2 = rng.uniform(size=(5, 7, 4)).astype(np.float32)
    both = _problem._shift_loss([t, t2], ones, 3)
    np.testing.assert_allclose(both, (numpy_shift_loss(t) + numpy_shift_loss(t2[..., :3])) / 2,
                               rtol=1e-6)  # fmt: skip
    mask = ones.copy()
    mask[:, 4:] = 0.0
    np.testing.assert_allclose(_problem._shift_loss([t], mask, 3), numpy_shift_loss(t[:, :4]),
                               rtol=1e-6)  # fmt: skip
    var = t[:, :4].astype(np.float64).var(axis=(0, 1)).mean()
    np.testing.assert_allclose(_problem._target_variance([t], mask, 3), var, rtol=1e-6)
    # A target of one colour: no variance, no edges; the floor is 8-bit quantisation.
    flat = np.full((4, 4, 4), 0.3, np.float32)
    assert _problem._shift_loss([flat], ones[:4, :4], 4) == 0.0
    assert _result._floor(0.0, None) == pytest.approx((1 / 255) ** 2 / 12)


def test_the_verdict_and_the_floor_argument():
    ok, status = _result._verdict(True, "converged (x)", 1e-3, 0.1, 1e-4)
    assert not ok and status.startswith("stuck in a local minimum") and "1% of" in status
    assert status.endswith("The solver said: converged (x)")
    assert _result._verdict(True, "converged", 1e-5, 0.1, 1e-4) == (True, "converged")
    assert _result._verdict(False, "stopped", 0.0, 0.1, 1e-4) == (False, "stopped")
    assert _result._verdict(True, "c", math.nan, 0.1, 1e-4)[0] is False
    assert _result._floor(0.5, 2e-3) == 2e-3 and _result._floor(0.5, math.inf) == math.inf
    with pytest.raises(ValueError, match=r"`floor` must be a loss >= 0"):
        _result._floor(0.5, -1.0)


def test_retry_values_try_a_half_and_a_third_then_neighbours():
    assert _integers._retry_values(12.0, 1, 32) == [6.0, 4.0, 11.0, 13.0, 10.0, 14.0]
    assert _integers._retry_values(2.0, 1, 32) == [1.0, 3.0, 4.0]  # 2/3 rounds to 1: once
    assert _integers._retry_values(32.0, 1, 32) == [16.0, 11.0, 31.0, 30.0]  # within bounds


def test_a_fit_converged_above_its_floor_is_polished_once_and_kept_only_if_lower():
    # `_integers.polish` on a stand-in session (the logic, without pixels): a solve that
    # converged above the floor gets one more full-size solve, kept only when it lowers
    # the loss; one at the floor, or one that failed, gets none.
    from jaxshade.fit._solve import _Solved  # pyright: ignore[reportMissingImports]

    class Session:
        floor, full = 1.0, (48, 48)

        def __init__(self, next_loss):
            self.next_loss, self.calls = next_loss, []

        def solve(self, z, tf, sizes, label):
            self.calls.append((z.tolist(), tf, sizes, label))
            return _Solved(z + 1, True, "converged (polishing)", loss=self.next_loss)

    z, tf = np.zeros(2), object()
    sess = Session(next_loss=0.5)  # polishing reaches the floor: kept
    got = _integers.polish(sess, _Solved(z, True, "converged", loss=1.5), tf)
    assert sess.calls == [([0.0, 0.0], tf, [(48, 48)], "polishing, ")]
    assert got.loss == 0.5 and got.z.tolist() == [1.0, 1.0]
    sess = Session(next_loss=2.0)  # polishing makes it worse: the first solve is kept
    first = _Solved(z, True, "converged", loss=1.5)
    assert _integers.polish(sess, first, tf) is first and len(sess.calls) == 1
    for solved in (_Solved(z, True, "converged", loss=1.0), _Solved(z, False, "failed", loss=9.0)):
        sess = Session(next_loss=0.0)  # at the floor, or not converged: no extra solve
        assert _integers.polish(sess, solved, tf) is solved and sess.calls == []
