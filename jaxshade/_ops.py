"""Minko's shader vocabulary in snake_case: the graph-building functions of `jaxshade.sl`.

Every function takes shader values, Python numbers or sequences (turned into constants)
and returns a new `Value`. Component counts are checked here, when the graph is built, and
a mismatch raises `ShaderGraphError` naming the user's line and the fix.

Step-like operations (comparisons, `floor`, `fractional`, `sign`, `kill`) keep their exact
forward value; for gradients they use a smooth surrogate documented in
docs/differentiability.md and in `jaxshade._lower`.
"""

from __future__ import annotations

import builtins as _py
from collections.abc import Sequence

import numpy as np

from ._dsl import (
    _KILLS,
    FRAGMENT,
    MAT3,
    MAT4,
    UNIFORM,
    VERTEX,
    Node,
    Value,
    _type_name,
    as_value,
    current_stage,
    extract,
    leaf,
    make,
)
from ._errors import graph_error, user_site


UNARY = (
    "negate reciprocal fractional floor ceil absolute sign saturate exp exp2 log log2 "
    "sqrt rsqrt sin cos tan asin acos atan logical_not"
).split()
ELEMENTWISE = (
    "add subtract multiply divide min max power modulo atan2 less_than greater_equal "
    "greater_than less_equal equal not_equal logical_and logical_or"
).split()
BROADCAST3 = ("clamp", "mix", "smoothstep", "linstep", "ternary")
STEP_OPS = {"less_than", "greater_equal", "greater_than", "less_equal", "floor", "ceil"}
STEP_OPS |= {"fractional", "sign", "modulo"}
FRAGMENT_ONLY = {"sample_texture", "kill"}

# Built-in vertex components (Minko's VertexComponent) and their sizes.
COMPONENT_SIZES = {"XYZ": 3, "XY": 2, "UV": 2, "ST": 2, "RGB": 3, "RGBA": 4, "NORMAL": 3}
COMPONENT_SIZES |= {"TANGENT": 3, "ID": 1}


def _broadcast_size(op: str, nodes: Sequence[Node], site: str) -> int:
    sizes = [n.size for n in nodes]
    big = {s for s in sizes if s != 1}
    if len(big) > 1:
        names = " and ".join(_type_name(s) for s in sizes)
        lo = _py.min(big)
        raise graph_error(
            site,
            f"cannot {op} {names}: component counts differ",
            f"make them match, e.g. take .{'xyzw'[:lo]} of the larger one or build a "
            f"float{_py.max(big)}(...) of the smaller one",
        )
    return big.pop() if big else 1


def _need(op: str, n: Node, sizes: tuple[int, ...], site: str, what: str) -> None:
    if n.size not in sizes:
        allowed = " or ".join(_type_name(s) for s in sizes)
        raise graph_error(
            site,
            f"`{op}` needs {what} to be a {allowed}, got a {_type_name(n.size)}",
            "use a swizzle (.xyz) or float3(...)/float4(...) to change the component count",
        )


def result_size(op: str, nodes: tuple[Node, ...], attrs: tuple, site: str) -> int:
    """The component count of `op` applied to `nodes`, or raise ShaderGraphError."""
    if op in UNARY or op in ("normalize",):
        if op == "normalize":
            _need(op, nodes[0], (1, 2, 3, 4), site, "its argument")
        return nodes[0].size
    if op in ELEMENTWISE or op in BROADCAST3:
        return _broadcast_size(op, nodes, site)
    if op in ("dot_product2", "dot_product3", "dot_product4"):
        n = int(op[-1])
        for a in nodes:
            if not n <= a.size <= 4:
                _need(op, a, tuple(range(n, 5)), site, "both arguments")
        return 1
    if op == "cross_product":
        for a in nodes:
            _need(op, a, (3, 4), site, "both arguments")
        return 3
    if op == "length":
        _need(op, nodes[0], (1, 2, 3, 4), site, "its argument")
        return 1
    if op == "reflect":
        return _broadcast_size(op, nodes, site)
    if op == "multiply4x4":
        _need(op, nodes[0], (3, 4), site, "the vector")
        _need(op, nodes[1], (MAT4,), site, "the matrix")
        return 4
    if op == "multiply3x3":
        _need(op, nodes[0], (3, 4), site, "the vector")
        _need(op, nodes[1], (MAT3, MAT4), site, "the matrix")
        return 3
    if op == "pack":
        _need(op, nodes[0], (1,), site, "its argument")
        return 4
    if op == "unpack":
        _need(op, nodes[0], (4,), site, "its argument")
        return 1
    raise graph_error(site, f"unknown operation {op!r}", "this is a jaxshade bug; report it")


