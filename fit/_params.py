"""Parameter packing: named shader parameters <-> one flat unconstrained vector `z`.

The solvers work on a flat float32 vector `z` of shape (k,), k the total number of
scalar components of the fitted continuous parameters. Each component x is a smooth,
monotone function of its own z, chosen from its bounds (lo, hi):

- no bounds:      x = s * z                           (z0 = x0 / s)
- lo only:        x = lo + s * softplus(z)            (x > lo)
- hi only:        x = hi - s * softplus(z)            (x < hi)
- lo and hi:      x = lo + (hi - lo) * sigmoid(z)     (lo < x < hi)

so every solver is unconstrained and every value it can reach is inside the bounds. The
scale s makes the start well conditioned: s = |x0 - bound| (or |x0| when unbounded) of
the component, floored at a tenth of the parameter's largest such magnitude, and 1 where
that is zero too; then a unit change of z is a change of about 100% of x.

Integer parameters are never in z: `jaxshade.fit` searches them discretely (see
`_integers.py`), within their bounds, `DEFAULT_INTEGER_BOUNDS` when neither the shader nor the
caller gives any.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


__all__ = [
    "DEFAULT_INTEGER_BOUNDS",
    "Packing",
    "Transform",
    "canonical",
    "check_names",
    "pack",
    "resolve_bounds",
]

DEFAULT_INTEGER_BOUNDS = (1, 32)
"""Search range of an integer parameter whose shader and caller give no bounds."""

_FREE, _LOWER, _UPPER, _BOTH = 0, 1, 2, 3
_EDGE = 1e-4  # a start on a bound is moved this fraction of the range (or scale) inside


def canonical(name: str) -> str:
    """A parameter name as the shader stores it (spaces and dashes read as underscores)."""
    return str(name).strip().replace(" ", "_").replace("-", "_")


def check_names(names: Sequence[str], valid: Mapping[str, Any], what: str) -> list[str]:
    """Canonicalise `names`; raise ValueError naming the first unknown one and the valid."""
    out = []
    for raw in names:
        name = canonical(raw)
        if name not in valid:
            listing = ", ".join(sorted(valid)) or "(this shader has none)"
            raise ValueError(f"unknown parameter {raw!r} in {what}; valid parameters: {listing}")
        out.append(name)
    return out


def resolve_bounds(info, user: tuple | None) -> tuple[float, float]:
    """(lo, hi) of one parameter, -inf/inf for a missing side.

    `user` (the caller's `bounds[name]`) replaces the shader's `info.bounds`; an integer
    parameter without either gets `DEFAULT_INTEGER_BOUNDS`.
    """
    raw = user if user is not None else info.bounds
    if raw is None and info.integer:
        raw = DEFAULT_INTEGER_BOUNDS
    return parse_bounds(info.name, raw)


def parse_bounds(name: str, raw: tuple | None) -> tuple[float, float]:
    """(lo, hi) floats of a (lo, hi) pair whose None sides are open (-inf / inf); None is
    open on both sides. Raises, naming `name`, unless lo < hi."""
    if raw is None:
        return -math.inf, math.inf
    if len(raw) != 2:
        raise ValueError(f"bounds of {name!r} must be (lo, hi), got {raw!r}")
    lo = -math.inf if raw[0] is None else float(raw[0])
    hi = math.inf if raw[1] is None else float(raw[1])
    if not lo < hi:
        raise ValueError(f"bounds of {name!r} must have lo < hi, got ({lo}, {hi})")
    return lo, hi


@dataclass(frozen=True)
class Packing:
    """The layout of `z`: the fitted continuous parameters in order, with the kind of
    transform of each component. Hashable and static: the numbers (bounds, scales) are
    arrays in `Transform`, so a new start or new bounds never retrace a compiled fit."""

    names: tuple[str, ...]
    sizes: tuple[int, ...]
    kinds: tuple[int, ...]  # per component: _FREE, _LOWER, _UPPER or _BOTH

    @property
    def size(self) -> int:
        """k, the length of z."""
        return sum(self.sizes)

    def slices(self) -> dict[str, slice]:
        """{name: slice of z}."""
        out, i = {}, 0
        for name, n in zip(self.names, self.sizes, strict=True):
            out[name] = slice(i, i + n)
            i += n
        return out

    def from_z(self, z: jax.Array, tf: Transform) -> dict[str, jax.Array]:
        """{name: (size,) float32} parameter values of z (k,) (traceable, differentiable).

        Frozen components (`tf.frozen` 1) take `tf.value` and have a zero derivative."""
        if not self.names:
            return {}
        kinds = np.asarray(self.kinds)
        lo, hi, s = tf.lo, tf.hi, tf.scale
        x = jnp.select(
            [kinds == _LOWER, kinds == _UPPER, kinds == _BOTH],
            [
                lo + s * jax.nn.softplus(z),
                hi - s * jax.nn.softplus(z),
                lo + (hi - lo) * jax.nn.sigmoid(z),
            ],
            s * z,
        )
        x = jnp.where(tf.frozen > 0, tf.value, x)
        return {name: x[sl] for name, sl in self.slices().items()}


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Transform:
    """The numbers of the z <-> x maps, each (k,) float32: lo, hi (0 where a bound is
    absent), scale; `frozen` (1 for a component held at `value`, 0 for a free one). A
    pytree of arrays: it travels as data into the compiled solve, so freezing a component
    (an integer being searched, an insensitive parameter) never recompiles."""

    lo: jax.Array
    hi: jax.Array
    scale: jax.Array
    frozen: jax.Array
    value: jax.Array

    def freeze(self, sl: slice, value) -> Transform:
        """This transform with components `sl` held at `value` (broadcast)."""
        frozen = self.frozen.at[sl].set(1.0)
        val = self.value.at[sl].set(jnp.asarray(value, jnp.float32))
        return Transform(self.lo, self.hi, self.scale, frozen, val)


def _kind(lo: float, hi: float) -> int:
    if np.isfinite(lo) and np.isfinite(hi):
        return _BOTH
    if np.isfinite(lo):
        return _LOWER
    return _UPPER if np.isfinite(hi) else _FREE


def _scale(x0: np.ndarray, lo: float, hi: float) -> np.ndarray:
    kind = _kind(lo, hi)
    if kind == _BOTH:
        return np.ones_like(x0)  # unused by the sigmoid map
    mag = {_LOWER: np.abs(x0 - lo), _UPPER: np.abs(hi - x0), _FREE: np.abs(x0)}[kind]
    scale = np.maximum(mag, 0.1 * float(np.max(mag)))
    return np.where(scale > 0, scale, 1.0)


def pack(
    starts: Mapping[str, np.ndarray], bounds: Mapping[str, tuple[float, float]]
) -> tuple[Packing, Transform, np.ndarray]:
    """Lay out the fitted continuous parameters.

    **Arguments:**

    - `starts`: {name: flat float64 start values}, in the order of z.
    - `bounds`: {name: (lo, hi)} with -inf / inf for an absent side.

    **Returns:** `(packing, transform, z0)` with z0 the (k,) float32 start (a start on a
    bound is moved a little inside it).
    """
    names, sizes, kinds, lo, hi, scale, xs = [], [], [], [], [], [], []
    for name, x0 in starts.items():
        x0 = np.asarray(x0, np.float64).reshape(-1)
        b_lo, b_hi = bounds[name]
        names.append(name)
        sizes.append(x0.size)
        kinds += [_kind(b_lo, b_hi)] * x0.size
        lo += [b_lo if np.isfinite(b_lo) else 0.0] * x0.size
        hi += [b_hi if np.isfinite(b_hi) else 0.0] * x0.size
        scale += list(_scale(x0, b_lo, b_hi))
        xs.append(x0)
    packing = Packing(tuple(names), tuple(sizes), tuple(kinds))
    lo_a, hi_a, scale_a = (np.asarray(a, np.float64) for a in (lo, hi, scale))
    x = np.concatenate(xs) if xs else np.zeros(0)
    z0 = _to_z(np.asarray(kinds, np.int64), lo_a, hi_a, scale_a, x)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    zeros = jnp.zeros(x.shape, jnp.float32)
    return packing, Transform(f32(lo_a), f32(hi_a), f32(scale_a), zeros, zeros), z0


def _to_z(kinds, lo, hi, scale, x) -> np.ndarray:
    z = x / scale
    z = np.where(kinds == _LOWER, _softplus_inv(np.maximum((x - lo) / scale, _EDGE)), z)
    z = np.where(kinds == _UPPER, _softplus_inv(np.maximum((hi - x) / scale, _EDGE)), z)
    both = kinds == _BOTH
    span = np.where(both, hi - lo, 1.0)
    t = np.clip((x - lo) / span, _EDGE, 1.0 - _EDGE)
    z = np.where(both, np.log(t) - np.log1p(-t), z)
    return z.astype(np.float32)


def _softplus_inv(y: np.ndarray) -> np.ndarray:
    return np.where(y > 20.0, y, np.log(np.expm1(np.minimum(y, 20.0))))
