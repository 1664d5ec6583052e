"""`jaxshade.fit` of scene variables (fit/_scene.py, fit/_firstorder.py): dotted names,
their errors, elementwise bounds, the first-order step compiled once over new views,
multi-view fits, the fitted-object accessors, and which solver "auto" picks.

CPU-sized: images <= 16 x 16, meshes of <= 49 vertices. Each fit compiles its own
programs; the tests share structures where they can.
"""

import inspect

import jax
import numpy as np
import optax
import pytest
from jaxshade.fit import _firstorder, _scene  # pyright: ignore[reportMissingImports]
from shaders import RGB, Flat

import jaxshade as js
from jaxshade import fit
from jaxshade._shader import program_of


class VertexColors(js.Shader):
    """Unlit interpolated vertex colours, through the camera."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.float4(self.interpolate(self.vertex_rgb), 1.0)


VCOL = VertexColors()
FLAT = Flat()


def colored_plane(n: int, colors) -> js.Mesh:
    m = js.meshes.plane(n, n, 1.6)
    return js.Mesh(m.positions, m.triangles, colors=colors)


def numpy_rodrigues(r) -> np.ndarray:
    r = np.asarray(r, np.float64)
    t = np.linalg.norm(r)
    if t == 0:
        return np.eye(3)
    k = r / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx


# --------------------------------------------------------------------------------------
# Names, starts and errors (no render)


def test_dotted_names_split_from_shader_parameters():
    shader, scene = _scene.split_names(
        ["color", "mesh.positions", "texture.albedo", "camera.fov_y"],
        ["color"],
        ("albedo",),
        "`params`",
    )
    assert shader == ["color"]
    assert scene == ["mesh.positions", "texture.albedo", "camera.fov_y"]


class _Displaced(js.Shader):
    """Vertices pushed along their normal by a parameter; the colour from another
    parameter, the vertex colours and a texture."""

    def output_position(self):
        self._rgb = self.get_vertex_attribute("RGB")
        push = self.multiply(self.vertex_normal, self.param("push", 0.1))
        return self.multiply4x4(self.add(self.vertex_position, self.float4(push, 0.0)),
                                self.local_to_screen_matrix)  # fmt: skip

    def output_color(self):
        albedo = self.sample_texture("albedo", self.interpolate(self.vertex_uv), "nearest",
                                     "none", "clamp")  # fmt: skip
        rgb = self.interpolate(self._rgb)
        return self.float4(self.multiply(self.add(rgb, albedo.rgb), self.param("gain", 1.0)), 1.0)


@pytest.mark.parametrize(
    "shader_names, scene_names, moves",
    [
        (["gain"], [], False),
        (["gain"], ["texture.albedo", "mesh.colors"], False),
        (["push"], [], True),
        (["gain"], ["mesh.positions"], True),
        ([], ["camera.fov_y"], True),
        ([], ["transform.rotation"], True),
    ],
)
def test_the_variables_that_move_geometry_are_read_from_the_graph(shader_names, scene_names,
                                                                   moves):  # fmt: skip
    # `fit` renders without the silhouette derivative unless one of them does.
    prog = program_of(_Displaced())
    assert _scene.moves_geometry(prog, shader_names, scene_names) is moves


class _ColourPushed(js.Shader):
    """Vertices moved by their own colours."""

    def output_position(self):
        rgb = self.get_vertex_attribute("RGB")
        return self.multiply4x4(self.add(self.vertex_position, self.float4(rgb, 0.0)),
                                self.local_to_screen_matrix)  # fmt: skip

    def output_color(self):
        return self.float4(1.0, 1.0, 1.0, 1.0)


def test_vertex_colours_move_geometry_only_where_the_position_reads_them():
    assert _scene.moves_geometry(program_of(RGB()), [], ["mesh.colors"]) is False
    assert _scene.moves_geometry(program_of(_ColourPushed()), [], ["mesh.colors"]) is True


@pytest.mark.parametrize(
    "bad, kind",
    [("mesh.position", "scene variable"), ("colour", "parameter"), ("texture.albedo", "scene")],
)
def test_unknown_names_list_the_valid_shader_and_scene_names(bad, kind):
    with pytest.raises(ValueError) as e:
        fit.fit(FLAT, js.meshes.quad(), None, np.zeros((4, 4, 4)), params=[bad], progress=False)
    msg = str(e.value)
    assert f"unknown {kind}" in msg and repr(bad) in msg
    assert "color" in msg  # the shader's parameter
    for name in _scene.SCENE_FIELDS:
        assert name in msg
    if bad.startswith("texture."):
        assert "samples no texture" in msg


def test_scene_starts_read_the_objects_and_init_and_check_shapes():
    mesh = colored_plane(1, np.full((4, 3), 0.25))
    cam = js.Camera.look_at(eye=(0, 1, 3), fov_y=50.0)
    names = ["mesh.positions", "mesh.colors", "camera.eye", "camera.fov_y", "transform.scale"]
    starts = _scene.scene_starts(names, mesh, cam, None, {"camera.eye": (0, 0, 5)})
    np.testing.assert_array_equal(starts["mesh.positions"], mesh.positions)
    np.testing.assert_array_equal(starts["mesh.colors"], mesh.colors)
    np.testing.assert_array_equal(starts["camera.eye"], [0, 0, 5])
    assert starts["camera.fov_y"].shape == () and float(starts["camera.fov_y"]) == 50.0
    np.testing.assert_array_equal(starts["transform.scale"], [1.0])
    with pytest.raises(ValueError, match=r"'mesh.positions' must have shape \(4, 3\)"):
        _scene.scene_starts(["mesh.positions"], mesh, cam, None, {"mesh.positions": np.zeros(3)})
    with pytest.raises(ValueError, match="the mesh has no colours"):
        _scene.scene_starts(["mesh.colors"], js.meshes.quad(), cam, None, None)
    with pytest.raises(ValueError, match="not fitted"):
        _scene.scene_starts([], mesh, cam, None, {"camera.eye": (0, 0, 5)})


def test_a_start_outside_its_bounds_is_an_error():
    mesh = colored_plane(1, np.full((4, 3), 0.9))
    with pytest.raises(ValueError, match=r"'mesh.colors' has 12 element\(s\) outside"):
        fit.fit(VCOL, mesh, None, np.zeros((4, 4, 4)), params=["mesh.colors"],
                bounds={"mesh.colors": (0.0, 0.5)}, progress=False)  # fmt: skip


def test_camera_variables_need_one_view():
    mesh = colored_plane(1, np.full((4, 3), 0.5))
    cams = [js.Camera.look_at(eye=(0, 0, 3)), js.Camera.look_at(eye=(0, 1, 3))]
    with pytest.raises(ValueError, match="camera variables are fitted for one view"):
        fit.fit(VCOL, mesh, cameras=cams, targets=[np.zeros((4, 4, 4))] * 2,
                params=["camera.eye"], progress=False)  # fmt: skip


def test_rotation_and_pose_matrices_match_numpy():
    for r in [(0.0, 0.0, 0.0), (1e-4, 0.0, 2e-4), (0.3, -0.5, 0.2), (2.0, 1.0, -1.0)]:
        np.testing.assert_allclose(fit.rotation_matrix(r), numpy_rodrigues(r), atol=1e-6)
    m = np.asarray(fit.pose_matrix((0.3, -0.5, 0.2), (1.0, 2.0, 3.0), (2.0,)))
    expect = np.eye(4)
    expect[:3, :3] = numpy_rodrigues((0.3, -0.5, 0.2)) * 2.0
    expect[:3, 3] = (1.0, 2.0, 3.0)
    np.testing.assert_allclose(m, expect, atol=1e-6)


def test_auto_picks_levenberg_marquardt_for_few_scalars_and_adam_for_many():
    from jaxshade.fit._solve import resolve_solver  # pyright: ignore[reportMissingImports]

    k = fit.AUTO_LM_MAX
    assert resolve_solver("auto", k, False) == "levenberg-marquardt"
    assert resolve_solver("auto", k + 1, False) == "adam"
    assert resolve_solver("auto", 3, True) == "adam"  # a view sampler
    assert resolve_solver("bfgs", 1000, False) == "bfgs"


# --------------------------------------------------------------------------------------
# Fits


def test_colours_in_elementwise_bounds_and_the_pose_from_two_views(tmp_path):
    """4 vertex colours and the model's translation (15 scalars: "auto" runs
    Levenberg-Marquardt) from two views, the colours with bounds [0.25, 0.75]. Channels
    are independent: red's truth is inside the bounds (found), green's above them and
    blue's below (each ends near its nearer bound); every fitted value is inside. The
    pose moves the model after the given `transform`. The accessors give the fitted
    mesh and transform, their other parts the start's."""
    rng = np.random.default_rng(1)
    truth = np.stack([rng.uniform(0.35, 0.65, 4), rng.uniform(0.9, 1.0, 4),
                      rng.uniform(0.0, 0.1, 4)], axis=1)  # fmt: skip
    cams = [js.Camera.look_at(eye=(0, 0, 3.0)), js.Camera.look_at(eye=(2.5, 0.5, 1.5))]
    t_true = np.array([0.15, -0.1, 0.2])
    base = np.eye(4)
    base[0, 3] = 0.05  # the given transform
    pose = np.asarray(fit.pose_matrix(None, t_true)) @ base
    targets = [np.asarray(js.render(VCOL, colored_plane(1, truth), c, (16, 16), transform=pose,
                                    culling="none")) for c in cams]  # fmt: skip
    start = colored_plane(1, np.full((4, 3), 0.5))
    report = tmp_path / "scene.png"
    res = fit.fit(VCOL, start, cameras=cams, targets=targets,
                  params=["mesh.colors", "transform.translation"],
                  bounds={"mesh.colors": (0.25, 0.75)}, transform=base, culling="none",
                  progress=False, report=report)  # fmt: skip
    assert res.solver == "levenberg-marquardt"
    got = res.params["mesh.colors"]
    assert got.shape == (4, 3)
    assert np.all(got >= 0.25) and np.all(got <= 0.75)
    np.testing.assert_allclose(got[:, 0], truth[:, 0], atol=0.02)
    assert np.all(got[:, 1] > 0.7) and np.all(got[:, 2] < 0.3)
    # From 0.27 away. Not to 0.01: green and blue cannot match (the bounds), and their
    # residuals at the silhouette pull the edges (alone, the translation comes to 0.01).
    np.testing.assert_allclose(res.params["transform.translation"], t_true, atol=0.04)
    # The accessors: the fitted objects, their other parts the start's.
    np.testing.assert_allclose(res.transform, pose, atol=0.04)
    np.testing.assert_array_equal(res.mesh.colors, got)
    np.testing.assert_array_equal(res.mesh.positions, start.positions)
    assert res.camera is cams[0] and res.textures == {}
    assert report.exists() and res.loss < 0.5 * res.history[0]


