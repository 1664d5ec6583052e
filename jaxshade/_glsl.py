"""GLSL export: the compiled `Program` as a vertex and a fragment shader.

A sibling of the JAX lowering (`jaxshade._lower`): it reads the frozen SSA program of
`jaxshade._compile`, so the common subexpressions merged and the constants folded there
carry over, and the sources have one statement per program instruction. Nothing is
re-traced. Two dialects: ``"330"`` (desktop GLSL 3.30 core) and ``"webgl2"`` (GLSL ES
3.00, with ``precision highp`` qualifiers).

    glsl = js.to_glsl(shader, dialect="webgl2")
    glsl.vertex, glsl.fragment                  # the sources
    glsl.table()                                # uniforms, samplers, attributes (JSON-able)
    glsl.uniform_values(camera, params, time=t, size=(W, H))   # {uniform name: float32 array}
    glsl.mesh_arrays(mesh)                      # attribute arrays and indices to upload
    glsl.texture_levels(textures)               # {sampler name: [level 0, level 1, ...]}

Conventions (see docs/glsl.md):

- Matrices. jaxshade keeps Minko's row-vector convention: ``multiply4x4(v, m)`` is
  v × M with M stored flat, row-major, built-in matrices stored transposed. Uploading
  that flat array unchanged to a GLSL ``mat4`` (which reads it column-major) gives the
  transpose G = Mᵀ, and v × M = G · v: so ``multiply4x4(v, m)`` is ``m * v`` in GLSL and
  the built-in ``local_to_screen_matrix`` is the usual projection · view · model.
- Step-like operations keep jaxshade's exact forward values (``less_than(a, b)`` is
  ``b - a > 0``, ``fractional(x)`` is ``x - floor(x)``, ``mix`` is ``a + f (b - a)``);
  `normalize`, `length` and `power` use helpers with jaxshade's values at zero and for
  negative bases.
- Window-linear varyings (``interpolate(x, perspective=False)``) are ``noperspective`` in
  GLSL 3.30. GLSL ES has no ``noperspective``: the vertex stage writes x · w and the
  fragment stage multiplies by ``gl_FragCoord.w`` (the interpolated 1/w), which gives
  the window-linear value.
- ``edge_distance`` (the wireframe's window-space distances to the three edges) needs the
  mesh de-indexed with one-hot barycentric corners (the attribute ``a_js_bary``, as WebGL
  ports of Bærentzen et al.'s single-pass wireframe do): the fragment stage divides the
  window-linear barycentrics by the length of their screen gradients. `mesh_arrays`
  de-indexes the mesh when the program needs it.
- ``fragment_position`` is ``gl_FragCoord`` with y counted from the top (jaxshade's row 0
  is the top of the image).
- Textures: upload the (H, W, 4) array row 0 first, so that uv (0, 0) is the top-left
  texel as in jaxshade; mip levels are jaxshade's own (`construct_mip`), so that both
  sample the same pyramid.

Multi-pass effects (render targets sampled by later passes) are not exported as a whole:
`to_glsl` raises `GLSLExportError` naming the passes; ``pass_only=True`` exports the
shader's own pass alone (its render-target textures are then samplers the caller fills).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._compile import Instr, Program, dependencies
from ._errors import JaxshadeError


__all__ = ["DIALECTS", "GLSLExportError", "GLSLProgram", "glsl_mesh", "to_glsl"]

DIALECTS = ("webgl2", "330")

GL_FACTORS = {
    "zero": "ZERO",
    "one": "ONE",
    "source_color": "SRC_COLOR",
    "one_minus_source_color": "ONE_MINUS_SRC_COLOR",
    "source_alpha": "SRC_ALPHA",
    "one_minus_source_alpha": "ONE_MINUS_SRC_ALPHA",
    "destination_color": "DST_COLOR",
    "one_minus_destination_color": "ONE_MINUS_DST_COLOR",
    "destination_alpha": "DST_ALPHA",
    "one_minus_destination_alpha": "ONE_MINUS_DST_ALPHA",
}
"""jaxshade's blend factor names -> the OpenGL / WebGL enum names (without ``GL_``)."""

BUILTIN_SOURCES = {
    "local_to_screen_matrix": "P @ V @ M",
    "local_to_world_matrix": "M",
    "world_to_local_matrix": "inv(M)",
    "world_to_screen_matrix": "P @ V",
    "world_to_view_matrix": "V",
    "local_to_view_matrix": "V @ M",
    "projection_matrix": "P",
    "camera_position": "(camera.eye, 1)",
    "camera_local_position": "inv(M) @ (camera.eye, 1)",
    "camera_direction": "camera.direction",
    "camera_near": "camera.near",
    "camera_far": "camera.far",
    "viewport_size": "(W, H) in pixels",
    "time": "time in seconds",
}
"""How each built-in uniform is computed from a `Camera` (P = camera.projection_matrix(),
V = camera.view_matrix()), the mesh transform M (column vectors) and the frame. Matrices
are uploaded column-major (GL's default, no transpose)."""


