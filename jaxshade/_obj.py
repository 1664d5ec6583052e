"""Wavefront OBJ loading: ``load_obj(path) -> Mesh``.

Supported statements: ``v x y z [w]`` (also ``v x y z r g b``, vertex colours), ``vt u [v
[w]]``, ``vn x y z`` and ``f`` with ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` corners,
1-based or negative (relative) indices, polygons of 3 or more corners (fan-triangulated,
counter-clockwise front faces as OBJ specifies). ``o g s usemtl mtllib l`` statements,
comments and other statements are ignored; a trailing backslash continues a line.

The text is UTF-8 unless a byte-order mark says UTF-8, UTF-16 or UTF-32 (LE or BE); a
UTF-16 file without one is recognized by its zero bytes. No file reads as an empty mesh:
one without any OBJ statement (another format, binary data, an empty file) or without
faces is refused with a ValueError that says what the file looks like.
"""

from __future__ import annotations

import math
import os
import re
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ._mesh import Mesh, vertex_normals


__all__ = ["load_obj"]


@dataclass
class _ObjData:
    """What the statements of a file define, in file order.

    ``corners`` maps each unique (v, vt, vn) triple of 0-based indices (-1: absent) to
    its mesh vertex; ``triangles`` holds mesh-vertex indices.
    """

    path: str
    positions: list[tuple[float, float, float]] = field(default_factory=list)
    colors: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    texcoords: list[tuple[float, float]] = field(default_factory=list)
    normals: list[tuple[float, float, float]] = field(default_factory=list)
    corners: dict[tuple[int, int, int], int] = field(default_factory=dict)
    triangles: list[tuple[int, int, int]] = field(default_factory=list)

    def error(self, line: int, what: str) -> ValueError:
        return ValueError(f"{self.path}:{line}: {what}")


def _numbers(data: _ObjData, line: int, keyword: str, tokens: list[str]) -> list[float]:
    """Parse the numbers of a ``v``/``vt``/``vn`` statement."""
    out = []
    for tok in tokens:
        try:
            value = float(tok)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise data.error(line, f"bad number {tok!r} in '{keyword}' statement")
        out.append(value)
    return out


def _vertex(data: _ObjData, line: int, tokens: list[str]) -> None:
    values = _numbers(data, line, "v", tokens)
    if len(values) not in (3, 4, 6):
        raise data.error(
            line,
            f"'v' needs 3 numbers (x y z), 4 (x y z w) or 6 (x y z r g b), got {len(values)}",
        )
    if len(values) == 6:
        data.colors[len(data.positions)] = (values[3], values[4], values[5])
    data.positions.append((values[0], values[1], values[2]))


def _texcoord(data: _ObjData, line: int, tokens: list[str]) -> None:
    values = _numbers(data, line, "vt", tokens)
    if not 1 <= len(values) <= 3:
        raise data.error(line, f"'vt' needs 1 to 3 numbers (u [v [w]]), got {len(values)}")
    data.texcoords.append((values[0], values[1] if len(values) > 1 else 0.0))


def _normal(data: _ObjData, line: int, tokens: list[str]) -> None:
    values = _numbers(data, line, "vn", tokens)
    if len(values) != 3:
        raise data.error(line, f"'vn' needs 3 numbers (x y z), got {len(values)}")
    data.normals.append((values[0], values[1], values[2]))


def _index(data: _ObjData, line: int, token: str, corner: str, kind: str, count: int) -> int:
    """0-based index of a 1-based or negative OBJ index `token` into `count` elements."""
    try:
        k = int(token)
    except ValueError:
        raise data.error(line, f"bad {kind} index {token!r} in face corner {corner!r}") from None
    if k == 0:
        raise data.error(line, f"{kind} index 0 in face corner {corner!r} (OBJ indices start at 1)")
    i = k - 1 if k > 0 else count + k
    if not 0 <= i < count:
        raise data.error(
            line,
            f"{kind} index {k} in face corner {corner!r} is out of range: {count} defined so far",
        )
    return i


def _corner(data: _ObjData, line: int, corner: str) -> int:
    """Mesh-vertex index of a face corner ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``."""
    parts = corner.split("/")
    if len(parts) > 3 or not parts[0]:
        raise data.error(line, f"bad face corner {corner!r} (expected v, v/vt, v//vn or v/vt/vn)")
    v = _index(data, line, parts[0], corner, "vertex", len(data.positions))
    vt = vn = -1
    if len(parts) > 1 and parts[1]:
        vt = _index(data, line, parts[1], corner, "texture coordinate", len(data.texcoords))
    if len(parts) > 2 and parts[2]:
        vn = _index(data, line, parts[2], corner, "normal", len(data.normals))
    return data.corners.setdefault((v, vt, vn), len(data.corners))