def test_scene_objects_put_fitted_values_into_the_camera_mesh_and_textures():
    """`Scene.objects` (what `res.camera`, `res.mesh`, `res.textures` return) and
    `Scene.apply` (what each render of a fit sees) agree with objects built directly:
    the render of one equals the render of the other."""
    mesh = colored_plane(1, np.full((4, 3), 0.5))
    cam = js.Camera.look_at(eye=(0.1, 0.2, 2.5), fov_y=46.0)
    tex = {"albedo": np.zeros((2, 2, 3))}
    new = {
        "camera.fov_y": np.float32(38.0),
        "camera.eye": np.array([0.0, 0.5, 2.0], np.float32),
        "mesh.colors": np.linspace(0, 1, 12, dtype=np.float32).reshape(4, 3),
        "texture.albedo": np.ones((2, 2, 3), np.float32),
    }
    scene = _scene.Scene.of(new)
    got = scene.objects(new, mesh, cam, tex, None)
    assert float(got["camera"].fov_y) == 38.0
    np.testing.assert_array_equal(got["camera"].eye, new["camera.eye"])
    np.testing.assert_array_equal(got["camera"].target, cam.target)
    np.testing.assert_array_equal(got["mesh"].colors, new["mesh.colors"])
    np.testing.assert_array_equal(got["textures"]["albedo"], new["texture.albedo"])
    assert got["transform"] is None
    direct = js.Camera.look_at(eye=(0.0, 0.5, 2.0), target=(0, 0, 0), fov_y=38.0)
    a = js.render(VCOL, got["mesh"], got["camera"], (8, 8))
    b = js.render(VCOL, mesh.replace(colors=new["mesh.colors"]), direct, (8, 8))
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert float(np.abs(np.asarray(a) - np.asarray(js.render(VCOL, mesh, cam, (8, 8)))).max()) > 0.1