class GLSLExportError(JaxshadeError, ValueError):
    """The shader (or part of it) has no GLSL export; the message names what and why."""


# --------------------------------------------------------------------------------------
# Tables


@dataclass(frozen=True)
class GLSLUniform:
    """One uniform: a named parameter (``kind="parameter"``) or a built-in input."""

    name: str  # the GLSL identifier
    kind: str  # "parameter" | "builtin"
    source: str  # canonical parameter name, or built-in name
    type: str  # GLSL type: float, vec3, mat4, float[8] ...
    size: int
    default: tuple[float, ...] = ()
    shape: tuple[int, ...] = ()
    integer: bool = False
    bounds: tuple | None = None
    stages: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "type": self.type,
                               "size": self.size, "stages": list(self.stages)}  # fmt: skip
        if self.kind == "parameter":
            out |= {"parameter": self.source, "default": list(self.default),
                    "shape": list(self.shape), "integer": self.integer,
                    "bounds": None if self.bounds is None else list(self.bounds)}  # fmt: skip
        else:
            out |= {"builtin": self.source, "computed": BUILTIN_SOURCES[self.source]}
        return out


@dataclass(frozen=True)
class GLSLSampler:
    """A sampler2D uniform: the texture it reads and its sampler state."""

    name: str
    texture: str
    unit: int
    filter: str  # "nearest" | "linear"
    mip: str  # "none" | "nearest" | "linear"
    wrap: str  # "repeat" | "clamp"

    @property
    def gl_min_filter(self) -> str:
        f = self.filter.upper()
        return f if self.mip == "none" else f"{f}_MIPMAP_{self.mip.upper()}"

    @property
    def gl_mag_filter(self) -> str:
        return self.filter.upper()

    @property
    def gl_wrap(self) -> str:
        return "REPEAT" if self.wrap == "repeat" else "CLAMP_TO_EDGE"

    def as_dict(self) -> dict:
        return {"name": self.name, "texture": self.texture, "unit": self.unit,
                "filter": self.filter, "mip": self.mip, "wrap": self.wrap,
                "gl": {"min_filter": self.gl_min_filter, "mag_filter": self.gl_mag_filter,
                       "wrap": self.gl_wrap}}  # fmt: skip


@dataclass(frozen=True)
class GLSLAttribute:
    """A vertex input: the mesh component it reads, its location, size and padding."""

    name: str
    component: str  # mesh component ("XYZ", "NORMAL", ...), or "js_bary" / "js_vertex_index"
    location: int
    size: int
    pad: float = 0.0

    def as_dict(self) -> dict:
        return {"name": self.name, "component": self.component, "location": self.location,
                "size": self.size, "type": _type(self.size), "pad": self.pad}  # fmt: skip


@dataclass(frozen=True)
class GLSLMesh:
    """The arrays to upload: {attribute name: (N, size) float32} and (T, 3) uint32
    indices (``deindexed``: the vertices are the 3T triangle corners, in order)."""

    attributes: dict[str, np.ndarray]
    indices: np.ndarray
    deindexed: bool


