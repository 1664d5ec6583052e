"""js.load_mesh: glTF/GLB, PLY, STL, OFF and OBJ, each compared with trimesh's reading."""

import glob
import importlib.util
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

import jaxshade as js
from jaxshade._cli import main
from jaxshade._mesh import vertex_normals


trimesh = pytest.importorskip("trimesh")
from PIL import Image  # noqa: E402
from trimesh.transformations import rotation_matrix, translation_matrix  # noqa: E402


ASSIMP = "/usr/share/assimp/models"


def _sphere(seed=0):
    """An icosphere (42 vertices) with random RGBA vertex colours and its own normals."""
    m = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(seed)
    m.visual.vertex_colors = rng.integers(0, 256, (len(m.vertices), 4), dtype=np.uint8)
    m.vertex_normals  # computed now: exported by the formats that store normals
    return m


def _textured(seed=0, mode="RGB"):
    """An icosphere with random uvs and a 16 x 8 base-colour texture."""
    m = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(seed)
    uv = rng.random((len(m.vertices), 2))
    pixels = rng.integers(0, 256, (8, 16, len(mode)), dtype=np.uint8)
    image = Image.fromarray(pixels, mode)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=image)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return m, uv, pixels


def _trimesh_mesh(path):
    """trimesh's own reading of `path`, flattened to one mesh."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return trimesh.load_scene(path, process=False).to_mesh()


def _corner_table(positions, triangles, *per_vertex):
    """(T, 3, k): each triangle's corners, the data of each corner in a row."""
    data = np.concatenate([np.asarray(positions, np.float64)]
                          + [np.asarray(a, np.float64) for a in per_vertex], axis=1)  # fmt: skip
    return data[np.asarray(triangles)]


def _same_triangles(a_pos, a_tri, b_pos, b_tri, *pairs, atol=1e-5):
    """The two meshes have the same triangles (corner data included, winding kept), whatever
    their vertex and triangle order: each triangle of one, in one of its 3 rotations, is
    within `atol` of a triangle of the other, both ways."""
    from scipy.spatial import cKDTree

    a = _corner_table(a_pos, a_tri, *(p[0] for p in pairs))
    b = _corner_table(b_pos, b_tri, *(p[1] for p in pairs))
    assert a.shape == b.shape
    for x, y in ((a, b), (b, a)):
        tree = cKDTree(y.reshape(len(y), -1))
        dist = np.min(
            [tree.query(np.roll(x, r, axis=1).reshape(len(x), -1), p=np.inf)[0] for r in range(3)],
            axis=0,
        )
        assert dist.max(initial=0.0) <= atol, f"{np.sum(dist > atol)} triangles differ"


# -- each format against trimesh ---------------------------------------------------------


@pytest.mark.parametrize("ext", ["glb", "ply", "stl", "off"])
def test_trimesh_formats_match_trimesh(tmp_path, ext):
    path = str(tmp_path / f"sphere.{ext}")
    _sphere().export(path)
    mesh = js.load_mesh(path)
    ref = _trimesh_mesh(path)
    # Same vertex order as the file: compared array to array.
    np.testing.assert_allclose(mesh.positions, ref.vertices, atol=1e-6)
    np.testing.assert_array_equal(mesh.triangles, ref.faces)
    assert mesh.normals is not None and mesh.uvs is None
    if ext in ("glb", "ply"):  # files with vertex normals and colours
        np.testing.assert_allclose(mesh.normals, ref.vertex_normals, atol=1e-6)
        assert mesh.colors is not None and mesh.colors.shape == (42, 4)
        np.testing.assert_allclose(mesh.colors, ref.visual.vertex_colors / 255.0, atol=1e-6)
    else:  # STL: face normals only (three vertices a triangle); OFF: none, load_obj's rule
        assert mesh.colors is None
        if ext == "stl":
            assert mesh.num_vertices == 3 * mesh.num_triangles
            np.testing.assert_allclose(mesh.normals, np.repeat(ref.face_normals, 3, 0), atol=1e-5)
        np.testing.assert_allclose(mesh.normals, vertex_normals(ref.vertices, ref.faces), atol=1e-6)


