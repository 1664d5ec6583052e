"""Cameras: perspective (`Camera.look_at`) and orthographic (`Camera.orthographic`).

A camera is a JAX pytree of arrays, so it can be traced, differentiated and batched with
`jax.vmap` (eye positions, fields of view...). It only produces matrices; the rasterizer
knows nothing of cameras.

Matrices are returned in the usual column-vector convention (clip = P @ V @ p); the
shader built-ins use Minko's row-vector convention, i.e. their transposes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float
from numpy.typing import ArrayLike


def _concrete(x) -> np.ndarray | None:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _f32(x) -> jax.Array:
    """`x` as a float32 JAX array. Host data (numbers, tuples, NumPy) is converted by
    NumPy first: `jnp.asarray(x, jnp.float32)` of a tuple of Python floats converts
    float64 on the device, a small XLA program compiled in every new process (0.15 s of
    render-to-texture's first frame in a second process went to its cameras')."""
    if not isinstance(x, jax.Array):
        try:
            return jnp.asarray(np.asarray(x, np.float32))
        except (TypeError, ValueError, jax.errors.JAXTypeError):  # e.g. a tracer in a tuple
            pass
    return jnp.asarray(x, jnp.float32)


def _vec3(name: str, v) -> jax.Array:
    arr = _f32(v)
    if arr.shape != (3,):
        raise ValueError(f"Camera: `{name}` must be 3 numbers (x, y, z), got shape {arr.shape}")
    return arr


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Camera:
    """A look-at camera. Build it with `Camera.look_at` or `Camera.orthographic`.

    Fields: `eye`, `target`, `up` (3,) float32 world positions / direction; `fov_y` ()
    vertical field of view in degrees (perspective); `width` () height of the view
    volume in world units (orthographic; the width is `width * aspect`); `aspect`,
    `near`, `far` (); `ortho` a static bool.
    """

    eye: Float[Array, "3"]
    target: Float[Array, "3"]
    up: Float[Array, "3"]
    fov_y: Float[Array, ""]
    aspect: Float[Array, ""]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: Float[Array, ""]
    ortho: bool = field(default=False, metadata=dict(static=True))

    @classmethod
    def look_at(
        cls,
        eye: Float[ArrayLike, "3"] = (0.0, 0.0, 3.0),
        target: Float[ArrayLike, "3"] = (0.0, 0.0, 0.0),
        up: Float[ArrayLike, "3"] = (0.0, 1.0, 0.0),
        fov_y: Float[ArrayLike, ""] = 45.0,
        aspect: Float[ArrayLike, ""] = 1.0,
        near: Float[ArrayLike, ""] = 0.1,
        far: Float[ArrayLike, ""] = 100.0,
    ) -> Camera:
        """A perspective camera at `eye` looking at `target` (`fov_y` in degrees)."""
        return cls._build(eye, target, up, fov_y, aspect, near, far, 2.0, False)

    @classmethod
    def orthographic(
        cls,
        eye: Float[ArrayLike, "3"] = (0.0, 0.0, 3.0),
        target: Float[ArrayLike, "3"] = (0.0, 0.0, 0.0),
        up: Float[ArrayLike, "3"] = (0.0, 1.0, 0.0),
        width: Float[ArrayLike, ""] = 2.0,
        aspect: Float[ArrayLike, ""] = 1.0,
        near: Float[ArrayLike, ""] = 0.1,
        far: Float[ArrayLike, ""] = 100.0,
    ) -> Camera:
        """An orthographic camera; the view volume is `width*aspect` x `width` wide."""
        return cls._build(eye, target, up, 45.0, aspect, near, far, width, True)

    @classmethod
    def _build(cls, eye, target, up, fov_y, aspect, near, far, width, ortho: bool) -> Camera:
        cam = cls(_vec3("eye", eye), _vec3("target", target), _vec3("up", up), _f32(fov_y),
                  _f32(aspect), _f32(near), _f32(far), _f32(width), ortho)  # fmt: skip
        cam._validate()
        return cam

    def _validate(self) -> None:
        vals = [_concrete(getattr(self, k)) for k in ("fov_y", "aspect", "near", "far", "width")]
        concrete = [v for v in vals if v is not None]
        if len(concrete) < len(vals):
            return  # traced: checked by the caller's concrete call
        fov, aspect, near, far, width = (float(v) for v in concrete)
        _check(
            self.ortho or 0.0 < fov < 180.0,
            f"Camera: `fov_y` must be in (0, 180) degrees, got {fov}",
        )
        _check(aspect > 0, f"Camera: `aspect` must be > 0, got {aspect}")
        _check(
            self.ortho or near > 0,
            f"Camera: `near` must be > 0 for a perspective camera, got {near}",
        )
        _check(far > near, f"Camera: `far` ({far}) must be greater than `near` ({near})")
        _check(not self.ortho or width > 0, f"Camera: `width` must be > 0, got {width}")
        eye, target, up = (_concrete(x) for x in (self.eye, self.target, self.up))
        if eye is not None and target is not None and up is not None:
            fwd = target - eye
            _check(bool(np.linalg.norm(fwd) > 0), "Camera: `eye` and `target` must differ")
            _check(
                bool(np.linalg.norm(np.cross(fwd, up)) > 1e-9 * np.linalg.norm(fwd)),
                "Camera: `up` must not be parallel to the view direction (target - eye)",
            )

    # Matrices (column-vector convention) --------------------------------------------
    def view_matrix(self) -> jax.Array:
        """(4, 4) float32 world -> view (camera looks down -z, y up)."""
        f = self.target - self.eye
        f = f / jnp.linalg.norm(f)
        s = jnp.cross(f, self.up)
        s = s / jnp.linalg.norm(s)
        u = jnp.cross(s, f)
        rot = jnp.stack([s, u, -f])
        top = jnp.concatenate([rot, -(rot @ self.eye)[:, None]], axis=1)
        return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]])], axis=0)

    def projection_matrix(self) -> jax.Array:
        """(4, 4) float32 view -> clip, OpenGL conventions (z_ndc in [-1, 1])."""
        n, fa = self.near, self.far
        if self.ortho:
            h = self.width / 2.0
            w = h * self.aspect
            return jnp.array(
                [
                    [1.0 / w, 0.0, 0.0, 0.0],
                    [0.0, 1.0 / h, 0.0, 0.0],
                    [0.0, 0.0, -2.0 / (fa - n), -(fa + n) / (fa - n)],
                    [0.0, 0.0, 0.0, 1.0],
                ]
            )
        t = 1.0 / jnp.tan(jnp.deg2rad(self.fov_y) / 2.0)
        return jnp.array(
            [
                [t / self.aspect, 0.0, 0.0, 0.0],
                [0.0, t, 0.0, 0.0],
                [0.0, 0.0, -(fa + n) / (fa - n), -2.0 * fa * n / (fa - n)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )

    def world_to_clip(self) -> jax.Array:
        """(4, 4) float32 projection @ view."""
        return self.projection_matrix() @ self.view_matrix()

    @property
    def direction(self) -> jax.Array:
        """(3,) float32 unit view direction in world space."""
        f = self.target - self.eye
        return f / jnp.linalg.norm(f)