@dataclass(frozen=True)
class GLSLProgram:
    """`to_glsl`'s result: the two sources and what a host program needs to run them.

    Attributes: `dialect`, `vertex`, `fragment` (sources), `uniforms` (`GLSLUniform`s:
    every named parameter and built-in used), `samplers` (`GLSLSampler`s), `attributes`
    (`GLSLAttribute`s with their locations), `states` (culling, blending factors, depth
    test and write of the shader's pass), `deindex` (whether the mesh must be
    de-indexed: `edge_distance`), `instructions` (program instructions emitted, per stage).
    """

    dialect: str
    vertex: str
    fragment: str
    uniforms: tuple[GLSLUniform, ...]
    samplers: tuple[GLSLSampler, ...]
    attributes: tuple[GLSLAttribute, ...]
    states: dict = field(compare=False)
    deindex: bool
    instructions: dict = field(compare=False)
    program: Program = field(compare=False, repr=False)

    # -- host-side helpers --------------------------------------------------------------
    def uniform_values(
        self,
        camera=None,
        params: Mapping[str, Any] | None = None,
        *,
        time=0.0,
        size=(256, 256),
        transform=None,
    ) -> dict[str, np.ndarray]:
        """{GLSL uniform name: flat float32 array} for `camera` (default
        `Camera.look_at()`), `params` (defaults for the others), `time` (seconds), the
        viewport `size` (W, H) and the mesh `transform` ((4, 4) local to world, column
        vectors; default identity). The built-ins are `jaxshade.render`'s own."""
        from ._camera import Camera
        from ._render import _builtins, check_params

        camera = Camera.look_at() if camera is None else camera
        xf = jnp.eye(4, dtype=jnp.float32) if transform is None else jnp.asarray(transform)
        vals = check_params(self.program, params)
        built = _builtins(camera, xf.astype(jnp.float32), tuple(size), time)
        out = {}
        for u in self.uniforms:
            src = vals[u.source] if u.kind == "parameter" else built[u.source]
            out[u.name] = np.asarray(src, np.float32).reshape(-1)
        return out

    def mesh_arrays(self, mesh) -> GLSLMesh:
        """The vertex arrays and indices to upload for `mesh` (see `glsl_mesh`)."""
        return glsl_mesh(self, mesh)

    def texture_levels(self, textures: Mapping[str, Any]) -> dict[str, list[np.ndarray]]:
        """{sampler name: [(H_k, W_k, 4) float32 level k, ...]}: the (H, W, C) textures as
        RGBA, row 0 first (upload in this order: uv (0, 0) is then the top-left texel),
        with jaxshade's mip pyramid (`construct_mip`) for samplers that mipmap."""
        from ._render import _check_textures
        from ._texture import construct_mip

        needed = tuple(dict.fromkeys(s.texture for s in self.samplers))
        tex = _check_textures(needed, textures)
        out = {}
        for s in self.samplers:
            levels = construct_mip(tex[s.texture]) if s.mip != "none" else (tex[s.texture],)
            out[s.name] = [np.asarray(level, np.float32) for level in levels]
        return out

    def table(self) -> dict:
        """The uniform table and everything else a host needs, as JSON-able data."""
        return {
            "format": "jaxshade-glsl",
            "version": 1,
            "dialect": self.dialect,
            "attributes": [a.as_dict() for a in self.attributes],
            "uniforms": [u.as_dict() for u in self.uniforms],
            "samplers": [s.as_dict() for s in self.samplers],
            "states": self.states,
            "deindex": self.deindex,
            "instructions": self.instructions,
            "conventions": {
                "matrices": "flat float32 arrays uploaded to mat4/mat3 as given (no "
                "transpose); built-in matrices are column-vector GL matrices, see "
                "'computed' (P = camera.projection_matrix(), V = camera.view_matrix(), "
                "M = the mesh transform)",
                "textures": "RGBA, row 0 (the top of the image) uploaded first",
                "deindex": "when true, draw 3 vertices per triangle, the triangle corners "
                "in order, with a_js_bary the one-hot corner (1,0,0), (0,1,0), (0,0,1)",
            },
        }

    def to_json(self) -> str:
        return json.dumps(self.table(), indent=2)


def glsl_mesh(glsl: GLSLProgram, mesh) -> GLSLMesh:
    """The arrays to upload for drawing `mesh` with `glsl`.

    Each attribute of `glsl.attributes` gets the mesh component it reads as an (N, size)
    float32 array (a narrower component is padded with the attribute's `pad`, as
    jaxshade pads it). When `glsl.deindex` (the program reads `edge_distance`), the mesh
    is de-indexed: vertex 3t + c is corner c of triangle t, the attribute ``a_js_bary``
    is the one-hot (1, 0, 0), (0, 1, 0), (0, 0, 1) of the corner (whose window-linear
    interpolation gives the distances to the edges), ``a_js_vertex_index`` the original
    vertex index (for `vertex_index`), and the indices are 0 .. 3T - 1. Draw the indices
    in order, as GL_TRIANGLES.
    """
    tri = np.asarray(mesh.triangles, np.int64).reshape(-1, 3)
    n_vert = int(np.asarray(mesh.positions).shape[0])
    rows = tri.reshape(-1) if glsl.deindex else np.arange(n_vert)
    out: dict[str, np.ndarray] = {}
    available = mesh.components()
    for a in glsl.attributes:
        if a.component == "js_bary":
            out[a.name] = np.tile(np.eye(3, dtype=np.float32), (len(tri), 1))
            continue
        if a.component == "js_vertex_index":
            out[a.name] = rows.astype(np.float32)[:, None]
            continue
        if a.component not in available:
            have = ", ".join(sorted(available))
            raise ValueError(
                f"the shader reads vertex attribute {a.component!r} but the mesh has only: {have}"
            )
        data = np.asarray(mesh.component(a.component), np.float32).reshape(n_vert, -1)
        if data.shape[1] < a.size:
            pad = np.full((n_vert, a.size - data.shape[1]), a.pad, np.float32)
            data = np.concatenate([data, pad], axis=1)
        out[a.name] = np.ascontiguousarray(data[rows, : a.size])
    if glsl.deindex:
        indices = np.arange(3 * len(tri), dtype=np.uint32).reshape(-1, 3)
    else:
        indices = tri.astype(np.uint32)
    return GLSLMesh(out, indices, glsl.deindex)


# --------------------------------------------------------------------------------------
# Types, literals, identifiers


def _type(size: int) -> str:
    if size == 1:
        return "float"
    if size <= 4:
        return f"vec{size}"
    if size == 9:
        return "mat3"
    if size == 16:
        return "mat4"
    return f"float[{size}]"


def _lit(x: float) -> str:
    s = str(np.float32(x))
    if not any(c in s for c in ".e"):
        s += ".0"
    return s


def _const_expr(values: tuple[float, ...]) -> str:
    n = len(values)
    body = ", ".join(_lit(v) for v in values)
    if n == 1:
        return body
    if n in (2, 3, 4, 9, 16):
        return f"{_type(n)}({body})"
    return f"float[{n}]({body})"


