"""Built-in meshes: triangle, quad, plane, cube, uv_sphere, icosphere, torus, teapot.

Every builder returns a `Mesh` with positions, triangles, unit normals and uvs (the RGB
triangle also has colours). Conventions: right-handed, y up; triangles are
counter-clockwise seen from outside (the front side of flat meshes is +z) and normals
point outwards. Texture coordinates follow image order: uv (0, 0) is the top-left of the
image and v grows downward, so a texture seen from the front is upright and unmirrored.

``names()`` lists the builders and ``get(name, **kwargs)`` calls one by name.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from . import _teapot_data
from ._mesh import Mesh, vertex_normals


__all__ = [
    "cube",
    "get",
    "icosphere",
    "names",
    "plane",
    "quad",
    "teapot",
    "torus",
    "triangle",
    "uv_sphere",
]


# -- argument checks --------------------------------------------------------------------


def _int_arg(func: str, name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """`value` as an int in [lo, hi]; ValueError naming `func` and `name` otherwise."""
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if ok and value >= lo and (hi is None or value <= hi):
        return int(value)
    bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    raise ValueError(f"meshes.{func}: `{name}` must be an integer {bound}, got {value!r}")


def _positive_arg(func: str, name: str, value: Any) -> float:
    """`value` as a float > 0; ValueError naming `func` and `name` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not v > 0 or not math.isfinite(v):
        raise ValueError(f"meshes.{func}: `{name}` must be a positive number, got {value!r}")
    return v


# -- grid helpers -----------------------------------------------------------------------


def _grid_triangles(nu: int, nv: int, flip: bool = False) -> np.ndarray:
    """Triangles of a (nv + 1) x (nu + 1) vertex grid, vertex (i, j) at index j*(nu + 1) + i.

    Returns (2*nu*nv, 3) int32. The winding is counter-clockwise when, seen from the
    front, i runs to the right and j runs down; ``flip=True`` reverses it (i right, j up).
    """
    j, i = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    a = (j * (nu + 1) + i).reshape(-1)
    b, c = a + 1, a + nu + 1
    d = c + 1
    tri = np.stack([np.stack([a, c, d], 1), np.stack([a, d, b], 1)], 1).reshape(-1, 3)
    return (tri[:, ::-1] if flip else tri).astype(np.int32)


def _grid_uvs(nu: int, nv: int) -> np.ndarray:
    """(nv + 1)*(nu + 1) x 2 uvs of a grid: u = i / nu, v = j / nv, row-major in j."""
    v, u = np.meshgrid(np.linspace(0, 1, nv + 1), np.linspace(0, 1, nu + 1), indexing="ij")
    return np.stack([u.reshape(-1), v.reshape(-1)], 1)


