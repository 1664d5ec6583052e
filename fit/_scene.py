"""Scene variables: the mesh, the camera, the model transform and textures, fitted as
named variables beside a shader's parameters.

`fit(..., params=[...])` takes, besides shader parameter names, dotted scene names:

| name                     | shape            | what it sets                              |
|--------------------------|------------------|-------------------------------------------|
| `mesh.positions`         | (V, 3)           | the mesh's vertex positions               |
| `mesh.colors`            | (V, 3) or (V, 4) | its vertex colours (RGB / RGBA)           |
| `camera.eye`             | (3,)             | the camera's position                     |
| `camera.target`          | (3,)             | the point it looks at                     |
| `camera.fov_y`           | ()               | its vertical field of view, degrees       |
| `transform.rotation`     | (3,)             | axis-angle (radians) of the model pose    |
| `transform.translation`  | (3,)             | translation of the model pose             |
| `transform.scale`        | () or (3,)       | scale of the model pose (uniform or xyz)  |
| `texture.NAME`           | (H, W, C)        | the texture `NAME` of `render`'s textures |

The model pose is M = T(translation) R(rotation) S(scale) M0, with M0 the `transform`
given to `fit` (identity when absent): the pose moves the model after its own transform.
Its start is the identity (rotation 0, translation 0, scale 1) unless `init` gives one.
The mesh, camera and textures start at the objects given to `fit`, or at `init`'s
arrays. A mesh's normals are not recomputed from fitted positions (they stay the
given ones: fit positions with a shader that does not read normals, or give none).

Each variable is packed into z like a shader parameter (`fit._params`), with its
bounds applied to every element: `DEFAULT_BOUNDS` gives colours and texels [0, 1], the
field of view [1, 179] degrees and the scale (1e-3, inf) unless `bounds` says otherwise.

`Scene` is the static (hashable) part of the compiled problem: which variables are
fitted and their shapes. `Scene.apply` (traceable, differentiable) puts their values
into the mesh, cameras, textures and transform of one render.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxshade as js

from ._params import canonical, check_names, parse_bounds


__all__ = [
    "DEFAULT_BOUNDS",
    "SCENE_FIELDS",
    "Scene",
    "is_scene_name",
    "moves_geometry",
    "pose_matrix",
    "rotation_matrix",
    "scene_bounds",
    "scene_names",
    "scene_starts",
    "split_inputs",
    "split_names",
]

SCENE_FIELDS = (
    "mesh.positions",
    "mesh.colors",
    "camera.eye",
    "camera.target",
    "camera.fov_y",
    "transform.rotation",
    "transform.translation",
    "transform.scale",
)
"""The scene variables besides `texture.NAME` (one per texture the shader samples)."""

DEFAULT_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "mesh.colors": (0.0, 1.0),
    "texture": (0.0, 1.0),  # every texture.NAME
    "camera.fov_y": (1.0, 179.0),
    "transform.scale": (1e-3, None),
}
"""Elementwise bounds of scene variables unless `fit`'s `bounds` gives others."""

_PREFIXES = ("mesh.", "camera.", "transform.", "texture.")


def is_scene_name(name: str) -> bool:
    """Whether `name` is (meant as) a scene variable: it starts with a scene prefix."""
    return str(name).strip().startswith(_PREFIXES)


def scene_names(textures: Sequence[str]) -> list[str]:
    """Every valid scene name for a shader that samples `textures` (names)."""
    return [*SCENE_FIELDS, *(f"texture.{t}" for t in textures)]


def moves_geometry(prog, shader_names: Sequence[str], scene_names: Sequence[str]) -> bool:
    """Whether fitting these variables can move a triangle on screen: a shader parameter
    or a vertex attribute (`mesh.colors`) that the clip position depends on, or
    `mesh.positions`, the camera or the model transform (textures are sampled per pixel
    only). `fit` renders without the silhouette derivative when nothing fitted moves
    geometry (see `fit`'s `render_kwargs`)."""
    from jaxshade._compile import dependencies

    deps = [prog.instrs[i] for i in dependencies(prog, (prog.position,))]
    params = {canonical(ins.attrs[0]) for ins in deps if ins.op == "param"}
    attributes = {ins.attrs[0] for ins in deps if ins.op == "attribute"}
    for name in scene_names:
        if name == "mesh.positions" or name.startswith(("camera.", "transform.")):
            return True
        if name == "mesh.colors" and attributes & {"RGB", "RGBA"}:
            return True
    return any(canonical(n) in params for n in shader_names)


