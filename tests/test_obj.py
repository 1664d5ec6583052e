"""Wavefront OBJ loading: corner formats, de-duplication, triangulation, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import jaxshade.meshes as meshes
from jaxshade._mesh import Mesh
from jaxshade._obj import load_obj


def write(tmp_path: Path, text: str, name: str = "model.obj") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def save_obj(mesh: Mesh, path: Path) -> None:
    """Write positions, uvs (OBJ's v up) and normals, faces as v/vt/vn."""
    assert mesh.uvs is not None and mesh.normals is not None
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions]
    lines += [f"vt {u:.9g} {1 - v:.9g}" for u, v in mesh.uvs]
    lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.normals]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in t) for t in mesh.triangles]
    path.write_text("\n".join(lines) + "\n")


def test_round_trip(tmp_path):
    original = meshes.cube()
    path = tmp_path / "cube.obj"
    save_obj(original, path)
    loaded = load_obj(path)
    assert (loaded.num_vertices, loaded.num_triangles) == (24, 12)
    # vertices are numbered in order of first use by a face: compare corner by corner
    for name in ("XYZ", "UV", "NORMAL"):
        np.testing.assert_allclose(
            loaded.component(name)[loaded.triangles],
            original.component(name)[original.triangles],
            atol=1e-6,
        )
    assert load_obj(str(path)).num_triangles == 12  # str paths too


QUAD_WITH_EXTRAS = """\
# a unit square as one quad, with statements that are ignored
mtllib square.mtl
o square
g group
s 1
usemtl red
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 2
f 1/1/1 2/2/1 3/3/1 4/4/1   # fan-triangulated
l 1 2
"""


def test_quad_is_fan_triangulated(tmp_path):
    m = load_obj(write(tmp_path, QUAD_WITH_EXTRAS))
    np.testing.assert_array_equal(m.triangles, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(m.positions, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    # OBJ's v = 0 is the bottom; ours is the top
    np.testing.assert_array_equal(m.uvs, [[0, 1], [1, 1], [1, 0], [0, 0]])
    np.testing.assert_array_equal(m.normals, np.tile([0, 0, 1], (4, 1)))  # normalized


def test_negative_indices_and_corner_forms(tmp_path):
    text = """\
v 0 0 0
v 1 0 0
v 0 1 0
vt 0.5 0.25
f -3 -2 -1
v 0 0 1
f 1/1 2/1 4/1
vn 0 -1 0
f 1//1 4//-1 2//1
f -4/-1/-1 -3/1/1 -1/1/1
"""
    m = load_obj(write(tmp_path, text))
    assert m.num_triangles == 4
    corners = m.positions[m.triangles]
    np.testing.assert_array_equal(corners[0], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(corners[1], [[0, 0, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(corners[3], corners[1])
    # one vertex per unique (v, vt, vn) triple; each face above uses 3 new triples
    assert m.num_vertices == 3 + 3 + 3 + 3
    assert m.uvs is not None
    np.testing.assert_allclose(m.uvs[m.triangles[1]], [[0.5, 0.75]] * 3)
    np.testing.assert_allclose(m.uvs[m.triangles[0]], 0.0)  # corners without vt


def test_shared_corners_are_deduplicated(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n"
    m = load_obj(write(tmp_path, text))
    assert m.num_vertices == 4 and m.uvs is None
    np.testing.assert_allclose(m.component("NORMAL"), np.tile([0, 0, 1], (4, 1)), atol=1e-6)


def test_missing_normals_are_smooth(tmp_path):
    sphere = meshes.icosphere(2)
    lines = [f"v {x} {y} {z}" for x, y, z in sphere.positions]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in sphere.triangles]
    m = load_obj(write(tmp_path, "\n".join(lines)))
    assert m.normals is not None
    assert sphere.normals is not None
    cosines = np.einsum("tij,tij->ti", m.normals[m.triangles], sphere.normals[sphere.triangles])
    np.testing.assert_allclose(cosines, 1.0, atol=1e-3)


def test_vertex_colors_and_continuation(tmp_path):
    text = "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0\nf 1 2 \\\n 3\n"
    m = load_obj(write(tmp_path, text))
    np.testing.assert_array_equal(m.component("RGB"), [[1, 0, 0], [0, 1, 0], [1, 1, 1]])


def test_missing_file(tmp_path):
    path = tmp_path / "nope.obj"
    with pytest.raises(FileNotFoundError, match=r"load_obj: no such file: .*nope\.obj"):
        load_obj(path)


@pytest.mark.parametrize(
    ("bad_line", "message"),
    [
        ("v 1 2 x", r"bad number 'x' in 'v' statement"),
        ("v 1 2", r"'v' needs 3 numbers \(x y z\), 4 \(x y z w\) or 6 .*got 2"),
        ("vt", r"'vt' needs 1 to 3 numbers"),
        ("vn 0 1", r"'vn' needs 3 numbers \(x y z\), got 2"),
        ("vn 0 1 nan", r"bad number 'nan' in 'vn' statement"),
        ("f 1 2", r"a face needs at least 3 vertices, got 2"),
        ("f 1 2 9", r"vertex index 9 in face corner '9' is out of range: 3 defined so far"),
        ("f 1 2 -4", r"vertex index -4 .* out of range: 3 defined so far"),
        ("f 1 2 0", r"vertex index 0 in face corner '0' \(OBJ indices start at 1\)"),
        ("f 1 2 3/1", r"texture coordinate index 1 in face corner '3/1' is out of range: 0"),
        ("f 1 2 3//2", r"normal index 2 in face corner '3//2' is out of range: 0 defined"),
        ("f 1 2 a", r"bad vertex index 'a' in face corner 'a'"),
        ("f 1 2 3/x", r"bad texture coordinate index 'x' in face corner '3/x'"),
        ("f 1 2 3/1/1/1", r"bad face corner '3/1/1/1'"),
        ("f 1 2 /1", r"bad face corner '/1'"),
    ],
)
def test_malformed_lines_report_path_and_line(tmp_path, bad_line, message):
    text = f"# header\nv 0 0 0\nv 1 0 0\n\nv 0 1 0\n{bad_line}\nf 1 2 3\n"
    path = write(tmp_path, text)
    with pytest.raises(ValueError, match=rf"^{path}:6: {message}"):
        load_obj(path)
