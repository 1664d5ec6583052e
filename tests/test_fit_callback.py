"""`fit`'s progress hook (`callback=`, `fit.FitProgress`): called once per history entry
in every phase (the start, pyramid levels, integer searches, Adam steps), a True return
stops the fit with the best point so far, an exception propagates unchanged.

CPU-sized: one banded-Lambert structure at 24² (two pyramid levels, an integer) shared
by the Levenberg-Marquardt tests, and a 9-vertex plane's colours at 8² for Adam.
"""

import numpy as np
import pytest

import jaxshade as js
from jaxshade import fit


class Bands(js.Shader):
    """Lambert quantised to an integer number of `levels` (cel shading without its
    outline pass: a cheaper compile)."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        n = self.normalize(self.interpolate(self.vertex_normal))
        light = self.normalize(self.get_named_parameter("light direction", (1.0, -1.0, -1.0)))
        lam = self.saturate(-self.dot_product3(light, n))
        levels = self.get_named_parameter("levels", 3, bounds=(1, 8))
        lam = lam * levels
        lam = (lam - self.fractional(lam)) / levels
        return self.float4(lam * 0.8 + 0.1, lam * 0.6 + 0.1, 0.3, 1.0)


LR = 2.0  # Adam on vertex colours: large enough that the loss rises again by step 3
HIDDEN = {"levels": 5, "light_direction": (0.6, -1.0, -0.8)}
SIZE = 24


@pytest.fixture(scope="module")
def cel():
    shader, mesh, cam = Bands(), js.meshes.icosphere(2), js.Camera.look_at(eye=(0, 0, 3))
    target = fit.render_target(shader, mesh, cam, (SIZE, SIZE), HIDDEN)
    return shader, mesh, cam, target, {}


def cel_fit(cel, callback, **options):
    shader, mesh, cam, target, kw = cel
    return fit.fit(shader, mesh, cam, target, params=list(HIDDEN), progress=False,
                   callback=callback, **options, **kw)  # fmt: skip


@pytest.fixture(scope="module")
def watched(cel):
    seen: list[fit.FitProgress] = []
    res = cel_fit(cel, seen.append)  # append returns None: never stops
    return res, seen


def test_the_callback_sees_every_history_entry_of_every_phase(watched):
    res, seen = watched
    assert [p.loss for p in seen] == res.history
    assert [p.index for p in seen] == list(range(len(res.history)))
    assert [p.level for p in seen] == res.history_sizes
    assert [p.renders for p in seen] == res.render_counts
    steps = [p.step for p in seen]
    assert steps[0] == 0 and steps[-1] == res.steps and steps == sorted(steps)
    phases = {p.phase for p in seen}
    assert seen[0].phase == "start"
    assert {"relaxed integers", "integers fixed", "integer search (levels)"} <= phases, phases
    assert len({p.level for p in seen}) == 2  # the pyramid's coarse level, then full size
    # The params are the point of each entry, in natural units: the last one is the
    # result (for a fit that ended on a solver step).
    last = seen[-1].params
    assert set(last) == set(HIDDEN)
    assert last["light_direction"].shape == (3,) and last["levels"].shape == ()
    np.testing.assert_allclose(last["light_direction"], res.params["light_direction"], rtol=1e-6)
    assert float(last["levels"]) == res.params["levels"]
    full = [p.loss for p in seen if p.level == (SIZE, SIZE)]
    assert seen[-1].best_loss == min(full)
    assert all(b.seconds >= a.seconds for a, b in zip(seen, seen[1:], strict=False))


def numpy_loss(shader, mesh, cam, target, res) -> float:
    """The mean squared error of a full-size render of the result against the target."""
    img = np.asarray(js.render(shader, mesh, cam, (SIZE, SIZE), res.all_params()), np.float64)
    return float(np.mean((img - target) ** 2))


# Step 1 is on the coarse level (12²) with `levels` relaxed; step 16 at full size.
@pytest.mark.parametrize("n", [1, 16])
def test_returning_true_stops_after_n_steps_with_the_best_point(cel, watched, n):
    seen: list[fit.FitProgress] = []

    def stop_after(p):
        seen.append(p)
        return p.step >= n

    res = cel_fit(cel, stop_after)
    assert res.steps == n and seen[-1].step == n
    assert not res.success and not res.converged
    assert res.status.startswith(f"stopped by the callback at step {n}"), res.status
    # The same fit as the unwatched one up to the stop (the fit is deterministic).
    assert res.history == [p.loss for p in watched[1][: len(seen)]]
    # The best so far: the least full-size loss, else the latest entry (a coarse level).
    full = [p for p in seen if p.level == (SIZE, SIZE)]
    assert bool(full) == (n == 16)
    kept = min(full, key=lambda p: p.loss) if full else seen[-1]
    for name, value in kept.params.items():
        got = res.params[name]
        if name == "levels":  # relaxed on the coarse level: the result rounds it
            assert got == int(np.round(value))
            assert (float(value) != got) == (n == 1)
        else:
            np.testing.assert_allclose(np.asarray(got, np.float32), value, rtol=1e-6)
    # Its loss is at full size, of the rounded integers: one more render when it was not
    # known (a coarse level, a relaxed integer).
    shader, mesh, cam, target, _ = cel
    np.testing.assert_allclose(res.loss, numpy_loss(shader, mesh, cam, target, res), rtol=1e-5)
    assert res.renders == seen[-1].renders + (0 if full else 1)
    if full:
        assert res.loss == kept.loss


class Stop(Exception):
    pass


def test_an_exception_in_the_callback_propagates_unchanged(cel):
    err = Stop("from the callback")

    def boom(p):
        if p.step >= 1:
            raise err

    with pytest.raises(Stop) as info:
        cel_fit(cel, boom)
    assert info.value is err


def test_a_callback_that_is_not_callable_is_rejected(cel):
    with pytest.raises(TypeError, match="`callback` must be a function"):
        cel_fit(cel, callback=3)


class VertexColors(js.Shader):
    """Unlit interpolated vertex colours, through the camera."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.float4(self.interpolate(self.vertex_rgb), 1.0)