def _face(data: _ObjData, line: int, tokens: list[str]) -> None:
    if len(tokens) < 3:
        raise data.error(line, f"a face needs at least 3 vertices, got {len(tokens)}")
    ids = [_corner(data, line, c) for c in tokens]
    data.triangles.extend((ids[0], ids[k], ids[k + 1]) for k in range(1, len(ids) - 1))


_STATEMENTS = {"v": _vertex, "vt": _texcoord, "vn": _normal, "f": _face}


# Every statement keyword of the OBJ format (polygons, free-form geometry, grouping,
# display): a file holding none of them is not an OBJ file.
_KEYWORDS = frozenset(
    "v vt vn vp f fo l p o g s mg usemtl mtllib usemap maplib lod bevel c_interp d_interp "
    "shadow_obj trace_obj ctech stech cstype deg bmat step curv curv2 surf parm trim hole "
    "scrv sp end con call csh".split()
)

_BOMS = (
    (b"\xef\xbb\xbf", "utf-8"),
    (b"\xff\xfe\x00\x00", "utf-32-le"),  # before UTF-16 LE, whose mark it starts with
    (b"\x00\x00\xfe\xff", "utf-32-be"),
    (b"\xff\xfe", "utf-16-le"),
    (b"\xfe\xff", "utf-16-be"),
)


def _decode(raw: bytes) -> str:
    """The text of the file: by its byte-order mark, else UTF-8 (bad bytes replaced)."""
    for bom, encoding in _BOMS:
        if raw.startswith(bom):
            return raw[len(bom) :].decode(encoding, errors="replace")
    head = raw[:4096]
    if len(head) >= 4 and b"\x00" in head:  # ASCII text in UTF-16 without a mark
        even, odd = head[0::2], head[1::2]
        if even.count(0) == 0 and odd.count(0) >= 0.9 * len(odd):
            return raw.decode("utf-16-le", errors="replace")
        if odd.count(0) == 0 and even.count(0) >= 0.9 * len(even):
            return raw.decode("utf-16-be", errors="replace")
    return raw.decode("utf-8", errors="replace")


def _binary_stl(raw: bytes) -> bool:
    """An 80-byte header, a triangle count n, then n records of 50 bytes."""
    return len(raw) >= 84 and len(raw) == 84 + 50 * int.from_bytes(raw[80:84], "little")


_USE_LOAD_MESH = "read it with js.load_mesh (the file needs the {} extension)"


def _other_format(raw: bytes) -> str | None:
    """What the file looks like and the fix, for a mesh format recognized by its first
    bytes; None for any other file."""
    if raw.startswith(b"glTF"):
        return "it looks like a binary glTF (GLB) file; " + _USE_LOAD_MESH.format(".glb")
    if re.match(rb"ply\r?\n", raw):
        return "it looks like a PLY file; " + _USE_LOAD_MESH.format(".ply")
    if _binary_stl(raw):
        return "it looks like a binary STL file; " + _USE_LOAD_MESH.format(".stl")
    return None


def _looks_like(raw: bytes, text: str) -> str:
    """What a file without OBJ statements (and no `_other_format`) looks like, and the
    fix."""
    if not raw:
        return "it is empty (0 bytes); export the mesh again"
    start = text.lstrip("\ufeff \t\r\n")
    first = start.split(None, 1)[0] if start.split() else ""
    if first.lower() == "solid":
        return "it looks like an ASCII STL file; " + _USE_LOAD_MESH.format(".stl")
    if re.fullmatch(r"(ST)?C?N?4?n?OFF", first):
        return "it looks like an OFF file; " + _USE_LOAD_MESH.format(".off")
    if start.startswith("{") and '"asset"' in start:
        return "it looks like a glTF (JSON) file; " + _USE_LOAD_MESH.format(".gltf")
    sample = text[:4096]
    odd = sum(1 for c in sample if c == "\ufffd" or (c < " " and c not in "\t\r\n\f\v"))
    if odd > 0.05 * len(sample) or "\x00" in sample:
        return "it looks like binary data, not text; check that it is the file you meant"
    if not any(line.strip() for _, line in _logical_lines(text)):
        return "it holds only comments and blank lines; export the mesh again"
    line = start.splitlines()[0][:60]
    return f"it is text of another kind, starting {line!r}; check that it is an OBJ file"


