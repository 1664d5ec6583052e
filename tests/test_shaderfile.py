"""Shader files (`.jss.json`): every effect round-trips bit for bit; malformed files always
raise a clear `ValueError` naming the JSON path (a seeded fuzz test included).

The round trips render at 24 x 24 with the effects' default options, the size and shapes
of tests/test_effects_seed2.py and `jaxshade demo` in tests/test_cli.py, so a process that
runs those reuses the compiled draws; the loaded shader's render always reuses the
original's (equal programs share compiled code), one compile per effect.
"""

from __future__ import annotations

import json
import os
import random

import numpy as np
import pytest

import jaxshade as js
from jaxshade import _shaderfile as sf, effects


SIZE = (24, 24)
TIME = 0.35


def original_frame(fx, time=TIME) -> np.ndarray:
    """The frame the effect draws itself (as `jaxshade render EFFECT` does)."""
    mesh = fx.prepare_mesh(fx.default_mesh())
    if hasattr(fx, "render_scene"):
        return np.asarray(fx.render_scene(SIZE, mesh=mesh, time=time))
    kw = fx.render_kwargs() | {"time": time}
    return np.asarray(js.render(fx, mesh, fx.default_camera(SIZE[0] / SIZE[1]), SIZE, **kw))


def check_same_program(a: js.Shader, b: js.Shader) -> None:
    pa, pb = a.program, b.program
    assert pa == pb and hash(pa) == hash(pb)
    assert a.listing() == b.listing()
    assert (pa.params, pa.attributes, pa.textures, pa.builtins) == (
        pb.params, pb.attributes, pb.textures, pb.builtins)  # fmt: skip
    assert (pa.varyings, pa.kills, pa.position, pa.color) == (
        pb.varyings, pb.kills, pb.position, pb.color)  # fmt: skip


# The sprite, particle and multi-pass effects are round-tripped in
# tests/test_effects_seed2.py, right after that file renders the same frame: one compiled
# draw serves both (the loaded program equals the original, so it hits the jit cache).
SEED2 = ("explosion", "flag", "fog", "particles", "portal", "render-to-texture",
         "shadow-mapping", "spritesheet")  # fmt: skip


def test_every_effect_is_round_tripped_somewhere():
    from test_effects_seed2 import NEW_EFFECTS

    assert set(SEED2) == set(NEW_EFFECTS)
    assert set(effects.names()) == set(SEED2) | set(HERE)


HERE = tuple(n for n in effects.names() if n not in SEED2)


@pytest.mark.parametrize("name", HERE)
def test_every_effect_round_trips_bit_for_bit(name, tmp_path):
    check_round_trip(name, tmp_path)


def check_round_trip(name, tmp_path):
    """Effect `name` saved with its scene and loaded: the same programs, parameters,
    passes and states, save after load the identity, and the same frame bit for bit."""
    fx = effects.get(name)
    scene = sf.effect_scene(fx, SIZE, time=TIME)
    path = tmp_path / f"{name}.jss.json"
    js.save_shader(fx, path, scene=scene, name=name)
    loaded = js.load_shader(path)
    assert isinstance(loaded, js.Shader) and loaded.file_name == name
    check_same_program(loaded, fx)
    assert loaded.parameters == fx.parameters
    assert loaded.parameter_info == fx.parameter_info
    assert loaded.culling == getattr(fx, "culling", "back")
    others = fx.pass_shaders() if hasattr(fx, "pass_shaders") else []
    if "passes" in scene:  # the pass list: same shaders, states, targets, order
        got, want = loaded.scene["passes"], scene["passes"]
        assert len(got) == len(want)
        for p, q in zip(got, want, strict=True):
            check_same_program(p.shader, q.shader)
            for f in ("target", "size", "depth_test", "depth_write", "culling", "priority",
                      "antialias", "max_layers", "max_fragments", "name"):  # fmt: skip
                assert getattr(p, f) == getattr(q, f), f
            assert tuple(p.blending) == js._states.blend_factors(q.blending)
            assert tuple(p.color_mask) == tuple(q.color_mask)
            np.testing.assert_array_equal(p.mesh.triangles, np.asarray(q.mesh.triangles))
        shaders = {id(p.shader): p.shader for p in got}
        assert len(loaded.pass_shaders()) == len(shaders) - (id(loaded) in shaders)
    for a, b in zip(loaded.pass_shaders(), others, strict=False):
        check_same_program(a, b)
    resaved = sf._dumps(sf.shader_document(loaded, loaded.scene, name=name))
    assert resaved == path.read_text()  # load -> save is the identity
    img = original_frame(fx)
    again = np.asarray(loaded.render_scene())
    assert again.shape == (SIZE[1], SIZE[0], 4)
    np.testing.assert_array_equal(again, img)  # bit for bit