def plane(colors) -> js.Mesh:
    m = js.meshes.plane(2, 2, 1.6)  # 3 x 3 vertices
    return js.Mesh(m.positions, m.triangles, colors=np.asarray(colors, np.float32))


def test_adam_steps_call_back_and_stop_with_the_least_loss():
    rng = np.random.default_rng(0)
    truth = plane(rng.uniform(0.1, 0.9, (9, 3)))
    cam = js.Camera.look_at()
    target = np.asarray(js.render(VertexColors(), truth, cam, (8, 8)))
    seen: list[fit.FitProgress] = []

    def stop_after_3(p):
        seen.append(p)
        return p.step >= 3

    # A learning rate large enough that the loss rises again: the latest is not the best.
    res = fit.fit(VertexColors(), plane(np.full((9, 3), 0.5)), cam, target,
                  params=["mesh.colors"], solver=fit.Adam(steps=50, learning_rate=LR),
                  callback=stop_after_3, progress=False)  # fmt: skip
    assert [p.phase for p in seen] == ["start"] + ["adam"] * 3
    assert res.steps == 3 and res.history == [p.loss for p in seen]
    assert not res.success and res.status.startswith("stopped by the callback at step 3")
    kept = min(seen, key=lambda p: p.loss)  # Adam's losses here are of one view
    assert kept is not seen[-1], [p.loss for p in seen]
    assert res.loss == kept.loss and seen[-1].best_loss == kept.loss
    assert seen[0].params["mesh.colors"].shape == (9, 3)
    np.testing.assert_allclose(res.params["mesh.colors"], kept.params["mesh.colors"])
    np.testing.assert_allclose(res.mesh.colors, kept.params["mesh.colors"])
