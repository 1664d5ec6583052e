"""The flag, sprite, particle and multi-pass effects (`flag`, `spritesheet`, `particles`,
`explosion`, `fog`, `render-to-texture`, `shadow-mapping`, `portal`).

Each effect is compiled once, at 24 x 24: the checks of one effect reuse its compiled
draw (same shader structure, image size, render states and array shapes).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from jaxshade.effects import _assets, _sprites

import jaxshade as js
from jaxshade import effects


SIZE = (24, 24)
NEW_EFFECTS = (
    "explosion",
    "flag",
    "fog",
    "particles",
    "portal",
    "render-to-texture",
    "shadow-mapping",
    "spritesheet",
)


def frame_of(name: str, params=None, time=0.0) -> np.ndarray:
    """One frame of effect `name` at SIZE, the way the command line draws it."""
    fx = effects.get(name)
    mesh = fx.prepare_mesh(fx.default_mesh())
    if hasattr(fx, "render_scene"):
        return np.asarray(fx.render_scene(SIZE, params=params, mesh=mesh, time=time))
    kw = fx.render_kwargs() | {"time": time}
    cam = fx.default_camera(aspect=SIZE[0] / SIZE[1])
    return np.asarray(js.render(fx, mesh, cam, SIZE, params=params, **kw))


def test_new_effects_are_registered():
    names = effects.names()
    assert set(NEW_EFFECTS) <= set(names)
    for name in NEW_EFFECTS:
        fx = effects.get(name)
        assert isinstance(fx, js.Shader) and fx.description
        assert getattr(fx, "animated", False)


@pytest.mark.parametrize("name", NEW_EFFECTS)
def test_effect_renders_without_nan(name):
    img = frame_of(name, time=0.35)
    assert img.shape == (SIZE[1], SIZE[0], 4)
    assert np.isfinite(img).all()
    bg = np.asarray(effects.get(name).render_kwargs().get("background", (0, 0, 0, 1)))
    assert (np.abs(img - bg).max(-1) > 0.02).sum() >= 12  # something was drawn


@pytest.mark.parametrize("name", NEW_EFFECTS)
def test_effect_round_trips_through_a_shader_file(name, tmp_path):
    # After the render above in this file (same worker): the original frame and the
    # loaded shader's reuse its compiled draw. See tests/test_shaderfile.py.
    from test_shaderfile import check_round_trip

    check_round_trip(name, tmp_path)


# -- spritesheet -------------------------------------------------------------------------


def test_sheet_uv_formula_and_wrapping():
    corner = np.array([[-0.5, 0.5], [0.5, -0.5], [0.1, 0.2]])
    for k in range(25):
        col, row = k % 5, k // 5
        want = (np.array([col, row]) + np.stack([0.5 + corner[:, 0], 0.5 - corner[:, 1]], 1)) / 5
        np.testing.assert_allclose(_sprites.sheet_uv(k, corner), want)
        for wrapped in (k + 25, k - 25, k + 250, k + 0.6):
            np.testing.assert_allclose(_sprites.sheet_uv(wrapped, corner), want)
    np.testing.assert_allclose(_sprites.sheet_uv(-1, corner), _sprites.sheet_uv(24, corner))
    np.testing.assert_allclose(
        _sprites.sheet_uv(np.array([1.0, 3.0]), corner[:2]),
        [_sprites.sheet_uv(1, corner[0]), _sprites.sheet_uv(3, corner[1])],
    )


def _uv_sheet(n: int = 512) -> np.ndarray:
    """A sheet whose texel is its own uv: (u, v, 0, 1); linear filtering (and any mip
    level, a box average) reproduces uv exactly away from the outer border."""
    c = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(c, c)
    return np.stack([u, v, np.zeros_like(u), np.ones_like(u)], -1).astype(np.float32)


@pytest.mark.parametrize("frame", [0, 5, 7, 10, 12.7, 15, 20, 24, 25, -1, 31, -26, 1e4 + 3])
def test_spritesheet_samples_the_frame_sub_rectangle(frame):
    fx = _sprites.Spritesheet(texture=_uv_sheet())
    img = np.asarray(fx.render_scene(SIZE, params={"frame": frame}, time=0.7))
    bg = np.asarray(fx.render_kwargs()["background"])
    # the billboard faces the camera at distance 1.6 (fov 45): corner = ndc * 1.6 / t
    t = 1.0 / math.tan(math.radians(22.5))
    x = (np.arange(SIZE[0]) + 0.5) / SIZE[0] * 2 - 1
    y = 1 - (np.arange(SIZE[1]) + 0.5) / SIZE[1] * 2
    cx, cy = np.meshgrid(x * 1.6 / t, y * 1.6 / t)
    corner = np.stack([cx, cy], -1)
    want = _sprites.sheet_uv(frame, corner)
    ok = (np.abs(corner) < 0.47).all(-1) & (want > 0.02).all(-1) & (want < 0.98).all(-1)
    assert ok.sum() >= 100
    # additive (SRC_ALPHA | ONE) over the background, alpha 1: rgb = uv + background
    np.testing.assert_allclose(img[ok][:, :2] - bg[:2], want[ok], rtol=0, atol=2e-4)
    outside = (np.abs(corner) > 0.53).any(-1)
    np.testing.assert_allclose(img[outside], np.broadcast_to(bg, img[outside].shape), atol=1e-6)


# -- flag --------------------------------------------------------------------------------


def test_flag_stripes_are_blue_white_red_in_thirds_of_u():
    fx = effects.get("flag")
    # flat (no waves) and unlit (ambient 1): each pixel shows its stripe's colour exactly
    img = frame_of("flag", params={"amplitude": (0.0, 0.0, 0.0), "ambient": 1.0}, time=0.35)
    cam = fx.default_camera()
    m = np.asarray(cam.world_to_clip(), np.float64)
    want = {-1.0: fx.BLUE, 0.0: fx.WHITE, 1.0: fx.RED}  # x = -1, 0, 1: u = 1/6, 1/2, 5/6
    for xw, rgb in want.items():
        for yw in (-0.5, 0.0, 0.5):
            c = m @ np.array([xw, yw, 0.0, 1.0])
            col = int((c[0] / c[3] + 1) / 2 * SIZE[0])
            row = int((1 - c[1] / c[3]) / 2 * SIZE[1])
            np.testing.assert_allclose(img[row, col, :3], rgb, atol=1e-6)


def test_flag_is_held_at_the_pole_and_waves_elsewhere():
    fx = effects.get("flag")
    mesh = fx.default_mesh()
    out = js.evaluate_vertices(fx, mesh, fx.default_camera(), time=0.8)
    clip = np.asarray(out["position"])
    flat = (
        np.asarray(fx.default_camera().world_to_clip())
        @ np.concatenate([np.asarray(mesh.positions), np.ones((mesh.num_vertices, 1))], 1).T
    )
    moved = np.abs(clip - flat.T).max(-1)
    pole = np.asarray(mesh.positions)[:, 0] <= -1.5 + 1e-6
    assert moved[pole].max() < 1e-5 and moved[~pole].max() > 0.05


# -- particles ---------------------------------------------------------------------------


def test_sort_back_to_front_orders_quads_by_view_depth():
    mesh = _sprites.particle_mesh([[0.0, 0.0, 0.0], [0.3, 0.0, -2.0], [0.0, 0.2, 1.0]])
    cam = js.Camera.look_at(eye=(0.0, 0.0, 5.0))
    tri = np.asarray(_sprites.sort_back_to_front(mesh, cam).triangles).reshape(3, 2, 3)
    quads = tri[:, 0, 0] // 4
    assert list(quads) == [1, 0, 2]  # view z: -7 (farthest), -5, -4
    np.testing.assert_array_equal(tri, np.asarray(mesh.triangles).reshape(3, 2, 3)[[1, 0, 2]])
    # moving centres re-sort
    centres = jnp.asarray([[0.0, 0.0, -3.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    tri = np.asarray(_sprites.sort_back_to_front(mesh, cam, centres).triangles)
    assert list(tri.reshape(3, 2, 3)[:, 0, 0] // 4) == [0, 2, 1]


def test_sorted_alpha_particles_do_not_depend_on_the_mesh_order():
    fx = effects.get("particles")
    mesh = fx.default_mesh()
    cam = fx.default_camera()
    n = mesh.num_triangles // 2
    rev = mesh.replace(triangles=np.asarray(mesh.triangles).reshape(n, 2, 3)[::-1].reshape(-1, 3))
    kw = fx.render_kwargs()

    def draw(shader, m):
        passes = shader.passes(m, cam, time=0.35)
        return np.asarray(
            js.render_passes(passes, SIZE, kw["background"], kw["textures"], time=0.35)
        )

    a, b = draw(fx, mesh), draw(fx, rev)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a, frame_of("particles", time=0.35), rtol=0, atol=1e-6)
    unsorted = effects.get("particles", sort=False)
    assert np.abs(draw(unsorted, mesh) - draw(unsorted, rev)).max() > 1e-3  # order matters


def test_particle_mesh_layout_follows_minko_billboards():
    mesh = _sprites.billboards(2)
    np.testing.assert_array_equal(
        np.asarray(mesh.positions)[:4, :2], [[-0.5, 0.5], [0.5, 0.5], [0.5, -0.5], [-0.5, -0.5]]
    )
    np.testing.assert_array_equal(
        np.asarray(mesh.triangles), [[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]]
    )
    np.testing.assert_array_equal(np.asarray(mesh.attributes["ID"])[:, 0], [0] * 4 + [1] * 4)


# -- the explosion asset -----------------------------------------------------------------


def test_explosion_asset_is_512_square_and_regenerates_deterministically():
    stored = np.asarray(js.load_image(_assets.EXPLOSION_PATH))
    assert stored.shape == (512, 512, 4)
    a = _assets.explosion_spritesheet()
    np.testing.assert_array_equal(a, _assets.explosion_spritesheet())
    diff = np.abs(_assets.to_uint8(a).astype(int) - np.round(stored * 255).astype(int))
    assert diff.max() <= 1 and (diff == 0).mean() > 0.999
    # 25 frames (102.4 px each), each windowed to alpha 0 at its border; the fire fades
    edges = np.floor(np.arange(6) * 512 / 5).astype(int)
    alpha = a[..., 3]
    assert alpha[edges[1:-1]].max() < 0.02 and alpha[:, edges[1:-1]].max() < 0.02
    sums = [
        alpha[edges[r] : edges[r + 1], edges[c] : edges[c + 1]].sum()
        for r in range(5)
        for c in range(5)
    ]
    assert max(sums[:8]) > 5 * sums[24] and min(sums) > 0


def test_animate_particles_equals_frame_by_frame_renders():
    """`js.animate` of a blended particle effect (frames through `lax.map`, see
    `sequential_frames`) gives the frames `render_scene` gives one at a time. The default
    explosion at SIZE: its frames reuse the draw test_effect_renders_without_nan compiled
    (time is an input), so only the animation's `lax.map` compiles here."""
    fx = effects.get("explosion")
    mesh = fx.prepare_mesh(fx.default_mesh())
    assert fx.sequential_frames
    frames = js.animate(fx, mesh, size=SIZE, frames=3, fps=5.0, batch=3, progress=False)
    for i, t in enumerate((0.0, 0.2, 0.4)):
        want = np.asarray(fx.render_scene(SIZE, mesh=mesh, time=t))
        np.testing.assert_allclose(frames[i], want, atol=1e-5)
    assert np.abs(frames[0] - frames[2]).max() > 1e-2  # the explosion moves