def test_adam_step_compiles_once_over_new_sampled_views(monkeypatch):
    """A 7 x 7-vertex plane's 147 colour scalars: "auto" runs Adam; 5 steps, each on a
    new camera from the sampler, trace the step once; the loss falls. Later fits with
    an equal solver reuse the step, and their steps do not re-hash the solver (its optax
    closures are hashed by their source: a read of it per closure per step, before)."""
    rng = np.random.default_rng(4)
    truth = colored_plane(6, rng.uniform(0, 1, (49, 3)))
    start = colored_plane(6, np.full((49, 3), 0.5))
    seen = []

    def view(step, key):
        angle = float(jax.random.uniform(key, (), minval=-0.4, maxval=0.4))
        cam = js.Camera.look_at(eye=(2.2 * np.sin(angle), 0.2, 2.2 * np.cos(angle)))
        seen.append(np.asarray(cam.eye))
        return cam, np.asarray(js.render(VCOL, truth, cam, (13, 13)))

    before = _firstorder.TRACES["step"]
    res = fit.fit(VCOL, start, params=["mesh.colors"],
                  solver=fit.Adam(view_sampler=view, steps=5, learning_rate=0.2),
                  progress=False)  # fmt: skip
    assert res.solver == "adam"
    assert _firstorder.TRACES["step"] - before == 1
    assert res.steps == 5 and len(res.history) == 6  # the start, then one loss a step
    eyes = np.array(seen[:5])
    assert len({tuple(e.round(6)) for e in eyes}) == 5  # five different cameras
    assert res.success and res.loss < 0.8 * res.history[0]
    err = lambda c: np.sqrt(np.mean((np.asarray(c) - truth.colors) ** 2))
    assert err(res.mesh.colors) < err(start.colors)
    got = res.params["mesh.colors"]
    assert np.all((got > 0) & (got < 1))  # the default colour bounds

    reads, source = [], inspect.getsource
    monkeypatch.setattr(inspect, "getsource", lambda obj: (reads.append(obj), source(obj))[1])
    per_fit = []
    for steps in (2, 6):
        n = len(reads)
        fit.fit(VCOL, start, params=["mesh.colors"], progress=False,
                solver=fit.Adam(view_sampler=view, steps=steps, learning_rate=0.2))  # fmt: skip
        per_fit.append(len(reads) - n)
    assert _firstorder.TRACES["step"] - before == 1  # both reused the compiled step
    two, six = per_fit
    assert two > 0 and six == two  # the solver's source is read per fit, not per step