# --------------------------------------------------------------------------------------
# Public graph-building functions


def _named(f, op: str, doc: str):
    """`f` as the public operation `op`: its name (help, tracebacks) and docstring."""
    f.__name__ = f.__qualname__ = op
    f.__doc__ = doc
    return f


def _unary(op: str, doc: str):
    def f(x) -> Value:
        return make(op, (x,), site=user_site())

    return _named(f, op, doc)


def _variadic(op: str, doc: str):
    def f(a, b, *more) -> Value:
        site = user_site()
        out = make(op, (a, b), site=site)
        for m in more:
            out = make(op, (out, m), site=site)
        return out

    return _named(f, op, doc)


def _binary(op: str, doc: str):
    def f(a, b) -> Value:
        return make(op, (a, b), site=user_site())

    return _named(f, op, doc)


negate = _unary("negate", "−x, component-wise.")
reciprocal = _unary("reciprocal", "1/x, component-wise.")
fractional = _unary(
    "fractional",
    "x − floor(x), component-wise (a step op: exact value, smooth surrogate derivative).",
)
floor = _unary("floor", "The largest integer ≤ x, component-wise (a step op).")
ceil = _unary("ceil", "The smallest integer ≥ x, component-wise (a step op).")
absolute = _unary("absolute", "|x|, component-wise.")
sign = _unary("sign", "−1, 0 or 1 by the sign of x, component-wise (a step op).")
saturate = _unary("saturate", "x clamped to [0, 1], component-wise.")
exp = _unary("exp", "eˣ, component-wise.")
exp2 = _unary("exp2", "2ˣ, component-wise.")
log = _unary("log", "The natural logarithm, component-wise.")
log2 = _unary("log2", "The base-2 logarithm, component-wise.")
sqrt = _unary("sqrt", "√x, component-wise.")
rsqrt = _unary("rsqrt", "1/√x, component-wise.")
sin = _unary("sin", "Sine (radians), component-wise.")
cos = _unary("cos", "Cosine (radians), component-wise.")
tan = _unary("tan", "Tangent (radians), component-wise.")
asin = _unary("asin", "Arc sine, component-wise (exact, not Minko's Newton approximation).")
acos = _unary("acos", "Arc cosine, component-wise (exact, not Minko's Newton approximation).")
atan = _unary("atan", "Arc tangent, component-wise.")
logical_not = _unary("logical_not", "1 where x is 0, else 0 (Minko's `not`).")
add = _variadic("add", "a + b (+ more…), component-wise; a scalar broadcasts.")
multiply = _variadic("multiply", "a · b (· more…), component-wise; a scalar broadcasts.")
min = _variadic("min", "The smallest of the arguments, component-wise.")  # noqa: A001  (Minko's name)
max = _variadic("max", "The largest of the arguments, component-wise.")  # noqa: A001
logical_and = _variadic(
    "logical_and", "1 where every argument is non-zero, else 0 (Minko's `and`)."
)
logical_or = _variadic("logical_or", "1 where any argument is non-zero, else 0 (Minko's `or`).")
subtract = _binary("subtract", "a − b, component-wise; a scalar broadcasts.")
divide = _binary("divide", "a / b, component-wise; a scalar broadcasts.")
power = _binary("power", "aᵇ, component-wise.")
modulo = _binary("modulo", "a − b·floor(a/b), component-wise (a step op).")
atan2 = _binary(
    "atan2", "The angle of the point (b, a) = atan(a/b) with the quadrant, component-wise."
)
less_than = _binary("less_than", "1 where a < b, else 0, component-wise (a step op; AGAL `slt`).")
greater_equal = _binary(
    "greater_equal", "1 where a ≥ b, else 0, component-wise (a step op; AGAL `sge`)."
)
greater_than = _binary("greater_than", "1 where a > b, else 0, component-wise (a step op).")
less_equal = _binary("less_equal", "1 where a ≤ b, else 0, component-wise (a step op).")
equal = _binary("equal", "1 where a == b, else 0, component-wise (no derivative).")
not_equal = _binary("not_equal", "1 where a != b, else 0, component-wise (no derivative).")
dot_product2 = _binary("dot_product2", "The dot product of two float2 (a float1).")
dot_product3 = _binary(
    "dot_product3", "The dot product of the first three components (a float1; AGAL `dp3`)."
)
dot_product4 = _binary("dot_product4", "The dot product of two float4 (a float1; AGAL `dp4`).")
cross_product = _binary("cross_product", "The cross product of two float3.")
reflect = _binary("reflect", "a − 2(a·b)·b: `a` reflected about the unit normal `b`.")
multiply4x4 = _binary(
    "multiply4x4",
    "The float4 `a` transformed by the 4x4 matrix `b` (Minko's vector × matrix; AGAL `m44`).",
)
multiply3x3 = _binary(
    "multiply3x3", "The float3 `a` transformed by the upper 3x3 of the matrix `b` (AGAL `m33`)."
)
normalize = _unary("normalize", "x / |x| (a zero vector stays zero, with a finite derivative).")
length = _unary("length", "|x| = √(x·x), a float1.")
pack = _unary(
    "pack", "A [0, 1] scalar packed into an RGBA float4 of base-256 digits (Minko 2's `pack`)."
)
unpack = _unary(
    "unpack", "The scalar of an RGBA float4 written by `pack` (a dot product with 256⁻ᵏ)."
)