def _logical_lines(text: str) -> list[tuple[int, str]]:
    """(first line number, line) pairs, comments removed, backslash continuations joined."""
    out: list[tuple[int, str]] = []
    pending, start = "", 0
    for number, raw in enumerate(text.splitlines(), 1):
        body = raw.split("#", 1)[0].rstrip()
        if not pending:
            start = number
        if body.endswith("\\"):
            pending += body[:-1] + " "
            continue
        out.append((start, pending + body))
        pending = ""
    if pending:
        out.append((start, pending))
    return out


def _build(data: _ObjData) -> Mesh:
    """Assemble the Mesh (`data` has triangles): one vertex per unique (v, vt, vn) corner."""
    keys = np.asarray(list(data.corners), dtype=np.int64).reshape(-1, 3)
    triangles = np.asarray(data.triangles, np.int32)
    positions = np.asarray(data.positions, np.float64)[keys[:, 0]]
    uvs = None
    if (keys[:, 1] >= 0).any():
        vt = np.asarray(data.texcoords, np.float64).reshape(-1, 2)
        uvs = np.where(keys[:, 1:2] >= 0, vt[np.maximum(keys[:, 1], 0)], 0.0)
        uvs[:, 1] = np.where(keys[:, 1] >= 0, 1.0 - uvs[:, 1], 0.0)
    normals = np.asarray(vertex_normals(positions, triangles), np.float64)
    if (keys[:, 2] >= 0).any():
        vn = np.asarray(data.normals, np.float64).reshape(-1, 3)[np.maximum(keys[:, 2], 0)]
        length = np.linalg.norm(vn, axis=1, keepdims=True)
        given = (keys[:, 2:3] >= 0) & (length > 0)
        normals = np.where(given, vn / np.where(length > 0, length, 1.0), normals)
    colors = None
    if data.colors:
        table = np.ones((len(data.positions), 3))
        for i, rgb in data.colors.items():
            table[i] = rgb
        colors = table[keys[:, 0]]
    return Mesh(positions, triangles, normals=normals, uvs=uvs, colors=colors)


def load_obj(path: str | os.PathLike[str]) -> Mesh:
    """Load a Wavefront OBJ file as a `Mesh`.

    Each unique (v, vt, vn) corner becomes one vertex; polygons are fan-triangulated.

    Returns a Mesh with positions (V, 3); uvs (V, 2) when the faces reference ``vt``,
    converted to image order ``(u, 1 - v)`` (OBJ has v = 0 at the bottom); normals (V, 3),
    the file's ``vn`` normalized, or area-weighted smooth normals for corners without
    one; colours (V, 3) when ``v`` lines carry r g b (white where one lacks them).

    The text is UTF-8, or UTF-16 / UTF-32 as its byte-order mark says.

    Raises:
        FileNotFoundError: no file at `path`.
        ValueError: ``"path:LINE: what is wrong"`` for a malformed line (a bad number,
            an index out of range or 0, a face with fewer than 3 vertices);
            ``"load_obj: path: ..."`` for a file that is no OBJ file (it says what the
            file looks like: a GLB, STL, PLY or OFF file, binary data, an empty file)
            or one without faces (points or lines only).
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise FileNotFoundError(f"load_obj: no such file: {name}") from None
    known = _other_format(raw)  # first: the bytes of a binary format may hold "v ..."
    if known:
        raise ValueError(f"load_obj: {name}: not a Wavefront OBJ file: {known}")
    text = _decode(raw)
    data = _ObjData(path=name)
    seen: Counter[str] = Counter()
    for number, line in _logical_lines(text):
        tokens = line.split()
        if tokens and tokens[0] in _STATEMENTS:
            _STATEMENTS[tokens[0]](data, number, tokens[1:])
        if tokens and tokens[0] in _KEYWORDS:
            seen[tokens[0]] += 1
    if not seen:
        raise ValueError(
            f"load_obj: {name}: not a Wavefront OBJ file (no v, vt, vn, f, o, g, usemtl or "
            f"mtllib statement): {_looks_like(raw, text)}"
        )
    if not data.triangles:
        held = [f"{len(data.positions)} vertices ('v')"]
        held += [f"{seen[k]} {w} ('{k}')" for k, w in (("l", "lines"), ("p", "points")) if seen[k]]
        raise ValueError(
            f"load_obj: {name}: no faces ('f' statements), nothing to draw: the file holds "
            f"{', '.join(held)}; load_obj reads polygons only (a point cloud or a line "
            "drawing has no triangles)"
        )
    return _build(data)