def split_names(
    names: Sequence[str], shader_params: Sequence[str], textures: Sequence[str], what: str
) -> tuple[list[str], list[str]]:
    """(shader names, scene names) of `names`, in order. Raise ValueError for a name that
    is neither a shader parameter (after `fit._params.canonical`) nor a scene variable;
    the message lists both kinds of valid names."""
    shader, scene = [], []
    valid = scene_names(textures)
    for raw in names:
        name = str(raw).strip()
        if name in valid:
            scene.append(name)
        elif not is_scene_name(name) and canonical(name) in shader_params:
            shader.append(raw)
        else:
            kind = "scene variable" if is_scene_name(name) else "parameter"
            hint = ""
            if name.startswith("texture.") and not textures:
                hint = " (this shader samples no texture)"
            params = ", ".join(sorted(shader_params)) or "(this shader has none)"
            raise ValueError(
                f"unknown {kind} {raw!r} in {what}{hint}; valid parameters: {params}; "
                f"valid scene variables: {', '.join(valid)}"
            )
    return shader, scene


def split_inputs(prog, params, init, bounds, mesh, camera, textures):
    """The shader and scene parts of `fit`'s `params`, `init` and `bounds`, validated.

    Returns `(names, starts, bnds, scene_starts, scene_bnds)`: the fitted shader
    parameters, {name: flat float64} start of every shader parameter and {name: (lo,
    hi)} of the fitted ones (as `fit._problem._fitted`), {scene name: float64 start in
    its shape} and {scene name: (lo, hi)}. `params` None: every shader parameter, no
    scene variable. Raises ValueError for an unknown name (listing the valid ones), an
    empty `params`, or a start outside its bounds."""
    from ._problem import _fitted, _starts

    infos = [p.name for p in prog.params]
    if isinstance(params, str):
        params = [p for p in params.split(",") if p.strip()]
    init = dict(init or {})
    bounds = dict(bounds or {})
    s_init = {k: v for k, v in init.items() if not is_scene_name(str(k))}
    s_bounds = {k: v for k, v in bounds.items() if not is_scene_name(str(k))}
    if params is None:
        scene: list[str] = []
        shader: list[str] | None = None
    else:
        shader, scene = split_names(list(params), infos, prog.textures, "`params`")
        scene = list(dict.fromkeys(scene))
    split_names(list(bounds), infos, prog.textures, "`bounds`")  # every name known
    split_names(list(init), infos, prog.textures, "`init`")
    starts_sc = scene_starts(scene, mesh, camera, textures, init)
    user = {str(k).strip(): v for k, v in bounds.items()}
    bnds_sc = {n: scene_bounds(n, user.get(n)) for n in scene}
    for n, x in starts_sc.items():
        lo, hi = bnds_sc[n]
        if np.any(x < lo) or np.any(x > hi):
            bad = int(np.sum((x < lo) | (x > hi)))
            raise ValueError(
                f"the start of {n!r} has {bad} element(s) outside its bounds [{lo:g}, "
                f"{hi:g}] (range {x.min():g} .. {x.max():g}); give an `init` inside them "
                "or change `bounds`"
            )
    if shader or not scene:
        names, starts, bnds = _fitted(prog, shader, s_init, s_bounds)
    else:  # scene variables only: the shader's parameters all stay at their starts
        check_names(list(s_bounds), {n: None for n in infos}, "`bounds`")
        names, starts, bnds = [], _starts(prog, s_init), {}
    return names, starts, bnds, starts_sc, bnds_sc