_IDENT = re.compile(r"[^A-Za-z0-9]+")


def _ident(prefix: str, name: str, taken: set[str]) -> str:
    base = prefix + (_IDENT.sub("_", name).strip("_") or "x")
    base = re.sub("_+", "_", base)
    ident, k = base, 1
    while ident in taken:
        ident, k = f"{base}_{k}", k + 1
    taken.add(ident)
    return ident


# --------------------------------------------------------------------------------------
# Helpers emitted on demand (overloaded per type)

_SCALAR_HELPERS = {
    "js_length": "float js_length({T} v) {{ float q = dot(v, v); "
    "return q > 1e-12 ? sqrt(q) : 0.0; }}",
    "js_normalize": "{T} js_normalize({T} v) {{ float q = dot(v, v); "
    "float n = q > 1e-12 ? sqrt(q) : 0.0; return v / (n > 0.0 ? n : 1.0); }}",
    "js_smoothstep": "{T} js_smoothstep({T} e0, {T} e1, {T} x) {{ "
    "{T} t = clamp((x - e0) / (e1 - e0), 0.0, 1.0); return t * t * (3.0 - 2.0 * t); }}",
}
_POW1 = """float js_pow(float x, float y) {
    // jaxshade's power: x > 0 as pow; y == 0 gives 1; a negative base needs an integer y.
    if (x > 0.0) return pow(x, y);
    if (y == 0.0) return 1.0;
    if (x == 0.0) return y > 0.0 ? 0.0 : intBitsToFloat(0x7f800000);
    if (y != floor(y)) return intBitsToFloat(0x7fc00000);
    float r = pow(-x, y);
    return y - 2.0 * floor(0.5 * y) == 1.0 ? -r : r;
}"""
_POWN = "{T} js_pow({T} x, {T} y) {{ return {T}({comps}); }}"
_PACK = """vec4 js_pack(float s) {
    vec4 c = s * vec4(16777216.0, 65536.0, 256.0, 1.0);
    c = c - floor(c);
    return c - c.xxyz * vec4(0.0, 0.00390625, 0.00390625, 0.00390625);
}"""


def _helper_source(name: str, size: int) -> str:
    t = _type(size)
    if name in _SCALAR_HELPERS:
        return _SCALAR_HELPERS[name].format(T=t)
    if name == "js_pow":
        if size == 1:
            return _POW1
        comps = ", ".join(f"js_pow(x.{c}, y.{c})" for c in "xyzw"[:size])
        return _POWN.format(T=t, comps=comps)
    if name == "js_pack":
        return _PACK
    raise AssertionError(name)  # pragma: no cover


# --------------------------------------------------------------------------------------
# The emitter

_CMP = {  # op -> (x = the quantity compared with 0 (jaxshade's step argument), test)
    "less_than": ("{b} - {a}", ">"),
    "greater_than": ("{a} - {b}", ">"),
    "greater_equal": ("{a} - {b}", ">="),
    "less_equal": ("{b} - {a}", ">="),
}
_VEC_TEST = {">": "greaterThan", ">=": "greaterThanEqual", "==": "equal", "!=": "notEqual"}
_FUNC1 = {
    "exp": "exp", "exp2": "exp2", "log": "log", "log2": "log2", "sqrt": "sqrt",
    "rsqrt": "inversesqrt", "sin": "sin", "cos": "cos", "tan": "tan", "asin": "asin",
    "acos": "acos", "atan": "atan", "absolute": "abs", "floor": "floor", "ceil": "ceil",
    "sign": "sign",
}  # fmt: skip
_INFIX = {"add": "+", "subtract": "-", "multiply": "*", "divide": "/"}
SUPPORTED_OPS = frozenset(
    {*_CMP, *_FUNC1, *_INFIX, "negate", "reciprocal", "fractional", "saturate", "min", "max",
     "clamp", "power", "modulo", "atan2", "equal", "not_equal", "logical_and", "logical_or",
     "logical_not", "mix", "ternary", "smoothstep", "linstep", "dot_product2",
     "dot_product3", "dot_product4", "cross_product", "normalize", "length", "reflect",
     "multiply4x4", "multiply3x3", "pack", "unpack", "construct", "extract", "overwrite",
     "interpolate", "sample_texture", "param", "attribute", "builtin", "const"}
)  # fmt: skip
"""Every instruction op the emitter lowers (the whole vocabulary of `jaxshade._ops`)."""


class _Stage:
    """The declarations and statements of one shader stage."""

    def __init__(self, name: str):
        self.name = name
        self.consts: list[str] = []
        self.body: list[str] = []
        self.helpers: dict[tuple[str, int], None] = {}
        self.uniforms: dict[str, None] = {}
        self.count = 0


