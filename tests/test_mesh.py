"""Mesh validation, components, derived meshes, pytree behaviour and the built-in meshes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxshade.meshes as meshes
from jaxshade._mesh import Mesh, vertex_normals


# -- helpers ----------------------------------------------------------------------------


def signed_volume(mesh: Mesh) -> float:
    """Volume enclosed by the triangles (positive when they face outwards)."""
    p = np.asarray(mesh.positions, np.float64)[mesh.triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6)


def face_normals(mesh: Mesh) -> np.ndarray:
    """(T, 3) unnormalized face normals, following the winding."""
    p = np.asarray(mesh.positions, np.float64)[mesh.triangles]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def welded_directed_edges(mesh: Mesh) -> np.ndarray:
    """(3T, 2) directed edges with coincident vertices merged."""
    keys = np.round(np.asarray(mesh.positions) * 1e5).astype(np.int64)
    _, weld = np.unique(keys, axis=0, return_inverse=True)
    t = weld.reshape(-1)[mesh.triangles]
    return np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])


def cube_mesh() -> Mesh:
    """8-vertex cube with shared corners."""
    p = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    tri = [[f[0], f[1], f[2]] for f in faces] + [[f[0], f[2], f[3]] for f in faces]
    return Mesh(p, np.array(tri))


ALL = meshes.names()
CLOSED = ["cube", "uv_sphere", "icosphere", "torus"]


# -- construction and validation --------------------------------------------------------


def test_stores_float32_and_int32_copies():
    p = np.zeros((3, 3), np.float64)
    m = Mesh(p, [[0, 1, 2]], uvs=np.zeros((3, 2)), attributes={"w": np.arange(3)})
    assert m.positions.dtype == np.float32 and m.triangles.dtype == np.int32
    assert m.uvs is not None and m.uvs.dtype == np.float32
    assert m.attributes["w"].shape == (3, 1)
    p[0, 0] = 5.0
    assert m.positions[0, 0] == 0.0
    with pytest.raises(ValueError):
        m.positions[0, 0] = 1.0  # read-only
    assert (m.num_vertices, m.num_triangles) == (3, 1)


def test_two_dimensional_positions_are_padded():
    m = Mesh([[0, 0.5], [-0.5, -0.5], [0.5, -0.5]], [[0, 1, 2]])
    assert m.positions.shape == (3, 3)
    np.testing.assert_array_equal(m.positions[:, 2], 0)
    np.testing.assert_array_equal(m.component("XY"), [[0, 0.5], [-0.5, -0.5], [0.5, -0.5]])


def test_empty_meshes_are_allowed():
    m = Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    assert m.positions.shape == (0, 3) and m.triangles.shape == (0, 3)
    m = Mesh(np.zeros((4, 3)), [])
    assert m.num_triangles == 0 and m.triangles.dtype == np.int32
    assert m.with_normals().normals is not None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"normals": np.zeros((8, 2))},
            r"Mesh: `normals` must have shape \(V, 3\) = \(8, 3\) to match `positions`, "
            r"got \(8, 2\)",
        ),
        ({"normals": np.zeros((7, 3))}, r"`normals` .* = \(8, 3\) .*got \(7, 3\)"),
        ({"uvs": np.zeros((8, 3))}, r"`uvs` must have shape \(V, 2\) = \(8, 2\) .*got \(8, 3\)"),
        (
            {"colors": np.zeros((8, 5))},
            r"`colors` must have shape \(V, 3\) or \(V, 4\) = \(8, 3\) or \(8, 4\) .*"
            r"got \(8, 5\)",
        ),
        (
            {"attributes": {"w": np.zeros((8, 5))}},
            r"attribute `w` must have shape \(V,\) or \(V, k\) with 1 <= k <= 4, V = 8 .*"
            r"got \(8, 5\)",
        ),
        ({"attributes": {"w": np.zeros((3, 2))}}, r"attribute `w` .*V = 8.*got \(3, 2\)"),
        ({"attributes": {"UV": np.zeros((8, 2))}}, r"attribute name 'UV' collides"),
        ({"attributes": {"XYZ": np.zeros((8, 3))}}, r"collides with a built-in component"),
        ({"attributes": [np.zeros((8, 2))]}, r"`attributes` must be a dict"),
        ({"normals": [["a", "b", "c"]] * 8}, r"`normals` must hold real numbers"),
    ],
)
def test_per_vertex_validation(kwargs, message):
    base = cube_mesh()
    with pytest.raises(ValueError, match=message):
        Mesh(base.positions, base.triangles, **kwargs)


@pytest.mark.parametrize(
    ("positions", "triangles", "message"),
    [
        (np.zeros((4,)), [[0, 1, 2]], r"`positions` must have shape \(V, 3\) or \(V, 2\), got"),
        (np.zeros((4, 4)), [[0, 1, 2]], r"`positions` .* got \(4, 4\)"),
        (np.zeros((4, 3)), [[0.0, 1.0, 2.0]], r"`triangles` must have an integer dtype, got"),
        (np.zeros((4, 3)), [[True, False, True]], r"`triangles` must have an integer dtype"),
        (np.zeros((4, 3)), [[0, 1, 2, 3]], r"`triangles` must have shape \(T, 3\), got \(1, 4\)"),
        (np.zeros((4, 3)), [0, 1, 2], r"`triangles` must have shape \(T, 3\), got \(3,\)"),
        (
            np.zeros((4, 3)),
            [[0, 1, 2], [1, 2, 4]],
            r"`triangles` index 4 \(triangle 1\) is out of range \[0, V\) with V = 4",
        ),
        (np.zeros((4, 3)), [[0, -1, 2]], r"index -1 \(triangle 0\) is out of range"),
    ],
)
def test_positions_and_triangles_validation(positions, triangles, message):
    with pytest.raises(ValueError, match=message):
        Mesh(positions, triangles)


# -- components -------------------------------------------------------------------------


def test_components_and_rgba():
    tri = meshes.triangle()
    assert tri.components() == {"XYZ": 3, "XY": 2, "NORMAL": 3, "UV": 2, "RGB": 3, "RGBA": 4}
    np.testing.assert_array_equal(tri.component("RGB"), np.eye(3))
    rgba = tri.component("RGBA")
    assert rgba.shape == (3, 4) and rgba.dtype == np.float32
    np.testing.assert_array_equal(rgba[:, 3], 1.0)
    four = tri.replace(colors=np.full((3, 4), 0.5))
    np.testing.assert_array_equal(four.component("RGBA"), 0.5)
    np.testing.assert_array_equal(four.component("RGB"), 0.5)


def test_custom_attribute_component():
    m = cube_mesh().with_attributes(w1_w2_w3=np.ones((8, 3)), id=np.arange(8.0))
    assert m.components()["w1_w2_w3"] == 3 and m.components()["id"] == 1
    assert m.component("id").shape == (8, 1)
    assert list(m.attributes) == ["id", "w1_w2_w3"]


def test_missing_component_lists_available():
    with pytest.raises(ValueError, match=r"no component 'UV'; available: XYZ, XY$"):
        cube_mesh().component("UV")
    with pytest.raises(ValueError, match=r"no component 'foo'"):
        meshes.cube().component("foo")


def test_replace_rejects_unknown_fields():
    with pytest.raises(ValueError, match=r"Mesh.replace: unknown field\(s\) position"):
        cube_mesh().replace(position=np.zeros((8, 3)))


# -- derived meshes ---------------------------------------------------------------------


def test_with_normals_area_weighted():
    m = cube_mesh().with_normals()
    assert m.normals is not None
    corner = np.array([-1.0, -1.0, -1.0]) / np.sqrt(3)
    np.testing.assert_allclose(m.normals[0], corner, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, rtol=1e-6)
    # an unused vertex gets the documented (0, 0, 1) fallback, never NaN
    lone = Mesh(np.zeros((4, 3)) + np.eye(4, 3), [[0, 1, 2]]).with_normals()
    assert lone.normals is not None
    np.testing.assert_allclose(lone.normals[3], [0, 0, 1])


def test_vertex_normals_jax_matches_numpy():
    m = meshes.icosphere(1)
    n_np = vertex_normals(m.positions, m.triangles)
    n_jax = vertex_normals(jnp.asarray(m.positions), jnp.asarray(m.triangles))
    np.testing.assert_allclose(np.asarray(n_jax), n_np, atol=1e-5)


def test_deindexed():
    m = meshes.cube().with_attributes(w=np.arange(24.0))
    d = m.deindexed()
    assert d.num_vertices == 3 * m.num_triangles and d.num_triangles == m.num_triangles
    np.testing.assert_array_equal(d.triangles.reshape(-1), np.arange(36))
    np.testing.assert_array_equal(d.positions, m.positions[m.triangles.reshape(-1)])
    assert d.normals is not None and d.uvs is not None and m.normals is not None
    np.testing.assert_array_equal(d.normals, m.normals[m.triangles.reshape(-1)])
    np.testing.assert_array_equal(d.attributes["w"][:, 0], m.triangles.reshape(-1))


def test_transformed():
    m = meshes.cube()
    scale_shift = np.diag([2.0, 1.0, 1.0, 1.0])
    scale_shift[:3, 3] = [1.0, 2.0, 3.0]
    t = m.transformed(scale_shift)
    np.testing.assert_allclose(t.positions, m.positions * [2, 1, 1] + [1, 2, 3], atol=1e-6)
    # axis-aligned normals are unchanged by a scale
    np.testing.assert_allclose(t.component("NORMAL"), m.component("NORMAL"), atol=1e-6)
    mirrored = m.transformed(np.diag([-1.0, 1.0, 1.0, 1.0]))
    assert signed_volume(mirrored) > 0
    with pytest.raises(ValueError, match=r"`matrix` must have shape \(4, 4\), got \(3, 3\)"):
        m.transformed(np.eye(3))


# -- pytree -----------------------------------------------------------------------------


def test_pytree_round_trip():
    m = meshes.triangle().with_attributes(w=np.ones(3), b=np.zeros((3, 2)))
    leaves, treedef = jax.tree_util.tree_flatten(m)
    assert len(leaves) == 2 + 3 + 2  # positions, triangles, normals/uvs/colors, attributes
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert isinstance(back, Mesh)
    assert back.components() == m.components()
    for name in m.components():
        np.testing.assert_array_equal(back.component(name), m.component(name))
    np.testing.assert_array_equal(back.triangles, m.triangles)
    # meshes without optional arrays have fewer leaves and a different treedef
    bare = Mesh(m.positions, m.triangles)
    assert len(jax.tree_util.tree_leaves(bare)) == 2
    assert jax.tree_util.tree_structure(bare) != treedef


def test_pytree_through_jit_and_tree_map():
    m = meshes.icosphere(1)
    doubled = jax.tree_util.tree_map(lambda a: a * 2, m)
    np.testing.assert_array_equal(doubled.positions, m.positions * 2)
    out = jax.jit(lambda mesh: mesh.replace(positions=mesh.positions + 1.0))(m)
    assert isinstance(out, Mesh)
    np.testing.assert_allclose(np.asarray(out.positions), m.positions + 1.0)


def test_equinox_partition_and_combine_keep_the_structure():
    """Filtered trees put None in the slots they leave out; the node still rebuilds."""
    import equinox as eqx

    m = meshes.icosphere(1)
    dyn, static = eqx.partition(m, lambda x: x is m.positions)
    assert dyn.triangles is None and dyn.normals is None and dyn.positions is m.positions
    back = eqx.combine(dyn, static)
    assert back.components() == m.components()
    np.testing.assert_array_equal(back.triangles, m.triangles)
    g = jax.grad(lambda d: jnp.sum(eqx.combine(d, static).positions ** 2))(dyn)
    np.testing.assert_allclose(np.asarray(g.positions), 2 * m.positions, rtol=1e-6)
    assert g.normals is None


def test_grad_with_respect_to_positions():
    m = meshes.icosphere(1)

    def loss(mesh: Mesh) -> jax.Array:
        return jnp.sum(mesh.positions**2)

    g = jax.grad(loss, allow_int=True)(m)
    assert isinstance(g, Mesh)
    np.testing.assert_allclose(np.asarray(g.positions), 2 * m.positions, rtol=1e-6)
    g_pos = jax.grad(lambda p: loss(m.replace(positions=p)))(jnp.asarray(m.positions))
    np.testing.assert_allclose(np.asarray(g_pos), 2 * m.positions, rtol=1e-6)


def test_traced_inputs_are_kept_and_shape_checked():
    m = meshes.cube()

    def f(p):
        mesh = Mesh(p, m.triangles, normals=m.normals)
        assert not isinstance(mesh.positions, np.ndarray)  # the tracer is kept
        return jnp.sum(mesh.with_normals().component("NORMAL") * p)

    assert np.isfinite(float(jax.jit(f)(jnp.asarray(m.positions))))
    with pytest.raises(ValueError, match=r"`normals` must have shape \(V, 3\) = \(24, 3\)"):
        jax.jit(lambda n: Mesh(m.positions, m.triangles, normals=n).positions)(jnp.zeros((24, 2)))
    with pytest.raises(ValueError, match=r"`triangles` must have an integer dtype"):
        Mesh(m.positions, jnp.zeros((2, 3)))


# -- built-in meshes --------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_builtin_mesh_invariants(name):
    m = meshes.get(name)
    assert m.normals is not None and m.uvs is not None
    assert m.positions.dtype == np.float32 and m.triangles.dtype == np.int32
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-5)
    assert m.uvs.min() >= 0.0 and m.uvs.max() <= 1.0
    assert np.all(np.isfinite(m.positions)) and np.all(np.isfinite(m.normals))
    # normals agree with the winding of every triangle
    agree = np.einsum("ij,ij->i", face_normals(m), m.normals[m.triangles].mean(axis=1))
    assert np.all(agree > 0)
    # consistent winding: no directed edge is used twice (seams welded for the check)
    _, counts = np.unique(welded_directed_edges(m), axis=0, return_counts=True)
    assert counts.max() == 1
    # no degenerate triangle, every vertex used
    assert np.all(np.linalg.norm(face_normals(m), axis=1) > 0)
    assert np.array_equal(np.unique(m.triangles), np.arange(m.num_vertices))


@pytest.mark.parametrize("name", CLOSED + ["teapot"])
def test_closed_meshes_face_outwards(name):
    assert signed_volume(meshes.get(name)) > 0


def test_closed_meshes_are_watertight():
    for name in CLOSED:
        edges = welded_directed_edges(meshes.get(name))
        forward = {tuple(e) for e in edges}
        assert all((b, a) in forward for a, b in forward), name


def test_triangle():
    m = meshes.triangle()
    np.testing.assert_array_equal(m.positions, [[0, 0.5, 0], [-0.5, -0.5, 0], [0.5, -0.5, 0]])
    np.testing.assert_array_equal(m.component("RGB"), np.eye(3))
    assert face_normals(m)[0, 2] > 0


def test_quad_uv_corners():
    m = meshes.quad(2.0)
    assert m.uvs is not None
    for p, uv in zip(m.positions, m.uvs, strict=True):
        np.testing.assert_allclose(uv, [(p[0] + 1) / 2, (1 - p[1]) / 2])
    top_left = np.argmin(np.linalg.norm(m.uvs, axis=1))
    np.testing.assert_allclose(m.positions[top_left], [-1, 1, 0])


def test_plane_counts_and_uvs():
    m = meshes.plane(4, 3, size=(4.0, 3.0))
    assert (m.num_vertices, m.num_triangles) == (20, 24)
    assert m.uvs is not None
    np.testing.assert_allclose(m.uvs[:, 0], (m.positions[:, 0] + 2) / 4, atol=1e-6)
    np.testing.assert_allclose(m.uvs[:, 1], (1.5 - m.positions[:, 1]) / 3, atol=1e-6)
    assert np.all(face_normals(m)[:, 2] > 0)
    np.testing.assert_allclose(meshes.plane(2, 2, size=3.0).positions.max(0), [1.5, 1.5, 0])


def test_cube():
    m = meshes.cube(2.0)
    assert (m.num_vertices, m.num_triangles) == (24, 12)
    np.testing.assert_allclose(np.abs(m.positions), 1.0)
    np.testing.assert_allclose(signed_volume(m), 8.0, rtol=1e-6)
    assert m.normals is not None
    np.testing.assert_allclose((m.positions * m.normals).sum(1), 1.0)  # flat normals


def test_spheres():
    s = meshes.uv_sphere(rings=8, segments=12, radius=2.0)
    assert s.num_triangles == 2 * 12 * (8 - 1)
    np.testing.assert_allclose(np.linalg.norm(s.positions, axis=1), 2.0, rtol=1e-6)
    np.testing.assert_allclose(s.component("NORMAL"), s.positions / 2.0, atol=1e-6)
    for n in range(4):
        ico = meshes.icosphere(n, radius=0.5)
        assert ico.num_triangles == 20 * 4**n
        assert ico.num_vertices == 10 * 4**n + 2  # Euler: no duplicated vertex
        assert len(np.unique(ico.positions, axis=0)) == ico.num_vertices
        np.testing.assert_allclose(ico.component("NORMAL"), ico.positions / 0.5, atol=1e-6)
    assert abs(signed_volume(meshes.icosphere(4)) - 4 / 3 * np.pi) < 0.02


def test_torus():
    m = meshes.torus(major=1.0, minor=0.25, rings=24, segments=12)
    assert (m.num_vertices, m.num_triangles) == (25 * 13, 2 * 24 * 12)
    np.testing.assert_allclose(signed_volume(m), 2 * np.pi**2 * 0.25**2, rtol=0.1)
    np.testing.assert_allclose(m.positions[:, 2].max(), 0.25, rtol=1e-6)


def test_teapot():
    m = meshes.teapot(6)
    assert m.num_triangles == 32 * 2 * 36 - 8 * 6  # minus the pole triangles
    np.testing.assert_allclose(np.linalg.norm(m.positions, axis=1).max(), 1.0, rtol=1e-6)
    lo, hi = m.positions.min(0), m.positions.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
    extent = (hi - lo) / (hi - lo)[0]  # x: handle -3 to spout tip 3.525; y: 0 to 3.15 (knob)
    np.testing.assert_allclose(extent, [1.0, 3.15 / 6.525, 4.0 / 6.525], atol=0.01)
    top = np.argmax(m.positions[:, 1])
    assert m.normals is not None
    assert m.normals[top, 1] > 0.99  # the knob's pole normal points up
    assert m.normals[np.argmin(m.positions[:, 1]), 1] < -0.99
    coarse = meshes.teapot(1)  # the spout tip's corners are collinear: those quads vanish
    assert coarse.num_triangles == 32 * 2 - 8 - 4
    assert coarse.normals is not None and np.all(np.isfinite(coarse.normals))
    assert np.all(np.linalg.norm(face_normals(coarse), axis=1) > 0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: meshes.plane(0, 2), r"meshes.plane: `nx` must be an integer >= 1, got 0"),
        (lambda: meshes.plane(2, 1.5), r"`ny` must be an integer >= 1, got 1.5"),  # type: ignore[arg-type]
        (lambda: meshes.plane(2, 2, size=(1, 2, 3)), r"`size` must be a number or"),  # type: ignore[arg-type]
        (lambda: meshes.plane(2, 2, size=-1), r"`size` must be a positive number"),
        (lambda: meshes.quad(0), r"meshes.quad: `size` must be a positive number, got 0"),
        (lambda: meshes.cube("big"), r"meshes.cube: `size` must be a positive number"),  # type: ignore[arg-type]
        (lambda: meshes.icosphere(9), r"`subdivisions` must be an integer in \[0, 8\], got 9"),
        (lambda: meshes.icosphere(-1), r"`subdivisions` must be an integer in \[0, 8\]"),
        (lambda: meshes.icosphere(True), r"`subdivisions` must be an integer"),
        (lambda: meshes.uv_sphere(rings=1), r"`rings` must be an integer >= 2, got 1"),
        (lambda: meshes.uv_sphere(segments=2), r"`segments` must be an integer >= 3"),
        (lambda: meshes.uv_sphere(radius=0), r"`radius` must be a positive number"),
        (lambda: meshes.torus(0.3, 0.5), r"`major` \(0.3\) must exceed `minor` \(0.5\)"),
        (lambda: meshes.torus(rings=2), r"meshes.torus: `rings` must be an integer >= 3"),
        (lambda: meshes.teapot(0), r"`tessellation` must be an integer in \[1, 64\], got 0"),
    ],
)
def test_builder_argument_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_names_and_get():
    assert meshes.names() == [
        "triangle", "quad", "plane", "cube", "uv_sphere", "icosphere", "torus", "teapot"
    ]  # fmt: skip
    assert meshes.get("icosphere", subdivisions=1).num_triangles == 80
    assert meshes.get("uv-sphere", rings=4).num_triangles == 2 * 32 * 3
    with pytest.raises(ValueError, match=r"unknown mesh 'bunny'; valid names: triangle, quad"):
        meshes.get("bunny")
