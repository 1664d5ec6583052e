"""Triangle meshes: positions, triangles and per-vertex components.

A `Mesh` holds NumPy arrays (float32 per-vertex data, int32 triangles), validated on
construction. Its per-vertex data is exposed under Minko's component names (``XYZ``,
``XY``, ``NORMAL``, ``UV``, ``RGB``, ``RGBA`` and custom attribute names), which is how a
shader's ``get_vertex_attribute`` finds it.

`Mesh` is a JAX pytree. Its fields may also be `jax.Array` values (tracers included):
those are kept as they are and only their shapes are checked, so ``jax.grad`` of a
render with respect to ``mesh.positions`` works.

Conventions: right-handed, y up; front faces are counter-clockwise seen from outside.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float, Int
from numpy.typing import ArrayLike

from ._vertex import VertexComponent, VertexStream, arrays_from_streams


__all__ = ["BUILTIN_COMPONENTS", "Mesh", "vertex_normals"]

Array = np.ndarray | jax.Array
"""A NumPy array, or a JAX array / tracer."""

BUILTIN_COMPONENTS: tuple[str, ...] = ("XYZ", "XY", "NORMAL", "UV", "RGB", "RGBA")
"""Component names a Mesh derives from its own fields; attributes may not use them."""

_MAX_ATTRIBUTE_WIDTH = 4


def _is_jax(x: Any) -> bool:
    return isinstance(x, jax.Array)


def _xp(*arrays: Any) -> Any:
    """`jax.numpy` when any of `arrays` is a JAX array, else `numpy`."""
    return jnp if any(_is_jax(a) for a in arrays) else np


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _float_array(arg: str, x: ArrayLike) -> Array:
    """`x` as a read-only float32 NumPy copy, or unchanged if it is a float JAX array."""
    if _is_jax(x):
        a = jnp.asarray(x)
        return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.float32)
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"Mesh: `{arg}` must be an array of numbers: {e}") from None
    if a.dtype.kind not in "biuf":
        raise ValueError(f"Mesh: `{arg}` must hold real numbers, got dtype {a.dtype}")
    return _frozen(a.astype(np.float32))


def _shapes(widths: Sequence[int], rows: int | str) -> str:
    return " or ".join(f"({rows}, {k})" for k in widths)


def _check_positions(x: ArrayLike) -> Array:
    """(V, 3) positions; (V, 2) input gets z = 0; any empty input gives (0, 3)."""
    a = _float_array("positions", x)
    if not _is_jax(a) and a.size == 0:
        return _frozen(np.zeros((0, 3), np.float32))
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"Mesh: `positions` must have shape (V, 3) or (V, 2), got {a.shape}")
    if a.shape[1] == 2:
        xp = _xp(a)
        a = xp.concatenate([a, xp.zeros((a.shape[0], 1), a.dtype)], axis=1)
        a = a if _is_jax(a) else _frozen(a)
    return a


def _check_triangles(x: ArrayLike, num_vertices: int) -> Array:
    """(T, 3) int32 triangles; NumPy input is also range-checked against `num_vertices`."""
    if _is_jax(x):
        a = jnp.asarray(x)
        if not jnp.issubdtype(a.dtype, jnp.integer):
            raise ValueError(f"Mesh: `triangles` must have an integer dtype, got {a.dtype}")
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"Mesh: `triangles` must have shape (T, 3), got {a.shape}")
        return a if a.dtype == jnp.int32 else a.astype(jnp.int32)
    a = np.asarray(x)
    if a.size == 0:
        return _frozen(np.zeros((0, 3), np.int32))
    if a.dtype.kind not in "iu":
        raise ValueError(f"Mesh: `triangles` must have an integer dtype, got {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"Mesh: `triangles` must have shape (T, 3), got {a.shape}")
    bad = np.flatnonzero((a < 0).any(axis=1) | (a >= num_vertices).any(axis=1))
    if bad.size:
        t = int(bad[0])
        index = next(int(i) for i in a[t] if not 0 <= i < num_vertices)
        raise ValueError(
            f"Mesh: `triangles` index {index} (triangle {t}) is out of range [0, V) "
            f"with V = {num_vertices}"
        )
    return _frozen(a.astype(np.int32))


def _check_per_vertex(arg: str, x: ArrayLike, num_vertices: int, widths: Sequence[int]) -> Array:
    """(V, k) float32 per-vertex data, k one of `widths`."""
    a = _float_array(arg, x)
    if a.ndim != 2 or a.shape[0] != num_vertices or a.shape[1] not in widths:
        raise ValueError(
            f"Mesh: `{arg}` must have shape {_shapes(widths, 'V')} = "
            f"{_shapes(widths, num_vertices)} to match `positions`, got {a.shape}"
        )
    return a


def _check_attributes(
    attributes: Mapping[str, ArrayLike] | None, num_vertices: int
) -> dict[str, Array]:
    """Custom per-vertex components, sorted by name, each (V, k) float32, 1 <= k <= 4."""
    if attributes is None:
        return {}
    if not isinstance(attributes, Mapping):
        raise ValueError(
            f"Mesh: `attributes` must be a dict {{name: (V, k) array}}, got "
            f"{type(attributes).__name__}"
        )
    out: dict[str, Array] = {}
    for name in sorted(attributes, key=str):
        if not isinstance(name, str) or not name:
            raise ValueError(f"Mesh: attribute names must be non-empty strings, got {name!r}")
        if name in BUILTIN_COMPONENTS:
            raise ValueError(
                f"Mesh: attribute name {name!r} collides with a built-in component; "
                f"built-in names: {', '.join(BUILTIN_COMPONENTS)}"
            )
        a = _float_array(f"attributes[{name!r}]", attributes[name])
        if a.ndim == 1:
            a = a.reshape(-1, 1)
        if a.ndim != 2 or a.shape[0] != num_vertices or not 1 <= a.shape[1] <= 4:
            raise ValueError(
                f"Mesh: attribute `{name}` must have shape (V,) or (V, k) with 1 <= k <= "
                f"{_MAX_ATTRIBUTE_WIDTH}, V = {num_vertices} to match `positions`, "
                f"got {np.shape(attributes[name])}"
            )
        out[name] = a
    return out


def _concrete_det3(m: Any) -> float:
    """Determinant of the upper 3x3 block of `m`, or 1.0 when `m` is a JAX tracer."""
    try:
        return float(np.linalg.det(np.asarray(m[:3, :3], np.float64)))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return 1.0


def vertex_normals(positions: Array, triangles: Array) -> Array:
    """Area-weighted smooth vertex normals.

    Args:
        positions: (V, 3) float vertex positions.
        triangles: (T, 3) int vertex indices, counter-clockwise front faces.

    Returns:
        (V, 3) float32 unit normals, the normalized sum of the (area-weighted) face
        normals around each vertex; (0, 0, 1) where that sum vanishes (unused vertices,
        degenerate fans). NumPy in, NumPy out; JAX in, JAX out (differentiable).
    """
    xp = _xp(positions, triangles)
    p = positions
    tri = triangles
    face = xp.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    if xp is np:
        acc = np.zeros(p.shape, np.float64)
        for k in range(3):
            np.add.at(acc, tri[:, k], face)
    else:
        acc = jnp.zeros(p.shape, face.dtype)
        for k in range(3):
            acc = acc.at[tri[:, k]].add(face)
    length = xp.linalg.norm(acc, axis=1, keepdims=True)
    ok = length > 1e-30
    unit = acc / xp.where(ok, length, 1.0)
    fallback = xp.asarray([0.0, 0.0, 1.0], dtype=unit.dtype)
    n = xp.where(ok, unit, fallback)
    return n.astype(np.float32) if xp is np else n


@jax.tree_util.register_pytree_node_class
class Mesh:
    """An indexed triangle mesh with per-vertex components.

    Args:
        positions: (V, 3) float vertex positions (a (V, 2) array gets z = 0).
        triangles: (T, 3) integer vertex indices in [0, V); counter-clockwise front faces
            seen from outside (right-handed, y up).
        normals: optional (V, 3) float per-vertex normals (component ``NORMAL``).
        uvs: optional (V, 2) float texture coordinates (component ``UV``); uv (0, 0) is
            the top-left of the image, v grows downward.
        colors: optional (V, 3) or (V, 4) float colours (components ``RGB`` and ``RGBA``).
        attributes: optional ``{name: (V, k) or (V,) float array}``, 1 <= k <= 4, custom
            components named `name` (names must differ from `BUILTIN_COMPONENTS`).

    Attributes:
        positions: (V, 3) float32.
        triangles: (T, 3) int32.
        normals, uvs, colors: (V, 3), (V, 2), (V, 3 | 4) float32, or None.
        attributes: read-only ``{name: (V, k) float32}``, sorted by name.

    NumPy inputs are copied to read-only float32 / int32 NumPy arrays. JAX inputs
    (including tracers) are kept as they are: only their shapes and dtypes are checked,
    not index ranges. Empty meshes (V = 0 or T = 0) are allowed.

    Raises:
        ValueError: a wrong shape or dtype (the message names the argument and the
            expected shape), an index out of range, or a reserved attribute name.
    """

    positions: Float[Array, "V 3"]
    triangles: Int[Array, "T 3"]
    normals: Float[Array, "V 3"] | None
    uvs: Float[Array, "V 2"] | None
    colors: Float[Array, "V c"] | None
    attributes: Mapping[str, Float[Array, "V k"]]

    def __init__(
        self,
        positions: Float[ArrayLike, "V 3"],
        triangles: Int[ArrayLike, "T 3"],
        normals: Float[ArrayLike, "V 3"] | None = None,
        uvs: Float[ArrayLike, "V 2"] | None = None,
        colors: Float[ArrayLike, "V c"] | None = None,
        attributes: Mapping[str, Float[ArrayLike, "V k"]] | None = None,
    ) -> None:
        self.positions = _check_positions(positions)
        v = self.positions.shape[0]
        self.triangles = _check_triangles(triangles, v)
        self.normals = None if normals is None else _check_per_vertex("normals", normals, v, (3,))
        self.uvs = None if uvs is None else _check_per_vertex("uvs", uvs, v, (2,))
        self.colors = None if colors is None else _check_per_vertex("colors", colors, v, (3, 4))
        self.attributes = MappingProxyType(_check_attributes(attributes, v))

    # -- construction ---------------------------------------------------------------

    @classmethod
    def from_streams(
        cls,
        streams: VertexStream | Sequence[VertexStream],
        triangles: ArrayLike | None = None,
    ) -> Mesh:
        """Build a Mesh from one or several Minko `VertexStream` objects of equal length.

        XYZ or XY -> positions, NORMAL -> normals, UV -> uvs, RGB or RGBA -> colors, any
        other component -> ``attributes[component.name]``.

        Args:
            streams: a stream or a sequence of streams, N vertices each.
            triangles: (T, 3) integer indices, or a flat index list of length 3T (Minko's
                index stream); None means sequential triangles (0, 1, 2), (3, 4, 5), ...

        Raises:
            ValueError: no position component, mismatched streams, or (with
                ``triangles=None``) N not a multiple of 3.
        """
        kwargs = arrays_from_streams(streams)
        n = kwargs["positions"].shape[0]
        if triangles is None:
            if n % 3:
                raise ValueError(
                    f"Mesh.from_streams: with triangles=None the vertex count must be a "
                    f"multiple of 3, got {n}"
                )
            tri: Array = np.arange(n, dtype=np.int32).reshape(-1, 3)
        else:
            tri = jnp.asarray(triangles) if _is_jax(triangles) else np.asarray(triangles)
            if tri.ndim == 1 and tri.shape[0] % 3 == 0:
                tri = tri.reshape(-1, 3)
        return cls(triangles=tri, **kwargs)

    def replace(self, **changes: Any) -> Mesh:
        """A new Mesh with some constructor arguments replaced, validated again.

        Example: ``mesh.replace(positions=new_positions)``, ``mesh.replace(colors=None)``.
        """
        fields = {
            "positions": self.positions,
            "triangles": self.triangles,
            "normals": self.normals,
            "uvs": self.uvs,
            "colors": self.colors,
            "attributes": dict(self.attributes),
        }
        unknown = set(changes) - set(fields)
        if unknown:
            raise ValueError(
                f"Mesh.replace: unknown field(s) {', '.join(sorted(unknown))}; fields: "
                f"{', '.join(fields)}"
            )
        fields.update(changes)
        return Mesh(**fields)

    # -- sizes and components ---------------------------------------------------------

    @property
    def num_vertices(self) -> int:
        """V, the number of vertices."""
        return int(self.positions.shape[0])

    @property
    def num_triangles(self) -> int:
        """T, the number of triangles."""
        return int(self.triangles.shape[0])

    def components(self) -> dict[str, int]:
        """``{component name: number of floats}`` of every component this mesh provides."""
        out = {"XYZ": 3, "XY": 2}
        if self.normals is not None:
            out["NORMAL"] = 3
        if self.uvs is not None:
            out["UV"] = 2
        if self.colors is not None:
            out["RGB"] = 3
            out["RGBA"] = 4
        for name, a in self.attributes.items():
            out[name] = int(a.shape[1])
        return out

    def component(self, name: str | VertexComponent) -> Array:
        """(V, k) float32 data of the component `name` (a name or a `VertexComponent`).

        ``XYZ``: positions; ``XY``: positions[:, :2]; ``NORMAL``; ``UV``; ``RGB``:
        colors[:, :3]; ``RGBA``: colors, alpha 1 appended to 3-component colours; any
        attribute name.

        Raises:
            ValueError: the mesh has no such component (the message lists those it has).
        """
        key = name if isinstance(name, str) else name.name
        if key not in self.components():
            raise ValueError(
                f"Mesh has no component {key!r}; available: {', '.join(self.components())}"
            )
        if key == "XYZ":
            return self.positions
        if key == "XY":
            return self.positions[:, :2]
        if key in ("NORMAL", "UV", "RGB", "RGBA"):
            return self._builtin(key)
        return self.attributes[key]

    def _builtin(self, key: str) -> Array:
        if key == "NORMAL":
            assert self.normals is not None
            return self.normals
        if key == "UV":
            assert self.uvs is not None
            return self.uvs
        colors = self.colors
        assert colors is not None
        if key == "RGB":
            return colors[:, :3]
        if colors.shape[1] == 4:
            return colors
        xp = _xp(colors)
        return xp.concatenate([colors, xp.ones((colors.shape[0], 1), colors.dtype)], axis=1)

    # -- derived meshes -----------------------------------------------------------------

    def with_normals(self) -> Mesh:
        """A new Mesh whose normals are the area-weighted smooth normals (`vertex_normals`)."""
        return self.replace(normals=vertex_normals(self.positions, self.triangles))

    def with_attributes(self, **attributes: ArrayLike) -> Mesh:
        """A new Mesh with custom components added (or replaced): ``name=(V, k) array``."""
        merged: dict[str, Any] = dict(self.attributes)
        merged.update(attributes)
        return self.replace(attributes=merged)

    def deindexed(self) -> Mesh:
        """A new Mesh where each triangle has its own 3 vertices (3T vertices in all).

        Triangle t becomes vertices (3t, 3t + 1, 3t + 2); every per-vertex array is
        gathered accordingly. Used for per-corner data such as wireframe distances.
        """
        idx = self.triangles.reshape(-1)

        def take(a: Array | None) -> Array | None:
            return None if a is None else a[idx]

        return Mesh(
            positions=self.positions[idx],
            triangles=np.arange(idx.shape[0], dtype=np.int32).reshape(-1, 3),
            normals=take(self.normals),
            uvs=take(self.uvs),
            colors=take(self.colors),
            attributes={k: a[idx] for k, a in self.attributes.items()},
        )

    def transformed(self, matrix: ArrayLike) -> Mesh:
        """A new Mesh with positions mapped by a 4x4 matrix (column vectors: ``M @ [p, 1]``).

        Positions are divided by the resulting w; normals are mapped by the inverse
        transpose of the upper 3x3 block and renormalized. A mirroring matrix (negative
        determinant, known when not traced) also reverses the triangles' winding so
        front faces stay outside.

        Args:
            matrix: (4, 4) float matrix.
        """
        xp = _xp(self.positions, self.normals, matrix)
        m = xp.asarray(matrix, dtype=xp.float32)
        if m.shape != (4, 4):
            raise ValueError(f"Mesh.transformed: `matrix` must have shape (4, 4), got {m.shape}")
        p = self.positions
        h = p @ m[:3, :3].T + m[:3, 3]
        w = p @ m[3, :3] + m[3, 3]
        changes: dict[str, Any] = {"positions": h / w[:, None]}
        if self.normals is not None:
            n = self.normals @ xp.linalg.inv(m[:3, :3])
            length = xp.linalg.norm(n, axis=1, keepdims=True)
            changes["normals"] = n / xp.where(length > 0, length, 1.0)
        if _concrete_det3(m) < 0:
            changes["triangles"] = self.triangles[:, ::-1]
        return self.replace(**changes)

    # -- pytree -------------------------------------------------------------------------

    def tree_flatten(self) -> tuple[tuple[Any, ...], tuple[str, ...]]:
        """Children: positions, triangles, normals, uvs, colors (None where absent: an
        empty subtree) and the attributes in name order; aux data: the attribute names.
        The node always has the same children, whatever is None, so filtered trees
        (`equinox.partition` puts None in the slots it leaves out) rebuild and combine."""
        names = tuple(self.attributes)
        children = (
            self.positions, self.triangles, self.normals, self.uvs, self.colors,
            *(self.attributes[n] for n in names),
        )  # fmt: skip
        return children, names

    @classmethod
    def tree_unflatten(cls, aux: tuple[str, ...], children: Sequence[Any]) -> Mesh:
        """Rebuild a Mesh from `tree_flatten` output, without validation."""
        obj = object.__new__(cls)
        obj.positions, obj.triangles, obj.normals, obj.uvs, obj.colors = children[:5]
        obj.attributes = MappingProxyType(dict(zip(aux, children[5:], strict=True)))
        return obj

    def __repr__(self) -> str:
        return (
            f"Mesh(V={self.num_vertices}, T={self.num_triangles}, "
            f"components={', '.join(self.components())})"
        )
