"""Shader files (`.jss.json`): a compiled shader graph, its render states and a scene, as data.

    js.save_shader(shader, "cel.jss.json", scene={"mesh": "icosphere", "camera": cam})
    shader = js.load_shader("cel.jss.json")        # a Shader: render, .parameters, .listing()
    img = shader.render_scene((64, 64))            # the file's own scene

The file is versioned JSON (``"format": "jaxshade-shader", "version": 1``), described
field by field in docs/shader-files.md and by the JSON Schema `SCHEMA_PATH` shipped in
the package. It holds the compiled `Program` of each shader (every SSA instruction with
its op, inputs and static attributes), so a loaded shader's program is *equal* to the
saved one (same structure key, same listing, the same compiled JAX code and so the same
image bit for bit), never re-derived from Python.

Loading never executes code: the text is parsed by `json.loads` (no NaN, no duplicate
keys), checked against size limits (`LIMITS`) before anything is allocated, and every
field is validated; op names are looked up in the DSL's own vocabulary. Every problem
raises `ShaderFileError` (a `ValueError`) naming the JSON path and what was expected,
e.g. ``shaders[0].nodes[12].inputs[1]: node 40 does not exist``.

This module is a sibling of the JAX lowering: it reads and writes `Program`s; it never
imports `jaxshade.effects`.
"""

from __future__ import annotations

import base64
import binascii
import contextvars
import dataclasses
import json
import math
import os
import re
import tempfile
import weakref
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from . import _lower, _ops
from ._camera import Camera
from ._compile import Instr, Program, _finish
from ._dsl import CONST, FRAGMENT, UNIFORM, VERTEX, Node
from ._errors import JaxshadeError
from ._mesh import Mesh
from ._raster import CULLING_MODES, DEPTH_TESTS, MAX_SIZE
from ._shader import Shader
from ._states import FACTORS, PRESETS


__all__ = [
    "FORMAT",
    "LIMITS",
    "SCHEMA_PATH",
    "VERSION",
    "LoadedShader",
    "ShaderFileError",
    "effect_scene",
    "load_shader",
    "parse_shader",
    "save_shader",
    "shader_document",
    "shader_file_format",
]

FORMAT = "jaxshade-shader"
VERSION = 1
SUFFIX = ".jss.json"
SCHEMA_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shader-file.schema.json")
"""The JSON Schema of the format, inside the installed package."""

LIMITS = {
    "file_bytes": 64 * 1024 * 1024,  # the whole file
    "depth": 32,  # JSON nesting
    "shaders": 64,
    "passes": 64,
    "meshes": 64,
    "textures": 64,
    "nodes": 65536,  # per shader
    "inputs": 16,  # per node
    "components": 4096,  # of one constant or parameter
    "name": 256,  # characters of a name
    "vertices": 1 << 20,  # of one mesh
    "triangles": 1 << 21,
    "texture_side": 8192,
    "texels": 4096 * 4096,  # of one texture
    "max_layers": 1 << 20,
    "decoded_bytes": 512 * 1024 * 1024,  # all arrays of a file together, once decoded
}
"""Upper bounds checked before allocation (a larger file is refused with a clear error)."""

_STAGE_OF = {CONST: "const", UNIFORM: "uniform", VERTEX: "vertex", FRAGMENT: "fragment"}
_ARITY: dict[str, tuple[int, int]] = {}
for _op in (*_ops.UNARY, "normalize", "length", "pack", "unpack"):
    _ARITY[_op] = (1, 1)
for _op in (*_ops.ELEMENTWISE, "dot_product2", "dot_product3", "dot_product4", "cross_product",
            "reflect", "multiply4x4", "multiply3x3"):  # fmt: skip
    _ARITY[_op] = (2, 2)
for _op in _ops.BROADCAST3:
    _ARITY[_op] = (3, 3)
_ARITY |= {"construct": (1, LIMITS["inputs"]), "extract": (1, 1), "overwrite": (2, 2)}
_ARITY |= {"interpolate": (1, 1), "sample_texture": (1, 1)}
_ARITY |= {"const": (0, 0), "param": (0, 0), "attribute": (0, 0), "builtin": (0, 0)}
OPS = tuple(sorted(_ARITY))
"""Every op a shader file may name: the compiled graph's vocabulary (`jaxshade._ops`)."""
assert set(_lower.SIMPLE) | set(_lower.STEPS) <= set(_ARITY)

_BUILTIN_SIZES = {**_ops.UNIFORM_BUILTINS, **_ops.FRAGMENT_BUILTINS, "vertex_index": 1}
_BUILTIN_KINDS = {n: UNIFORM for n in _ops.UNIFORM_BUILTINS}
_BUILTIN_KINDS |= {n: FRAGMENT for n in _ops.FRAGMENT_BUILTINS} | {"vertex_index": VERTEX}


def shader_file_format() -> dict:
    """The shader-file vocabulary and limits, as data (what a graph editor such as
    ``jaxshade lab`` builds its node types from; the loader checks files against it).

    Returns a new dict:

    - ``"format"``, ``"version"``: the ``format`` and newest ``version`` a file names;
    - ``"suffix"``: ``".jss.json"``, the file name ending;
    - ``"limits"``: {name: int} the upper bounds the loader checks (``"file_bytes"``,
      ``"nodes"``, ``"inputs"`` per node, ...);
    - ``"ops"``: {op: {"inputs": (lo, hi), "fields": (key, ...), "step": bool}} every op
      a node may name (the compiler's vocabulary), its input count range, the keys a node
      of that op carries besides ``id``, ``op`` and ``inputs``, and whether it is
      step-like (an exact forward value with a surrogate derivative: docs/differentiability.md);
    - ``"builtins"``: {name: components} the built-in inputs a ``builtin`` node names;
    - ``"components"``: {name: size} the vertex components of an ``attribute`` node
      with a fixed size (others, custom attributes, give theirs).
    """
    ops = {}
    for op in OPS:
        fields = tuple(k for k in _NODE_KEYS.get(op, ("inputs",)) if k != "inputs")
        ops[op] = {"inputs": _ARITY[op], "fields": fields, "step": op in _ops.STEP_OPS}
    return {"format": FORMAT, "version": VERSION, "suffix": SUFFIX, "limits": dict(LIMITS),
            "ops": ops, "builtins": dict(_BUILTIN_SIZES),
            "components": dict(_ops.COMPONENT_SIZES)}  # fmt: skip


# Built-in meshes a file may name, with the arguments each takes: name -> {arg: kind}.
# Kinds: ("int", lo, hi) or ("size",) (a positive number) or ("size2",) (a number or a pair).
_MESH_ARGS: dict[str, dict[str, tuple]] = {
    "triangle": {},
    "plane": {"nx": ("int", 1, 256), "ny": ("int", 1, 256), "size": ("size2",)},
    "quad": {"size": ("size",)},
    "cube": {"size": ("size",)},
    "uv_sphere": {"rings": ("int", 2, 256), "segments": ("int", 3, 256), "radius": ("size",)},
    "icosphere": {"subdivisions": ("int", 0, 6), "radius": ("size",)},
    "torus": {
        "major": ("size",),
        "minor": ("size",),
        "rings": ("int", 3, 256),
        "segments": ("int", 3, 256),
    },  # fmt: skip
    "teapot": {"tessellation": ("int", 1, 32)},
}

# Meshes built from a file's {"builtin": ...} reference remember it, so saving them again
# writes the reference rather than the arrays.
_MESH_SPECS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


_BUDGET: contextvars.ContextVar[list[int]] = contextvars.ContextVar("jaxshade_file_budget")


def _spend(nbytes: int, path: str) -> None:
    """Charge `nbytes` of decoded arrays to the file being read (before allocating them)."""
    left = _BUDGET.get(None)
    if left is None:
        return
    if nbytes > left[0]:
        raise _err(path, f"the file's arrays would take more than "
                   f"{LIMITS['decoded_bytes']} bytes once decoded")  # fmt: skip
    left[0] -= nbytes


class ShaderFileError(JaxshadeError, ValueError):
    """A shader file is malformed, truncated, too large or inconsistent.

    The message starts with the file name (when read from a file) and the JSON path of
    the offending value, then says what was expected.
    """


def _err(path: str, what: str) -> ShaderFileError:
    return ShaderFileError(f"{path}: {what}")


# ======================================================================================
# Writing