def _array(name: str, value, shape: tuple[int, ...] | None, widths=None) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (or (V, w) with w in `widths`)."""
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"the start of {name!r} must be an array of numbers") from None
    if shape is not None and name == "transform.scale" and arr.shape in ((), (1,), (3,)):
        arr = arr.reshape(-1)
    elif shape is not None and arr.shape != shape:
        if not (widths and arr.ndim == 2 and arr.shape[0] == shape[0] and arr.shape[1] in widths):
            raise ValueError(
                f"the start of {name!r} must have shape {shape}, got {arr.shape}; give "
                f"init={{{name!r}: array of shape {shape}}}"
            )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"the start of {name!r} must be finite")
    return arr


def scene_starts(
    names: Sequence[str],
    mesh,
    camera: js.Camera | None,
    textures: Mapping[str, Any] | None,
    init: Mapping[str, Any] | None,
) -> dict[str, np.ndarray]:
    """{name: float64 start array, in the variable's shape} of each scene name: `init`
    where it gives one, else read from `mesh`, `camera` and `textures` (the pose:
    rotation 0, translation 0, scale 1)."""
    init = {str(k).strip(): v for k, v in (init or {}).items() if is_scene_name(str(k))}
    extra = sorted(set(init) - set(names))
    if extra:
        raise ValueError(
            f"`init` gives scene variable(s) {extra} that are not fitted; add them to "
            "`params`, or set them on the mesh, camera, transform or textures you pass"
        )
    out: dict[str, np.ndarray] = {}
    v = int(np.shape(mesh.positions)[0])
    cam = js.Camera.look_at() if camera is None else camera
    tex = dict(textures or {})
    for name in names:
        given = init.get(name)
        if name == "mesh.positions":
            start = mesh.positions if given is None else given
            out[name] = _array(name, start, (v, 3))
        elif name == "mesh.colors":
            if given is None and mesh.colors is None:
                raise ValueError(
                    "'mesh.colors' is fitted but the mesh has no colours; give "
                    f"init={{'mesh.colors': array of shape ({v}, 3)}} or a mesh with colors"
                )
            start = mesh.colors if given is None else given
            width = int(np.shape(start)[-1]) if np.ndim(start) == 2 else 3
            out[name] = _array(name, start, (v, width), widths=(3, 4))
        elif name.startswith("camera."):
            field = name.split(".", 1)[1]
            start = getattr(cam, field) if given is None else given
            out[name] = _array(name, start, () if field == "fov_y" else (3,))
        elif name == "transform.scale":
            out[name] = _array(name, 1.0 if given is None else given, (1,))
        elif name.startswith("transform."):
            out[name] = _array(name, np.zeros(3) if given is None else given, (3,))
        else:  # texture.NAME
            key = name.split(".", 1)[1]
            if given is None and key not in tex:
                raise ValueError(
                    f"{name!r} is fitted but `textures` has no {key!r}; pass "
                    f"textures={{{key!r}: (H, W, C) array}} or init={{{name!r}: array}}"
                )
            start = np.asarray(tex[key] if given is None else given, np.float64)
            if start.ndim == 2:
                start = start[..., None]
            if start.ndim != 3 or not 1 <= start.shape[-1] <= 4 or 0 in start.shape:
                raise ValueError(
                    f"the start of {name!r} must have shape (H, W, C), C in 1..4, got {start.shape}"
                )
            out[name] = _array(name, start, start.shape)
    return out


def scene_bounds(name: str, user: tuple | None) -> tuple[float, float]:
    """(lo, hi) of scene variable `name`: the caller's `bounds[name]` (replacing the
    default) or `DEFAULT_BOUNDS`; -inf / inf for an open side."""
    key = "texture" if name.startswith("texture.") else name
    return parse_bounds(name, user if user is not None else DEFAULT_BOUNDS.get(key))


def rotation_matrix(r: jax.Array) -> jax.Array:
    """(3, 3) float32 rotation of the axis-angle vector r (3,) (angle |r| radians about
    r / |r|), by Rodrigues' formula R = I + a K + b K^2 with K the cross-product matrix
    of r, a = sin(t) / t, b = (1 - cos(t)) / t^2, t = |r|; near t = 0 their Taylor series,
    so the derivative at r = 0 is finite (and exact)."""
    r = jnp.asarray(r, jnp.float32)
    t2 = jnp.dot(r, r)
    small = t2 < 1e-6
    t = jnp.sqrt(jnp.where(small, 1.0, t2))
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / jnp.where(small, 1.0, t2))
    x, y, z = r[0], r[1], r[2]
    zero = jnp.zeros((), r.dtype)
    k = jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]), jnp.stack([-y, x, zero])])
    return jnp.eye(3, dtype=jnp.float32) + a * k + b * (k @ k)


def pose_matrix(rotation=None, translation=None, scale=None) -> jax.Array:
    """(4, 4) float32 T(translation) R(rotation) S(scale), column-vector convention
    (`rotation` axis-angle (3,), `translation` (3,), `scale` (1,) or (3,); None: the
    identity part)."""
    m = jnp.eye(3, dtype=jnp.float32)
    if scale is not None:
        s = jnp.broadcast_to(jnp.asarray(scale, jnp.float32).reshape(-1), (3,))
        m = m * s[None, :]
    if rotation is not None:
        m = rotation_matrix(rotation) @ m
    t = jnp.zeros(3, jnp.float32) if translation is None else jnp.asarray(translation, jnp.float32)
    top = jnp.concatenate([m, t.reshape(3, 1)], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], jnp.float32)], axis=0)


@dataclass(frozen=True)
class Scene:
    """The fitted scene variables: `names` (dotted, in z's order) and `shapes` (each
    variable's shape). Hashable and static."""

    names: tuple[str, ...] = ()
    shapes: tuple[tuple[int, ...], ...] = ()

    @classmethod
    def of(cls, starts: Mapping[str, np.ndarray]) -> Scene:
        return cls(tuple(starts), tuple(tuple(np.shape(v)) for v in starts.values()))

    def __bool__(self) -> bool:
        return bool(self.names)

    @property
    def size(self) -> int:
        """The number of scalars of every scene variable together."""
        return sum(math.prod(s) for s in self.shapes)

    def has_camera(self) -> bool:
        return any(n.startswith("camera.") for n in self.names)

    def split(self, values: Mapping[str, jax.Array]) -> tuple[dict, dict]:
        """(shader values, {scene name: value reshaped to its shape}) of `values`."""
        shapes = dict(zip(self.names, self.shapes, strict=True))
        shader = {k: v for k, v in values.items() if k not in shapes}
        scene = {k: jnp.reshape(values[k], shapes[k]) for k in self.names if k in values}
        return shader, scene

    def apply(self, scene: Mapping[str, jax.Array], mesh, camera, textures, transform):
        """(mesh, camera, textures, transform) with the scene `values` put in (traceable).

        - `scene`: {name: value in its shape} (`split`'s second part).
        - `mesh`: a `jaxshade.Mesh`; `camera`: a `jaxshade.Camera`; `textures`: {name:
          array}; `transform`: (4, 4) float32 local-to-world or None.
        """
        if "mesh.positions" in scene or "mesh.colors" in scene:
            children, aux = mesh.tree_flatten()
            children = list(children)
            if "mesh.positions" in scene:
                children[0] = scene["mesh.positions"]
            if "mesh.colors" in scene:
                children[4] = scene["mesh.colors"]
            mesh = type(mesh).tree_unflatten(aux, children)
        cam = {n.split(".", 1)[1]: scene[n] for n in scene if n.startswith("camera.")}
        if cam:
            camera = dataclasses.replace(camera, **cam)
        tex = {n.split(".", 1)[1]: scene[n] for n in scene if n.startswith("texture.")}
        if tex:
            textures = {**dict(textures or {}), **tex}
        pose = {n.split(".", 1)[1]: scene[n] for n in scene if n.startswith("transform.")}
        if pose:
            m = pose_matrix(pose.get("rotation"), pose.get("translation"), pose.get("scale"))
            transform = m if transform is None else m @ jnp.asarray(transform, jnp.float32)
        return mesh, camera, textures, transform

    def objects(self, values: Mapping[str, Any], mesh, camera, textures, transform) -> dict:
        """The fitted objects as NumPy-backed values: {"mesh": Mesh, "camera": Camera,
        "textures": {name: (H, W, C) float32}, "transform": (4, 4) float32 or None}."""
        scene = {
            n: jnp.reshape(jnp.asarray(values[n], jnp.float32), s)
            for n, s in zip(self.names, self.shapes, strict=True)
            if n in values
        }
        mesh2, cam2, tex2, xf2 = self.apply(scene, mesh, camera, textures, transform)
        if mesh2 is not mesh:  # a validated Mesh of NumPy arrays
            mesh2 = mesh.replace(
                positions=np.asarray(mesh2.positions, np.float32),
                colors=None if mesh2.colors is None else np.asarray(mesh2.colors, np.float32),
            )
        tex2 = {k: np.asarray(v, np.float32) for k, v in dict(tex2 or {}).items()}
        xf2 = None if xf2 is None else np.asarray(xf2, np.float32)
        return {"mesh": mesh2, "camera": cam2, "textures": tex2, "transform": xf2}
