"""Minko's vertex vocabulary: components, formats, streams and the vertex iterator.

Minko describes vertex data with *components* (named groups of float fields, such as
``XYZ = (x, y, z)``), a *format* (an ordered list of components, interleaved per vertex)
and a *stream* (the interleaved float data). A `VertexIterator` fills a stream in the
three styles of Minko's RGB-triangle tutorial::

    fmt = VertexFormat(VertexComponent.XY, VertexComponent.RGB)
    stream = VertexStream(fmt)
    vertices = VertexIterator(stream)
    vertices[0] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0, "b": 0.0}  # 1. inline object
    vertices[1].x = -0.5                                               # 2. per field
    stream.push(0.5, -0.5, 0.0, 0.0, 1.0)                              # 3. push

`jaxshade.Mesh.from_streams` turns one or several streams into a `Mesh`.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike


__all__ = [
    "VertexComponent",
    "VertexFormat",
    "VertexIterator",
    "VertexReference",
    "VertexStream",
    "arrays_from_streams",
]

_MAX_FIELDS = 4  # Minko's native types are FLOAT_1 ... FLOAT_4


@dataclass(frozen=True)
class VertexComponent:
    """A named group of 1 to 4 float fields of a vertex, such as ``XYZ = (x, y, z)``.

    Attributes:
        name: the component's name, used as the `Mesh` component / attribute name.
        fields: the field names, valid Python identifiers, distinct.

    Predefined components (class attributes): ``XYZ`` (x, y, z), ``XY`` (x, y),
    ``UV`` (u, v), ``RGB`` (r, g, b), ``RGBA`` (r, g, b, a), ``NORMAL`` (nx, ny, nz),
    ``ST`` (s, t), ``TANGENT`` (tx, ty, tz), ``ID`` (id). Make custom ones with `create`.
    """

    name: str
    fields: tuple[str, ...]

    XYZ: ClassVar[VertexComponent]
    XY: ClassVar[VertexComponent]
    UV: ClassVar[VertexComponent]
    RGB: ClassVar[VertexComponent]
    RGBA: ClassVar[VertexComponent]
    NORMAL: ClassVar[VertexComponent]
    ST: ClassVar[VertexComponent]
    TANGENT: ClassVar[VertexComponent]
    ID: ClassVar[VertexComponent]

    def __post_init__(self) -> None:
        object.__setattr__(self, "fields", tuple(self.fields))
        _check_fields(self.fields)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(
                f"VertexComponent: `name` must be a non-empty string, got {self.name!r}"
            )

    @property
    def size(self) -> int:
        """Number of floats of the component (1 to 4)."""
        return len(self.fields)

    @classmethod
    def create(cls, fields: Sequence[str], name: str | None = None) -> VertexComponent:
        """Return a custom component, e.g. ``create(["w1", "w2", "w3"])`` (Minko's wireframe).

        Args:
            fields: 1 to 4 distinct field names (Python identifiers).
            name: the component's name; default: the fields joined by ``"_"``
                (``"w1_w2_w3"``). Fields equal to a predefined component's give that
                component when no name is given.

        Raises:
            ValueError: bad fields, or a predefined name reused with other fields.
        """
        fields = tuple(fields) if not isinstance(fields, str) else (fields,)
        _check_fields(fields)
        if name is None:
            for known in _PREDEFINED.values():
                if known.fields == fields:
                    return known
            name = "_".join(fields)
        known = _PREDEFINED.get(name)
        if known is not None and known.fields != fields:
            raise ValueError(
                f"VertexComponent.create: {name!r} is a predefined component with fields "
                f"{', '.join(known.fields)}; got fields {', '.join(fields)}"
            )
        return cls(name, fields)

    def __repr__(self) -> str:
        return f"VertexComponent({self.name}: {', '.join(self.fields)})"


def _check_fields(fields: tuple[str, ...]) -> None:
    """Raise ValueError unless `fields` holds 1 to 4 distinct identifiers."""
    if not 1 <= len(fields) <= _MAX_FIELDS:
        raise ValueError(
            f"VertexComponent: a component has 1 to {_MAX_FIELDS} fields, got {len(fields)}"
        )
    for f in fields:
        if not isinstance(f, str) or not f.isidentifier() or f.startswith("_"):
            raise ValueError(
                f"VertexComponent: field names must be identifiers not starting with '_', got {f!r}"
            )
    if len(set(fields)) != len(fields):
        raise ValueError(f"VertexComponent: duplicate field names in {fields}")


_PREDEFINED: dict[str, VertexComponent] = {
    c.name: c
    for c in (
        VertexComponent("XYZ", ("x", "y", "z")),
        VertexComponent("XY", ("x", "y")),
        VertexComponent("UV", ("u", "v")),
        VertexComponent("RGB", ("r", "g", "b")),
        VertexComponent("RGBA", ("r", "g", "b", "a")),
        VertexComponent("NORMAL", ("nx", "ny", "nz")),
        VertexComponent("ST", ("s", "t")),
        VertexComponent("TANGENT", ("tx", "ty", "tz")),
        VertexComponent("ID", ("id",)),
    )
}
for _name, _component in _PREDEFINED.items():
    setattr(VertexComponent, _name, _component)


def _component_name(component: VertexComponent | str) -> str:
    return component if isinstance(component, str) else component.name


class VertexFormat:
    """An ordered list of components: the interleaved layout of one vertex.

    Attributes:
        components: the components, in layout order.
        fields: every field name, in layout order.
        size: floats per vertex (the sum of the component sizes).

    ``VertexFormat(XYZ, UV)`` and ``VertexFormat([XYZ, UV])`` are the same format.
    Presets (class attributes): ``XYZ``, ``XYZ_RGB``, ``XYZ_UV``, ``XY_RGB``, ``XYZ_UV_ST``.

    Raises:
        ValueError: no component, or a field name in two components (``XYZ`` and ``XY``).
    """

    XYZ: ClassVar[VertexFormat]
    XYZ_RGB: ClassVar[VertexFormat]
    XYZ_UV: ClassVar[VertexFormat]
    XY_RGB: ClassVar[VertexFormat]
    XYZ_UV_ST: ClassVar[VertexFormat]

    def __init__(self, *components: VertexComponent | Sequence[VertexComponent]) -> None:
        items = components[0] if len(components) == 1 else components
        items = items if isinstance(items, list | tuple) else (items,)
        comps: list[VertexComponent] = []
        for c in items:
            if not isinstance(c, VertexComponent):
                raise TypeError(f"VertexFormat: expected VertexComponent, got {c!r}")
            comps.append(c)
        if not comps:
            raise ValueError("VertexFormat: needs at least one component")
        owner: dict[str, VertexComponent] = {}
        offsets: dict[str, int] = {}
        offset = 0
        for c in comps:
            for f in c.fields:
                if f in owner:
                    raise ValueError(
                        f"VertexFormat: field {f!r} appears in both {owner[f].name} and {c.name}"
                    )
                owner[f] = c
            offsets[c.name] = offset
            offset += c.size
        self.components: tuple[VertexComponent, ...] = tuple(comps)
        self.fields: tuple[str, ...] = tuple(owner)
        self.size: int = offset
        self._offsets = offsets
        self._field_index = {f: i for i, f in enumerate(self.fields)}

    def has_component(self, component: VertexComponent | str) -> bool:
        """Whether the format holds `component` (a component or its name)."""
        if isinstance(component, str):
            return component in self._offsets
        return component in self.components

    def offset_of(self, component: VertexComponent | str) -> int:
        """Offset, in floats, of `component` inside one vertex.

        Raises:
            ValueError: the format lacks the component (the message lists those it has).
        """
        if not self.has_component(component):
            raise ValueError(
                f"{self!r} has no component {_component_name(component)}; it has "
                f"{', '.join(c.name for c in self.components)}"
            )
        return self._offsets[_component_name(component)]

    def field_index(self, field: str) -> int:
        """Offset, in floats, of the field named `field` inside one vertex.

        Raises:
            ValueError: the format has no such field.
        """
        if field not in self._field_index:
            raise ValueError(f"{self!r} has no field {field!r}; fields: {', '.join(self.fields)}")
        return self._field_index[field]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, VertexFormat) and other.components == self.components

    def __hash__(self) -> int:
        return hash(self.components)

    def __repr__(self) -> str:
        return f"VertexFormat({', '.join(c.name for c in self.components)})"


VertexFormat.XYZ = VertexFormat(VertexComponent.XYZ)
VertexFormat.XYZ_RGB = VertexFormat(VertexComponent.XYZ, VertexComponent.RGB)
VertexFormat.XYZ_UV = VertexFormat(VertexComponent.XYZ, VertexComponent.UV)
VertexFormat.XY_RGB = VertexFormat(VertexComponent.XY, VertexComponent.RGB)
VertexFormat.XYZ_UV_ST = VertexFormat(VertexComponent.XYZ, VertexComponent.UV, VertexComponent.ST)


class VertexStream:
    """Interleaved vertex data of one `VertexFormat` (Minko's ``VertexStream``).

    Args:
        format: the layout of one vertex.
        data: optional initial data: an (N, format.size) array or a flat sequence whose
            length is a multiple of ``format.size``.

    Values are stored as float32. ``len(stream)`` is the number of vertices.
    """

    def __init__(self, format: VertexFormat, data: ArrayLike | None = None) -> None:
        if not isinstance(format, VertexFormat):
            raise TypeError(f"VertexStream: `format` must be a VertexFormat, got {format!r}")
        self._format = format
        self._values: list[float] = []
        if data is not None:
            self.push(data)

    @property
    def format(self) -> VertexFormat:
        """The layout of one vertex."""
        return self._format

    def __len__(self) -> int:
        return len(self._values) // self._format.size

    def push(self, *values: Any) -> None:
        """Append whole vertices: ``push(x0, y0, r0, g0, b0, x1, ...)`` or ``push(sequence)``.

        Raises:
            ValueError: the number of values is not a multiple of ``format.size``, or a
                value is not a number.
        """
        if len(values) == 1 and not isinstance(values[0], int | float | np.number):
            values = values[0]
        try:
            flat = np.asarray(values, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError) as e:
            raise ValueError(f"VertexStream.push: values must be numbers: {e}") from None
        size = self._format.size
        if flat.size % size:
            raise ValueError(
                f"VertexStream.push: got {flat.size} values, not a multiple of {size}, the "
                f"number of floats per vertex of {self._format!r} "
                f"({', '.join(self._format.fields)})"
            )
        self._values.extend(flat.tolist())

    @property
    def data(self) -> np.ndarray:
        """(N, format.size) float32 copy of the interleaved data, one row per vertex."""
        return np.asarray(self._values, dtype=np.float32).reshape(len(self), self._format.size)

    def component(self, component: VertexComponent | str) -> np.ndarray:
        """(N, component.size) float32 columns of `component`.

        Raises:
            ValueError: the format lacks the component.
        """
        offset = self._format.offset_of(component)
        name = _component_name(component)
        size = next(c.size for c in self._format.components if c.name == name)
        return self.data[:, offset : offset + size]

    def get(self, index: int, field: str) -> float:
        """Value of `field` of vertex `index` (0 <= index < len(self))."""
        if not 0 <= index < len(self):
            raise IndexError(
                f"VertexStream: vertex {index} does not exist (the stream has {len(self)})"
            )
        return self._values[index * self._format.size + self._format.field_index(field)]

    def set(self, index: int, field: str, value: float) -> None:
        """Set `field` of vertex `index`; ``index == len(self)`` first appends a zero vertex."""
        column = self._format.field_index(field)
        self._grow_to(index)
        self._values[index * self._format.size + column] = _float32(value)

    def set_vertex(self, index: int, values: Sequence[float]) -> None:
        """Set every field of vertex `index` (``format.size`` values, in layout order);
        ``index == len(self)`` appends."""
        if len(values) != self._format.size:
            raise ValueError(
                f"VertexStream: a vertex of {self._format!r} has {self._format.size} values, "
                f"got {len(values)}"
            )
        self._grow_to(index)
        start = index * self._format.size
        self._values[start : start + self._format.size] = [_float32(v) for v in values]

    def delete(self, index: int) -> None:
        """Remove vertex `index`; later vertices move down by one."""
        if not 0 <= index < len(self):
            raise IndexError(
                f"VertexStream: vertex {index} does not exist (the stream has {len(self)})"
            )
        start = index * self._format.size
        del self._values[start : start + self._format.size]

    def _grow_to(self, index: int) -> None:
        """Append a zero vertex when ``index == len(self)``; IndexError past that."""
        if not 0 <= index <= len(self):
            raise IndexError(
                f"VertexStream: vertex index {index} is out of range for a stream of "
                f"{len(self)} vertices (index {len(self)} appends one)"
            )
        if index == len(self):
            self._values.extend([0.0] * self._format.size)

    def __repr__(self) -> str:
        return f"VertexStream({self._format!r}, {len(self)} vertices)"


def _float32(value: Any) -> float:
    try:
        return float(np.float32(value))
    except (TypeError, ValueError):
        raise ValueError(f"vertex values must be numbers, got {value!r}") from None


class VertexReference:
    """A live view of one vertex of a stream: ``ref.x`` reads, ``ref.x = 1.0`` writes.

    Obtained from a `VertexIterator`. Writing a field of the vertex just past the end of
    the stream appends a zero vertex first. ``ref["x"]`` works too.
    """

    __slots__ = ("_stream", "_index")
    _stream: VertexStream
    _index: int

    def __init__(self, stream: VertexStream, index: int) -> None:
        object.__setattr__(self, "_stream", stream)
        object.__setattr__(self, "_index", index)

    @property
    def index(self) -> int:
        """The vertex's index in the stream."""
        return self._index

    def _check_field(self, name: str) -> None:
        if name not in self._stream.format.fields:
            raise AttributeError(
                f"vertex of {self._stream.format!r} has no field {name!r}; fields: "
                f"{', '.join(self._stream.format.fields)}"
            )

    def __getattr__(self, name: str) -> float:
        if name.startswith("_"):
            raise AttributeError(name)
        self._check_field(name)
        return self._stream.get(self._index, name)

    def __setattr__(self, name: str, value: float) -> None:
        self._check_field(name)
        self._stream.set(self._index, name, value)

    def __getitem__(self, name: str) -> float:
        return self.__getattr__(name)

    def __setitem__(self, name: str, value: float) -> None:
        self.__setattr__(name, value)

    def to_dict(self) -> dict[str, float]:
        """Every field of the vertex, ``{field: value}``."""
        return {f: self._stream.get(self._index, f) for f in self._stream.format.fields}

    def __repr__(self) -> str:
        if self._index >= len(self._stream):
            return f"VertexReference({self._index}, not yet in the stream)"
        return f"VertexReference({self._index}, {self.to_dict()})"


class VertexIterator:
    """Indexable, iterable view of a `VertexStream` (Minko's ``VertexIterator``).

    * ``it[i] = {"x": 0.0, "y": 0.5, "r": 1.0, "g": 0.0, "b": 0.0}`` sets (``i < len``) or
      appends (``i == len``) a whole vertex; the mapping must give exactly every field.
    * ``it[i].x = 0.0`` sets one field (``i == len`` appends a zero vertex first).
    * ``it[i].x`` reads; ``for v in it`` yields `VertexReference` objects;
      ``del it[i]`` removes a vertex.
    """

    def __init__(self, stream: VertexStream) -> None:
        if not isinstance(stream, VertexStream):
            raise TypeError(f"VertexIterator: expected a VertexStream, got {stream!r}")
        self._stream = stream

    @property
    def stream(self) -> VertexStream:
        """The stream this iterator reads and writes."""
        return self._stream

    def __len__(self) -> int:
        return len(self._stream)

    def _index(self, index: int) -> int:
        """Normalize a negative index; allow ``len`` (append); IndexError beyond."""
        n = len(self._stream)
        i = index + n if index < 0 else index
        if not 0 <= i <= n:
            raise IndexError(
                f"VertexIterator: vertex index {index} is out of range for a stream of "
                f"{n} vertices (index {n} appends one)"
            )
        return i

    def __getitem__(self, index: int) -> VertexReference:
        return VertexReference(self._stream, self._index(index))

    def __setitem__(self, index: int, vertex: Mapping[str, float]) -> None:
        i = self._index(index)
        if not isinstance(vertex, Mapping):
            raise TypeError(
                f"VertexIterator: vertex {i} must be a mapping {{field: value}}, got {vertex!r}"
            )
        fields = self._stream.format.fields
        missing = [f for f in fields if f not in vertex]
        unknown = [str(k) for k in vertex if k not in fields]
        if missing or unknown:
            problems = []
            if missing:
                problems.append(f"missing: {', '.join(missing)}")
            if unknown:
                problems.append(f"unknown: {', '.join(unknown)}")
            raise ValueError(
                f"VertexIterator: vertex {i} must give exactly the fields "
                f"{', '.join(fields)} of {self._stream.format!r}; {'; '.join(problems)}"
            )
        self._stream.set_vertex(i, [vertex[f] for f in fields])

    def __delitem__(self, index: int) -> None:
        i = self._index(index)
        self._stream.delete(i)

    def __iter__(self) -> Iterator[VertexReference]:
        i = 0
        while i < len(self._stream):
            yield VertexReference(self._stream, i)
            i += 1


_BUILTIN_TARGETS = {"NORMAL": "normals", "UV": "uvs", "RGB": "colors", "RGBA": "colors"}


def arrays_from_streams(streams: VertexStream | Sequence[VertexStream]) -> dict[str, Any]:
    """Split the components of `streams` into `Mesh` keyword arguments.

    XYZ or XY -> ``positions``, NORMAL -> ``normals``, UV -> ``uvs``, RGB or RGBA ->
    ``colors``, any other component -> ``attributes[component.name]``. Every array is
    (N, k) float32 with N the common vertex count. Used by `Mesh.from_streams`.

    Raises:
        ValueError: no stream, streams of different lengths, a component given twice, both
            XYZ and XY, both RGB and RGBA, or no position component.
    """
    if isinstance(streams, VertexStream):
        streams = [streams]
    streams = list(streams)
    if not streams:
        raise ValueError("Mesh.from_streams: needs at least one VertexStream")
    lengths = [len(s) for s in streams]
    if len(set(lengths)) > 1:
        raise ValueError(f"Mesh.from_streams: the streams have different vertex counts {lengths}")
    found: dict[str, np.ndarray] = {}
    for s in streams:
        for c in s.format.components:
            if c.name in found:
                raise ValueError(f"Mesh.from_streams: component {c.name} is in two streams")
            found[c.name] = s.component(c)
    for a, b in (("XYZ", "XY"), ("RGB", "RGBA")):
        if a in found and b in found:
            raise ValueError(f"Mesh.from_streams: give {a} or {b}, not both")
    if "XYZ" not in found and "XY" not in found:
        raise ValueError(
            f"Mesh.from_streams: no position component (XYZ or XY) among {', '.join(found)}"
        )
    kwargs: dict[str, Any] = {"positions": found.pop("XYZ", None)}
    if kwargs["positions"] is None:
        kwargs["positions"] = found.pop("XY")
    for name in list(found):
        if name in _BUILTIN_TARGETS:
            kwargs[_BUILTIN_TARGETS[name]] = found.pop(name)
    kwargs["attributes"] = found
    return kwargs