def save_shader(shader, path, scene=None, *, name: str | None = None) -> None:
    """Write `shader` (its compiled graph and render states) and an optional `scene` to
    the shader file `path` (by convention ``NAME.jss.json``), atomically.

    **Arguments:**

    - `shader`: a `jaxshade.Shader` (or a `Program`). A multi-pass effect's other
      shaders (`pass_shaders()`) are written after it.
    - `scene`: None, a list of `jaxshade.Pass`, or a dict. A single draw:
      ``{"mesh": Mesh | "icosphere" | ("icosphere", {"subdivisions": 3}), "camera":
      Camera, "size": (W, H), "background": RGBA, "time": s, "params": {...},
      "textures": {name: array}, "transform": (4, 4), "culling": str, "antialias":
      bool}`` (all but "mesh" optional); several passes: ``{"passes": [Pass, ...],
      "size", "background", "time", "textures"}``. The meshes, cameras, transforms and
      parameter values are written as they are (concrete values, not tracers).
    - `name`: the file's name field (default: the shader's `name` or class name).

    Raises:
        ValueError: the scene holds something a file cannot (a traced value, an unknown
            key or parameter, a non-finite number, a texture no pass writes or gives); the
            document is read back before it is written, so nothing is written then.
    """
    doc = shader_document(shader, scene, name=name)
    text = _dumps(doc)
    try:  # never write a file that load_shader would refuse
        parse_shader(text)
    except ShaderFileError as e:
        raise ValueError(f"save_shader: this shader or scene cannot be read back: {e}") from None
    _atomic_write(os.fspath(path), text)


def _atomic_write(path: str, text: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        try:  # mkstemp makes the file private; give it the old file's mode, or rw-r--r--
            mode = os.stat(path).st_mode & 0o777
        except OSError:
            mode = 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _program_of(shader) -> Program:
    if isinstance(shader, Program):
        return shader
    prog = getattr(shader, "program", None)
    if not isinstance(prog, Program):
        raise TypeError(f"`shader` must be a jaxshade.Shader instance, got {type(shader).__name__}")
    return prog


def _f32(x) -> float:
    """The shortest decimal that reads back as the same float32 (as a Python float)."""
    v = np.float32(x)
    if not np.isfinite(v):
        raise ValueError(f"save_shader: the non-finite number {v} cannot be saved")
    return float(str(v))


def _f32_list(a) -> list:
    a = np.asarray(a, np.float32)
    if a.ndim == 0:
        return _f32(a)  # type: ignore[return-value]
    return [_f32_list(x) for x in a]


def _concrete(x, what: str) -> np.ndarray:
    try:
        return np.asarray(x)
    except Exception:  # a tracer: the file stores values, not computations
        raise ValueError(f"save_shader: {what} is a traced value; save concrete values") from None


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ValueError(f"save_shader: {what} has non-finite values")
    return a


def _array_doc(a: np.ndarray, what: str, dtype: str = "float32", inline: int = 48):
    """An array as nested lists (small) or base64 of its zlib-compressed bytes."""
    a = np.asarray(a)
    if dtype == "float32":
        a = _finite(np.asarray(a, np.float32), what)
        if 0 < a.size <= inline:
            return _f32_list(a)
        raw = a.astype("<f4").tobytes()
    elif dtype == "int32":
        a = np.asarray(a, np.int32)
        if 0 < a.size <= inline:
            return a.tolist()
        raw = a.astype("<i4").tobytes()
    else:  # unorm8: a uint8 array standing for value / 255
        raw = a.astype(np.uint8).tobytes()
    data = base64.b64encode(zlib.compress(raw, 6)).decode("ascii")
    return {"dtype": dtype, "shape": list(a.shape), "compression": "zlib", "data": data}


def _texture_doc(tex, what: str):
    a = _finite(np.asarray(_concrete(tex, what), np.float32), what)
    u8 = np.clip(np.round(a * 255.0), 0, 255).astype(np.uint8)
    if np.array_equal(_unorm8(u8), a):  # an 8-bit image: stored as bytes, exactly
        return _array_doc(u8, what, "unorm8")
    return _array_doc(a, what, "float32")


def _unorm8(u8: np.ndarray) -> np.ndarray:
    return u8.astype(np.float32) / np.float32(255.0)


def _shader_states(shader) -> dict:
    from ._states import blend_factors

    try:
        blending = list(blend_factors(getattr(shader, "blending", "opaque")))
    except (TypeError, ValueError):
        blending = ["one", "zero"]
    mask = getattr(shader, "color_mask", (True, True, True, True))
    return {
        "culling": str(getattr(shader, "culling", "back")),
        "blending": blending,
        "depth_test": str(getattr(shader, "depth_test", "less")),
        "depth_write": bool(getattr(shader, "depth_write", True)),
        "color_mask": [bool(m) for m in mask],
    }


def _param_doc(attrs) -> dict:
    name, default, shape, integer, bounds = attrs
    return {
        "name": name,
        "default": list(default),
        "shape": list(shape),
        "integer": bool(integer),
        "bounds": None if bounds is None else list(bounds),
    }


def _node_doc(ins: Instr, table: dict[str, tuple]) -> dict:
    d: dict[str, Any] = {"id": ins.out, "op": ins.op}
    if ins.op == "const":
        d["value"] = [_f32(v) for v in ins.attrs]
    elif ins.op == "param":
        d["name"] = ins.attrs[0]
        if table.get(ins.attrs[0]) != ins.attrs:  # a second declaration, other attributes
            d |= {k: v for k, v in _param_doc(ins.attrs).items() if k != "name"}
    elif ins.op == "attribute":
        d |= {"component": ins.attrs[0], "size": ins.attrs[1], "pad": float(ins.attrs[2])}
    elif ins.op == "builtin":
        d["name"] = ins.attrs[0]
    else:
        d["inputs"] = list(ins.args)
        if ins.op == "interpolate":
            d["perspective"] = bool(ins.attrs[0])
        elif ins.op == "sample_texture":
            tex, filt, mip, wrap = ins.attrs
            d |= {"texture": tex, "filter": filt, "mip": mip, "wrap": wrap}
        elif ins.op in ("construct", "extract", "overwrite"):
            d["components"] = list(ins.attrs[0])
    return d


def _shader_doc(shader) -> dict:
    prog = _program_of(shader)
    table = {p.name: (p.name, p.default, p.shape, p.integer, p.bounds) for p in prog.params}
    return {
        "name": str(getattr(shader, "name", None) or type(shader).__name__),
        "states": _shader_states(shader),
        "parameters": [_param_doc(a) for a in table.values()],
        "attributes": [{"component": c, "size": s, "pad": float(p)} for c, s, p in prog.attributes],
        "textures": list(prog.textures),
        "nodes": [_node_doc(ins, table) for ins in prog.instrs],
        "outputs": {"position": prog.position, "color": prog.color, "kills": list(prog.kills)},
    }


def shader_document(shader, scene=None, *, name: str | None = None) -> dict:
    """The JSON document (a dict of JSON values) `save_shader` writes for `shader` (a
    `jaxshade.Shader`, a `LoadedShader` or a multi-pass effect) with the optional
    `scene` (the dict `effect_scene` gives) and `name`; ``json.dumps`` of it is the file
    and `parse_shader` reads it back. See `save_shader` and docs/shader-files.md."""
    shaders: list = []
    ids: dict[int, int] = {}

    def add(s) -> int:
        if id(s) not in ids:
            _program_of(s)
            ids[id(s)] = len(shaders)
            shaders.append(s)
        return ids[id(s)]

    add(shader)
    for s in getattr(shader, "pass_shaders", lambda: [])():
        add(s)
    scene_doc = None if scene is None else _scene_doc(scene, add, shader)
    doc: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "name": str(name or getattr(shader, "file_name", None) or type(shader).__name__),
    }
    desc = getattr(shader, "description", "")
    if isinstance(desc, str) and desc:
        doc["description"] = desc
    doc["shaders"] = [_shader_doc(s) for s in shaders]
    if scene_doc is not None:
        doc["scene"] = scene_doc
    return doc


_SINGLE_KEYS = {"mesh", "camera", "params", "transform", "culling", "antialias"}
_COMMON_KEYS = {"size", "background", "time", "textures"}