def test_loaded_shader_works_with_render(tmp_path):
    fx = effects.get("vertex-color")
    path = tmp_path / "vc.jss.json"
    js.save_shader(fx, path)  # no scene: the graph and states only
    loaded = js.load_shader(path)
    assert loaded.scene is None and "shaders" in json.loads(path.read_text())
    mesh = fx.prepare_mesh(fx.default_mesh())
    a = js.render(fx, mesh, size=SIZE)
    np.testing.assert_array_equal(js.render(loaded, mesh, size=SIZE), a)
    assert loaded.program.key == fx.program.key
    with pytest.raises(TypeError, match="graph is data"):
        loaded.output_position()


def test_builtin_mesh_is_stored_by_name_and_resaved_identically(tmp_path):
    fx = effects.get("cel-shading")
    cam = js.Camera.look_at(eye=(0.5, 0.3, 3.0), fov_y=40.0)
    scene = {"mesh": ("icosphere", {"subdivisions": 1}), "camera": cam, "size": (16, 16),
             "params": {"levels": 3, "light direction": (1.0, -0.5, 0.2)},
             "background": (0.1, 0.2, 0.3, 1.0)}  # fmt: skip
    a, b = tmp_path / "a.jss.json", tmp_path / "b.jss.json"
    js.save_shader(fx, a, scene=scene)
    doc = json.loads(a.read_text())
    assert doc["scene"]["meshes"] == [{"builtin": "icosphere", "args": {"subdivisions": 1}}]
    assert doc["scene"]["params"] == {"levels": 3.0, "light_direction": [1.0, -0.5, 0.2]}
    loaded = js.load_shader(a)
    assert loaded.scene["mesh"].num_triangles == js.meshes.icosphere(1).num_triangles
    js.save_shader(loaded, b, scene=loaded.scene)
    assert b.read_text() == a.read_text()  # load -> save is the identity
    with pytest.raises(ValueError, match="scene params: unknown parameter 'level'; valid: "):
        js.save_shader(fx, b, scene=scene | {"params": {"level": 2}})
    with pytest.raises(ValueError, match="parameter 'ambient' needs 1 number"):
        js.save_shader(fx, b, scene=scene | {"params": {"ambient": (1, 2)}})
    assert b.read_text() == a.read_text()


def test_arrays_textures_and_transforms_round_trip_exactly(tmp_path):
    rng = np.random.default_rng(0)
    fx = effects.get("spritesheet")
    tex_f = rng.random((5, 7, 4)).astype(np.float32)  # not 8-bit: stored as float32
    tex_8 = (rng.integers(0, 256, (3, 3, 4)) / np.float32(255)).astype(np.float32)
    mesh = js.meshes.plane(3, 2).with_attributes(ID=rng.random(12).astype(np.float32))
    xf = rng.normal(size=(4, 4)).astype(np.float32)
    for tex, dtype in ((tex_f, "float32"), (tex_8, "unorm8")):
        path = tmp_path / f"{dtype}.jss.json"
        js.save_shader(fx, path, scene={"mesh": mesh, "textures": {"diffuseMap": tex},
                                        "transform": xf})  # fmt: skip
        doc = json.loads(path.read_text())
        enc = doc["scene"]["textures"]["diffuseMap"]
        assert not isinstance(enc, dict) or enc["dtype"] == dtype
        sc = js.load_shader(path).scene
        np.testing.assert_array_equal(sc["textures"]["diffuseMap"], tex)
        np.testing.assert_array_equal(sc["transform"], xf)
        m = sc["mesh"]
        for k in ("positions", "triangles", "normals", "uvs"):
            np.testing.assert_array_equal(getattr(m, k), getattr(mesh, k))
        np.testing.assert_array_equal(m.attributes["ID"], mesh.attributes["ID"])