def _clean(
    positions: np.ndarray, triangles: np.ndarray, **per_vertex: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Drop zero-area triangles (poles of parametric surfaces), then unused vertices.

    A triangle is degenerate when twice its area is below 1e-9 times its longest squared
    edge. Returns the kept positions (V', 3), re-indexed triangles (T', 3) int32 and the
    per-vertex arrays restricted to the kept vertices.
    """
    p = positions[triangles]
    cross = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], 1)
    longest = (edges**2).sum(-1).max(-1)
    triangles = triangles[cross > 1e-9 * longest]
    used = np.zeros(len(positions), bool)
    used[triangles.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    kept = {k: a[used] for k, a in per_vertex.items()}
    return positions[used], remap[triangles].astype(np.int32), kept


# -- flat meshes ------------------------------------------------------------------------


def triangle() -> Mesh:
    """Minko's RGB triangle: (0, .5) red, (-.5, -.5) green, (.5, -.5) blue, in z = 0.

    Returns a Mesh with 3 vertices, 1 triangle facing +z, normals (0, 0, 1), uvs
    ``(x + .5, .5 - y)`` and (3, 3) colours.
    """
    xy = np.array([[0.0, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    return Mesh(
        positions=np.concatenate([xy, np.zeros((3, 1))], 1),
        triangles=[[0, 1, 2]],
        normals=np.tile([0.0, 0.0, 1.0], (3, 1)),
        uvs=np.stack([xy[:, 0] + 0.5, 0.5 - xy[:, 1]], 1),
        colors=np.eye(3),
    )


def plane(nx: int = 10, ny: int = 10, size: float | tuple[float, float] = (2.0, 2.0)) -> Mesh:
    """An nx x ny grid of quads in the z = 0 plane, centred at the origin, facing +z.

    Args:
        nx, ny: quads along x and y (integers >= 1).
        size: (width, height), or one number for a square.

    Returns a Mesh with (nx + 1)(ny + 1) vertices (row-major from the top row: vertex
    (i, j) at index j*(nx + 1) + i), 2*nx*ny triangles, normals (0, 0, 1) and uvs
    (i / nx, j / ny): (0, 0) at the top-left corner (-w/2, +h/2), u along +x, v along -y.
    """
    nx = _int_arg("plane", "nx", nx, 1)
    ny = _int_arg("plane", "ny", ny, 1)
    sizes = (size, size) if np.ndim(size) == 0 else tuple(np.asarray(size).reshape(-1))
    if len(sizes) != 2:
        raise ValueError(f"meshes.plane: `size` must be a number or (width, height), got {size!r}")
    w = _positive_arg("plane", "size", sizes[0])
    h = _positive_arg("plane", "size", sizes[1])
    uvs = _grid_uvs(nx, ny)
    positions = np.stack([(uvs[:, 0] - 0.5) * w, (0.5 - uvs[:, 1]) * h, np.zeros(len(uvs))], 1)
    return Mesh(
        positions=positions,
        triangles=_grid_triangles(nx, ny),
        normals=np.tile([0.0, 0.0, 1.0], (len(uvs), 1)),
        uvs=uvs,
    )


def quad(size: float = 1.0) -> Mesh:
    """A size x size square in z = 0 facing +z: 4 vertices, 2 triangles.

    Vertices: top-left (-s/2, s/2) uv (0, 0), top-right uv (1, 0), bottom-left uv (0, 1),
    bottom-right (s/2, -s/2) uv (1, 1). Same layout as ``plane(1, 1, size)``.
    """
    s = _positive_arg("quad", "size", size)
    return plane(1, 1, (s, s))


# -- solids -----------------------------------------------------------------------------

# (outward normal, right, up) of each cube face as seen from outside: right x up = normal.
_CUBE_FACES = (
    ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
    ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ((0, 0, -1), (-1, 0, 0), (0, 1, 0)),
)


def cube(size: float = 1.0) -> Mesh:
    """An axis-aligned cube of edge `size` centred at the origin.

    Returns a Mesh with 24 vertices (4 per face, in the order +x, -x, +y, -y, +z, -z;
    each face's corners top-left, top-right, bottom-left, bottom-right as seen from
    outside), 12 triangles, flat face normals and per-face uvs covering [0, 1]^2.
    """
    s = _positive_arg("cube", "size", size) / 2
    corner_uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    positions, normals = [], []
    for n, right, up in _CUBE_FACES:
        n, right, up = np.array(n), np.array(right), np.array(up)
        for u, v in corner_uv:
            positions.append(s * (n + (2 * u - 1) * right + (1 - 2 * v) * up))
            normals.append(n)
    quad_tri = _grid_triangles(1, 1)
    return Mesh(
        positions=np.array(positions),
        triangles=np.concatenate([quad_tri + 4 * f for f in range(6)]),
        normals=np.array(normals, dtype=np.float32),
        uvs=np.tile(corner_uv, (6, 1)),
    )


def uv_sphere(rings: int = 16, segments: int = 32, radius: float = 1.0) -> Mesh:
    """A latitude-longitude sphere centred at the origin, poles on the y axis.

    Args:
        rings: latitude bands, pole to pole (>= 2).
        segments: longitude slices (>= 3).
        radius: the sphere's radius (> 0).

    Vertex (i, j) is at polar angle theta = pi*j/rings from +y and azimuth
    phi = 2*pi*i/segments from +z towards +x; uv = (i/segments, j/rings), so v = 0 at the
    north pole. The seam column is duplicated (segments + 1 columns) for the uvs. Returns
    2*segments*(rings - 1) triangles; normals = positions / radius.
    """
    rings = _int_arg("uv_sphere", "rings", rings, 2)
    segments = _int_arg("uv_sphere", "segments", segments, 3)
    radius = _positive_arg("uv_sphere", "radius", radius)
    uvs = _grid_uvs(segments, rings)
    theta, phi = np.pi * uvs[:, 1], 2 * np.pi * uvs[:, 0]
    normals = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], 1)
    positions, triangles, rest = _clean(
        radius * normals, _grid_triangles(segments, rings), normals=normals, uvs=uvs
    )
    return Mesh(positions, triangles, normals=rest["normals"], uvs=rest["uvs"])


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """12 unit vertices (12, 3) and 20 outward counter-clockwise faces (20, 3)."""
    t = (1 + math.sqrt(5)) / 2
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
    )  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    p = v[f]
    outward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.sum(1))
    f[outward < 0] = f[outward < 0][:, ::-1]
    return v, f


def _subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split each triangle into 4 at its edge midpoints, projected onto the unit sphere.

    Each edge gets one midpoint shared by its two triangles, so vertices stay unique.
    """
    n = len(v)
    corners = [f[:, 0], f[:, 1], f[:, 2]]
    a = np.concatenate(corners)
    b = np.concatenate(corners[1:] + corners[:1])  # edges 01, 12, 20
    keys = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
    unique, inverse = np.unique(keys, return_inverse=True)
    mid = v[unique // n] + v[unique % n]
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    m01, m12, m20 = (inverse.reshape(3, -1) + n).astype(f.dtype)
    faces = [
        np.stack([f[:, 0], m01, m20], 1),
        np.stack([f[:, 1], m12, m01], 1),
        np.stack([f[:, 2], m20, m12], 1),
        np.stack([m01, m12, m20], 1),
    ]
    return np.concatenate([v, mid]), np.concatenate(faces)


def icosphere(subdivisions: int = 2, radius: float = 1.0) -> Mesh:
    """A subdivided icosahedron: 20*4**subdivisions triangles, no duplicated vertex.

    Args:
        subdivisions: levels of 1-to-4 splitting, 0 <= subdivisions <= 8.
        radius: the sphere's radius (> 0).

    Normals = positions / radius. uvs are spherical, u = atan2(x, z) / (2 pi) mod 1 and
    v = acos(y) / pi (as `uv_sphere`); since vertices are shared, the triangles that
    straddle the u = 0 / 1 seam interpolate across the whole texture.
    """
    subdivisions = _int_arg("icosphere", "subdivisions", subdivisions, 0, 8)
    radius = _positive_arg("icosphere", "radius", radius)
    v, f = _icosahedron()
    for _ in range(subdivisions):
        v, f = _subdivide(v, f)
    uvs = np.stack(
        [np.mod(np.arctan2(v[:, 0], v[:, 2]) / (2 * np.pi), 1.0),
         np.arccos(np.clip(v[:, 1], -1, 1)) / np.pi], 1
    )  # fmt: skip
    return Mesh(radius * v, f, normals=v, uvs=uvs)


def torus(major: float = 1.0, minor: float = 0.35, rings: int = 32, segments: int = 16) -> Mesh:
    """A torus in the z = 0 plane around the z axis (it faces a camera on the z axis).

    Args:
        major: distance from the centre to the tube's centre line (> minor).
        minor: the tube's radius (> 0).
        rings: divisions around the z axis (>= 3).
        segments: divisions around the tube (>= 3).

    Vertex (i, j): azimuth phi = 2 pi i / rings from +x towards +y, tube angle
    theta = -2 pi j / segments from the outer equator; uv = (i / rings, j / segments).
    Seams are duplicated for the uvs: (rings + 1)(segments + 1) vertices,
    2*rings*segments triangles.
    """
    minor = _positive_arg("torus", "minor", minor)
    major = _positive_arg("torus", "major", major)
    if major <= minor:
        raise ValueError(f"meshes.torus: `major` ({major}) must exceed `minor` ({minor})")
    rings = _int_arg("torus", "rings", rings, 3)
    segments = _int_arg("torus", "segments", segments, 3)
    uvs = _grid_uvs(rings, segments)
    phi, theta = 2 * np.pi * uvs[:, 0], -2 * np.pi * uvs[:, 1]
    radial = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    normals = np.cos(theta)[:, None] * radial + np.sin(theta)[:, None] * np.array([0, 0, 1.0])
    positions = major * radial + minor * normals
    return Mesh(positions, _grid_triangles(rings, segments), normals=normals, uvs=uvs)


# -- teapot -----------------------------------------------------------------------------


def _bernstein(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bernstein basis (n, 4) at parameters `t` (n,), and its derivative (n, 4)."""
    s = 1 - t
    b = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], 1)
    db = np.stack([-3 * s**2, 3 * s**2 - 6 * t * s, 6 * t * s - 3 * t**2, 3 * t**2], 1)
    return b, db


def _teapot_control_points() -> np.ndarray:
    """(32, 4, 4, 3) control points [patch, row, column, xyz], converted to y up.

    Newell's data is z up; (x, y, z) -> (x, z, -y) is a rotation, so it keeps the
    patches' orientation (d/dcolumn x d/drow outward).
    """
    v = np.asarray(_teapot_data.VERTICES, dtype=np.float64)
    v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1)
    return v[np.asarray(_teapot_data.PATCHES) - 1].reshape(32, 4, 4, 3)


def _welded_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted normals computed on the mesh with coincident vertices merged."""
    keys = np.round(positions * 1e6).astype(np.int64)
    _, weld = np.unique(keys, axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    merged = np.zeros((weld.max() + 1, 3))
    merged[weld] = positions
    return np.asarray(vertex_normals(merged, weld[triangles]))[weld]


def teapot(tessellation: int = 8) -> Mesh:
    """The Utah teapot from Newell's 32 bicubic Bezier patches.

    Args:
        tessellation: quads per patch side (1 <= tessellation <= 64); each patch gives
            (tessellation + 1)**2 vertices and 2*tessellation**2 triangles, less the
            zero-area triangles at the lid and bottom poles, which are dropped.

    y up, spout towards +x, centred on its bounding box and scaled so every vertex lies
    within the unit sphere (the farthest touches it). Patch seams are not welded; uvs are
    the (column, row) patch parameters in [0, 1]^2. Normals come from the patch
    derivatives; where those vanish (the poles) they are the averaged normals of the
    surrounding triangles. Like the original, the teapot is not closed (open spout, gap
    between lid and rim) but every triangle faces outwards.
    """
    n = _int_arg("teapot", "tessellation", tessellation, 1, 64)
    b, db = _bernstein(np.linspace(0.0, 1.0, n + 1))
    cp = _teapot_control_points()
    # [patch, row param r, column param c, xyz]
    surface = np.einsum("ra,pabk,cb->prck", b, cp, b)
    d_col = np.einsum("ra,pabk,cb->prck", b, cp, db)
    d_row = np.einsum("ra,pabk,cb->prck", db, cp, b)
    positions = surface.reshape(-1, 3)
    normals = np.cross(d_col, d_row).reshape(-1, 3)
    per_patch = (n + 1) ** 2
    grid = _grid_triangles(n, n, flip=True)  # column i right, row j up, seen from outside
    triangles = np.concatenate([grid + p * per_patch for p in range(32)])
    uvs = np.tile(_grid_uvs(n, n), (32, 1))
    positions, triangles, rest = _clean(positions, triangles, normals=normals, uvs=uvs)
    normals = rest["normals"]
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    good = length[:, 0] > 1e-6 * np.median(length)
    normals = np.where(good[:, None], normals / np.maximum(length, 1e-300), 0.0)
    if not good.all():
        normals[~good] = _welded_normals(positions, triangles)[~good]
    lo, hi = positions.min(0), positions.max(0)
    positions = positions - (lo + hi) / 2
    positions /= np.linalg.norm(positions, axis=1).max()
    return Mesh(positions, triangles, normals=normals, uvs=rest["uvs"])


# -- registry ---------------------------------------------------------------------------

_BUILDERS: dict[str, Callable[..., Mesh]] = {
    "triangle": triangle,
    "quad": quad,
    "plane": plane,
    "cube": cube,
    "uv_sphere": uv_sphere,
    "icosphere": icosphere,
    "torus": torus,
    "teapot": teapot,
}


def names() -> list[str]:
    """Names of the built-in meshes, for `get`."""
    return list(_BUILDERS)


def get(name: str, **kwargs: Any) -> Mesh:
    """Build the built-in mesh `name` (``-`` is read as ``_``: "uv-sphere") with `kwargs`.

    Raises:
        ValueError: unknown name (the message lists the valid names).
    """
    key = name.replace("-", "_") if isinstance(name, str) else name
    if key not in _BUILDERS:
        raise ValueError(f"unknown mesh {name!r}; valid names: {', '.join(_BUILDERS)}")
    return _BUILDERS[key](**kwargs)