class _Emitter:
    def __init__(self, prog: Program, dialect: str, where: str):
        self.prog, self.dialect, self.where = prog, dialect, where
        self.es = dialect == "webgl2"
        self.taken: set[str] = set()
        self.uniforms: dict[str, GLSLUniform] = {}  # by GLSL name, in first-use order
        self.uniform_stages: dict[str, dict[str, None]] = {}
        self.param_names: dict[str, str] = {}
        self.builtin_names: dict[str, str] = {}
        self.samplers: dict[tuple, GLSLSampler] = {}
        self.attr_decl: dict[str, list] = {}  # component -> [ident, size, pad]
        self.needs_bary = any(
            i.op == "builtin" and i.attrs[0] == "edge_distance" for i in prog.instrs
        )

    # -- errors ---------------------------------------------------------------------
    def fail(self, ins: Instr | None, what: str) -> GLSLExportError:
        at = f" (instruction %{ins.out}, {ins.site})" if ins is not None and ins.site else ""
        if ins is not None and not at:
            at = f" (instruction %{ins.out})"
        return GLSLExportError(f"{self.where}: {what}{at}")

    # -- names ----------------------------------------------------------------------
    def uniform(self, st: _Stage, kind: str, source: str, ins: Instr) -> str:
        table = self.param_names if kind == "parameter" else self.builtin_names
        name = table.get(source)
        if name is None:
            name = table[source] = _ident("p_" if kind == "parameter" else "u_", source,
                                          self.taken)  # fmt: skip
            if kind == "parameter":
                info = next(p for p in self.prog.params if p.name == source)
                shape = tuple(info.shape)
                u = GLSLUniform(name, kind, source, _type(info.size), info.size,
                                tuple(info.default), shape, info.integer, info.bounds)  # fmt: skip
            else:
                u = GLSLUniform(name, kind, source, _type(ins.size), ins.size)
            self.uniforms[name] = u
            self.uniform_stages[name] = {}
        self.uniform_stages[name][st.name] = None
        st.uniforms[name] = None
        return name

    def attribute(self, component: str, size: int, pad: float) -> str:
        decl = self.attr_decl.get(component)
        if decl is None:
            decl = self.attr_decl[component] = [_ident("a_", component, self.taken), size, pad]
        elif size > decl[1]:
            decl[1], decl[2] = size, pad
        return decl[0]

    # -- expressions ----------------------------------------------------------------
    def comp(self, refs, i: int, c: int) -> str:
        """Component c of instruction i's value, as a scalar expression."""
        n = self.prog.instrs[i].size
        r = refs[i]
        if n == 1:
            return r
        if n <= 4:
            return f"{r}.{'xyzw'[c]}"
        if n in (9, 16):
            k = 3 if n == 9 else 4
            return f"{r}[{c // k}][{c % k}]"
        return f"{r}[{c}]"

    def promote(self, refs, i: int, size: int) -> str:
        if self.prog.instrs[i].size == 1 and size > 1:
            return f"{_type(size)}({refs[i]})"
        return refs[i]

    def vector_only(self, ins: Instr) -> None:
        sizes = [ins.size] + [self.prog.instrs[a].size for a in ins.args]
        if any(s > 4 for s in sizes):
            raise self.fail(
                ins,
                f"`{ins.op}` on a {max(sizes)}-component value (a matrix or an array) has "
                "no GLSL lowering: only parameters, built-ins and constants may be matrices "
                "or arrays; index the array first (e.g. amplitude[i]) and use "
                "multiply4x4/multiply3x3 for matrices",
            )

    def helper(self, st: _Stage, name: str, size: int) -> str:
        st.helpers[(name, size)] = None
        if name == "js_pow" and size > 1:
            st.helpers[(name, 1)] = None
        return name

    def expr(self, st: _Stage, ins: Instr, refs: dict[int, str]) -> str:
        op, n, args = ins.op, ins.size, ins.args
        if op not in SUPPORTED_OPS:
            raise self.fail(ins, f"operation `{op}` has no GLSL lowering")
        if op in ("construct", "extract", "overwrite"):
            return self.shuffle(ins, refs)
        if op in ("multiply4x4", "multiply3x3"):
            v, m = refs[args[0]], refs[args[1]]
            vs, ms = self.prog.instrs[args[0]].size, self.prog.instrs[args[1]].size
            if op == "multiply4x4":
                return f"{m} * {v}" if vs == 4 else f"{m} * vec4({v}, 1.0)"
            v3 = v if vs == 3 else f"{v}.xyz"
            return f"{m} * {v3}" if ms == 9 else f"mat3({m}) * {v3}"
        self.vector_only(ins)
        p = [self.promote(refs, a, n) for a in args]
        t = _type(n)
        if op in _INFIX:
            return f"{p[0]} {_INFIX[op]} {p[1]}"
        if op in _FUNC1:
            return f"{_FUNC1[op]}({p[0]})"
        if op in _CMP:
            x, test = _CMP[op]
            x = x.format(a=p[0], b=p[1])
            if n == 1:
                return f"float({x} {test} 0.0)"
            return f"{t}({_VEC_TEST[test]}({x}, {t}(0.0)))"
        if op in ("equal", "not_equal"):
            test = "==" if op == "equal" else "!="
            if n == 1:
                return f"float({p[0]} {test} {p[1]})"
            return f"{t}({_VEC_TEST[test]}({p[0]}, {p[1]}))"
        if op in ("logical_and", "logical_or", "logical_not"):
            zero = "0.0" if n == 1 else f"{t}(0.0)"

            def nz(e):
                return f"float({e} != 0.0)" if n == 1 else f"{t}(notEqual({e}, {zero}))"

            if op == "logical_not":
                return f"float({p[0]} == 0.0)" if n == 1 else f"{t}(equal({p[0]}, {zero}))"
            if op == "logical_and":
                return f"{nz(p[0])} * {nz(p[1])}"
            return f"max({nz(p[0])}, {nz(p[1])})"
        simple = {
            "negate": "-{0}",
            "reciprocal": "1.0 / {0}",
            "fractional": "{0} - floor({0})",
            "saturate": "clamp({0}, 0.0, 1.0)",
            "min": "min({0}, {1})",
            "max": "max({0}, {1})",
            "clamp": "max({1}, min({2}, {0}))",
            "atan2": "atan({0}, {1})",
            "modulo": "{1} * ({0} / {1} - floor({0} / {1}))",
            "mix": "{0} + {2} * ({1} - {0})",
            "ternary": "{2} + {0} * ({1} - {2})",
            "linstep": "clamp(({2} - {0}) / ({1} - {0}), 0.0, 1.0)",
            "reflect": "{0} - 2.0 * dot({0}, {1}) * {1}",
        }
        if op in simple:
            return simple[op].format(*p)
        if op in ("power", "smoothstep", "normalize", "length"):
            name = "js_pow" if op == "power" else f"js_{op}"
            size = self.prog.instrs[args[0]].size if op == "length" else n
            return f"{self.helper(st, name, size)}({', '.join(p)})"
        if op.startswith("dot_product"):
            k = int(op[-1])
            sw = [refs[a] + ("" if self.prog.instrs[a].size == k else "." + "xyzw"[:k])
                  for a in args]  # fmt: skip
            return f"dot({sw[0]}, {sw[1]})"
        if op == "cross_product":
            sw = [refs[a] + ("" if self.prog.instrs[a].size == 3 else ".xyz") for a in args]
            return f"cross({sw[0]}, {sw[1]})"
        if op == "pack":
            return f"{self.helper(st, 'js_pack', 1)}({refs[args[0]]})"
        if op == "unpack":
            return f"dot({p[0]}, vec4(5.9604645e-08, 1.5258789e-05, 0.00390625, 1.0))"
        raise self.fail(ins, f"operation `{op}` has no GLSL lowering")  # pragma: no cover

    def shuffle(self, ins: Instr, refs) -> str:
        (idx,) = ins.attrs
        if ins.op == "extract":
            comps = [self.comp(refs, ins.args[0], i) for i in idx]
            src = self.prog.instrs[ins.args[0]]
            if 1 < src.size <= 4:
                return f"{refs[ins.args[0]]}.{''.join('xyzw'[i] for i in idx)}"
        elif ins.op == "construct":
            flat = [(a, c) for a in ins.args for c in range(self.prog.instrs[a].size)]
            comps = [self.comp(refs, *flat[i]) for i in idx]
        else:  # overwrite
            v, x = ins.args
            comps = [self.comp(refs, v, c) for c in range(ins.size)]
            xs = self.prog.instrs[x].size
            for j, i in enumerate(idx):
                comps[i] = refs[x] if xs == 1 else self.comp(refs, x, j)
        if ins.size > 4:
            raise self.fail(ins, f"`{ins.op}` building a {ins.size}-component value")
        if len(comps) == 1:
            return comps[0]
        if len(set(comps)) == 1 and ins.op == "construct":
            return f"{_type(ins.size)}({comps[0]})"
        return f"{_type(ins.size)}({', '.join(comps)})"

    # -- stages ---------------------------------------------------------------------
    def emit_stage(self, st: _Stage, roots, varying_names) -> dict[int, str]:
        refs: dict[int, str] = {}
        # every stage's inputs, the uniform stage's too: a GLSL stage computes them inline
        for i in dependencies(self.prog, roots):
            ins = self.prog.instrs[i]
            t = _type(ins.size)
            if ins.op == "const":
                refs[i] = f"c{i}"
                decl = f"float c{i}[{ins.size}]" if t.startswith("float[") else f"{t} c{i}"
                st.consts.append(f"const {decl} = {_const_expr(ins.attrs)};")
                continue
            if ins.op == "param":
                refs[i] = self.uniform(st, "parameter", ins.attrs[0], ins)
                continue
            if ins.op == "builtin" and ins.stage == "uniform":
                refs[i] = self.uniform(st, "builtin", ins.attrs[0], ins)
                continue
            if ins.size > 4:
                self.vector_only(ins)
            refs[i] = f"t{i}"
            st.count += 1
            st.body.append(f"    {t} t{i} = {self.leaf_or_expr(st, ins, refs, varying_names)};")
        return refs

    def leaf_or_expr(self, st: _Stage, ins: Instr, refs, varying_names) -> str:
        if ins.op == "attribute":
            comp, size, pad = ins.attrs
            name = self.attribute(comp, size, pad)
            return f"JS_ATTR({name}, {size}, {_lit(pad)})"  # resolved once declared sizes are known
        if ins.op == "builtin":
            b = ins.attrs[0]
            if b == "vertex_index":
                if self.needs_bary:
                    name = self.attribute("js_vertex_index", 1, 0.0)
                    return f"JS_ATTR({name}, 1, 0.0)"
                return "float(gl_VertexID)"
            if b == "fragment_position":
                h = self.uniform(st, "builtin", "viewport_size", _VIEWPORT)
                return (f"vec4(gl_FragCoord.x, {h}.y - gl_FragCoord.y, gl_FragCoord.z, "
                        "gl_FragCoord.w)")  # fmt: skip
            if b == "edge_distance":
                bary = "v_js_bary * gl_FragCoord.w" if self.es else "v_js_bary"
                return f"js_edge_distance({bary})"
            raise self.fail(ins, f"built-in `{b}` has no GLSL lowering")
        if ins.op == "interpolate":
            src = ins.args[0]
            name, persp = varying_names[src]
            if not persp and self.es:
                return f"{name} * gl_FragCoord.w"
            return name
        if ins.op == "sample_texture":
            tex, filt, mip, wrap = ins.attrs
            key = (tex, filt, mip, wrap)
            s = self.samplers.get(key)
            if s is None:
                s = GLSLSampler(_ident("s_", tex, self.taken), tex, len(self.samplers), filt,
                                mip, wrap)  # fmt: skip
                self.samplers[key] = s
            return f"texture({s.name}, {refs[ins.args[0]]})"
        return self.expr(st, ins, refs)