def _scene_doc(scene, add, main) -> dict:
    from ._passes import Pass

    if isinstance(scene, list | tuple):
        scene = {"passes": list(scene)}
    if not isinstance(scene, Mapping):
        raise TypeError(f"`scene` must be a dict or a list of Pass, got {type(scene).__name__}")
    multi = "passes" in scene
    allowed = _COMMON_KEYS | ({"passes"} if multi else _SINGLE_KEYS)
    unknown = sorted(set(scene) - allowed)
    if unknown:
        raise ValueError(f"save_shader: unknown scene key(s) {unknown}; allowed: {sorted(allowed)}")
    meshes: list = []
    mesh_ids: dict[int, int] = {}

    def mesh_index(m, what) -> int:
        key = id(m)
        if key not in mesh_ids:
            mesh_ids[key] = len(meshes)
            meshes.append(_mesh_doc(m, what))
        return mesh_ids[key]

    out: dict[str, Any] = {}
    if scene.get("size") is not None:
        w, h = (int(s) for s in scene["size"])
        out["size"] = [w, h]
    out["background"] = _f32_list(_concrete(scene.get("background", (0, 0, 0, 1)), "background"))
    out["time"] = _f32(_concrete(scene.get("time", 0.0), "time"))
    textures: dict[Any, Any] = dict(scene.get("textures") or {})
    out["textures"] = {str(k): _texture_doc(v, f"texture {k!r}") for k, v in textures.items()}
    if multi:
        passes = []
        for i, p in enumerate(scene["passes"]):
            if not isinstance(p, Pass):
                raise TypeError(
                    f"scene passes[{i}] must be a jaxshade.Pass, got {type(p).__name__}"
                )
            passes.append(_pass_doc(p, add(p.shader), mesh_index(p.mesh, f"passes[{i}].mesh")))
        out["meshes"] = meshes
        out["passes"] = passes
        return out
    if scene.get("mesh") is None:
        raise ValueError("save_shader: a single-draw scene needs a 'mesh'")
    out["mesh"] = mesh_index(scene["mesh"], "scene mesh")
    out["meshes"] = meshes
    cam = scene.get("camera")
    if cam is not None:
        out["camera"] = _camera_doc(cam)
    out["params"] = _params_doc(scene.get("params"), "scene params", main)
    if scene.get("transform") is not None:
        out["transform"] = _f32_list(_concrete(scene["transform"], "transform"))
    if scene.get("culling") is not None:
        out["culling"] = str(scene["culling"])
    out["antialias"] = bool(scene.get("antialias", True))
    return out


def _params_doc(params, what: str, shader) -> dict:
    infos = {p.name: p for p in _program_of(shader).params}
    out = {}
    for k, v in (params or {}).items():
        name = _ops.canonical_name(str(k))
        if name not in infos:
            valid = ", ".join(sorted(infos)) or "(none)"
            raise ValueError(f"save_shader: {what}: unknown parameter {k!r}; valid: {valid}")
        a = _finite(np.asarray(_concrete(v, f"{what} {k!r}"), np.float32), f"{what} {k!r}")
        if a.size != infos[name].size:
            raise ValueError(f"save_shader: {what}: parameter {k!r} needs {infos[name].size} "
                             f"number(s), got {a.size}")  # fmt: skip
        out[name] = _f32_list(a)
    return out


def _camera_doc(cam) -> dict:
    if not isinstance(cam, Camera):
        raise TypeError(f"a scene camera must be a jaxshade.Camera, got {type(cam).__name__}")
    d: dict[str, Any] = {
        k: _f32_list(_concrete(getattr(cam, k), f"camera {k}")) for k in ("eye", "target", "up")
    }
    for k in ("fov_y", "aspect", "near", "far", "width"):
        d[k] = _f32(_concrete(getattr(cam, k), f"camera {k}"))
    d["orthographic"] = bool(cam.ortho)
    return d


def _mesh_doc(m, what: str) -> dict:
    if isinstance(m, str):
        m = (m, {})
    if isinstance(m, tuple):
        name, args = m
        key = str(name).replace("-", "_")
        spec = {"builtin": key, "args": dict(args)}
        _parse_builtin_mesh(json.loads(json.dumps(spec)), what)  # the loader's checks
        return spec
    if not isinstance(m, Mesh):
        raise TypeError(f"{what} must be a jaxshade.Mesh or a built-in mesh name, got {m!r}")
    spec = _MESH_SPECS.get(m)
    if spec is not None:
        return json.loads(json.dumps(spec))
    d: dict[str, Any] = {
        "positions": _array_doc(_concrete(m.positions, what), what),
        "triangles": _array_doc(_concrete(m.triangles, what), what, "int32"),
    }
    for k in ("normals", "uvs", "colors"):
        a = getattr(m, k)
        if a is not None:
            d[k] = _array_doc(_concrete(a, what), f"{what} {k}")
    if m.attributes:
        d["attributes"] = {
            k: _array_doc(_concrete(a, what), f"{what} {k}") for k, a in m.attributes.items()
        }
    return d


def _pass_doc(p, shader_index: int, mesh_index: int) -> dict:
    from ._states import blend_factors

    d: dict[str, Any] = {"shader": shader_index, "mesh": mesh_index}
    d["camera"] = None if p.camera is None else _camera_doc(p.camera)
    d["target"] = p.target
    d["size"] = None if p.size is None else [int(s) for s in p.size]
    d["params"] = _params_doc(p.params, "pass params", p.shader)
    d["blending"] = list(blend_factors(p.blending))
    d["depth_test"] = str(p.depth_test)
    d["depth_write"] = bool(p.depth_write)
    d["culling"] = p.culling
    d["color_mask"] = [bool(m) for m in p.color_mask]
    d["priority"] = float(p.priority)
    d["transform"] = None if p.transform is None else _f32_list(_concrete(p.transform, "transform"))
    d["clear"] = _f32_list(_concrete(p.clear, "clear"))
    d["antialias"] = bool(p.antialias)
    d["max_layers"] = int(p.max_layers)
    d["max_fragments"] = None if p.max_fragments is None else int(p.max_fragments)
    d["name"] = p.name
    return d


def _dumps(doc) -> str:
    """JSON with short values on one line and long ones broken over lines, readably."""
    out: list[str] = []

    def emit(v, indent: str) -> None:
        flat = json.dumps(v, allow_nan=False, ensure_ascii=False)
        if len(flat) + len(indent) <= 100 or not isinstance(v, dict | list) or not v:
            out.append(flat)
            return
        inner = indent + "  "
        out.append("{\n" if isinstance(v, dict) else "[\n")
        items = list(v.items()) if isinstance(v, dict) else [(None, x) for x in v]
        for i, (k, x) in enumerate(items):
            out.append(inner)
            if k is not None:
                out.append(json.dumps(k, ensure_ascii=False) + ": ")
            emit(x, inner)
            out.append(",\n" if i < len(items) - 1 else "\n")
        out.append(indent + ("}" if isinstance(v, dict) else "]"))

    emit(doc, "")
    return "".join(out) + "\n"


class _Captured(Exception):
    pass


def effect_scene(effect, size=(256, 256), params=None, mesh=None, time=None) -> dict:
    """The scene an effect draws, as the dict `save_shader` takes.

    Uses only the effect protocol (`default_mesh`, `prepare_mesh`, `default_camera`,
    `render_kwargs`, `render_scene`). A multi-pass effect's `render_scene` is run with
    `jaxshade.render_passes` replaced by a recorder (nothing is rendered), so the passes
    are exactly those it would draw at `size` and `time`: meshes, cameras and transforms
    computed in Python for that frame (the particles' back-to-front order, a spinning
    part's matrix, a portal's virtual camera) are stored as they are at that time. (The
    replacement is process-wide while `render_scene` runs: do not render from another
    thread meanwhile.)
    """
    import jaxshade

    kw = dict(effect.render_kwargs()) if hasattr(effect, "render_kwargs") else {}
    t = kw.pop("time", 0.0) if time is None else time
    if mesh is None and hasattr(effect, "default_mesh"):
        mesh = effect.default_mesh()
        mesh = effect.prepare_mesh(mesh) if hasattr(effect, "prepare_mesh") else mesh
    size = (int(size[0]), int(size[1]))
    if hasattr(effect, "render_scene"):
        got: dict[str, Any] = {}

        def record(passes, size=(256, 256), background=(0.0, 0.0, 0.0, 1.0), textures=None,
                   *, time=0.0, return_targets=False):  # fmt: skip
            got.update(passes=list(passes), size=size, background=background,
                       textures=textures, time=time)  # fmt: skip
            raise _Captured

        real = jaxshade.render_passes
        jaxshade.render_passes = record
        try:
            effect.render_scene(size, params=params, mesh=mesh, time=t)
        except _Captured:
            pass
        finally:
            jaxshade.render_passes = real
        if not got:
            raise ValueError(
                f"{type(effect).__name__}.render_scene did not draw through "
                "jaxshade.render_passes: its scene cannot be captured"
            )
        return {"passes": got["passes"], "size": tuple(got["size"]),
                "background": got["background"], "time": got["time"],
                "textures": dict(got["textures"] or {})}  # fmt: skip
    unknown = sorted(set(kw) - _SINGLE_KEYS - _COMMON_KEYS)
    if unknown:
        raise ValueError(f"{type(effect).__name__}.render_kwargs() has keys a scene cannot hold: "
                         f"{unknown}")  # fmt: skip
    cam = (
        effect.default_camera(aspect=size[0] / size[1])
        if hasattr(effect, "default_camera")
        else None
    )
    return {
        **kw,
        "mesh": mesh,
        "camera": cam,
        "size": size,
        "time": t,
        "params": dict(params or {}),
    }


# ======================================================================================
# Reading