def clamp(v, lo, hi) -> Value:
    """max(lo, min(hi, v)), component-wise."""
    return make("clamp", (v, lo, hi), site=user_site())


def mix(a, b, f) -> Value:
    """a + f·(b − a): a where f is 0, b where f is 1."""
    return make("mix", (a, b, f), site=user_site())


def ternary(cond, if_value, else_value) -> Value:
    """`if_value` where `cond` is 1, `else_value` where it is 0 (Minko 2's ternary)."""
    return make("ternary", (cond, if_value, else_value), site=user_site())


def smoothstep(edge0, edge1, x) -> Value:
    """t·t·(3 − 2t) with t = saturate((x − edge0)/(edge1 − edge0))."""
    return make("smoothstep", (edge0, edge1, x), site=user_site())


def linstep(edge0, edge1, x) -> Value:
    """saturate((x − edge0)/(edge1 − edge0))."""
    return make("linstep", (edge0, edge1, x), site=user_site())


def _construct(n: int, args: Sequence, site: str) -> Value:
    if not args:
        raise graph_error(site, f"float{n}() needs arguments", f"give {n} components")
    vals = [as_value(a, site) for a in args]
    if len(vals) == 1 and vals[0].size == 1:
        return make("construct", vals, ((0,) * n,), site=site, size=n)
    total = sum(v.size for v in vals)
    if total < n:
        sizes = " + ".join(str(v.size) for v in vals)
        raise graph_error(
            site,
            f"float{n}(...) got {sizes} = {total} components, needs {n}",
            f"add {n - total} more component(s), e.g. float{n}(v, 1.0)",
        )
    # attrs: the flat component index of each output into the concatenated inputs.
    return make("construct", vals, (tuple(range(n)),), site=site, size=n)


def float2(*args) -> Value:
    """Build a float2 from scalars and vectors (concatenated, then truncated to 2)."""
    return _construct(2, args, user_site())


def float3(*args) -> Value:
    """Build a float3; a single scalar is replicated, extra components are dropped."""
    return _construct(3, args, user_site())


def float4(*args) -> Value:
    """Build a float4; a single scalar is replicated, extra components are dropped."""
    return _construct(4, args, user_site())