_VIEWPORT = Instr(-1, "builtin", (), ("viewport_size",), 2, "uniform")

_EDGE = """vec3 js_edge_distance(vec3 b) {
    // window-space distance (pixels) to each edge: the window-linear barycentric over the
    // length of its screen gradient (exact for an affine function)
    vec3 dx = dFdx(b), dy = dFdy(b);
    return abs(b) / sqrt(max(dx * dx + dy * dy, vec3(1e-30)));
}"""


def _header(dialect: str) -> str:
    if dialect == "webgl2":
        return ("#version 300 es\nprecision highp float;\nprecision highp int;\n"
                "precision highp sampler2D;")  # fmt: skip
    return "#version 330 core"


def _multipass(shader) -> list[str]:
    fn = getattr(shader, "pass_shaders", None)
    if not callable(fn):
        return []
    others: Any = fn()
    return [type(s).__name__ for s in others]


def to_glsl(shader, dialect: str = "webgl2", *, pass_only: bool = False) -> GLSLProgram:
    """Export `shader`'s compiled program as GLSL: vertex and fragment sources and tables.

    **Arguments:**

    - `shader`: a `jaxshade.Shader` (or a compiled `Program`).
    - `dialect`: ``"webgl2"`` (GLSL ES 3.00, ``#version 300 es`` with ``precision
      highp``) or ``"330"`` (desktop GLSL 3.30 core).
    - `pass_only`: for a multi-pass effect, export this shader's own pass anyway (the
      textures its other passes render are then plain samplers); without it a
      multi-pass effect raises.

    **Returns:** a `GLSLProgram` (see its docstring and the module's for the conventions).

    **Raises:** `GLSLExportError` (a `ValueError`): unknown dialect, a multi-pass effect
    without `pass_only`, or an operation with no GLSL lowering (the message names the
    op and the instruction's source line).
    """
    from ._render import _program
    from ._states import blend_factors

    if dialect not in DIALECTS:
        raise GLSLExportError(
            f"unknown GLSL dialect {dialect!r}; valid dialects: {', '.join(DIALECTS)}"
        )
    prog = _program(shader)
    where = type(shader).__name__ if not isinstance(shader, Program) else "Program"
    others = _multipass(shader)
    if others and not pass_only:
        raise GLSLExportError(
            f"{where} is a multi-pass effect (its passes also draw {', '.join(others)} "
            "into render targets that this pass samples); to_glsl exports one pass: the "
            "whole effect is not covered. Pass pass_only=True to export this shader's own "
            "pass, and provide its render-target textures yourself"
        )
    em = _Emitter(prog, dialect, where)
    vs, fs = _Stage("vertex"), _Stage("fragment")
    varyings: dict[int, tuple[str, bool]] = {}
    for i, persp in prog.varyings:
        size = prog.instrs[i].size
        if size > 4:
            raise em.fail(prog.instrs[i], f"interpolating a {size}-component value")
        varyings[i] = (_ident("v_", str(i), em.taken), persp)
    roots_v = (prog.position, *varyings)
    vrefs = em.emit_stage(vs, roots_v, varyings)
    frefs = em.emit_stage(fs, (prog.color, *prog.kills), varyings)

    # attribute declarations, now that every read's size is known
    if em.needs_bary:
        em.attribute("js_bary", 3, 0.0)
    attrs = tuple(
        GLSLAttribute(ident, comp, loc, size, float(pad))
        for loc, (comp, (ident, size, pad)) in enumerate(em.attr_decl.items())
    )
    declared = {a.name: a.size for a in attrs}

    def resolve(line: str) -> str:
        def sub(m):
            name, size = m.group(1), int(m.group(2))
            have = declared[name]
            return name if size == have else f"{name}.{'xyzw'[:size]}"

        return re.sub(r"JS_ATTR\((\w+), (\d+), [^)]*\)", sub, line)

    vs.body = [resolve(line) for line in vs.body]

    # outputs
    pos = prog.position
    pos_ref = vrefs[pos] if prog.instrs[pos].size == 4 else f"vec4({vrefs[pos]})"
    vs.body.append(f"    vec4 js_position = {pos_ref};")
    vs.body.append("    gl_Position = js_position;")
    v_out, f_in = [], []
    for i, (name, persp) in varyings.items():
        t = _type(prog.instrs[i].size)
        if persp:
            v_out.append(f"out {t} {name};")
            f_in.append(f"in {t} {name};")
            vs.body.append(f"    {name} = {vrefs[i]};")
        elif em.es:  # no noperspective in GLSL ES: x * w, times the interpolated 1/w
            v_out.append(f"out {t} {name};  // window-linear: x * w (see the fragment stage)")
            f_in.append(f"in {t} {name};  // times gl_FragCoord.w: window-linear")
            vs.body.append(f"    {name} = {vrefs[i]} * js_position.w;")
        else:
            v_out.append(f"noperspective out {t} {name};")
            f_in.append(f"noperspective in {t} {name};")
            vs.body.append(f"    {name} = {vrefs[i]};")
    if em.needs_bary:
        bary = next(a.name for a in attrs if a.component == "js_bary")
        if em.es:
            v_out.append("out vec3 v_js_bary;  // window-linear barycentrics times w")
            f_in.append("in vec3 v_js_bary;")
            vs.body.append(f"    v_js_bary = {bary} * js_position.w;")
        else:
            v_out.append("noperspective out vec3 v_js_bary;")
            f_in.append("noperspective in vec3 v_js_bary;")
            vs.body.append(f"    v_js_bary = {bary};")

    col = prog.color
    csize = prog.instrs[col].size
    cref = frefs[col]
    cexpr = {4: cref, 3: f"vec4({cref}, 1.0)", 1: f"vec4({cref})"}.get(csize, f"vec4({cref})")
    for k in prog.kills:
        n = prog.instrs[k].size
        r = frefs[k]
        test = f"!({r} >= 0.0)" if n == 1 else f"!all(greaterThanEqual({r}, {_type(n)}(0.0)))"
        fs.body.append(f"    if ({test}) discard;  // kill")
    fs.body.append(f"    js_color = {cexpr};")

    def uniform_decls(st: _Stage) -> list[str]:
        out = []
        for name in st.uniforms:
            u = em.uniforms[name]
            if u.type.startswith("float["):
                out.append(f"uniform float {name}[{u.size}];")
            else:
                out.append(f"uniform {u.type} {name};")
        return out

    def helpers(st: _Stage) -> list[str]:
        order = sorted(st.helpers, key=lambda h: (h[0] != "js_pow" or h[1] != 1, h))
        return [_helper_source(name, size) for name, size in order]

    banner = (f"// generated by jaxshade.to_glsl from {where}'s compiled program "
              "(one statement per instruction)")  # fmt: skip
    v_src = [_header(dialect), banner]
    v_src += [f"layout(location = {a.location}) in {_type(a.size)} {a.name};" for a in attrs]
    v_src += uniform_decls(vs) + vs.consts + v_out + helpers(vs)
    v_src += ["void main() {", *vs.body, "}", ""]
    samplers = tuple(em.samplers.values())
    f_src = [_header(dialect), banner]
    f_src += uniform_decls(fs) + [f"uniform sampler2D {s.name};" for s in samplers]
    f_src += fs.consts + f_in + ["layout(location = 0) out vec4 js_color;"] + helpers(fs)
    if em.needs_bary:
        f_src.append(_EDGE)
    f_src += ["void main() {", *fs.body, "}", ""]

    uniforms = tuple(
        GLSLUniform(**{**u.__dict__, "stages": tuple(em.uniform_stages[name])})
        for name, u in em.uniforms.items()
    )
    blending = blend_factors(getattr(shader, "blending", "opaque"))
    opaque = blending == ("one", "zero")
    states = {
        "culling": getattr(shader, "culling", "back"),
        "blending": list(blending),
        "gl_blend": [GL_FACTORS[b] for b in blending],
        "depth_test": "less",
        "depth_write": bool(getattr(shader, "depth_write", opaque)),
        "front_face": "ccw",
    }
    counts = {"vertex": vs.count, "fragment": fs.count, "program": len(prog.instrs)}
    return GLSLProgram(dialect, "\n".join(v_src), "\n".join(f_src), uniforms, samplers, attrs,
                       states, em.needs_bary, counts, prog)  # fmt: skip
