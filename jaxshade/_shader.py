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

import inspect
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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        fallback = getattr(cls, "__getattr__", None)  # its own or a mixin's
        if fallback is not None and not hasattr(fallback, "_jaxshade_guarded"):
            cls.__getattr__ = _guard_getattr(fallback)  # type: ignore[method-assign]

    # ----------------------------------------------------------------------------------
    @property
    def program(self) -> Program:
        """The compiled graph (built on first use, then cached on the instance).

        Any exception of `output_position` / `output_color` propagates unchanged, an
        AttributeError included (a typo such as ``self.vertex_positon``).
        """
        prog = self.__dict__.get("_jaxshade_program")
        if prog is None:
            self.__dict__.pop("_jaxshade_build_error", None)
            try:
                prog = self.build()
            except AttributeError as e:
                # Python hands an AttributeError that leaves a property to the class's
                # `__getattr__`, which would answer in its place: leave the error where
                # the guarded `__getattr__` (see __init_subclass__) re-raises it.
                if hasattr(type(self), "__getattr__"):
                    self.__dict__["_jaxshade_build_error"] = e
                raise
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


def _guard_getattr(fallback):
    """Wrap a subclass's `__getattr__`: asked for a property (`program`, `parameters`,
    ...) whose graph build failed with an AttributeError, it re-raises that error (left by
    `Shader.program`) instead of answering in its place."""

    def __getattr__(self, name: str) -> Any:
        err = self.__dict__.get("_jaxshade_build_error")
        if err is not None and isinstance(inspect.getattr_static(type(self), name, None), property):
            raise err
        return fallback(self, name)

    __getattr__._jaxshade_guarded = True  # type: ignore[attr-defined]
    __getattr__.__doc__ = fallback.__doc__
    return __getattr__


_MISSING = object()


def program_of(shader: Any) -> Program:
    """The `Program` of a shader (or `shader` itself if it is one).

    Raises TypeError only for an object that is no shader at all; an exception raised
    while the shader's own methods build the graph propagates as it is, traceback and all.
    """
    if isinstance(shader, Program):
        return shader
    # getattr_static: looking the attribute up must not run the (failing) graph build
    prog = _MISSING
    if inspect.getattr_static(shader, "program", _MISSING) is not _MISSING:
        prog = shader.program
    if not isinstance(prog, Program):
        raise TypeError(
            f"`shader` must be a jaxshade.Shader instance, got {type(shader).__name__}; "
            "instantiate the class (MyShader()) or use jaxshade.effects.get(name)"
        )
    return prog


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
