"""Wavefront OBJ loading: corner formats, de-duplication, triangulation, errors."""

from __future__ import annotations

import codecs
import re
import struct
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


# ---------------------------------------------------------------------------------------
# Encodings, and files that are no OBJ: never read silently as an empty mesh

BOX = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\n"


@pytest.mark.parametrize(
    ("encoding", "bom"),
    [
        ("utf-8", b""),
        ("utf-8", codecs.BOM_UTF8),
        ("utf-16-le", codecs.BOM_UTF16_LE),
        ("utf-16-be", codecs.BOM_UTF16_BE),
        ("utf-32-le", codecs.BOM_UTF32_LE),
        ("utf-32-be", codecs.BOM_UTF32_BE),
        ("utf-16-le", b""),  # no mark: recognized by the zero high bytes of ASCII
        ("utf-16-be", b""),
    ],
)
def test_encodings_by_byte_order_mark(tmp_path, encoding, bom):
    path = tmp_path / "box.obj"
    path.write_bytes(bom + BOX.encode(encoding))
    m = load_obj(path)
    assert m.num_triangles == 2
    np.testing.assert_array_equal(m.positions, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    np.testing.assert_array_equal(m.normals, np.tile([0.0, 0.0, 1.0], (4, 1)))


_STL_RECORD = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)
_GLB_JSON = b'{"asset":{"version":"2.0"}}   '  # padded to a multiple of 4


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        (
            "glb",
            b"glTF"
            + struct.pack("<II", 2, 20 + len(_GLB_JSON))
            + struct.pack("<I", len(_GLB_JSON))
            + b"JSON"
            + _GLB_JSON,
            r"not a Wavefront OBJ file: it looks like a binary glTF \(GLB\) file; read it "
            r"with js\.load_mesh \(the file needs the \.glb extension\)",
        ),
        (  # a binary STL whose header starts with "solid", as some exporters write it
            "stl-binary",
            b"solid exported".ljust(80, b" ") + struct.pack("<I", 2) + _STL_RECORD * 2,
            r"it looks like a binary STL file; read it with js\.load_mesh .*\.stl",
        ),
        (
            "stl-ascii",
            b"solid tri\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0"
            b"\n   vertex 0 1 0\n  endloop\n endfacet\nendsolid tri\n",
            r"\(no v, vt, vn, f, o, g, usemtl or mtllib statement\): it looks like an "
            r"ASCII STL file; read it with js\.load_mesh .*\.stl",
        ),
        (
            "ply-ascii",
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
            r"it looks like a PLY file; read it with js\.load_mesh .*\.ply",
        ),
        (
            "ply-binary",
            b"ply\r\nformat binary_little_endian 1.0\r\nelement vertex 1\r\n"
            b"property float x\r\nend_header\r\n" + struct.pack("<f", 1.0),
            r"it looks like a PLY file",
        ),
        (
            "off",
            b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
            r"it looks like an OFF file; read it with js\.load_mesh .*\.off",
        ),
        (
            "gltf-json",
            b'{\n  "asset": {"version": "2.0"},\n  "meshes": []\n}\n',
            r"it looks like a glTF \(JSON\) file; read it with js\.load_mesh .*\.gltf",
        ),
        (
            "binary",
            bytes(range(256)) * 4,
            r"it looks like binary data, not text",
        ),
        ("empty", b"", r"it is empty \(0 bytes\); export the mesh again"),
        (
            "comments",
            b"# exported by nothing\n\n   \n# the end\n",
            r"it holds only comments and blank lines",
        ),
        (
            "text",
            b"hello world\nthis is no mesh\n",
            r"it is text of another kind, starting 'hello world'",
        ),
    ],
)
def test_a_file_that_is_no_obj_is_refused_and_named(tmp_path, name, content, message):
    path = tmp_path / f"{name}.obj"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=rf"^load_obj: {re.escape(str(path))}: .*{message}"):
        load_obj(path)


@pytest.mark.parametrize(
    ("text", "held"),
    [
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", r"3 vertices \('v'\)"),
        ("v 0 0 0\nv 1 0 0\nl 1 2\n", r"2 vertices \('v'\), 1 lines \('l'\)"),
        ("o points\nv 0 0 0\np 1\np 1\n", r"1 vertices \('v'\), 2 points \('p'\)"),
        ("mtllib scene.mtl\ng nothing\n", r"0 vertices \('v'\)"),
    ],
)
def test_a_file_without_faces_is_refused(tmp_path, text, held):
    path = write(tmp_path, text)
    with pytest.raises(
        ValueError,
        match=rf"^load_obj: {re.escape(str(path))}: no faces \('f' statements\), nothing to "
        rf"draw: the file holds {held}; load_obj reads polygons only",
    ):
        load_obj(path)