def test_first_order_options_are_fields_of_adam_and_wrong_combinations_are_named():
    mesh = colored_plane(1, np.full((4, 3), 0.5))
    cam = js.Camera.look_at()
    pairs = [(cam, np.zeros((4, 4, 4)))]
    with pytest.raises(TypeError, match=r"`view_sampler`.*solver=fit.Adam\(view_sampler="):
        fit.fit(VCOL, mesh, params=["mesh.colors"], view_sampler=pairs,
                solver="levenberg-marquardt", progress=False)  # fmt: skip
    with pytest.raises(TypeError, match=r"`learning_rate`, `steps`.*fit.Adam\(learning_rate="):
        fit.fit(VCOL, mesh, cam, np.zeros((4, 4, 4)), params=["mesh.colors"], steps=3,
                learning_rate=0.1, progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="not both"):
        fit.fit(VCOL, mesh, cam, np.zeros((4, 4, 4)), params=["mesh.colors"],
                solver=fit.Adam(view_sampler=pairs), progress=False)  # fmt: skip
    with pytest.raises(ValueError, match=r"`max_steps`.*not Adam.*fit.Adam\(steps="):
        fit.fit(VCOL, mesh, cam, np.zeros((4, 4, 4)), params=["mesh.colors"],
                solver="adam", max_steps=5, progress=False)  # fmt: skip
    with pytest.raises(TypeError, match="`solver` must be one of"):
        fit.fit(VCOL, mesh, cam, np.zeros((4, 4, 4)), params=["mesh.colors"], solver=3)
    with pytest.raises(ValueError, match=r"fit.Adam\(steps=...\) must be an integer >= 1"):
        fit.Adam(steps=0)
    with pytest.raises(ValueError, match=r"fit.Adam\(learning_rate=...\) must be a float > 0"):
        fit.Adam(learning_rate=-1.0)
    with pytest.raises(ValueError, match="carries its own rate"):
        fit.Adam(optimiser=optax.sgd(0.1), learning_rate=0.1)
    assert fit.Adam().n_steps == 200 and fit.Adam().rate == 0.05