def load_shader(path) -> LoadedShader:
    """Read the shader file `path` into a `LoadedShader` (a `jaxshade.Shader`).

    The loaded shader's `program` equals the saved one; use it with `jaxshade.render`,
    `Pass`, `.parameters`, `.listing()`. `.scene` is the file's scene (as the dict
    `save_shader` takes) or None, and `.render_scene(size)` draws it.

    Raises:
        FileNotFoundError: no file at `path`.
        ShaderFileError (a ValueError): the file is not a valid shader file; the message
            names the file, the JSON path and what was expected.
    """
    path = os.fspath(path)
    limit = LIMITS["file_bytes"]
    size = os.path.getsize(path)
    if size > limit:
        raise ShaderFileError(f"{path}: the file has {size} bytes, more than the limit {limit}")
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    try:
        return parse_shader(data)
    except ShaderFileError as e:
        raise ShaderFileError(f"{path}: {e}") from None


def parse_shader(data: bytes | str) -> LoadedShader:
    """`load_shader` for the text (or UTF-8 bytes) of a shader file: `data` is the JSON
    document (`shader_document` gives it as a dict: ``json.dumps`` it). Never executes
    anything; the same checks, limits and messages as `load_shader`.

    Raises:
        ShaderFileError (a ValueError): not a valid shader file; the message names the
            JSON path (``shaders[0].nodes[12].inputs``) and what was expected.
    """
    if isinstance(data, bytes | bytearray):
        if len(data) > LIMITS["file_bytes"]:
            raise _err("file", f"more than {LIMITS['file_bytes']} bytes")
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as e:
            raise _err("file", f"not UTF-8 text (byte {e.start})") from None
    elif isinstance(data, str):
        text = data
        if len(text) > LIMITS["file_bytes"]:
            raise _err("file", f"more than {LIMITS['file_bytes']} characters")
    else:
        raise TypeError(f"parse_shader takes str or bytes, got {type(data).__name__}")
    _check_depth(text)
    try:
        doc = json.loads(text, parse_constant=_no_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as e:
        raise _err("file", f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except RecursionError:  # pragma: no cover - _check_depth bounds the nesting
        raise _err("file", "nested too deeply") from None
    except ValueError as e:  # NaN / Infinity, duplicate keys, a 5000-digit integer
        raise _err("file", str(e)) from None
    token = _BUDGET.set([LIMITS["decoded_bytes"]])
    try:
        return _parse_document(doc)
    finally:
        _BUDGET.reset(token)


_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def _check_depth(text: str) -> None:
    depth, limit = 0, LIMITS["depth"]
    for m in _TOKENS.finditer(text):
        c = m.group()
        if c in "[{":
            depth += 1
            if depth > limit:
                raise _err("file", f"JSON nested deeper than {limit} levels")
        elif c in "]}":
            depth -= 1


def _no_constant(name: str):
    raise ValueError(f"{name} is not allowed (numbers must be finite)")


def _no_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r} in an object")
        out[k] = v
    return out


# -- small typed readers ------------------------------------------------------------------


def _type(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, int | float):
        return f"the number {x!r}"
    if isinstance(x, str):
        return f"the string {x[:40]!r}"
    if isinstance(x, list):
        return f"a list of {len(x)}"
    return "an object"


def _obj(x, path: str, required: Sequence[str] = (), optional: Sequence[str] = ()) -> dict:
    if not isinstance(x, dict):
        raise _err(path, f"expected an object, got {_type(x)}")
    for k in required:
        if k not in x:
            raise _err(path, f"missing key {k!r}")
    allowed = set(required) | set(optional)
    for k in x:
        if k not in allowed and not k.startswith("x-"):
            raise _err(path, f"unexpected key {k!r}; expected: {', '.join(sorted(allowed))}")
    return x


def _list(x, path: str, lo: int = 0, hi: int | None = None) -> list:
    if not isinstance(x, list):
        raise _err(path, f"expected a list, got {_type(x)}")
    if len(x) < lo or (hi is not None and len(x) > hi):
        want = f"{lo}" if hi == lo else f"{lo} to {hi}" if hi is not None else f"at least {lo}"
        raise _err(path, f"expected a list of {want} items, got {len(x)}")
    return x


def _str(x, path: str, choices: Sequence[str] | None = None, empty: bool = False) -> str:
    if not isinstance(x, str):
        raise _err(path, f"expected a string, got {_type(x)}")
    if choices is not None and x not in choices:
        raise _err(path, f"{x[:60]!r} is not one of: {', '.join(choices)}")
    if (not x and not empty) or len(x) > LIMITS["name"]:
        raise _err(path, f"expected a string of 1 to {LIMITS['name']} characters")
    return x


def _bool(x, path: str) -> bool:
    if not isinstance(x, bool):
        raise _err(path, f"expected true or false, got {_type(x)}")
    return x


def _int(x, path: str, lo: int, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        if isinstance(x, float) and x.is_integer() and lo <= x <= hi:
            return int(x)
        raise _err(path, f"expected an integer in [{lo}, {hi}], got {_type(x)}")
    if not lo <= x <= hi:
        raise _err(path, f"expected an integer in [{lo}, {hi}], got {x}")
    return x


def _num(x, path: str, f32: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise _err(path, f"expected a number, got {_type(x)}")
    try:
        v = float(x)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v) or (f32 and abs(v) > 3.4028234663852886e38):
        raise _err(path, f"{x!r} is out of range (numbers must be finite float32)")
    return v


def _nums(x, path: str, n: int | None = None, f32: bool = True, hi: int | None = None) -> list:
    xs = _list(x, path, n if n is not None else 1, n if n is not None else hi)
    return [_num(v, f"{path}[{i}]", f32) for i, v in enumerate(xs)]


def _opt(d: dict, key: str, default, read):
    return default if d.get(key) is None else read(d[key])


# -- arrays -----------------------------------------------------------------------------------

_ITEMSIZE = {"float32": 4, "int32": 4, "unorm8": 1}


def _array(x, path: str, dtypes: Sequence[str], ndims: Sequence[int], max_elems: int,
           check=None) -> np.ndarray:  # fmt: skip
    """A float32 / int32 array from nested lists or an encoded {"dtype", "shape", "data"}."""
    if isinstance(x, dict):
        return _encoded_array(x, path, dtypes, ndims, max_elems, check)
    if not isinstance(x, list):
        raise _err(path, f"expected an array (nested lists or an encoded object), got {_type(x)}")
    shape, probe = [], x
    while isinstance(probe, list):
        shape.append(len(probe))
        if math.prod(shape) > max_elems:
            raise _err(path, f"more than {max_elems} elements")
        probe = probe[0] if probe else None
    if len(shape) not in ndims:
        raise _err(path, f"expected {' or '.join(map(str, ndims))} dimension(s), got {len(shape)}")
    if check is not None:
        check(shape)
    _spend(math.prod(shape) * 8, path)
    try:
        arr = np.array(x)
    except (ValueError, TypeError, OverflowError):
        raise _err(path, "expected a rectangular array of numbers") from None
    if arr.dtype.kind not in "iuf" or arr.ndim != len(shape):
        raise _err(path, "expected a rectangular array of numbers")
    if "int32" in dtypes:
        f = arr.astype(np.float64)
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)) or np.any(np.abs(f) >= 2**31):
            raise _err(path, "expected integers")
        return f.astype(np.int32)
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)) or np.any(np.abs(out) > 3.4028234663852886e38):
        raise _err(path, "expected finite float32 numbers")
    return out.astype(np.float32)


