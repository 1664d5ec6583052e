"""Minko's VertexComponent / VertexFormat / VertexStream / VertexIterator and Mesh.from_streams."""

from __future__ import annotations

import numpy as np
import pytest

from jaxshade._mesh import Mesh
from jaxshade._vertex import VertexComponent, VertexFormat, VertexIterator, VertexStream


RGB_TRIANGLE = np.array(
    [[0.0, 0.5, 1.0, 0.0, 0.0], [-0.5, -0.5, 0.0, 1.0, 0.0], [0.5, -0.5, 0.0, 0.0, 1.0]],
    np.float32,
)


def rgb_format() -> VertexFormat:
    return VertexFormat(VertexComponent.XY, VertexComponent.RGB)


# -- components and formats -------------------------------------------------------------


def test_predefined_components():
    expected = {
        "XYZ": ("x", "y", "z"),
        "XY": ("x", "y"),
        "UV": ("u", "v"),
        "RGB": ("r", "g", "b"),
        "RGBA": ("r", "g", "b", "a"),
        "NORMAL": ("nx", "ny", "nz"),
        "ST": ("s", "t"),
        "TANGENT": ("tx", "ty", "tz"),
        "ID": ("id",),
    }
    for name, fields in expected.items():
        c = getattr(VertexComponent, name)
        assert (c.name, c.fields, c.size) == (name, fields, len(fields))


def test_create_custom_component():
    w = VertexComponent.create(["w1", "w2", "w3"])
    assert (w.name, w.fields, w.size) == ("w1_w2_w3", ("w1", "w2", "w3"), 3)
    assert VertexComponent.create(["w1", "w2", "w3"]) == w  # value semantics, hashable
    assert len({w, VertexComponent.create(("w1", "w2", "w3"))}) == 1
    assert VertexComponent.create(["x", "y", "z"]) is VertexComponent.XYZ
    shatter = VertexComponent.create(["sx", "sy", "sz", "st"], name="SHATTER")
    assert shatter.name == "SHATTER" and shatter.size == 4


@pytest.mark.parametrize(
    ("fields", "name", "message"),
    [
        ([], None, r"a component has 1 to 4 fields, got 0"),
        (["a", "b", "c", "d", "e"], None, r"1 to 4 fields, got 5"),
        (["a", "a"], None, r"duplicate field names"),
        (["1x"], None, r"field names must be identifiers .*got '1x'"),
        (["_private"], None, r"not starting with '_'"),
        (["a", "b"], "XYZ", r"'XYZ' is a predefined component with fields x, y, z; got"),
    ],
)
def test_create_errors(fields, name, message):
    with pytest.raises(ValueError, match=message):
        VertexComponent.create(fields, name)


def test_format_layout():
    fmt = VertexFormat(VertexComponent.XYZ, VertexComponent.UV, VertexComponent.RGB)
    assert fmt.size == 8
    assert fmt.fields == ("x", "y", "z", "u", "v", "r", "g", "b")
    assert [fmt.offset_of(c) for c in fmt.components] == [0, 3, 5]
    assert fmt.offset_of("UV") == 3
    assert fmt.has_component(VertexComponent.UV) and fmt.has_component("RGB")
    assert not fmt.has_component(VertexComponent.NORMAL)
    assert VertexFormat([VertexComponent.XYZ, VertexComponent.UV]) == VertexFormat.XYZ_UV
    assert repr(fmt) == "VertexFormat(XYZ, UV, RGB)"
    with pytest.raises(ValueError, match=r"VertexFormat\(XYZ, UV, RGB\) has no component NORMAL"):
        fmt.offset_of(VertexComponent.NORMAL)


def test_format_presets():
    assert VertexFormat.XYZ.size == 3
    assert VertexFormat.XYZ_RGB.components == (VertexComponent.XYZ, VertexComponent.RGB)
    assert VertexFormat.XYZ_UV.size == 5
    assert VertexFormat.XY_RGB == rgb_format()


def test_format_errors():
    with pytest.raises(ValueError, match=r"field 'x' appears in both XYZ and XY"):
        VertexFormat(VertexComponent.XYZ, VertexComponent.XY)
    with pytest.raises(ValueError, match=r"needs at least one component"):
        VertexFormat()


# -- streams and the iterator -----------------------------------------------------------


def test_three_ways_to_fill_the_rgb_triangle():
    # 1. inline objects
    s1 = VertexStream(rgb_format())
    v = VertexIterator(s1)
    v[0] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0, "b": 0.0}
    v[1] = {"x": -0.5, "y": -0.5, "r": 0.0, "g": 1.0, "b": 0.0}
    v[2] = {"x": 0.5, "y": -0.5, "r": 0.0, "g": 0.0, "b": 1.0}
    # 2. per field (each first write to index len(stream) appends a vertex)
    s2 = VertexStream(rgb_format())
    v = VertexIterator(s2)
    v[0].x = 0.0
    v[0].y = 0.5
    v[0].r = 1.0
    v[0].g = 0.0
    v[0].b = 0.0
    v[1].x = -0.5
    v[1].y = -0.5
    v[1].r = 0.0
    v[1].g = 1.0
    v[1].b = 0.0
    v[2].x = 0.5
    v[2].y = -0.5
    v[2].r = 0.0
    v[2].g = 0.0
    v[2].b = 1.0
    # 3. push
    s3 = VertexStream(rgb_format())
    s3.push(0.0, 0.5, 1.0, 0.0, 0.0, -0.5, -0.5, 0.0, 1.0, 0.0, 0.5, -0.5, 0.0, 0.0, 1.0)
    for s in (s1, s2, s3):
        assert len(s) == 3
        assert s.data.dtype == np.float32 and s.data.shape == (3, 5)
        np.testing.assert_array_equal(s.data, RGB_TRIANGLE)
    np.testing.assert_array_equal(s3.component(VertexComponent.RGB), np.eye(3))
    np.testing.assert_array_equal(s3.component("XY"), RGB_TRIANGLE[:, :2])