def test_writing_is_atomic(tmp_path, monkeypatch):
    fx = effects.get("vertex-color")
    path = tmp_path / "x.jss.json"
    js.save_shader(fx, path)
    before = path.read_text()
    with pytest.raises(ValueError, match="non-finite"):  # refused before anything is written
        js.save_shader(fx, path, scene={"mesh": "triangle", "background": (np.nan, 0, 0, 1)})

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(sf.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        js.save_shader(effects.get("waves"), path)
    assert path.read_text() == before
    assert os.listdir(tmp_path) == ["x.jss.json"]  # no temporary file left behind


def test_schema_ships_in_the_package_and_names_the_vocabulary():
    assert os.path.dirname(sf.SCHEMA_PATH) == os.path.dirname(js.__file__)
    with open(sf.SCHEMA_PATH) as f:
        schema = json.load(f)
    defs = schema["$defs"]
    assert schema["properties"]["format"]["const"] == sf.FORMAT
    assert schema["properties"]["version"]["const"] == sf.VERSION
    assert defs["node"]["properties"]["op"]["enum"] == list(sf.OPS)
    assert set(defs["builtin_mesh"]["properties"]["builtin"]["enum"]) == set(js.meshes.names())


def test_saved_files_validate_against_the_schema(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    with open(sf.SCHEMA_PATH) as f:
        validator = jsonschema.Draft202012Validator(json.load(f))
    for name in ("cel-shading", "shadow-mapping"):
        fx = effects.get(name, **({"map_size": 8} if name == "shadow-mapping" else {}))
        doc = sf.shader_document(fx, sf.effect_scene(fx, (8, 8)))
        validator.validate(json.loads(sf._dumps(doc)))
    validator.validate(TINY)


# -- errors -------------------------------------------------------------------------------


def base_doc(name: str = "cel-shading") -> dict:
    fx = effects.get(name)
    scene = {"mesh": ("icosphere", {"subdivisions": 0}), "size": (8, 8)}
    return json.loads(sf._dumps(sf.shader_document(fx, scene)))


def load_text(text: str):
    return sf.parse_shader(text)


def load_doc(doc: dict):
    return sf.parse_shader(json.dumps(doc))


def edit(doc: dict, path: str, value) -> dict:
    """A copy of `doc` with the value at `path` (dotted, [i] for lists) set (None deletes)."""
    doc = json.loads(json.dumps(doc))
    parts = [
        int(p) if p.isdigit() else p for p in path.replace("[", ".").replace("]", "").split(".")
    ]
    obj = doc
    for p in parts[:-1]:
        obj = obj[p]
    if value is _DELETE:
        del obj[parts[-1]]
    else:
        obj[parts[-1]] = value
    return doc


_DELETE = object()


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("shaders[0].nodes[12].inputs", [3, 400],
         "shaders[0].nodes[12].inputs[1]: node 400 does not exist"),
        ("shaders[0].nodes[12].inputs", [3, 20],
         "shaders[0].nodes[12].inputs[1]: node 20 is not before node 12"),
        ("shaders[0].nodes[3].op", "os.system",
         "shaders[0].nodes[3].op: unknown op the string 'os.system'; expected one of: absolute"),
        ("shaders[0].nodes[3].op", "__import__", "unknown op"),
        ("format", "jaxshade", "format: expected 'jaxshade-shader'"),
        ("version", 2, "version: version 2 is newer than this jaxshade reads (1)"),
        ("shaders", [], "shaders: expected a list of 1 to 64 items, got 0"),
        ("shaders[0].outputs.color", 10_000, "shaders[0].outputs.color: node 10000 does not exist"),
        ("shaders[0].parameters[0].name", "thick ness", "is not canonical; write 'thick_ness'"),
        ("shaders[0].parameters[0].default", [1.0, 2.0], "does not hold the 2 default value(s)"),
        ("shaders[0].states.culling", "sideways",
         "shaders[0].states.culling: 'sideways' is not one of: back, front, none"),
        ("shaders[0].textures", ["diffuseMap"],
         "shaders[0].textures: does not match the textures the nodes sample []"),
        ("shaders[0].nodes[0].id", 5, "shaders[0].nodes[0].id: is 5, but this is node 0"),
        ("shaders[0].bogus", 1, "shaders[0]: unexpected key 'bogus'"),
        ("scene.meshes[0].args", {"subdivisions": 40},
         "scene.meshes[0].args.subdivisions: expected an integer in [0, 6], got 40"),
        ("scene.meshes[0].builtin", "dragon",
         "scene.meshes[0].builtin: 'dragon' is not one of: triangle"),
        ("scene.mesh", 3, "scene.mesh: mesh 3 does not exist"),
        ("scene.params", {"levels": [1, 2]},
         "scene.params.levels: expected a list of 1 items, got 2"),
        ("scene.params", {"nope": 1},
         "scene.params.nope: unknown parameter; valid parameters: ambient"),
        ("scene.camera", {"eye": [0, 0, 1], "target": [0, 0, 1]},
         "scene.camera: Camera: `eye` and `target` must differ"),
        ("scene.size", [0, 8], "scene.size[0]: expected an integer in [1, 16384], got 0"),
        ("scene.background", [0, 0, "red", 1],
         "scene.background[2]: expected a number, got the string 'red'"),
    ],
)  # fmt: skip
def test_errors_name_the_json_path(path, value, message):
    doc = edit(base_doc(), path, value)
    with pytest.raises(ValueError) as e:
        load_doc(doc)
    assert isinstance(e.value, js.ShaderFileError)
    assert message in str(e.value)