def test_scene_helpers_run_in_numpy_when_concrete_and_trace_when_not():
    """The multi-pass scenes' matrices and merged meshes are NumPy for concrete inputs
    (each jax.numpy op would compile an XLA program of its own before the first frame)
    and traceable otherwise, with the same values."""
    import jax
    from jaxshade.effects._rtt import merge_meshes, rotation, translation
    from jaxshade.effects._shadows import light_camera, spun_direction

    axis, angle = np.array([0.3, 1.0, 0.2]), 0.7
    r = rotation(axis, angle)
    assert isinstance(r, np.ndarray) and r.dtype == np.float32 and r.shape == (4, 4)
    np.testing.assert_allclose(r[:3, :3] @ r[:3, :3].T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(r[:3, :3] @ axis, axis, atol=1e-6)  # the axis is fixed
    about_y = rotation((0.0, 2.0, 0.0), angle)[:3, :3]  # x -> (cos, 0, -sin), right-handed
    np.testing.assert_allclose(about_y @ [1.0, 0.0, 0.0], [math.cos(angle), 0.0,
                               -math.sin(angle)], atol=1e-6)  # fmt: skip
    m = translation((1.0, -2.0, 0.5), 3.0) @ r
    p = np.array([0.2, 0.4, -0.1], np.float32)
    np.testing.assert_allclose((m @ np.append(p, 1.0))[:3], 3.0 * r[:3, :3] @ p + [1, -2, 0.5],
                               rtol=1e-6)  # fmt: skip
    cube = js.meshes.cube(1.0)
    merged = merge_meshes([(cube, m, (1.0, 0.0, 0.0))])
    assert isinstance(merged.positions, np.ndarray) and isinstance(merged.normals, np.ndarray)

    def traced(a):
        mesh = merge_meshes([(cube, translation((1.0, -2.0, 0.5), 3.0) @ rotation(axis, a),
                              (1.0, 0.0, 0.0))])  # fmt: skip
        return mesh.positions, mesh.normals, spun_direction((1.0, 0.5, 0.0), 2.0, a)

    pos, nrm, light = jax.jit(traced)(angle)
    np.testing.assert_allclose(pos, merged.positions, atol=1e-5)
    np.testing.assert_allclose(nrm, merged.normals, atol=1e-5)
    concrete = spun_direction((1.0, 0.5, 0.0), 2.0, angle)
    assert isinstance(concrete, np.ndarray)
    np.testing.assert_allclose(light, concrete, atol=1e-6)
    cam = light_camera(concrete)
    assert isinstance(cam.eye, jax.Array)  # a Camera holds JAX arrays either way
    np.testing.assert_allclose(jax.jit(lambda d: light_camera(d).eye)(concrete), cam.eye,
                               atol=1e-4)  # fmt: skip