class _LogLoss:
    """sum(-log(z) + c z): a minimum at z = 1 / c, NaN for z <= 0 (a big step gets
    there)."""

    def __hash__(self):
        return 0

    def __eq__(self, other):
        return isinstance(other, _LogLoss)

    def __call__(self, z, data):
        import jax.numpy as jnp

        return jnp.sum(-jnp.log(z) + z * data), None


def test_first_order_run_stops_at_a_non_finite_loss_with_the_last_finite_point():
    # Adam's first step is -learning_rate * sign(gradient): 0.5 -> -1.5, where log is NaN.
    out = _firstorder.run(_LogLoss(), np.full(3, 0.5), lambda i: 3.0, 50,
                          learning_rate=2.0)  # fmt: skip
    assert out.nonfinite and "the loss became nan" in out.status
    np.testing.assert_array_equal(out.z, np.full(3, 0.5))  # the last finite-loss point
    assert out.steps == 2 and len(out.history) == 1  # the failing step counted, not logged
    ok = _firstorder.run(_LogLoss(), np.full(3, 0.5), lambda i: 1.0, 200, learning_rate=0.05)
    assert not ok.nonfinite and np.allclose(ok.z, 1.0, atol=0.05)


def test_a_list_of_views_is_drawn_at_random_and_must_share_one_shape():
    cams = [js.Camera.look_at(eye=(0, 0, 3.0 + i)) for i in range(3)]
    pairs = [(c, np.full((4, 4, 4), float(i))) for i, c in enumerate(cams)]
    at, shape = _firstorder.sampler(pairs, seed=3)
    assert shape == (4, 4, 4)
    drawn = {float(at(i)[1][0, 0, 0]) for i in range(30)}
    assert drawn == {0.0, 1.0, 2.0}
    bad, _ = _firstorder.sampler([pairs[0], (cams[1], np.zeros((5, 4, 4)))], seed=0)
    with pytest.raises(ValueError, match="every view must match the first"):
        for i in range(30):
            bad(i)
    with pytest.raises(TypeError, match="camera, target"):
        _firstorder.sampler([cams[0]])