TINY = {
    "format": "jaxshade-shader",
    "version": 1,
    "shaders": [{
        "parameters": [{"name": "tint", "default": [1.0, 0.5, 0.25]}],
        "nodes": [
            {"op": "attribute", "component": "XYZ", "size": 4, "pad": 1.0},
            {"op": "builtin", "name": "local_to_screen_matrix"},
            {"op": "multiply4x4", "inputs": [0, 1]},
            {"op": "attribute", "component": "RGB", "size": 3},
            {"op": "interpolate", "inputs": [3]},
            {"op": "param", "name": "tint"},
            {"op": "multiply", "inputs": [4, 5]},
            {"op": "const", "value": [0.5]},
        ],
        "outputs": {"position": 2, "color": 6},
    }],
}  # fmt: skip


def test_a_hand_written_file_loads_and_renders():
    shader = load_doc(TINY)
    assert shader.parameters == {"tint": (1.0, 0.5, 0.25)}
    assert "multiply4x4(%0, %1)" in shader.listing()
    img = np.asarray(js.render(shader, effects.rgb_triangle(), size=(16, 16)))
    assert img.shape == (16, 16, 4) and img[8, 8, 0] > img[8, 8, 2] > 0


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("shaders[0].outputs.color", 3, "shaders[0].outputs.color: node 3 must be a float3 or "
         "float4 of the fragment stage"),
        ("shaders[0].outputs.position", 6, "shaders[0].outputs.position: node 6 must be a float4 "
         "of the vertex stage"),
        ("shaders[0].nodes[6]", {"op": "add", "inputs": [3, 4]}, "shaders[0].nodes[6]: mixes a "
         "vertex-stage and a fragment-stage input; interpolate the vertex value first"),
        ("shaders[0].nodes[6]", {"op": "cross_product", "inputs": [1, 4]}, "shaders[0].nodes[6]: "
         "`cross_product` needs both arguments to be a float3 or float4, got a float4x4"),
        ("shaders[0].nodes[6]", {"op": "add", "inputs": [4, 0]}, "shaders[0].nodes[6]: mixes"),
        ("shaders[0].nodes[6]", {"op": "sin", "inputs": [5, 5]}, "shaders[0].nodes[6].inputs: "
         "expected a list of 1 items, got 2"),
        ("shaders[0].nodes[7]", {"op": "sin", "inputs": [7]}, "shaders[0].nodes[7].inputs[0]: "
         "node 7 is not before node 7"),
        ("shaders[0].nodes[7]", {"op": "exp", "inputs": [6]}, None),
        ("shaders[0].nodes[4]", {"op": "interpolate", "inputs": [1]}, "shaders[0].nodes[4]."
         "inputs[0]: node 1 is not a vertex-stage value"),
        ("shaders[0].nodes[5].name", "tnit", "shaders[0].nodes[5].name: parameter 'tnit' is not "
         "declared in parameters"),
        ("shaders[0].nodes[5].default", [1.0], "shaders[0].nodes[5]: parameter 'tint' is declared "
         "with another type than in parameters"),
        ("shaders[0].nodes[1].name", "model_matrix", "shaders[0].nodes[1].name: 'model_matrix' is "
         "not one of: local_to_screen_matrix"),
        ("shaders[0].nodes[3].size", 5, "shaders[0].nodes[3].size: expected an integer in [1, 4], "
         "got 5"),
        ("shaders[0].nodes[7]", {"op": "extract", "inputs": [6], "components": [3]},
         "shaders[0].nodes[7].components[0]: expected an integer in [0, 2], got 3"),
    ],
)  # fmt: skip
def test_graph_errors_name_the_node(path, value, message):
    doc = edit(TINY, path, value)
    if message is None:  # an unused node is allowed
        assert load_doc(doc).program.instrs[7].op == "exp"
        return
    with pytest.raises(ValueError) as e:
        load_doc(doc)
    assert message in str(e.value), str(e.value)
    assert "an op on constants" not in message