def test_obj_goes_through_load_obj_and_matches_trimesh(tmp_path):
    path = str(tmp_path / "sphere.obj")
    _sphere().export(path)
    mesh = js.load_mesh(path)
    ours = js.load_obj(path)
    np.testing.assert_array_equal(mesh.positions, ours.positions)
    np.testing.assert_array_equal(mesh.triangles, ours.triangles)
    ref = _trimesh_mesh(path)  # OBJ's corners are re-indexed by each reader
    _same_triangles(
        mesh.positions, mesh.triangles, ref.vertices, ref.faces,
        (mesh.normals, ref.vertex_normals), (mesh.colors, ref.visual.vertex_colors[:, :3] / 255),
        atol=2e-3,  # OBJ's colours and normals are written with few digits
    )  # fmt: skip


@pytest.mark.parametrize("ext", ["glb", "ply", "obj"])
def test_uvs_in_image_order(tmp_path, ext):
    m, uv, _ = _textured()
    path = str(tmp_path / f"tex.{ext}")
    m.export(path)
    mesh = js.load_mesh(path)
    ref = _trimesh_mesh(path)
    assert mesh.uvs is not None
    # trimesh's v grows upward (OpenGL); jaxshade's grows downward (image rows)
    flipped = np.stack([ref.visual.uv[:, 0], 1.0 - ref.visual.uv[:, 1]], axis=1)
    _same_triangles(mesh.positions, mesh.triangles, ref.vertices, ref.faces, (mesh.uvs, flipped))
    if ext != "obj":  # same order as the file: the uvs written, flipped
        np.testing.assert_allclose(mesh.uvs, np.stack([uv[:, 0], 1 - uv[:, 1]], 1), atol=1e-6)


def test_ply_face_colours_become_corner_colours(tmp_path):
    m = trimesh.creation.box()
    rng = np.random.default_rng(1)
    m.visual.face_colors = rng.integers(0, 256, (len(m.faces), 4), dtype=np.uint8)
    path = str(tmp_path / "faces.ply")
    m.export(path)
    mesh = js.load_mesh(path)
    ref = _trimesh_mesh(path)
    assert mesh.num_vertices == 3 * len(ref.faces)
    np.testing.assert_allclose(mesh.positions, ref.vertices[ref.faces.reshape(-1)], atol=1e-6)
    expected = np.repeat(ref.visual.face_colors / 255.0, 3, axis=0)
    np.testing.assert_allclose(mesh.colors, expected, atol=1e-6)


def test_opaque_colours_are_rgb(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=0)
    rgb = np.random.default_rng(2).integers(0, 256, (len(m.vertices), 3), dtype=np.uint8)
    m.visual.vertex_colors = rgb
    path = str(tmp_path / "opaque.ply")
    m.export(path)
    mesh = js.load_mesh(path)
    assert mesh.colors is not None and mesh.colors.shape == (12, 3)
    np.testing.assert_allclose(mesh.colors, rgb / 255.0, atol=1e-6)


# -- glTF scenes and textures -------------------------------------------------------------


