"""The shader-graph DSL: values that build a graph instead of computing.

A `Value` wraps an immutable `Node` of the graph. Operations on values (the functions of
`jaxshade.sl`, Python operators, swizzles) create new nodes; nothing is computed until the
compiler lowers the graph to JAX. Like Minko's `SValue`, a value can be modified in place
(`v.normalize()`, `v.xy = ...`, `v.increment_by(x)`): that rebinds the wrapper to a new node.

This module knows nothing of pixels or of the rasterizer. Each node records its *kind*
(constant, uniform, vertex, fragment) so that stage errors are caught when the graph is
built, and its creation site (the user's ``file:line``) so that the error points there.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from ._errors import graph_error, user_site


CONST, UNIFORM, VERTEX, FRAGMENT = 0, 1, 2, 3
KIND_NAMES = {CONST: "constant", UNIFORM: "uniform", VERTEX: "vertex", FRAGMENT: "fragment"}
MAT3, MAT4 = 9, 16

_SWIZZLE = re.compile(r"^([xyzw]{1,4}|[rgba]{1,4})$")
_COMPONENT = {c: i for i, c in enumerate("xyzw")} | {c: i for i, c in enumerate("rgba")}


class Node:
    """One operation of a shader graph (immutable).

    `op` names the operation, `args` are the input nodes, `size` the number of float
    components of the result (1-4 for scalars and vectors, 9 / 16 for 3x3 / 4x4
    matrices, any N for array parameters), `kind` the stage it depends on, `attrs` a
    hashable tuple of static settings (constant values, parameter names, swizzle
    indices, sampler modes), `site` where it was created (not part of its identity).
    """

    __slots__ = ("op", "args", "size", "kind", "attrs", "site", "serial", "_key")

    def __init__(self, op: str, args: tuple[Node, ...], size: int, kind: int, attrs=(), site=""):
        self.op, self.args, self.size, self.kind = op, args, size, kind
        self.attrs, self.site = attrs, site
        self.serial = 0
        self._key: tuple | None = None

    def key(self) -> tuple:
        """Structural identity: equal keys compute equal values (used to merge nodes)."""
        if self._key is None:
            self._key = (self.op, self.size, self.attrs, tuple(a.key() for a in self.args))
        return self._key

    def __repr__(self) -> str:
        return f"Node({self.op}, size={self.size}, kind={KIND_NAMES[self.kind]})"


# --------------------------------------------------------------------------------------
# The stage being built: set by `Shader` while `output_position` / `output_color` run.

_STAGE: list[str | None] = [None]
_KILLS: list[list[Node]] = []


@contextlib.contextmanager
def building(stage: str | None) -> Iterator[list[Node]]:
    """Context in which graph-building calls belong to `stage` ("vertex" / "fragment").

    Yields the list that collects the `kill` nodes created in the stage.
    """
    kills: list[Node] = []
    _STAGE.append(stage)
    _KILLS.append(kills)
    try:
        yield kills
    finally:
        _STAGE.pop()
        _KILLS.pop()


def current_stage() -> str | None:
    return _STAGE[-1]


# --------------------------------------------------------------------------------------
# Values


def _type_name(size: int) -> str:
    if size == 1:
        return "float"
    if size <= 4:
        return f"float{size}"
    if size == MAT3:
        return "float3x3"
    if size == MAT4:
        return "float4x4"
    return f"float[{size}]"


class Value:
    """A shader value: a handle on a graph node, with Minko's operators and swizzles.

    Python operators (`+ - * / ** -x < <= > >=`) and swizzles (`v.xyz`, `c.rgb`, `v.x`)
    build nodes. Using a value in a Python `if`, `and`, `while` raises: the graph is built
    once, so a shader value has no truth value; use `mix`, `less_than` or `ternary`.
    """

    __slots__ = ("_node",)
    __array_priority__ = 1000  # numpy scalars on the left defer to Value's operators

    def __init__(self, node: Node):
        object.__setattr__(self, "_node", node)

    # Introspection ----------------------------------------------------------------
    @property
    def node(self) -> Node:
        return self._node

    @property
    def size(self) -> int:
        """Number of float components (1-4, 9 or 16 for matrices)."""
        return self._node.size

    @property
    def kind(self) -> str:
        """ "constant", "uniform", "vertex" or "fragment": what the value depends on."""
        return KIND_NAMES[self._node.kind]

    def __repr__(self) -> str:
        return f"<shader {self.kind} {_type_name(self.size)}: {self._node.op}>"

    def __bool__(self):
        raise graph_error(
            user_site(),
            "a shader value was used as a Python truth value (`if`, `and`, `or`, `while`): "
            "the graph is built once on the CPU, so it has no value yet",
            "select with mix(a, b, less_than(x, y)) or ternary(cond, a, b) instead",
        )

    def __iter__(self):
        raise graph_error(
            user_site(),
            "a shader value cannot be iterated or unpacked in Python",
            "read components with swizzles (v.x, v.xy) or indexing (v[0])",
        )

    def __len__(self) -> int:
        return self.size

    # Swizzles -----------------------------------------------------------------------
    def __getattr__(self, name: str) -> Value:
        if _SWIZZLE.match(name):
            return extract(self, tuple(_COMPONENT[c] for c in name), _site=user_site())
        raise AttributeError(
            f"shader value has no attribute {name!r}; swizzles use the letters xyzw or rgba"
        )

    def __setattr__(self, name: str, value: Any) -> None:
        if _SWIZZLE.match(name):
            idx = tuple(_COMPONENT[c] for c in name)
            site = user_site()
            new = overwrite(self, idx, value, _site=site)
            object.__setattr__(self, "_node", new._node)
            return
        raise AttributeError(f"cannot set {name!r} on a shader value; only swizzles (v.xy = ...)")

    def __getitem__(self, i) -> Value:
        site = user_site()
        if isinstance(i, slice):
            idx = tuple(range(self.size))[i]
        elif isinstance(i, int | np.integer):
            idx = (int(i),)
        else:
            raise graph_error(site, f"cannot index a shader value with {i!r}", "use an int")
        return extract(self, idx, _site=site)

    # Operators ----------------------------------------------------------------------
    def __add__(self, o):
        return _binary("add", self, o)

    def __radd__(self, o):
        return _binary("add", o, self)

    def __sub__(self, o):
        return _binary("subtract", self, o)

    def __rsub__(self, o):
        return _binary("subtract", o, self)

    def __mul__(self, o):
        return _binary("multiply", self, o)

    def __rmul__(self, o):
        return _binary("multiply", o, self)

    def __truediv__(self, o):
        return _binary("divide", self, o)

    def __rtruediv__(self, o):
        return _binary("divide", o, self)

    def __pow__(self, o):
        return _binary("power", self, o)

    def __rpow__(self, o):
        return _binary("power", o, self)

    def __neg__(self):
        return make("negate", (self,), site=user_site())

    def __abs__(self):
        return make("absolute", (self,), site=user_site())

    def __lt__(self, o):
        return _binary("less_than", self, o)

    def __le__(self, o):
        return _binary("less_equal", self, o)

    def __gt__(self, o):
        return _binary("greater_than", self, o)

    def __ge__(self, o):
        return _binary("greater_equal", self, o)

    __hash__ = object.__hash__

    # Minko's in-place methods --------------------------------------------------------
    def _rebind(self, v: Value) -> Value:
        object.__setattr__(self, "_node", v._node)
        return self

    def normalize(self) -> Value:
        """Normalize in place (Minko's `SValue.normalize()`); returns self."""
        return self._rebind(make("normalize", (self,), site=user_site()))

    def negate(self) -> Value:
        """Negate in place; returns self."""
        return self._rebind(make("negate", (self,), site=user_site()))

    def scale_by(self, o) -> Value:
        """Multiply in place (Minko's `scaleBy`); returns self."""
        return self._rebind(_binary("multiply", self, o))

    def increment_by(self, o) -> Value:
        """Add in place (Minko's `incrementBy`); returns self."""
        return self._rebind(_binary("add", self, o))

    def decrement_by(self, o) -> Value:
        """Subtract in place (Minko's `decrementBy`); returns self."""
        return self._rebind(_binary("subtract", self, o))


def _binary(op: str, a, b) -> Value:
    return make(op, (a, b), site=user_site())


# --------------------------------------------------------------------------------------
# Node construction with type and stage checks


def constant(value, site: str | None = None) -> Value:
    """A constant value from a Python number, sequence or NumPy array (flattened)."""
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise graph_error(site or user_site(), "empty constant", "give at least one number")
    if not np.all(np.isfinite(arr)):
        raise graph_error(site or user_site(), f"constant {value!r} is not finite", "fix it")
    attrs = tuple(float(x) for x in arr.astype(np.float32))
    return Value(Node("const", (), arr.size, CONST, attrs, site or ""))


def as_value(x, site: str) -> Value:
    """Coerce a Python number / sequence / array / Value to a Value."""
    if isinstance(x, Value):
        return x
    if isinstance(x, Node):
        return Value(x)
    if isinstance(x, bool):
        return constant(float(x), site)
    try:
        return constant(x, site)
    except (TypeError, ValueError):
        raise graph_error(
            site, f"cannot use {type(x).__name__} {x!r} in a shader", "use a number or a value"
        ) from None


def _check_stage(op: str, args: Sequence[Node], site: str, kind: int) -> None:
    stage = current_stage()
    if stage == "fragment" and any(a.kind == VERTEX for a in args) and op != "interpolate":
        raise graph_error(
            site,
            f"`{op}` uses a vertex-stage value (a vertex attribute, or a value computed from "
            "one) in the fragment stage",
            "pass it through interpolate(...) in the fragment stage, e.g. "
            "interpolate(vertex_normal)",
        )
    if stage == "vertex" and kind == FRAGMENT:
        raise graph_error(
            site,
            f"`{op}` uses a fragment-stage value (interpolate, sample_texture, a fragment "
            "built-in) in the vertex stage",
            "compute it in output_color instead",
        )
    if any(a.kind == VERTEX for a in args) and any(a.kind == FRAGMENT for a in args):
        if op != "interpolate":
            raise graph_error(
                site,
                f"`{op}` mixes a vertex-stage value with a fragment-stage value",
                "interpolate(...) the vertex-stage value first",
            )


def make(op: str, args: Sequence[Any], attrs: tuple = (), *, site: str, size: int | None = None):
    """Create a node for `op` after checking operand sizes and stages; return a Value."""
    from ._ops import result_size  # the per-op type rules

    nodes = tuple(as_value(a, site)._node for a in args)
    out_size = result_size(op, nodes, attrs, site) if size is None else size
    kind = max((n.kind for n in nodes), default=CONST)
    _check_stage(op, nodes, site, kind)
    return Value(Node(op, nodes, out_size, kind, attrs, site))


def extract(v, idx: tuple[int, ...], *, _site: str) -> Value:
    v = as_value(v, _site)
    for i in idx:
        if not 0 <= i < v.size:
            raise graph_error(
                _site,
                f"component {i} does not exist in a {_type_name(v.size)}",
                f"use components 0..{v.size - 1}",
            )
    if idx == tuple(range(v.size)):
        return v
    return make("extract", (v,), (idx,), site=_site, size=len(idx))


def overwrite(v, idx: tuple[int, ...], x, *, _site: str) -> Value:
    v = as_value(v, _site)
    x = as_value(x, _site)
    if len(set(idx)) != len(idx) or any(i >= v.size for i in idx):
        raise graph_error(
            _site, f"cannot write components {idx} of a {_type_name(v.size)}", "fix the swizzle"
        )
    if x.size not in (1, len(idx)):
        raise graph_error(
            _site,
            f"cannot write a {_type_name(x.size)} into {len(idx)} components",
            f"give a float or a {_type_name(len(idx))}",
        )
    return make("overwrite", (v, x), (idx,), site=_site, size=v.size)


_SERIAL = [0]


def leaf(op: str, size: int, kind: int, attrs: tuple, site: str) -> Value:
    """A graph input (parameter, attribute, built-in): a node without arguments.

    Its creation serial (not part of its identity) lets parameters be listed in the
    order the shader declared them.
    """
    _SERIAL[0] += 1
    node = Node(op, (), size, kind, attrs, site)
    node.serial = _SERIAL[0]
    return Value(node)