def test_an_op_on_constants_only_must_be_folded():
    doc = edit(
        TINY, "shaders[0].nodes", [*TINY["shaders"][0]["nodes"], {"op": "sin", "inputs": [7]}]
    )
    with pytest.raises(ValueError, match=r"nodes\[8\]: every input is a constant: fold it"):
        load_doc(doc)


def test_json_level_errors():
    text = sf._dumps(base_doc())
    for bad, message in [
        (text[: len(text) // 2], "file: not valid JSON"),
        (text.replace('"version": 1', '"version": NaN'), "NaN is not allowed"),
        (text.replace('"version": 1', '"version": 1, "version": 1'), "duplicate key 'version'"),
        ("[" * 5000 + "]" * 5000, "file: JSON nested deeper than 32 levels"),
        ("[1" + "0" * 5000 + "]", "file: "),
        (b"\xff\xfe{}", "file: not UTF-8 text"),
        ("[]", "file: expected an object, got a list of 0"),
    ]:
        with pytest.raises(ValueError, match=None) as e:
            sf.parse_shader(bad)
        assert message in str(e.value), (message, str(e.value))


def test_limits_are_checked_before_allocation(tmp_path, monkeypatch):
    doc = base_doc("spritesheet")
    huge = {"dtype": "float32", "shape": [100_000, 100_000, 4], "data": ""}
    doc["scene"]["textures"] = {"diffuseMap": huge}
    with pytest.raises(ValueError, match=r"scene.textures\['diffuseMap'\].shape: .* more than"):
        load_doc(doc)
    tex = {"dtype": "unorm8", "shape": [4000, 2, 4], "data": "AAAA"}
    doc["scene"]["textures"] = {"diffuseMap": tex}
    with pytest.raises(ValueError, match=r"expected 42668 base64 characters for 32000 bytes"):
        load_doc(doc)
    tex = {"dtype": "unorm8", "shape": [9000, 2, 4], "compression": "zlib", "data": "eJwDAAAAAAE="}
    doc["scene"]["textures"] = {"diffuseMap": tex}
    with pytest.raises(ValueError, match=r"a texture must be \(H, W, C\) with 1 <= H, W <= 8192"):
        load_doc(doc)
    pos = {"dtype": "float32", "shape": [1 << 22, 3], "data": ""}
    doc = edit(base_doc(), "scene.meshes[0]", {"positions": pos, "triangles": [[0, 1, 2]]})
    with pytest.raises(
        ValueError, match=r"meshes\[0\].positions.shape\[0\]: expected an integer in \[0, 3145728\]"
    ):
        load_doc(doc)
    doc = edit(base_doc(), "scene.meshes[0]", {"positions": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                                               "triangles": [[0, 1, 3]]})  # fmt: skip
    with pytest.raises(ValueError, match=r"scene.meshes\[0\].triangles: vertex indices must be in"):
        load_doc(doc)
    # a compressed payload larger than its declared shape is cut off, not inflated
    import base64
    import zlib

    bomb = base64.b64encode(zlib.compress(b"\0" * 10_000_000)).decode()
    doc = edit(base_doc(), "scene.meshes[0]", {"positions": {"dtype": "float32", "shape": [1, 3],
               "compression": "zlib", "data": bomb}, "triangles": [[0, 0, 0]]})  # fmt: skip
    with pytest.raises(ValueError, match=r"more than the 12 bytes of shape \[1, 3\]"):
        load_doc(doc)
    # however small the payloads, the decoded arrays of one file share one budget
    monkeypatch.setitem(sf.LIMITS, "decoded_bytes", 1000)
    doc = base_doc("spritesheet")
    doc["scene"]["textures"] = {"diffuseMap": sf._array_doc(np.zeros((16, 16, 4)), "t")}
    with pytest.raises(ValueError, match=r"diffuseMap'\]: the file's arrays would take more"):
        load_doc(doc)
    monkeypatch.setitem(sf.LIMITS, "decoded_bytes", 1 << 29)
    path = tmp_path / "big.jss.json"
    path.write_text(sf._dumps(base_doc()))
    monkeypatch.setitem(sf.LIMITS, "file_bytes", 100)
    with pytest.raises(
        ValueError, match=r"big.jss.json: the file has \d+ bytes, more than the limit 100"
    ):
        js.load_shader(path)


def test_loading_executes_no_code():
    with open(sf.__file__) as f:
        source = f.read()
    for word in ("pickle", "eval(", "exec(", "importlib", "__import__", "getattr(_ops"):
        assert word not in source, word


# -- fuzz ------------------------------------------------------------------------------


def _paths(x, prefix=()):
    yield prefix
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(x, list):
        for i, v in enumerate(x[:6]):
            yield from _paths(v, (*prefix, i))


_JUNK = [None, True, False, 0, -1, 1, 3, 2**31, 2**70, 0.5, -0.0, 1e38, 1e300, "", "x",
         "linear", "const", "XYZ", [], [0], [1, 2], [[0, 1, 2]], {}, {"op": "add"}, [[[[]]]],
         {"dtype": "float32", "shape": [2], "data": "AAAAAAAAAAA="}, "A" * 300]  # fmt: skip


def _mutate(doc, rng: random.Random):
    doc = json.loads(json.dumps(doc))
    paths = [p for p in _paths(doc) if p]
    for _ in range(rng.choice((1, 1, 2, 3))):
        path = rng.choice(paths)
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            key = path[-1]
            action = rng.random()
            if action < 0.25 and isinstance(parent, dict):
                del parent[key]
            elif action < 0.35 and isinstance(parent, list):
                parent.insert(key, parent[key])
            elif action < 0.45:
                other = rng.choice(paths)
                val = doc
                for k in other:
                    val = val[k]
                parent[key] = json.loads(json.dumps(val))
            elif action < 0.55 and isinstance(parent[key], int | float):
                parent[key] = parent[key] + rng.choice((1, -1, 7, 1000))
            else:
                parent[key] = rng.choice(_JUNK)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed this path
    return doc


def test_fuzz_mutated_and_truncated_files_raise_value_errors():
    rng = random.Random(15)
    bases = [base_doc("cel-shading"), base_doc("wireframe")]
    rtt = effects.get("render-to-texture", target_size=4)
    tiny = js.meshes.icosphere(0)
    tiny = tiny.replace(colors=np.ones((tiny.num_vertices, 3), np.float32))
    passes = [js.Pass(rtt.inner, tiny, target="scene", size=(4, 4), priority=1.0),
              js.Pass(rtt, js.meshes.cube(1.0), transform=np.eye(4))]  # fmt: skip
    scene = {"passes": passes, "size": (8, 8),
             "textures": {}, "background": (0.1, 0.1, 0.1, 1)}  # fmt: skip
    bases.append(json.loads(sf._dumps(sf.shader_document(rtt, scene))))
    texts = [sf._dumps(b) for b in bases]
    errors = 0
    for case in range(360):
        kind = case % 4
        base = case % len(bases)
        if kind == 0:  # truncated
            text = texts[base]
            text = text[: rng.randrange(len(text) - 2)]
        elif kind == 1:  # a byte changed
            raw = bytearray(texts[base].encode())
            raw[rng.randrange(len(raw))] = rng.choice(b'{}[]",:0123456789.eE-+ abcnulltrue\\\xff')
            text = bytes(raw)
        else:  # the structure mutated
            text = json.dumps(_mutate(bases[base], rng))
        try:
            shader = sf.parse_shader(text)
        except ValueError as e:
            assert isinstance(e, js.ShaderFileError), (case, repr(e))
            assert str(e).strip() and ": " in str(e), case
            errors += 1
            continue
        except Exception as e:  # pragma: no cover - the failure this test looks for
            pytest.fail(f"case {case}: {type(e).__name__}: {e}")
        assert shader.listing() and isinstance(shader.parameters, dict)  # still well formed
    assert errors >= 250, errors