def test_push_sequence_and_initial_data():
    s = VertexStream(rgb_format(), RGB_TRIANGLE)
    np.testing.assert_array_equal(s.data, RGB_TRIANGLE)
    s.push(list(RGB_TRIANGLE[0]))
    s.push(np.array(RGB_TRIANGLE[1:]))
    assert len(s) == 6
    np.testing.assert_array_equal(s.data[3:], RGB_TRIANGLE)


def test_push_errors():
    s = VertexStream(rgb_format())
    with pytest.raises(ValueError, match=r"got 7 values, not a multiple of 5.*\(x, y, r, g, b\)"):
        s.push(*range(7))
    with pytest.raises(ValueError, match=r"values must be numbers"):
        s.push("a", "b", "c", "d", "e")
    assert len(s) == 0


def test_iterator_read_iterate_delete():
    s = VertexStream(rgb_format(), RGB_TRIANGLE)
    it = VertexIterator(s)
    assert it[0].y == 0.5 and it[-1].b == 1.0 and it[1]["g"] == 1.0
    assert [ref.x for ref in it] == [0.0, -0.5, 0.5]
    assert it[2].to_dict() == {"x": 0.5, "y": -0.5, "r": 0.0, "g": 0.0, "b": 1.0}
    it[1] = {"x": 9.0, "y": 9.0, "r": 9.0, "g": 9.0, "b": 9.0}  # overwrite in place
    np.testing.assert_array_equal(s.data[1], 9.0)
    del it[1]
    assert len(it) == 2
    np.testing.assert_array_equal(s.data, RGB_TRIANGLE[[0, 2]])
    for ref in it:  # references write through
        ref.r = 0.25
    np.testing.assert_array_equal(s.data[:, 2], 0.25)


def test_iterator_errors():
    it = VertexIterator(VertexStream(rgb_format()))
    with pytest.raises(ValueError, match=r"vertex 0 must give exactly the fields .*missing: b$"):
        it[0] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0}
    with pytest.raises(ValueError, match=r"missing: g, b; unknown: q"):
        it[0] = {"x": 0.0, "y": 0.5, "r": 1.0, "q": 0.0}
    with pytest.raises(ValueError, match=r"unknown: z$"):
        it[0] = {"x": 0.0, "y": 0.5, "z": 0.0, "r": 1.0, "g": 0.0, "b": 0.0}
    with pytest.raises(IndexError, match=r"vertex index 2 is out of range .* 0 vertices"):
        it[2] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0, "b": 0.0}
    with pytest.raises(AttributeError, match=r"has no field 'z'; fields: x, y, r, g, b"):
        it[0].z = 1.0
    with pytest.raises(IndexError, match=r"vertex 0 does not exist"):
        _ = it[0].x
    assert len(it) == 0  # failed writes leave the stream unchanged


# -- Mesh.from_streams ------------------------------------------------------------------


def test_from_streams_rgb_triangle():
    mesh = Mesh.from_streams(VertexStream(rgb_format(), RGB_TRIANGLE))
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2]])
    np.testing.assert_array_equal(mesh.component("XY"), RGB_TRIANGLE[:, :2])
    np.testing.assert_array_equal(mesh.positions[:, 2], 0.0)
    np.testing.assert_array_equal(mesh.component("RGB"), np.eye(3))


def test_from_streams_several_streams_and_custom_component():
    n = 6
    main = VertexStream(
        VertexFormat(VertexComponent.XYZ, VertexComponent.UV, VertexComponent.NORMAL),
        np.arange(n * 8, dtype=np.float32).reshape(n, 8),
    )
    wire = VertexComponent.create(["w1", "w2", "w3"])
    extra = VertexStream(VertexFormat(wire, VertexComponent.RGBA), np.ones((n, 7)))
    mesh = Mesh.from_streams([main, extra], triangles=[0, 1, 2, 2, 1, 3])
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [2, 1, 3]])
    np.testing.assert_array_equal(mesh.positions, main.component("XYZ"))
    np.testing.assert_array_equal(mesh.component("UV"), main.component("UV"))
    np.testing.assert_array_equal(mesh.component("NORMAL"), main.component("NORMAL"))
    assert mesh.colors is not None and mesh.colors.shape == (n, 4)
    assert mesh.components()["w1_w2_w3"] == 3
    np.testing.assert_array_equal(mesh.component(wire), 1.0)


def test_from_streams_errors():
    colors_only = VertexStream(VertexFormat(VertexComponent.RGB), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"no position component \(XYZ or XY\) among RGB"):
        Mesh.from_streams(colors_only)
    xyz = VertexStream(VertexFormat.XYZ, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"vertex count must be a multiple of 3, got 4"):
        Mesh.from_streams(xyz)
    with pytest.raises(ValueError, match=r"different vertex counts \[4, 3\]"):
        Mesh.from_streams([xyz, colors_only])
    with pytest.raises(ValueError, match=r"component XYZ is in two streams"):
        Mesh.from_streams([xyz, xyz], triangles=[[0, 1, 2]])
    xy = VertexStream(VertexFormat(VertexComponent.XY), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"give XYZ or XY, not both"):
        Mesh.from_streams([xyz, xy], triangles=[[0, 1, 2]])
    with pytest.raises(ValueError, match=r"Mesh.from_streams: needs at least one VertexStream"):
        Mesh.from_streams([])