def float1(x) -> Value:
    """The first component of `x` (Minko's `float(x)`)."""
    site = user_site()
    return extract(as_value(x, site), (0,), _site=site)


def interpolate(x, perspective: bool = True) -> Value:
    """Pass a vertex-stage value to the fragment stage (a varying).

    The value is computed per vertex and interpolated across each triangle,
    perspective-correct by default; `perspective=False` interpolates linearly in window
    space (GLSL's `noperspective`). A constant or uniform value passes through unchanged.
    """
    site = user_site()
    v = as_value(x, site)
    if v.node.kind == FRAGMENT:
        raise graph_error(
            site,
            "interpolate(...) got a fragment-stage value; it only carries vertex-stage "
            "values to the fragment stage",
            "drop the interpolate(...) call",
        )
    if current_stage() == "vertex":
        raise graph_error(
            site,
            "interpolate(...) was called in the vertex stage",
            "store the vertex value (e.g. self._color = ...) and interpolate it in output_color",
        )
    if v.node.kind != VERTEX:
        return v
    return Value(Node("interpolate", (v.node,), v.size, FRAGMENT, (bool(perspective),), site))


FILTERS, MIPMAPS, WRAPS = ("nearest", "linear"), ("none", "nearest", "linear"), ("repeat", "clamp")


def sample_texture(
    texture: str, uv, filter: str = "linear", mip: str = "none", wrap: str = "repeat"
) -> Value:
    """Sample the texture named `texture` at `uv` (a float2); returns a float4.

    Fragment stage only. uv (0, 0) is the top-left corner of the image, v grows downward.
    The texture itself is given to `render(..., textures={name: (H, W, C) array})`.
    `filter` "nearest"/"linear", `mip` "none"/"nearest"/"linear" (level chosen from the
    screen-space derivatives of uv), `wrap` "repeat"/"clamp" (Minko 1's defaults are
    linear, linear, repeat; jaxshade defaults to no mipmaps like Minko 2).
    """
    site = user_site()
    if not isinstance(texture, str) or not texture:
        raise graph_error(site, f"texture name must be a non-empty str, got {texture!r}", "")
    for name, val, valid in (("filter", filter, FILTERS), ("mip", mip, MIPMAPS)):
        if val not in valid:
            raise graph_error(site, f"`{name}` {val!r} is not one of {valid}", "pick one")
    if wrap not in WRAPS:
        raise graph_error(site, f"`wrap` {wrap!r} is not one of {WRAPS}", "pick one")
    if current_stage() == "vertex":
        raise graph_error(
            site,
            "sample_texture(...) was called in the vertex stage; textures can only be "
            "sampled per pixel (as in Minko and Stage3D)",
            "interpolate the uv and sample in output_color",
        )
    uv_v = as_value(uv, site)
    if uv_v.size != 2:
        raise graph_error(
            site, f"sample_texture needs a float2 uv, got a {_type_name(uv_v.size)}", "use .xy"
        )
    if uv_v.node.kind == VERTEX:
        raise graph_error(
            site,
            "sample_texture(...) got a vertex-stage uv",
            "pass it through interpolate(...) first",
        )
    attrs = (texture, filter, mip, wrap)
    return Value(Node("sample_texture", (uv_v.node,), 4, FRAGMENT, attrs, site))


def kill(x) -> None:
    """Discard the fragment where `x` < 0 (any component). Fragment stage only."""
    site = user_site()
    if current_stage() != "fragment" or not _KILLS:
        raise graph_error(
            site,
            "kill(...) was called outside the fragment stage",
            "call it inside output_color",
        )
    v = as_value(x, site)
    if v.node.kind == VERTEX:
        raise graph_error(site, "kill(...) got a vertex-stage value", "interpolate it first")
    _KILLS[-1].append(v.node)


# --------------------------------------------------------------------------------------
# Inputs: named parameters, vertex attributes and built-ins


def canonical_name(name: str) -> str:
    """Parameter names are matched with spaces and dashes read as underscores."""
    return name.strip().replace(" ", "_").replace("-", "_")