def test_gltf_scene_is_flattened_with_node_transforms(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    ball = trimesh.creation.icosphere(subdivisions=1)
    scene = trimesh.Scene()
    parent = translation_matrix([3.0, 0.0, -1.0]) @ rotation_matrix(0.7, [0.0, 1.0, 1.0])
    scene.add_geometry(box, node_name="parent", geom_name="box", transform=parent)
    mirror = np.diag([-1.0, 2.0, 1.0, 1.0])  # a mirroring child of the parent node
    scene.add_geometry(ball, node_name="child", geom_name="ball", parent_node_name="parent",
                       transform=mirror)  # fmt: skip
    path = str(tmp_path / "scene.glb")
    scene.export(path)
    mesh = js.load_mesh(path)
    assert (mesh.num_vertices, mesh.num_triangles) == (8 + 42, 12 + 80)
    ref = _trimesh_mesh(path)
    _same_triangles(mesh.positions, mesh.triangles, ref.vertices, ref.faces)
    # The ball's vertices are placed by parent @ mirror, units untouched.
    world = (parent @ mirror) @ np.c_[ball.vertices, np.ones(42)].T
    np.testing.assert_allclose(np.sort(mesh.positions[8:], 0), np.sort(world[:3].T, 0), atol=1e-5)
    # The mirror reversed the winding: every face still faces along its vertices' normals.
    p, t = np.asarray(mesh.positions), np.asarray(mesh.triangles)
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    assert np.all(np.einsum("ij,ij->i", face, np.asarray(mesh.normals)[t].mean(axis=1)) > 0)


@pytest.mark.parametrize("mode", ["RGB", "RGBA"])
def test_gltf_base_colour_texture(tmp_path, mode):
    m, _, pixels = _textured(mode=mode)
    path = str(tmp_path / "tex.glb")
    m.export(path)
    mesh, texture = js.load_mesh(path, with_texture=True)
    assert isinstance(mesh, js.Mesh) and mesh.uvs is not None
    assert texture is not None and texture.shape == (8, 16, 4) and texture.dtype == np.float32
    np.testing.assert_allclose(texture[..., : len(mode)], pixels / 255.0, atol=1e-6)
    if mode == "RGB":
        assert np.all(texture[..., 3] == 1.0)
    assert isinstance(js.load_mesh(path), js.Mesh)  # without the flag: the mesh only


def test_gltf_vertex_colours_beside_a_texture(tmp_path):
    m, _, _ = _textured()
    rgba = np.random.default_rng(5).integers(0, 256, (42, 4), dtype=np.uint8)
    m.visual.vertex_attributes["color"] = rgba  # written as COLOR_0 with TEXCOORD_0
    path = str(tmp_path / "both.glb")
    m.export(path)
    mesh, texture = js.load_mesh(path, with_texture=True)
    assert texture is not None and mesh.uvs is not None
    np.testing.assert_allclose(mesh.colors, rgba / 255.0, atol=1e-6)


def test_several_textures_warn_and_return_the_first(tmp_path):
    scene = trimesh.Scene()
    first, _, pixels_a = _textured(seed=3)
    second, _, pixels_b = _textured(seed=4)
    scene.add_geometry(first, node_name="a", geom_name="a")
    shift = translation_matrix([3.0, 0.0, 0.0])
    scene.add_geometry(second, node_name="b", geom_name="b", transform=shift)
    path = str(tmp_path / "two.glb")
    scene.export(path)
    with pytest.warns(UserWarning, match="has 2 different base-colour textures; the first"):
        mesh, texture = js.load_mesh(path, with_texture=True)
    assert mesh.num_vertices == 84 and texture is not None
    # The texture of the part whose vertices come first in the mesh (b is shifted to x = 3).
    pixels = pixels_b if np.mean(mesh.positions[:42, 0]) > 1.5 else pixels_a
    np.testing.assert_allclose(texture[..., :3], pixels / 255.0, atol=1e-6)


def test_with_texture_is_none_without_one(tmp_path):
    for ext in ("glb", "ply", "obj"):
        path = str(tmp_path / f"plain.{ext}")
        _sphere().export(path)
        mesh, texture = js.load_mesh(path, with_texture=True)
        assert texture is None and mesh.num_triangles == 80


def test_texture_renders_through_the_returned_uvs(tmp_path):
    # A quad whose texture is red on top, blue below: the uv convention end to end.
    quad = trimesh.Trimesh(
        vertices=[[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]],
        process=False,
    )  # fmt: skip
    pixels = np.zeros((2, 1, 3), np.uint8)
    pixels[0, 0] = (255, 0, 0)
    pixels[1, 0] = (0, 0, 255)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(pixels))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)  # trimesh's uv: v up
    quad.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    path = str(tmp_path / "quad.glb")
    quad.export(path)
    mesh, texture = js.load_mesh(path, with_texture=True)
    top = np.argmax(np.asarray(mesh.positions)[:, 1])
    assert mesh.uvs is not None and mesh.uvs[top, 1] == pytest.approx(0.0)  # image row 0
    assert texture is not None and tuple(texture[0, 0]) == (1.0, 0.0, 0.0, 1.0)


# -- errors -------------------------------------------------------------------------------


