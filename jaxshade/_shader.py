"""`Shader`: Minko-style shaders whose two methods build a graph.

    class RGBShader(js.Shader):
        def output_position(self):
            xy = self.float2(self.get_vertex_attribute("XY"))
            self._color = self.get_vertex_attribute("RGB")
            return self.float4(xy, 0.0, 1.0)

        def output_color(self):
            return self.interpolate(self._color)

`output_position` (the vertex stage) returns the clip-space float4; `output_color` (the
fragment stage) returns a float4 RGBA (a float3 gets alpha 1). They run ONCE, when the
graph is first needed, never per vertex or pixel. Every function of `jaxshade.sl` is
also a method (`self.normalize(...)`) and every built-in input an attribute
(`self.vertex_position`), as in Minko's inherited API.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from . import _ops
from ._compile import Program, compile_graph
from ._dsl import Value, building
from ._errors import graph_error, user_site


class Shader:
    """Base class of shaders: override `output_position` and `output_color`.

    Render states (Minko's defaults) are class attributes a subclass may override:
    `culling` ("back", "front", "none").
    """

    culling: str = "back"

    if TYPE_CHECKING:  # the ops and built-ins are attached below, by name

        def __getattr__(self, name: str) -> Any: ...

    def output_position(self) -> Value:
        """Vertex stage: return the clip-space position (float4) of one vertex."""
        raise NotImplementedError(f"{type(self).__name__} must define output_position()")

    def output_color(self) -> Value:
        """Fragment stage: return the RGBA colour (float4, or float3 + alpha 1)."""
        raise NotImplementedError(f"{type(self).__name__} must define output_color()")

    # ----------------------------------------------------------------------------------
    @property
    def program(self) -> Program:
        """The compiled graph (built on first use, then cached on the instance)."""
        prog = self.__dict__.get("_jaxshade_program")
        if prog is None:
            prog = self.build()
            self.__dict__["_jaxshade_program"] = prog
        return prog

    def build(self) -> Program:
        """Run the two stage methods and compile the graph (raises ShaderGraphError)."""
        with building("vertex"):
            pos = self.output_position()
        with building("fragment") as kills:
            col = self.output_color()
        pos_v = _check_output(pos, "output_position", (4,), type(self).__name__)
        col_v = _check_output(col, "output_color", (3, 4), type(self).__name__)
        return compile_graph(pos_v.node, col_v.node, tuple(kills))

    @property
    def parameters(self) -> dict:
        """{name: default} of every named parameter (float, int, or tuple of floats)."""
        return {p.name: p.default_value() for p in self.program.params}

    @property
    def parameter_info(self) -> dict:
        """{name: ParamInfo} with size, shape, integer flag and bounds of each parameter."""
        return {p.name: p for p in self.program.params}

    def listing(self) -> str:
        """The compiled graph, stage by stage, one SSA instruction a line."""
        return self.program.listing()

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _check_output(v, method: str, sizes: tuple[int, ...], cls: str) -> Value:
    if isinstance(v, int | float):
        v = _ops.float4(v) if 4 in sizes else v
    if not isinstance(v, Value):
        raise graph_error(
            user_site(),
            f"{cls}.{method}() returned {type(v).__name__}, not a shader value",
            "return a float4 built with float4(...) or multiply4x4(...)",
        )
    if v.size not in sizes:
        want = " or ".join(f"float{s}" for s in sizes)
        raise graph_error(
            v.node.site or user_site(),
            f"{cls}.{method}() returned a float{v.size}, expected a {want}",
            "build the right size with float4(...)",
        )
    stage_ok = v.node.kind != 2 if method == "output_color" else v.node.kind != 3
    if not stage_ok:
        what = (
            "a vertex-stage value (computed from vertex attributes)"
            if method == "output_color"
            else "a fragment-stage value"
        )
        raise graph_error(
            v.node.site or user_site(),
            f"{cls}.{method}() returned {what}",
            "pass vertex values to the fragment stage with interpolate(...)",
        )
    return v


def _attach_methods() -> None:
    for name in _ops.OPERATIONS:
        setattr(Shader, name, staticmethod(getattr(_ops, name)))
    for name in _ops.BUILTIN_NODES:
        setattr(
            Shader, name, property(lambda self, n=name: _ops.builtin(n), doc=f"built-in {name}")
        )


_attach_methods()