def parameter_name(name: str) -> str:
    """The canonical form of a parameter name, as `render`, `fit`, `Shader.parameters` and
    shader files match names: surrounding spaces dropped, spaces and dashes read as
    underscores (``"diffuse color"`` -> ``"diffuse_color"``)."""
    return canonical_name(name)


def get_named_parameter(
    name: str,
    default,
    *,
    integer: bool | None = None,
    bounds: tuple[float | None, float | None] | None = None,
) -> Value:
    """A named, updatable parameter (a uniform) with a default value.

    `default` is a number, a sequence of numbers (a vector or colour) or an array (per-wave
    arrays); its element count is the parameter's size. A Python `int` default declares an
    integer parameter (fitted by discrete search); force it with `integer=`. `bounds`
    (lo, hi) are used by `jaxshade.fit`. Names are matched with spaces read as
    underscores, so the seed's "light direction" is the parameter `light_direction`.
    """
    site = user_site()
    if not isinstance(name, str) or not canonical_name(name):
        raise graph_error(site, f"parameter name must be a non-empty str, got {name!r}", "")
    arr = np.asarray(default, dtype=np.float64)
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise graph_error(
            site, f"parameter {name!r} has an invalid default {default!r}", "give finite numbers"
        )
    if integer is None:
        integer = isinstance(default, int | np.integer) and not isinstance(default, bool)
    if integer and arr.size != 1:
        raise graph_error(site, f"integer parameter {name!r} must be a scalar", "")
    limits = None
    if bounds is not None:
        if len(bounds) != 2:
            raise graph_error(site, f"`bounds` of {name!r} must be (lo, hi)", "")
        limits = tuple(None if b is None else float(b) for b in bounds)
    defaults = tuple(float(x) for x in arr.reshape(-1))
    attrs = (canonical_name(name), defaults, tuple(arr.shape), bool(integer), limits)
    return leaf("param", arr.size, UNIFORM, attrs, site)


param = get_named_parameter


def get_vertex_attribute(component, size: int | None = None) -> Value:
    """Read a vertex attribute by component: "XYZ", "XY", "UV", "RGB", "RGBA", "NORMAL",
    "ST", "TANGENT", "ID", a custom attribute name, or a `VertexComponent`.

    Custom names need their `size` unless a `VertexComponent` is given. Vertex stage only;
    pass the result through `interpolate` to use it per pixel.
    """
    site = user_site()
    name = getattr(component, "name", component)
    if size is None and hasattr(component, "size"):
        size = int(component.size)
    if not isinstance(name, str):
        raise graph_error(site, f"vertex component must be a name, got {component!r}", "")
    if current_stage() == "fragment":
        raise graph_error(
            site,
            f"vertex attribute {name!r} read in the fragment stage; reading vertex "
            "attributes in a fragment shader makes no sense (Minko)",
            "read it in output_position and pass it through interpolate(...)",
        )
    if name in COMPONENT_SIZES:
        size = COMPONENT_SIZES[name] if size is None else size
    if size is None or not 1 <= int(size) <= 4:
        raise graph_error(
            site,
            f"custom vertex attribute {name!r} needs its component count",
            "pass size=1..4 or a VertexComponent",
        )
    return leaf("attribute", int(size), VERTEX, (name, int(size), 0.0), site)


def _builtin(name: str, size: int, kind: int) -> Node:
    return Node("builtin", (), size, kind, (name,), "")


def _attr_builtin(component: str, size: int, pad: float = 0.0) -> Node:
    return Node("attribute", (), size, VERTEX, (component, size, pad), "")


UNIFORM_BUILTINS = {
    "local_to_screen_matrix": MAT4,
    "local_to_world_matrix": MAT4,
    "world_to_local_matrix": MAT4,
    "world_to_screen_matrix": MAT4,
    "world_to_view_matrix": MAT4,
    "local_to_view_matrix": MAT4,
    "projection_matrix": MAT4,
    "camera_position": 4,
    "camera_local_position": 4,
    "camera_direction": 3,
    "camera_near": 1,
    "camera_far": 1,
    "viewport_size": 2,
    "time": 1,
}
FRAGMENT_BUILTINS = {"fragment_position": 4, "edge_distance": 3}

