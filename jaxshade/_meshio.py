"""Mesh files of every common format: ``load_mesh(path) -> Mesh``.

OBJ goes through jaxshade's own reader (`load_obj`); glTF 2.0 (``.gltf``, ``.glb``), PLY,
STL and OFF go through trimesh, an optional dependency (``pip install
"jaxshade[meshes]"``) imported only when such a file is read.

Conventions of the result, whatever the format: positions as stored in the file (units
are left as they are; a glTF scene's node transforms are applied), counter-clockwise
front faces, uvs in image order (uv (0, 0) is the top-left of the texture, v grows
downward, as in `jaxshade.meshes`), colours as floats in [0, 1].
"""

from __future__ import annotations

import importlib.util
import json
import os
import warnings
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np

from ._image import _pil_to_rgba
from ._mesh import Mesh, vertex_normals
from ._obj import load_obj


if TYPE_CHECKING:
    import trimesh


__all__ = ["FORMATS", "load_mesh"]

_TRIMESH_TYPES = {".glb": "glb", ".gltf": "gltf", ".off": "off", ".ply": "ply", ".stl": "stl"}

FORMATS: tuple[str, ...] = (".glb", ".gltf", ".obj", ".off", ".ply", ".stl")
"""File extensions `load_mesh` reads (case-insensitive)."""

_FORMAT_NAMES = "glTF 2.0 (.gltf, .glb), PLY (.ply), STL (.stl), OFF (.off), OBJ (.obj)"
_INSTALL = 'pip install "jaxshade[meshes]"'


def _import_trimesh(path: str, ext: str) -> Any:
    try:
        import trimesh
    except ImportError:
        raise ImportError(
            f"load_mesh: reading {ext} files ({path!r}) needs trimesh, which is not "
            f"installed; install it with: {_INSTALL} (OBJ files need nothing more)"
        ) from None
    return trimesh