def test_unknown_extension(tmp_path):
    path = tmp_path / "model.fbx"
    path.write_bytes(b"whatever")
    with pytest.raises(ValueError, match=r"model\.fbx.*unknown mesh extension '\.fbx'") as e:
        js.load_mesh(path)
    message = str(e.value)
    assert "formats read: glTF 2.0 (.gltf, .glb), PLY (.ply), STL (.stl), OFF (.off)" in message
    assert "give the file the extension of its format" in message


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="no such file: nowhere.glb"):
        js.load_mesh("nowhere.glb")


def test_trimesh_is_imported_lazily():
    code = "import sys, jaxshade; sys.exit(1 if 'trimesh' in sys.modules else 0)"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


def test_missing_trimesh_names_the_extra(tmp_path, monkeypatch):
    glb, obj = str(tmp_path / "s.glb"), str(tmp_path / "s.obj")
    _sphere().export(glb)
    _sphere().export(obj)
    monkeypatch.setitem(sys.modules, "trimesh", None)  # `import trimesh` fails
    with pytest.raises(ImportError, match=r'needs trimesh.*pip install "jaxshade\[meshes\]"'):
        js.load_mesh(glb)
    assert js.load_mesh(obj).num_triangles == 80  # OBJ needs nothing more


@pytest.mark.parametrize(
    "name, data, message",
    [
        ("bad.glb", b"not a glb file at all", r"cannot read '.*bad\.glb' as \.glb"),
        ("bad.gltf", b"{ not json", r"cannot read '.*bad\.gltf' as \.gltf"),
        ("bad.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n",
         r"cannot read '.*bad\.ply' as \.ply"),
        ("bad.off", b"OFF\n3\n", r"cannot read '.*bad\.off' as \.off"),
        ("bad.stl", b"\x00" * 10, r"'.*bad\.stl' holds no triangles"),
        ("points.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
         b"property float y\nproperty float z\nend_header\n0 0 0\n", "holds no triangles"),
    ],
)  # fmt: skip
def test_corrupt_files(tmp_path, name, data, message):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(ValueError, match=message) as e:
        js.load_mesh(path)
    assert "formats read: glTF 2.0" in str(e.value)


def _gltf_triangle(path, indices):
    """A one-triangle glTF written by hand, its buffer embedded (base64)."""
    import base64

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    index_bytes = np.asarray(indices, np.uint16).tobytes()
    data = base64.b64encode(positions + index_bytes).decode()
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"byteLength": 42, "uri": "data:application/octet-stream;base64," + data}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 36, "byteLength": 6}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
        ],
    }  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def test_gltf_written_by_hand(tmp_path):
    mesh = js.load_mesh(_gltf_triangle(tmp_path / "tri.gltf", [0, 1, 2]))
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2]])
    np.testing.assert_allclose(mesh.normals, np.tile([0.0, 0.0, 1.0], (3, 1)))


def test_gltf_index_out_of_range(tmp_path):
    path = _gltf_triangle(tmp_path / "bad.gltf", [0, 1, 7])
    with pytest.raises(ValueError, match=r"uses vertex 7, out of range \[0, 3\).*corrupt"):
        js.load_mesh(path)


@pytest.mark.skipif(importlib.util.find_spec("DracoPy") is not None, reason="DracoPy decodes it")
def test_draco_without_dracopy_is_an_error(tmp_path):
    path = tmp_path / "draco.gltf"
    doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_draco_mesh_compression"]}
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="Draco-compressed.*pip install DracoPy"):
        js.load_mesh(path)


# -- the command line ---------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["glb", "ply", "stl"])
def test_cli_renders_mesh_files(tmp_path, ext, capsys):
    # Units far from the built-in meshes': the command line centres and scales the file.
    m = trimesh.creation.icosphere(subdivisions=1)
    m.apply_transform(np.diag([50.0, 50.0, 50.0, 1.0]) @ translation_matrix([4.0, 0.0, 0.0]))
    path = str(tmp_path / f"big.{ext}")
    m.export(path)
    out = tmp_path / f"{ext}.png"
    assert main(["render", "cel-shading", "-o", str(out), "--mesh", path, "--size", "24x24"]) == 0
    img = js.load_image(out)
    assert img.shape == (24, 24, 4)
    background = img[0, 0]
    covered = np.any(np.abs(img - background) > 1e-3, axis=-1)
    assert 0.1 < covered.mean() < 0.9  # the sphere is in view, not around the camera
    assert covered[12, 12]
    assert "wrote" in capsys.readouterr().out