# Built-in inputs, served as fresh Values (so in-place methods never alter a shared one).
BUILTIN_NODES: dict[str, Node] = {
    "vertex_position": _attr_builtin("XYZ", 4, 1.0),  # float4 (x, y, z, 1), an AGAL va
    "vertex_xy": _attr_builtin("XY", 2),
    "vertex_normal": _attr_builtin("NORMAL", 3),
    "vertex_uv": _attr_builtin("UV", 2),
    "vertex_rgb": _attr_builtin("RGB", 3),
    "vertex_rgba": _attr_builtin("RGBA", 4),
    "vertex_index": _builtin("vertex_index", 1, VERTEX),
    **{n: _builtin(n, s, UNIFORM) for n, s in UNIFORM_BUILTINS.items()},
    **{n: _builtin(n, s, FRAGMENT) for n, s in FRAGMENT_BUILTINS.items()},
}


# What each built-in input is (the language reference prints this table; a built-in
# without a line here fails the documentation build).
BUILTIN_DOCS = {
    "vertex_position": "float4 (x, y, z, 1): the vertex's local position (XYZ).",
    "vertex_xy": "float2: the vertex's XY component.",
    "vertex_normal": "float3: the vertex's normal (NORMAL).",
    "vertex_uv": "float2: the vertex's texture coordinates (UV).",
    "vertex_rgb": "float3: the vertex's colour (RGB).",
    "vertex_rgba": "float4: the vertex's colour with alpha (RGBA).",
    "vertex_index": "float1: the index of the vertex in the mesh (vertex stage).",
    "local_to_screen_matrix": "4x4: local (model) space to clip space (projection · view · model).",
    "local_to_world_matrix": "4x4: the mesh's `transform`, local to world.",
    "world_to_local_matrix": "4x4: the inverse of `local_to_world_matrix`.",
    "world_to_screen_matrix": "4x4: world to clip space (projection · view).",
    "world_to_view_matrix": "4x4: world to the camera's view space.",
    "local_to_view_matrix": "4x4: local to view space.",
    "projection_matrix": "4x4: view to clip space (OpenGL's perspective).",
    "camera_position": "float4: the camera's eye in world space (w = 1).",
    "camera_local_position": "float4: the camera's eye in the mesh's local space (w = 1).",
    "camera_direction": "float3: the unit direction the camera looks along, in world space.",
    "camera_near": "float1: the near clip distance.",
    "camera_far": "float1: the far clip distance.",
    "viewport_size": "float2: (W, H) of the image in pixels.",
    "time": "float1: the scene's time in seconds (`render(time=...)`, `animate`).",
    "fragment_position": "float4 (x, y, z, 1/w) in window coordinates (GLSL's gl_FragCoord);"
    " fragment stage.",
    "edge_distance": "float3: window-pixel distance to each of the triangle's three edge lines;"
    " fragment stage (single-pass wireframe).",
}


def builtin(name: str) -> Value:
    """A fresh Value for the built-in input `name` (see `BUILTIN_NODES`)."""
    return Value(BUILTIN_NODES[name])


OPERATIONS = [
    "add", "subtract", "multiply", "divide", "negate", "reciprocal", "fractional", "floor",
    "ceil", "absolute", "sign", "saturate", "min", "max", "clamp", "power", "modulo", "exp",
    "exp2", "log", "log2", "sqrt", "rsqrt", "sin", "cos", "tan", "asin", "acos", "atan",
    "atan2", "dot_product2", "dot_product3", "dot_product4", "cross_product", "normalize",
    "length", "reflect", "multiply4x4", "multiply3x3", "less_than", "greater_equal",
    "greater_than", "less_equal", "equal", "not_equal", "logical_and", "logical_or",
    "logical_not", "mix", "ternary", "smoothstep", "linstep", "float1", "float2", "float3",
    "float4", "interpolate", "sample_texture", "kill", "pack", "unpack",
    "get_named_parameter", "param", "get_vertex_attribute",
]  # fmt: skip