def _gltf_json(path: str, ext: str) -> dict:
    """The JSON part of a glTF (``.gltf``) or GLB (``.glb``) file; {} where unreadable."""
    try:
        with open(path, "rb") as f:
            if ext == ".gltf":
                data = f.read()
            else:  # 12-byte header, then the first chunk: length, type b"JSON", data
                head = f.read(20)
                if len(head) < 20 or head[:4] != b"glTF" or head[16:20] != b"JSON":
                    return {}
                data = f.read(int.from_bytes(head[12:16], "little"))
        out = json.loads(data.decode("utf-8"))
    except (OSError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


def _check_draco(path: str, ext: str) -> None:
    """Draco-compressed glTF without DracoPy: trimesh would return zeros, not fail."""
    if ext not in (".gltf", ".glb") or importlib.util.find_spec("DracoPy") is not None:
        return
    used = _gltf_json(path, ext).get("extensionsUsed")
    if isinstance(used, list) and "KHR_draco_mesh_compression" in used:
        raise ValueError(
            f"load_mesh: {path!r} is Draco-compressed (KHR_draco_mesh_compression), "
            f"which trimesh decodes only with DracoPy: pip install DracoPy (or export the "
            f"file without Draco compression)"
        )


def _unit_colors(colors: np.ndarray) -> np.ndarray:
    """Colours stored as 8-bit or 16-bit integers, or floats, as floats in [0, 1]."""
    c = np.asarray(colors)
    if c.dtype.kind in "iu":
        c = c / (65535.0 if c.dtype.itemsize == 2 else 255.0)
    return np.clip(np.asarray(c, np.float64), 0.0, 1.0)


def _rgb_or_rgba(colors: np.ndarray) -> np.ndarray:
    """(V, 3) when every alpha is 1, else (V, 4); (V, 3) input as it is."""
    if colors.shape[1] == 4 and np.all(colors[:, 3] >= 1.0):
        return colors[:, :3]
    return colors[:, :4]


def _base_color_image(material: Any) -> Any:
    """The PIL image of a glTF material's ``baseColorTexture`` (or of a simple material,
    as trimesh makes for a PLY's texture file), None where there is none."""
    if material is None:
        return None
    if hasattr(material, "baseColorTexture"):
        return material.baseColorTexture
    image = getattr(material, "image", None)
    if image is not None and getattr(image, "format", None) is None and image.size == (2, 2):
        return None  # trimesh's placeholder for texture coordinates without an image
    return image


def _part(geom: trimesh.Trimesh, path: str, name: str) -> tuple[Mesh, Any]:
    """One trimesh geometry as a Mesh (in its own frame) and its base-colour image."""
    positions = np.asarray(geom.vertices, np.float64).reshape(-1, 3)
    triangles = np.asarray(geom.faces, np.int64).reshape(-1, 3)
    bad = triangles[(triangles < 0) | (triangles >= len(positions))]
    if bad.size:
        raise ValueError(
            f"load_mesh: {path!r}: a triangle of {name!r} uses vertex {int(bad[0])}, out of "
            f"range [0, {len(positions)}): the file is corrupt; export it again"
        )
    # Normals stored in the file are kept in trimesh's cache (`process=False`); only
    # those are read: trimesh's computed ones would differ from load_obj's rule.
    normals = None
    if "vertex_normals" in geom._cache:
        n = np.asarray(geom.vertex_normals, np.float64)
        if n.shape == positions.shape and np.all(np.isfinite(n)):
            length = np.linalg.norm(n, axis=1, keepdims=True)
            normals = np.where(length > 0, n / np.where(length > 0, length, 1.0), np.nan)
    visual: Any = geom.visual  # ColorVisuals or TextureVisuals
    kind = getattr(visual, "kind", None)
    uvs = colors = image = None
    face_colors = None
    if kind == "texture":
        uv = getattr(visual, "uv", None)
        if uv is not None and len(uv) == len(positions):
            uv = np.asarray(uv, np.float64)[:, :2]
            uvs = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # trimesh's v is up
        image = _base_color_image(getattr(visual, "material", None))
        extra = getattr(visual, "vertex_attributes", {}).get("color")
        if extra is not None and len(extra) == len(positions):
            colors = _unit_colors(np.asarray(extra).reshape(len(positions), -1))
    elif kind == "vertex":
        colors = _unit_colors(np.asarray(visual.vertex_colors))
    elif kind == "face":
        face_colors = _unit_colors(np.asarray(visual.face_colors))
    if colors is not None and colors.shape[1] in (3, 4):
        colors = _rgb_or_rgba(colors)
    elif colors is not None:
        colors = None
    fill = vertex_normals(positions, triangles)
    normals = fill if normals is None else np.where(np.isnan(normals), fill, normals)
    mesh = Mesh(positions, triangles, normals=normals, uvs=uvs, colors=colors)
    if face_colors is not None and len(face_colors) == len(triangles):
        # Per-face colours become per-corner ones: each triangle gets its own vertices.
        mesh = mesh.deindexed().replace(colors=_rgb_or_rgba(np.repeat(face_colors, 3, axis=0)))
    return mesh, image


def _concatenate(parts: list[Mesh]) -> Mesh:
    """One Mesh of all `parts`; uvs (zeros) and colours (white) filled where one lacks them."""
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [p.num_vertices for p in parts])
    positions = np.concatenate([p.positions for p in parts])
    shifted = zip(parts, offsets[:-1], strict=True)
    triangles = np.concatenate([np.asarray(p.triangles) + o for p, o in shifted])
    normals = np.concatenate([p.normals for p in parts if p.normals is not None])
    uvs = colors = None
    if any(p.uvs is not None for p in parts):
        uvs = np.concatenate(
            [np.zeros((p.num_vertices, 2)) if p.uvs is None else p.uvs for p in parts]
        )
    if any(p.colors is not None for p in parts):
        width = max(p.colors.shape[1] for p in parts if p.colors is not None)
        colors = np.concatenate(
            [
                np.ones((p.num_vertices, width))
                if p.colors is None
                else np.asarray(p.component("RGBA" if width == 4 else "RGB"))
                for p in parts
            ]
        )
    return Mesh(positions, triangles, normals=normals, uvs=uvs, colors=colors)


def _flatten(scene: trimesh.Scene, path: str) -> tuple[Mesh, np.ndarray | None]:
    """Every triangle geometry of `scene` placed by its node's world transform."""
    import trimesh

    parts: list[Mesh] = []
    textures: list[np.ndarray] = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue  # points and lines are not drawn
        mesh, image = _part(geom, path, str(geom_name))
        matrix = np.asarray(transform, np.float64)
        if not np.allclose(matrix, np.eye(4)):
            mesh = mesh.transformed(matrix)
        parts.append(mesh)
        if image is not None:
            rgba = _pil_to_rgba(image)
            if not any(t.shape == rgba.shape and np.array_equal(t, rgba) for t in textures):
                textures.append(rgba)
    if not parts:
        raise ValueError(
            f"load_mesh: {path!r} holds no triangles (an empty or corrupt file, or points "
            f"or lines only); formats read: {_FORMAT_NAMES}; jaxshade draws triangle "
            f"meshes: check the file, or export its surface as triangles"
        )
    if len(textures) > 1:
        warnings.warn(
            f"load_mesh: {path!r} has {len(textures)} different base-colour textures; "
            f"the first is returned (jaxshade's mesh has one uv set for one texture)",
            stacklevel=3,
        )
    return _concatenate(parts), (textures[0] if textures else None)