def test_cli_mesh_file_errors(tmp_path, capsys):
    os.chdir(tmp_path)
    assert main(["render", "cel-shading", "-o", "x.png", "--mesh", "missing.glb"]) == 2
    assert "mesh file 'missing.glb' does not exist" in capsys.readouterr().err
    (tmp_path / "model.fbx").write_bytes(b"x")
    assert main(["render", "cel-shading", "-o", "x.png", "--mesh", "model.fbx"]) == 2
    assert "unknown mesh extension '.fbx'; formats read:" in capsys.readouterr().err
    assert main(["render", "cel-shading", "-o", "x.png", "--mesh", "tepot"]) == 2
    assert "or a mesh file (.glb, .gltf, .obj, .off, .ply, .stl)" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_cli_missing_trimesh_exits_2(tmp_path, capsys, monkeypatch):
    path = str(tmp_path / "s.glb")
    _sphere().export(path)
    monkeypatch.setitem(sys.modules, "trimesh", None)
    assert main(["render", "cel-shading", "-o", str(tmp_path / "x.png"), "--mesh", path]) == 2
    assert 'pip install "jaxshade[meshes]"' in capsys.readouterr().err


# -- assimp's test models (Debian's assimp-testmodels), where installed ---------------------

_ASSIMP_MODELS = [
    "glTF2/BoxTextured-glTF-Binary/BoxTextured.glb",
    "glTF2/BoxTextured-glTF/BoxTextured.gltf",
    "glTF2/2CylinderEngine-glTF-Binary/2CylinderEngine.glb",
    "glTF2/textureTransform/TextureTransformTest.gltf",
    "PLY/cube.ply",
    "PLY/cube_binary.ply",
    "PLY/Wuson.ply",
    "PLY/float-color.ply",
    "STL/Spider_ascii.stl",
    "STL/Spider_binary.stl",
    "STL/triangle_with_two_solids.stl",
    "OFF/Cube.off",
    "OFF/Wuson.off",
]


@pytest.mark.skipif(not os.path.isdir(ASSIMP), reason="assimp-testmodels is not installed")
@pytest.mark.parametrize("model", _ASSIMP_MODELS)
def test_assimp_models_match_trimesh(model):
    path = os.path.join(ASSIMP, model)
    if not os.path.exists(path):
        pytest.skip(f"{model} is not in this version of assimp-testmodels")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mesh, texture = js.load_mesh(path, with_texture=True)
    several = any("different base-colour textures" in str(w.message) for w in caught)
    ref = _trimesh_mesh(path)
    assert (mesh.num_vertices, mesh.num_triangles) == (len(ref.vertices), len(ref.faces))
    pairs = []
    if mesh.colors is not None:
        pairs.append((mesh.component("RGBA"), ref.visual.vertex_colors / 255.0))
    if mesh.uvs is not None and not several:  # trimesh packs several textures in an atlas
        pairs.append((mesh.uvs, np.stack([ref.visual.uv[:, 0], 1 - ref.visual.uv[:, 1]], 1)))
    scale = float(np.ptp(ref.vertices, axis=0).max())
    _same_triangles(mesh.positions, mesh.triangles, ref.vertices, ref.faces, *pairs,
                    atol=1e-5 * max(scale, 1.0))  # fmt: skip
    assert np.all(np.isfinite(np.asarray(mesh.normals)))
    if model.startswith("glTF2/BoxTextured"):
        assert texture is not None and texture.shape == (211, 211, 4)


@pytest.mark.skipif(not os.path.isdir(ASSIMP), reason="assimp-testmodels is not installed")
def test_assimp_invalid_models_are_value_errors():
    bad = [p for p in glob.glob(os.path.join(ASSIMP, "invalid", "*")) if
           os.path.splitext(p)[1].lower() in (".ply", ".off", ".stl", ".glb", ".gltf")]  # fmt: skip
    for path in bad:
        with pytest.raises(ValueError, match="formats read"):
            js.load_mesh(path)