def _encoded_array(x, path, dtypes, ndims, max_elems, check=None) -> np.ndarray:
    d = _obj(x, path, ("dtype", "shape", "data"), ("compression",))
    dtype = _str(d["dtype"], f"{path}.dtype", tuple(dtypes))
    shape = [_int(s, f"{path}.shape[{i}]", 0, max_elems)
             for i, s in enumerate(_list(d["shape"], f"{path}.shape", 0, 8))]  # fmt: skip
    if len(shape) not in ndims:
        raise _err(f"{path}.shape", f"expected {' or '.join(map(str, ndims))} dimension(s)")
    n = math.prod(shape)
    if n > max_elems:
        raise _err(f"{path}.shape", f"{shape} has more than {max_elems} elements")
    if check is not None:
        check(shape)
    nbytes = n * _ITEMSIZE[dtype]
    _spend(n * 4, path)  # decoded to float32 / int32
    data = d["data"]
    if not isinstance(data, str):
        raise _err(f"{path}.data", f"expected a base64 string, got {_type(data)}")
    comp = _opt(
        d, "compression", "none", lambda c: _str(c, f"{path}.compression", ("zlib", "none"))
    )
    if comp == "none" and len(data) != 4 * -(-nbytes // 3):
        raise _err(f"{path}.data", f"expected {4 * -(-nbytes // 3)} base64 characters for "
                   f"{nbytes} bytes, got {len(data)}")  # fmt: skip
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise _err(f"{path}.data", "not valid base64") from None
    if comp == "zlib":
        dec = zlib.decompressobj()
        try:
            raw = dec.decompress(raw, nbytes + 1)
        except zlib.error:
            raise _err(f"{path}.data", "not valid zlib data") from None
        if not dec.eof or dec.unconsumed_tail or dec.unused_data:
            if len(raw) <= nbytes:
                raise _err(f"{path}.data", "truncated zlib data")
            raise _err(f"{path}.data", f"more than the {nbytes} bytes of shape {shape}")
    if len(raw) != nbytes:
        raise _err(f"{path}.data", f"{len(raw)} bytes, expected {nbytes} for shape {shape}")
    if dtype == "unorm8":
        return _unorm8(np.frombuffer(raw, np.uint8).reshape(shape))
    arr = np.frombuffer(raw, "<f4" if dtype == "float32" else "<i4").reshape(shape)
    arr = arr.astype(np.float32 if dtype == "float32" else np.int32)
    if dtype == "float32" and not np.all(np.isfinite(arr)):
        raise _err(f"{path}.data", "non-finite values")
    return arr


# -- the document --------------------------------------------------------------------------


def _parse_document(doc) -> LoadedShader:
    d = _obj(doc, "file", ("format", "version", "shaders"), ("name", "description", "scene"))
    if d["format"] != FORMAT:
        raise _err("format", f"expected {FORMAT!r}, got {_type(d['format'])}")
    version = _int(d["version"], "version", 1, 1 << 30)
    if version > VERSION:
        raise _err("version", f"version {version} is newer than this jaxshade reads ({VERSION}); "
                   "upgrade jaxshade")  # fmt: skip
    name = _opt(d, "name", "shader", lambda x: _str(x, "name"))
    desc = d.get("description", "")
    if not isinstance(desc, str) or len(desc) > 4096:
        raise _err("description", "expected a string of at most 4096 characters")
    raw = _list(d["shaders"], "shaders", 1, LIMITS["shaders"])
    parsed = [_parse_shader(s, f"shaders[{i}]") for i, s in enumerate(raw)]
    shaders = [
        LoadedShader(prog, name=sname, states=states, description=desc if i == 0 else "")
        for i, (prog, sname, states) in enumerate(parsed)
    ]
    main = shaders[0]
    main._others = shaders[1:]
    main.file_name = name
    if d.get("scene") is not None:
        main.scene = _parse_scene(d["scene"], "scene", shaders)
    return main


def _parse_states(x, path: str) -> dict:
    d = _obj(x, path, (), ("culling", "blending", "depth_test", "depth_write", "color_mask"))
    return {
        "culling": _opt(d, "culling", "back", lambda v: _str(v, f"{path}.culling", CULLING_MODES)),
        "blending": _opt(
            d, "blending", ("one", "zero"), lambda v: _blending(v, f"{path}.blending")
        ),
        "depth_test": _opt(
            d, "depth_test", "less", lambda v: _str(v, f"{path}.depth_test", DEPTH_TESTS)
        ),  # fmt: skip
        "depth_write": _opt(d, "depth_write", True, lambda v: _bool(v, f"{path}.depth_write")),
        "color_mask": _opt(d, "color_mask", (True,) * 4, lambda v: _mask(v, f"{path}.color_mask")),
    }


def _blending(x, path: str) -> tuple[str, str]:
    if isinstance(x, str):
        return PRESETS[_str(x, path, tuple(PRESETS))]
    src, dst = _list(x, path, 2, 2)
    return _str(src, f"{path}[0]", FACTORS), _str(dst, f"{path}[1]", FACTORS)


def _mask(x, path: str) -> tuple[bool, bool, bool, bool]:
    m = _list(x, path, 4, 4)
    a, b, c, e = (_bool(v, f"{path}[{i}]") for i, v in enumerate(m))
    return a, b, c, e


def _param_attrs(d: dict, path: str, name: str) -> tuple:
    lim = LIMITS["components"]
    default = tuple(_nums(d["default"], f"{path}.default", f32=False, hi=lim))
    implied = [] if len(default) == 1 else [len(default)]  # as np.shape(default)
    raw_shape = _list(d.get("shape", implied), f"{path}.shape", 0, 8)
    shape = tuple(_int(s, f"{path}.shape[{i}]", 0, lim) for i, s in enumerate(raw_shape))
    if math.prod(shape) != len(default):
        raise _err(
            f"{path}.shape", f"{list(shape)} does not hold the {len(default)} default value(s)"
        )
    integer = _bool(d.get("integer", False), f"{path}.integer")
    if integer and len(default) != 1:
        raise _err(f"{path}.integer", "an integer parameter must be a scalar")
    bounds = d.get("bounds")
    if bounds is not None:
        b = _list(bounds, f"{path}.bounds", 2, 2)
        bounds = tuple(
            None if v is None else _num(v, f"{path}.bounds[{i}]") for i, v in enumerate(b)
        )
    return (name, default, shape, integer, bounds)


_PARAM_KEYS = ("name", "default", "shape", "integer", "bounds")


def _parse_shader(x, path: str) -> tuple[Program, str, dict]:
    keys = ("name", "states", "attributes", "textures")
    d = _obj(x, path, ("parameters", "nodes", "outputs"), keys)
    sname = _opt(d, "name", "LoadedShader", lambda v: _str(v, f"{path}.name"))
    states = _parse_states(d.get("states") or {}, f"{path}.states")
    # The parameter table: declaration order, defaults, shapes, integer flags, bounds.
    table: dict[str, tuple] = {}
    for i, p in enumerate(_list(d["parameters"], f"{path}.parameters", 0, LIMITS["nodes"])):
        pp = f"{path}.parameters[{i}]"
        e = _obj(p, pp, ("name", "default"), ("shape", "integer", "bounds"))
        name = _str(e["name"], f"{pp}.name")
        if _ops.canonical_name(name) != name:
            raise _err(
                f"{pp}.name", f"{name!r} is not canonical; write {_ops.canonical_name(name)!r}"
            )
        if name in table:
            raise _err(f"{pp}.name", f"parameter {name!r} is declared twice")
        table[name] = _param_attrs(e, pp, name)
    order = {n: k for k, n in enumerate(table)}
    nodes = _list(d["nodes"], f"{path}.nodes", 1, LIMITS["nodes"])
    instrs: list[Instr] = []
    kinds: list[int] = []
    used: set[str] = set()
    for i, nd in enumerate(nodes):
        ins, kind = _parse_node(
            nd, f"{path}.nodes[{i}]", i, len(nodes), instrs, kinds, table, order
        )
        if ins.op == "param" and ins.attrs == table[ins.attrs[0]]:
            used.add(ins.attrs[0])
        instrs.append(ins)
        kinds.append(kind)
    for name in table:
        if name not in used:
            raise _err(f"{path}.parameters[{order[name]}]", f"parameter {name!r} is not used by "
                       "any node with these attributes")  # fmt: skip
    out = _obj(d["outputs"], f"{path}.outputs", ("position", "color"), ("kills",))
    n = len(instrs)

    def ref(v, p):
        i = _int(v, p, 0, 1 << 31)
        if i >= n:
            raise _err(p, f"node {i} does not exist")
        return i

    pos = ref(out["position"], f"{path}.outputs.position")
    col = ref(out["color"], f"{path}.outputs.color")
    raw_kills = _list(out.get("kills", []), f"{path}.outputs.kills", 0, n)
    kills = tuple(ref(k, f"{path}.outputs.kills[{j}]") for j, k in enumerate(raw_kills))
    if instrs[pos].size != 4 or kinds[pos] == FRAGMENT:
        raise _err(f"{path}.outputs.position", f"node {pos} must be a float4 of the vertex stage")
    if instrs[col].size not in (3, 4) or kinds[col] == VERTEX:
        raise _err(f"{path}.outputs.color", f"node {col} must be a float3 or float4 of the "
                   "fragment stage (interpolate vertex values)")  # fmt: skip
    for j, k in enumerate(kills):
        if kinds[k] == VERTEX:
            raise _err(f"{path}.outputs.kills[{j}]", f"node {k} is a vertex-stage value")
    try:
        prog = _finish(instrs, pos, col, kills)
    except ValueError as e:  # pragma: no cover - duplicate declarations are checked above
        raise _err(path, str(e)) from None
    if "attributes" in d:
        want = [{"component": c, "size": s, "pad": float(p)} for c, s, p in prog.attributes]
        got = _list(d["attributes"], f"{path}.attributes", 0, n)
        if got != want:
            raise _err(f"{path}.attributes", f"does not match the nodes' vertex attributes {want}")
    if "textures" in d:
        got = _list(d["textures"], f"{path}.textures", 0, n)
        if got != list(prog.textures):
            raise _err(f"{path}.textures", f"does not match the textures the nodes sample "
                       f"{list(prog.textures)}")  # fmt: skip
    return prog, sname, states


_NODE_KEYS = {
    "const": ("value",),
    "param": _PARAM_KEYS,
    "attribute": ("component", "size", "pad"),
    "builtin": ("name",),
    "interpolate": ("inputs", "perspective"),
    "sample_texture": ("inputs", "texture", "filter", "mip", "wrap"),
    "construct": ("inputs", "components"),
    "extract": ("inputs", "components"),
    "overwrite": ("inputs", "components"),
}


def _parse_node(nd, p, i, count, instrs, kinds, table, order) -> tuple[Instr, int]:
    if not isinstance(nd, dict):
        raise _err(p, f"expected an object, got {_type(nd)}")
    if "op" not in nd:
        raise _err(p, "missing key 'op'")
    op = nd["op"]
    if not isinstance(op, str) or op not in _ARITY:
        raise _err(f"{p}.op", f"unknown op {_type(op)}; expected one of: {', '.join(OPS)}")
    _obj(nd, p, ("op",), ("id", *_NODE_KEYS.get(op, ("inputs",))))
    if "id" in nd and _int(nd["id"], f"{p}.id", 0, 1 << 31) != i:
        raise _err(f"{p}.id", f"is {nd['id']}, but this is node {i} (ids are list positions)")
    lo, hi = _ARITY[op]
    out: list[int] = []
    if hi:
        raw = _list(nd.get("inputs"), f"{p}.inputs", lo, hi)
        for j, a in enumerate(raw):
            a = _int(a, f"{p}.inputs[{j}]", -(1 << 31), 1 << 31)
            if not 0 <= a < count:
                raise _err(f"{p}.inputs[{j}]", f"node {a} does not exist")
            if a >= i:
                raise _err(f"{p}.inputs[{j}]", f"node {a} is not before node {i} (inputs must "
                           "refer to earlier nodes)")  # fmt: skip
            out.append(a)
    args = tuple(out)
    sizes = [instrs[a].size for a in args]
    akinds = [kinds[a] for a in args]
    attrs: tuple = ()
    serial = 0
    if op == "const":
        vals = _nums(nd.get("value"), f"{p}.value", hi=LIMITS["components"])
        attrs = tuple(float(v) for v in np.asarray(vals, np.float32))
        size, kind = len(attrs), CONST
    elif op == "param":
        name = _str(nd.get("name"), f"{p}.name")
        if name not in table:
            raise _err(f"{p}.name", f"parameter {name!r} is not declared in parameters")
        base = table[name]
        if any(k in nd for k in _PARAM_KEYS[1:]):
            e = {"default": list(base[1]), "shape": list(base[2]), "integer": base[3],
                 "bounds": None if base[4] is None else list(base[4])} | nd  # fmt: skip
            if "default" in nd and "shape" not in nd:
                del e["shape"]  # implied by the default, as for a declaration
            attrs = _param_attrs(e, p, name)
            if len(attrs[1]) != len(base[1]) or attrs[3] != base[3]:
                raise _err(p, f"parameter {name!r} is declared with another type than in "
                           "parameters")  # fmt: skip
        else:
            attrs = base
        size, kind = len(attrs[1]), UNIFORM
        serial = 2 * order[name] + (0 if attrs == base else 1)
    elif op == "attribute":
        comp = _str(nd.get("component"), f"{p}.component")
        size = _int(nd.get("size"), f"{p}.size", 1, 4)
        pad = _num(nd.get("pad", 0.0), f"{p}.pad", f32=True)
        attrs, kind = (comp, size, pad), VERTEX
    elif op == "builtin":
        name = _str(nd.get("name"), f"{p}.name", tuple(_BUILTIN_SIZES))
        attrs, size, kind = (name,), _BUILTIN_SIZES[name], _BUILTIN_KINDS[name]
    elif op == "interpolate":
        if akinds[0] != VERTEX:
            raise _err(f"{p}.inputs[0]", f"node {args[0]} is not a vertex-stage value")
        attrs = (_bool(nd.get("perspective", True), f"{p}.perspective"),)
        size, kind = sizes[0], FRAGMENT
    elif op == "sample_texture":
        if sizes[0] != 2 or akinds[0] == VERTEX:
            raise _err(f"{p}.inputs[0]", f"node {args[0]} must be a float2 uv of the fragment "
                       "stage")  # fmt: skip
        attrs = (
            _str(nd.get("texture"), f"{p}.texture"),
            _str(nd.get("filter", "linear"), f"{p}.filter", _ops.FILTERS),
            _str(nd.get("mip", "none"), f"{p}.mip", _ops.MIPMAPS),
            _str(nd.get("wrap", "repeat"), f"{p}.wrap", _ops.WRAPS),
        )
        size, kind = 4, FRAGMENT
    else:
        if VERTEX in akinds and FRAGMENT in akinds:
            raise _err(p, "mixes a vertex-stage and a fragment-stage input; interpolate the "
                       "vertex value first")  # fmt: skip
        kind = max(akinds)
        if kind == CONST:
            raise _err(p, "every input is a constant: fold it into a const node")
        if op in ("construct", "extract", "overwrite"):
            idx = _list(nd.get("components"), f"{p}.components", 1, 16)
            span = sum(sizes) if op == "construct" else sizes[0]
            comps = tuple(_int(c, f"{p}.components[{j}]", 0, span - 1) for j, c in enumerate(idx))
            attrs = (comps,)
            size = len(comps)
            if op == "overwrite":
                if len(set(comps)) != len(comps) or sizes[1] not in (1, len(comps)):
                    raise _err(f"{p}.components", f"cannot write a {sizes[1]}-component value "
                               f"into components {list(comps)}")  # fmt: skip
                size = sizes[0]
        else:
            fake = tuple(Node("input", (), s, k) for s, k in zip(sizes, akinds, strict=True))
            try:
                size = _ops.result_size(op, fake, (), p)
            except ValueError as e:
                raise ShaderFileError(str(e)) from None
    return Instr(i, op, args, attrs, size, _STAGE_OF[kind], "", serial), kind


# -- scenes -----------------------------------------------------------------------------------


def _parse_scene(x, path: str, shaders: list[LoadedShader]) -> dict:
    single = ("mesh", "camera", "params", "transform", "culling", "antialias")
    d = _obj(x, path, (), ("size", "background", "time", "textures", "meshes", "passes", *single))
    multi = d.get("passes") is not None
    if multi:
        extra = [k for k in single if k in d]
        if extra:
            raise _err(f"{path}.{extra[0]}", "a scene with passes sets this per pass")
    elif "mesh" not in d:
        raise _err(path, "missing key 'mesh' (or 'passes')")
    sc: dict[str, Any] = {}
    if d.get("size") is not None:
        w, h = (_int(v, f"{path}.size[{i}]", 1, MAX_SIZE)
                for i, v in enumerate(_list(d["size"], f"{path}.size", 2, 2)))  # fmt: skip
        sc["size"] = (w, h)
    sc["background"] = tuple(_opt(d, "background", [0.0, 0.0, 0.0, 1.0],
                                  lambda v: _rgba(v, f"{path}.background")))  # fmt: skip
    sc["time"] = _opt(d, "time", 0.0, lambda v: _num(v, f"{path}.time", f32=True))
    raw_tex = d.get("textures") or {}
    if not isinstance(raw_tex, dict):
        raise _err(f"{path}.textures", f"expected an object, got {_type(raw_tex)}")
    if len(raw_tex) > LIMITS["textures"]:
        raise _err(f"{path}.textures", f"more than {LIMITS['textures']} textures")
    textures = {}
    for k, v in raw_tex.items():
        tp = f"{path}.textures[{k[:40]!r}]"
        _str(k, tp)
        textures[k] = _texture(v, tp)
    sc["textures"] = textures
    meshes = [_parse_mesh(m, f"{path}.meshes[{i}]")
              for i, m in enumerate(_list(d.get("meshes") or [], f"{path}.meshes", 0,
                                          LIMITS["meshes"]))]  # fmt: skip

    def mesh_at(v, p) -> Mesh:
        if isinstance(v, dict):
            return _parse_mesh(v, p)
        i = _int(v, p, 0, 1 << 31)
        if i >= len(meshes):
            raise _err(p, f"mesh {i} does not exist ({len(meshes)} in {path}.meshes)")
        return meshes[i]

    if not multi:
        main = shaders[0]
        mesh = mesh_at(d["mesh"], f"{path}.mesh")
        _check_mesh(main.program, mesh, f"{path}.mesh")
        sc["mesh"] = mesh
        if d.get("camera") is not None:
            sc["camera"] = _parse_camera(d["camera"], f"{path}.camera")
        sc["params"] = _parse_params(d.get("params") or {}, f"{path}.params", main.program)
        if d.get("transform") is not None:
            sc["transform"] = _matrix(d["transform"], f"{path}.transform")
        if d.get("culling") is not None:
            sc["culling"] = _str(d["culling"], f"{path}.culling", CULLING_MODES)
        sc["antialias"] = _opt(d, "antialias", True, lambda v: _bool(v, f"{path}.antialias"))
        _check_textures(main.program, textures, f"{path}.textures")
        return sc
    raw = _list(d["passes"], f"{path}.passes", 1, LIMITS["passes"])
    passes = [_parse_pass(p, f"{path}.passes[{i}]", shaders, mesh_at) for i, p in enumerate(raw)]
    from ._passes import texture_target

    targets = {p.target for p in passes if p.target is not None}
    for i, p in enumerate(passes):
        for tex in p.shader.program.textures:
            if tex not in textures and texture_target(tex) not in targets:
                raise _err(f"{path}.passes[{i}]", f"its shader samples texture {tex!r}, which no "
                           f"pass writes and {path}.textures does not give")  # fmt: skip
    sc["passes"] = passes
    return sc


def _rgba(x, path: str) -> list[float]:
    return _nums(_list(x, path, 3, 4), path)


def _matrix(x, path: str) -> np.ndarray:
    m = _array(x, path, ("float32",), (2,), 16)
    if m.shape != (4, 4):
        raise _err(path, f"expected a 4 x 4 matrix, got shape {list(m.shape)}")
    return m


def _texture(x, path: str) -> np.ndarray:
    side, texels = LIMITS["texture_side"], LIMITS["texels"]

    def check(shape):
        h, w, c = shape if len(shape) == 3 else (*shape, 1)
        if not (1 <= h <= side and 1 <= w <= side and 1 <= c <= 4) or h * w > texels:
            raise _err(path, f"a texture must be (H, W, C) with 1 <= H, W <= {side}, H W <= "
                       f"{texels} and C in 1..4, got {list(shape)}")  # fmt: skip

    return _array(x, path, ("float32", "unorm8"), (2, 3), texels * 4, check)


def _check_textures(prog: Program, textures: dict, path: str) -> None:
    for t in prog.textures:
        if t not in textures:
            raise _err(path, f"the shader samples texture {t!r}, which the scene does not give")
    for t in textures:
        if t not in prog.textures:
            raise _err(f"{path}[{t!r}]", f"the shader does not sample this texture (it samples: "
                       f"{', '.join(prog.textures) or 'none'})")  # fmt: skip


def _check_mesh(prog: Program, mesh: Mesh, path: str) -> None:
    have = mesh.components()
    for name, _size, _pad in prog.attributes:
        if name not in have:
            raise _err(path, f"the shader reads vertex attribute {name!r} but the mesh has only: "
                       f"{', '.join(sorted(have))}")  # fmt: skip


def _parse_params(x, path: str, *progs: Program) -> dict:
    if not isinstance(x, dict):
        raise _err(path, f"expected an object, got {_type(x)}")
    infos = {pi.name: pi for prog in progs for pi in prog.params}
    out = {}
    for k, v in x.items():
        name = _ops.canonical_name(k)
        if name not in infos:
            raise _err(f"{path}.{k[:40]}", f"unknown parameter; valid parameters: "
                       f"{', '.join(sorted(infos)) or '(none)'}")  # fmt: skip
        n = infos[name].size
        if isinstance(v, list):
            vals = _nums(v, f"{path}.{name}", n)
            out[name] = np.asarray(vals, np.float32)
        else:
            if n != 1:
                raise _err(f"{path}.{name}", f"expected a list of {n} numbers")
            out[name] = np.float32(_num(v, f"{path}.{name}", f32=True))
    return out


def _parse_camera(x, path: str) -> Camera:
    keys = ("eye", "target", "up", "fov_y", "aspect", "near", "far", "width", "orthographic")
    d = _obj(x, path, ("eye", "target"), keys)
    vec = {k: np.asarray(_nums(d.get(k, [0.0, 1.0, 0.0]), f"{path}.{k}", 3), np.float32)
           for k in ("eye", "target", "up")}  # fmt: skip
    defaults = {"fov_y": 45.0, "aspect": 1.0, "near": 0.1, "far": 100.0, "width": 2.0}
    sc = {k: np.float32(_opt(d, k, v, lambda z, k=k: _num(z, f"{path}.{k}", True)))
          for k, v in defaults.items()}  # fmt: skip
    ortho = _opt(d, "orthographic", False, lambda v: _bool(v, f"{path}.orthographic"))
    import jax.numpy as jnp

    cam = Camera(
        *(jnp.asarray(vec[k]) for k in ("eye", "target", "up")),
        *(jnp.asarray(sc[k]) for k in ("fov_y", "aspect", "near", "far", "width")),
        ortho=ortho,
    )
    try:
        cam._validate()
    except ValueError as e:
        raise _err(path, str(e)) from None
    return cam


def _parse_builtin_mesh(d: dict, path: str) -> Mesh:
    from . import meshes

    d = _obj(d, path, ("builtin",), ("args",))
    name = _str(d["builtin"], f"{path}.builtin", tuple(_MESH_ARGS))
    spec = _MESH_ARGS[name]
    args = d.get("args") or {}
    if not isinstance(args, dict):
        raise _err(f"{path}.args", f"expected an object, got {_type(args)}")
    kw: dict[str, Any] = {}
    for k, v in args.items():
        ap = f"{path}.args.{k[:40]}"
        if k not in spec:
            raise _err(ap, f"{name} takes no such argument; it takes: {', '.join(spec) or 'none'}")
        kind = spec[k]
        if kind[0] == "int":
            kw[k] = _int(v, ap, kind[1], kind[2])
        elif kind[0] == "size2" and isinstance(v, list):
            kw[k] = tuple(_nums(v, ap, 2))
        else:
            kw[k] = _num(v, ap, f32=True)
        if kind[0] != "int" and not np.all(np.asarray(kw[k]) > 0):
            raise _err(ap, "expected a positive number")
    try:
        mesh = meshes.get(name, **kw)
    except ValueError as e:
        raise _err(path, str(e)) from None
    _spend(sum(a.nbytes for a in (mesh.positions, mesh.triangles, mesh.normals, mesh.uvs)
               if a is not None), path)  # fmt: skip
    _MESH_SPECS[mesh] = {"builtin": name, "args": dict(args)}
    return mesh


def _parse_mesh(x, path: str) -> Mesh:
    if isinstance(x, dict) and "builtin" in x:
        return _parse_builtin_mesh(x, path)
    keys = ("positions", "triangles", "normals", "uvs", "colors", "attributes")
    d = _obj(x, path, ("positions", "triangles"), keys)
    nv, nt = LIMITS["vertices"], LIMITS["triangles"]
    pos = _array(d["positions"], f"{path}.positions", ("float32",), (2,), 3 * nv)
    if pos.size == 0:
        pos = pos.reshape(0, 3)
    if pos.shape[1] not in (2, 3):
        raise _err(f"{path}.positions", f"expected shape (V, 3), got {list(pos.shape)}")
    v = pos.shape[0]
    tri = _array(d["triangles"], f"{path}.triangles", ("int32",), (2,), 3 * nt)
    if tri.size == 0:
        tri = tri.reshape(0, 3)
    if tri.shape[1] != 3:
        raise _err(f"{path}.triangles", f"expected shape (T, 3), got {list(tri.shape)}")
    if tri.size and (tri.min() < 0 or tri.max() >= v):
        raise _err(f"{path}.triangles", f"vertex indices must be in [0, {v}), got "
                   f"{int(tri.min())}..{int(tri.max())}")  # fmt: skip
    extra: dict[str, Any] = {}
    for k, widths in (("normals", (3,)), ("uvs", (2,)), ("colors", (3, 4))):
        if d.get(k) is not None:
            a = _array(d[k], f"{path}.{k}", ("float32",), (2,), 4 * nv)
            if a.shape[0] != v or (a.ndim == 2 and a.shape[1] not in widths):
                raise _err(f"{path}.{k}", f"expected shape (V, {' or '.join(map(str, widths))}) "
                           f"with V = {v}, got {list(a.shape)}")  # fmt: skip
            extra[k] = a
    attrs = d.get("attributes") or {}
    if not isinstance(attrs, dict) or len(attrs) > 64:
        raise _err(f"{path}.attributes", "expected an object of at most 64 arrays")
    extra["attributes"] = {}
    for k, a in attrs.items():
        ap = f"{path}.attributes.{k[:40]}"
        _str(k, ap)
        arr = _array(a, ap, ("float32",), (1, 2), 4 * nv)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.shape[0] != v or not 1 <= arr.shape[1] <= 4:
            raise _err(
                ap, f"expected shape (V, k) with V = {v} and k in 1..4, got {list(arr.shape)}"
            )
        extra["attributes"][k] = arr
    try:
        return Mesh(pos, tri, **extra)
    except ValueError as e:
        raise _err(path, str(e)) from None


def _parse_pass(x, path: str, shaders: list[LoadedShader], mesh_at):
    from ._passes import Pass

    keys = ("camera", "target", "size", "params", "blending", "depth_test", "depth_write",
            "culling", "color_mask", "priority", "transform", "clear", "antialias", "max_layers",
            "max_fragments", "name")  # fmt: skip
    d = _obj(x, path, ("shader", "mesh"), keys)
    si = _int(d["shader"], f"{path}.shader", 0, 1 << 31)
    if si >= len(shaders):
        raise _err(f"{path}.shader", f"shader {si} does not exist ({len(shaders)} in shaders)")
    shader = shaders[si]
    mesh = mesh_at(d["mesh"], f"{path}.mesh")
    _check_mesh(shader.program, mesh, f"{path}.mesh")
    size = None
    if d.get("size") is not None:
        size = tuple(_int(v, f"{path}.size[{i}]", 1, LIMITS["texture_side"])
                     for i, v in enumerate(_list(d["size"], f"{path}.size", 2, 2)))  # fmt: skip
    kw: dict[str, Any] = dict(
        camera=None if d.get("camera") is None else _parse_camera(d["camera"], f"{path}.camera"),
        target=_opt(d, "target", None, lambda v: _str(v, f"{path}.target")),
        size=size,
        params=_parse_params(d.get("params") or {}, f"{path}.params", shader.program),
        blending=_opt(d, "blending", ("one", "zero"), lambda v: _blending(v, f"{path}.blending")),
        depth_test=_opt(d, "depth_test", "less", lambda v: _str(v, f"{path}.depth_test",
                                                                DEPTH_TESTS)),  # fmt: skip
        depth_write=_opt(d, "depth_write", True, lambda v: _bool(v, f"{path}.depth_write")),
        culling=_opt(d, "culling", None, lambda v: _str(v, f"{path}.culling", CULLING_MODES)),
        color_mask=_opt(d, "color_mask", (True,) * 4, lambda v: _mask(v, f"{path}.color_mask")),
        priority=_opt(d, "priority", 0.0, lambda v: _num(v, f"{path}.priority")),
        transform=_opt(d, "transform", None, lambda v: _matrix(v, f"{path}.transform")),
        clear=_opt(d, "clear", (0.0, 0.0, 0.0, 1.0), lambda v: _rgba(v, f"{path}.clear")),
        antialias=_opt(d, "antialias", True, lambda v: _bool(v, f"{path}.antialias")),
        max_layers=_opt(d, "max_layers", 64,
                        lambda v: _int(v, f"{path}.max_layers", 1, LIMITS["max_layers"])),
        max_fragments=_opt(d, "max_fragments", None,
                           lambda v: _int(v, f"{path}.max_fragments", 1, 1 << 40)),
        name=_opt(d, "name", None, lambda v: _str(v, f"{path}.name")),
    )  # fmt: skip
    return Pass(shader, mesh, **kw)


# ======================================================================================
# The loaded shader


class LoadedShader(Shader):
    """A shader read from a shader file: its graph is data (`program`), not Python.

    Usable wherever a `Shader` is: `jaxshade.render`, `jaxshade.Pass`, `.parameters`,
    `.parameter_info`, `.listing()`, `.program`. Render states from the file are
    attributes (`culling`, `blending`, `depth_test`, `depth_write`, `color_mask`).

    Attributes:
        name: the shader's name in the file (its class name when it was saved).
        file_name: the file's name field (an effect's name when written by `jaxshade save`).
        scene: the file's scene as the dict `save_shader` takes (Meshes, Camera, arrays;
            ``{"passes": [Pass, ...], ...}`` for a multi-pass scene), or None.
    """

    def __init__(self, program: Program, *, name: str = "LoadedShader", states=None,
                 description: str = "", scene=None):  # fmt: skip
        st = _parse_states({}, "states") if states is None else states
        self.__dict__["_jaxshade_program"] = program
        self.name = name
        self.file_name = name
        self.description = description
        self.culling = st["culling"]
        self.blending = tuple(st["blending"])
        self.depth_test = st["depth_test"]
        self.depth_write = st["depth_write"]
        self.color_mask = tuple(st["color_mask"])
        self.scene: dict | None = scene
        self._others: list[LoadedShader] = []

    def build(self) -> Program:
        """The program read from the file (nothing is traced again)."""
        return self.__dict__["_jaxshade_program"]

    def output_position(self):
        raise TypeError("a loaded shader's graph is data: use .program, not output_position()")

    def output_color(self):
        raise TypeError("a loaded shader's graph is data: use .program, not output_color()")

    def pass_shaders(self) -> list[Shader]:
        """The file's other shaders (those of a multi-pass scene), in file order."""
        return list(self._others)

    @property
    def parameters(self) -> dict:
        """{name: default} of the named parameters of every shader of the file (first
        shader first; a name declared by several takes its first default)."""
        out: dict = {}
        for s in (self, *self._others):
            for p in s.program.params:
                out.setdefault(p.name, p.default_value())
        return out

    @property
    def parameter_info(self) -> dict:
        """{name: ParamInfo} of the named parameters of every shader of the file."""
        out: dict = {}
        for s in (self, *self._others):
            for p in s.program.params:
                out.setdefault(p.name, p)
        return out

    # -- the effect protocol (so the command line and `jaxshade.animate` take it) ------
    def default_mesh(self) -> Mesh:
        """The scene's mesh (of its first pass drawing this shader), else an icosphere."""
        sc = self.scene or {}
        if "mesh" in sc:
            return sc["mesh"]
        for p in sc.get("passes", ()):
            if p.shader is self:
                return p.mesh
        from . import meshes

        return meshes.icosphere(3)

    def default_camera(self, aspect: float = 1.0) -> Camera:
        """The scene's camera, else `Camera.look_at(aspect=aspect)`."""
        sc = self.scene or {}
        cam = sc.get("camera")
        return cam if cam is not None else Camera.look_at(aspect=aspect)

    def prepare_mesh(self, mesh: Mesh) -> Mesh:
        return mesh

    def render_kwargs(self) -> dict:
        """background, time and textures of the scene (for `jaxshade.render`)."""
        sc = self.scene or {}
        kw: dict[str, Any] = {"background": sc.get("background", (0.0, 0.0, 0.0, 1.0)),
                              "time": sc.get("time", 0.0)}  # fmt: skip
        if sc.get("textures"):
            kw["textures"] = sc["textures"]
        return kw

    def scene_passes(self, params: Mapping[str, Any] | None = None, mesh=None) -> list:
        """The scene's passes with `params` applied to every pass whose shader declares
        them, and `mesh` (if given) in place of the mesh of the passes drawing this shader."""
        sc = self.scene or {}
        given = {_ops.canonical_name(str(k)): v for k, v in (params or {}).items()}
        valid = self.parameters
        for k in given:
            if k not in valid:
                raise ValueError(
                    f"unknown parameter {k!r}; valid parameters: {', '.join(sorted(valid))}"
                )
        out = []
        for p in sc.get("passes", ()):
            own = {pi.name for pi in p.shader.program.params}
            pp = dict(p.params or {}) | {k: v for k, v in given.items() if k in own}
            m = mesh if (mesh is not None and p.shader is self) else p.mesh
            out.append(dataclasses.replace(p, params=pp, mesh=m))
        return out

    def render_scene(self, size=None, params=None, mesh=None, time=None):
        """Draw the file's scene: its passes (`jaxshade.render_passes`), or its single
        draw (`jaxshade.render`); `size` defaults to the scene's (else 256 x 256), `time`
        to the scene's. `params` override the scene's values."""
        from ._passes import render_passes
        from ._render import render

        sc = self.scene or {}
        size = tuple(size) if size is not None else sc.get("size", (256, 256))
        t = sc.get("time", 0.0) if time is None else time
        bg = sc.get("background", (0.0, 0.0, 0.0, 1.0))
        if "passes" in sc:
            passes = self.scene_passes(params, mesh)
            return render_passes(passes, size, bg, sc.get("textures") or None, time=t)
        p = dict(sc.get("params") or {})
        p.update({_ops.canonical_name(str(k)): v for k, v in (params or {}).items()})
        mesh = mesh if mesh is not None else self.default_mesh()
        cam = self.default_camera(aspect=size[0] / size[1])
        return render(self, mesh, cam, size, params=p, textures=sc.get("textures") or None,
                      background=bg, time=t, transform=sc.get("transform"),
                      culling=sc.get("culling"), antialias=sc.get("antialias", True))  # fmt: skip

    def __repr__(self) -> str:
        return f"LoadedShader({self.name!r})"