@overload
def load_mesh(path: str | os.PathLike[str], *, with_texture: Literal[False] = False) -> Mesh: ...


@overload
def load_mesh(
    path: str | os.PathLike[str], *, with_texture: Literal[True]
) -> tuple[Mesh, np.ndarray | None]: ...


def load_mesh(
    path: str | os.PathLike[str], *, with_texture: bool = False
) -> Mesh | tuple[Mesh, np.ndarray | None]:
    """Load a triangle mesh from a glTF/GLB, PLY, STL, OFF or OBJ file.

    The format is chosen by the file's extension (`FORMATS`, case-insensitive). OBJ is
    read by `load_obj`; the others by trimesh (``pip install "jaxshade[meshes]"``).

    Args:
        path: the file. A ``.gltf`` finds its buffers and images beside it.
        with_texture: also return the base-colour texture (see Returns).

    Returns:
        A `Mesh`; with ``with_texture=True``, a pair ``(mesh, texture)``.

        - positions (V, 3) and triangles (T, 3) as stored (no unit conversion; STL has
          three vertices per triangle, as in the file). A scene (glTF) is flattened:
          each mesh node's geometry is placed by its world transform (normals by the
          inverse transpose; a mirroring transform reverses the winding), all parts in
          one Mesh. Points and lines are skipped.
        - normals (V, 3): the file's vertex normals, normalized, where it has them;
          otherwise area-weighted smooth normals (`vertex_normals`), as `load_obj`.
        - uvs (V, 2) where the file has texture coordinates (glTF ``TEXCOORD_0``, PLY
          ``s t`` / ``u v`` / ``texture_u texture_v``), in image order: (0, 0) is the
          top-left of the texture. That is glTF's own convention; PLY's ``v``, like
          OBJ's, grows upward and is flipped (``1 - v``).
        - colors (V, 3), or (V, 4) when some alpha is below 1: the file's vertex colours
          (glTF ``COLOR_0``, PLY ``red green blue [alpha]``; PLY face colours become
          per-corner colours, each triangle with its own three vertices). Material
          colour factors are not applied. When only some parts of a scene have uvs or
          colours, the others get uv (0, 0) and white.
        - texture: (H, W, 4) float32 RGBA in [0, 1] (as `load_image`), the image of the
          glTF material's ``baseColorTexture`` (or a PLY's texture file), or None when
          there is none (always None for OBJ). Pass it as ``textures={name: texture}``
          to `render`. Where parts have different textures, that of the first textured
          part (in the mesh's vertex order) is returned, with a warning.

    Raises:
        ValueError: an unknown extension, an unreadable or corrupt file, or one without
            triangles; the message names the path, the formats read and the fix.
        ImportError: a non-OBJ file without trimesh installed (the message gives the
            ``pip install "jaxshade[meshes]"`` line).
        FileNotFoundError: no file at `path`.
    """
    name = os.fspath(path)
    ext = os.path.splitext(name)[1].lower()
    if ext not in FORMATS:
        raise ValueError(
            f"load_mesh: {name!r} has an unknown mesh extension {ext or '(none)'!r}; "
            f"formats read: {_FORMAT_NAMES}; give the file the extension of its format, "
            f"or convert it to one of these (Blender and trimesh export them all)"
        )
    if not os.path.isfile(name):
        raise FileNotFoundError(f"load_mesh: no such file: {name}")
    texture: np.ndarray | None = None
    if ext == ".obj":
        mesh = load_obj(name)
    else:
        trimesh = _import_trimesh(name, ext)
        _check_draco(name, ext)
        try:
            kind = _TRIMESH_TYPES[ext]
            if hasattr(trimesh, "load_scene"):  # trimesh >= 4.6
                scene = trimesh.load_scene(name, file_type=kind, process=False)
            else:
                scene = trimesh.load(name, file_type=kind, force="scene", process=False)
        except Exception as e:  # trimesh raises many kinds on a corrupt file
            raise ValueError(
                f"load_mesh: cannot read {name!r} as {ext} ({type(e).__name__}: {e}); "
                f"formats read: {_FORMAT_NAMES}; check that the file is complete and of "
                f"the format its extension says (export it again if it is truncated)"
            ) from e
        mesh, texture = _flatten(scene, name)
    return (mesh, texture) if with_texture else mesh