# Debian's assimp-testmodels (CI installs it): each OBJ there and what load_obj gives,
# the number of triangles (each polygon of n corners gives n - 2; the counts agree with
# trimesh's) or the start of the ValueError's message after the path.
ASSIMP_MODELS = Path("/usr/share/assimp/models")
ASSIMP_OBJ = {
    "OBJ/WusonOBJ.obj": 3732,
    "OBJ/box.obj": 12,
    "OBJ/box_UTF16BE.obj": 12,  # UTF-16 BE with a byte-order mark
    "OBJ/box_longline.obj": 944,
    "OBJ/box_mat_with_spaces.obj": 12,
    "OBJ/box_without_lineending.obj": 12,
    "OBJ/concave_polygon.obj": 64,
    "OBJ/cube_mtllib_after_g.obj": 12,
    "OBJ/cube_usemtl.obj": 12,
    "OBJ/cube_with_vertexcolors.obj": 12,
    "OBJ/cube_with_vertexcolors_uni.obj": 12,
    "OBJ/empty_mat.obj": 256,
    "OBJ/multiple_spaces.obj": 1,
    "OBJ/number_formats.obj": ":11: bad number '3.1+e2' in 'v' statement",  # "+e" is no float
    "OBJ/point_cloud.obj": ": no faces ('f' statements), nothing to draw: the file holds 3 ver",
    "OBJ/regr01.obj": 2710,
    "OBJ/regr_3429812.obj": 4,
    "OBJ/space_in_material_name.obj": 64,
    "OBJ/spider.obj": 1368,
    "OBJ/testline.obj": ": no faces ('f' statements), nothing to draw: the file holds 8 verti"
    "ces ('v'), 6 lines ('l')",
    "OBJ/testmixed.obj": 12,
    "OBJ/testpoints.obj": ": no faces ('f' statements), nothing to draw: the file holds 8 ver"
    "tices ('v'), 6 points ('p')",
    "invalid/empty.obj": ": not a Wavefront OBJ file (no v, vt, vn, f, o, g, usemtl or mtllib "
    "statement): it is empty (0 bytes)",
    "invalid/malformed.obj": ":23: vertex index 12 in face corner '12' is out of range: 8 def",
    "invalid/malformed2.obj": ":23: a face needs at least 3 vertices, got 0",
}


def _assimp_models() -> Path:
    if not ASSIMP_MODELS.is_dir():
        pytest.skip(f"{ASSIMP_MODELS} is absent (apt-get install assimp-testmodels)")
    return ASSIMP_MODELS


def test_assimp_testmodels_are_all_listed():
    root = _assimp_models()
    found = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.suffix.lower() == ".obj"}
    assert found == set(ASSIMP_OBJ), (
        sorted(found - set(ASSIMP_OBJ)),
        sorted(set(ASSIMP_OBJ) - found),
    )


@pytest.mark.parametrize(("name", "expected"), list(ASSIMP_OBJ.items()))
def test_assimp_testmodels(name, expected):
    path = _assimp_models() / name
    if isinstance(expected, str):
        prefix = "" if expected.startswith(":") and expected[1:2].isdigit() else "load_obj: "
        with pytest.raises(ValueError) as info:
            load_obj(path)
        assert str(info.value).startswith(f"{prefix}{path}{expected}"), str(info.value)
        return
    m = load_obj(path)
    assert m.num_triangles == expected >= 1
    assert m.positions.shape[0] >= 3 and np.isfinite(np.asarray(m.positions)).all()
    assert np.isfinite(np.asarray(m.normals)).all()


def test_assimp_utf16_box_equals_the_utf8_box():
    root = _assimp_models()
    utf16, utf8 = load_obj(root / "OBJ/box_UTF16BE.obj"), load_obj(root / "OBJ/box.obj")
    assert utf16.num_triangles == 12
    np.testing.assert_array_equal(utf16.positions, utf8.positions)
    np.testing.assert_array_equal(utf16.triangles, utf8.triangles)
