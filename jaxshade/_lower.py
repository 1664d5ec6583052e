"""Lowering rules: one JAX function per shader operation, for ONE vertex or ONE pixel.

Every rule takes the argument arrays (each of shape (size,), float32) and the node's
static `attrs`; the library batches with `jax.vmap`. Matrices are flat (16,) or (9,)
arrays in row-major order, used with Minko's row-vector convention: `multiply4x4(v, M)`
is v × M, i.e. out[c] = sum_r v[r] · M[r, c].

Step-like operations keep their exact forward value. Their derivative is that of a
box-filtered step of width `tau`: d step(x)/dx = 1/tau where |x| < tau/2, else 0. In the
fragment stage tau is the pixel footprint of the argument, fwidth(x) = |dx/dX| + |dx/dY|
(X, Y window pixels), so the gradient is that of the pixel-area average of the step (what
a supersampled render converges to). In the vertex and uniform stages tau = VERTEX_TAU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


VERTEX_TAU = 0.02
_EPS = 1e-12


@jax.custom_jvp
def step(x: jax.Array, tau: jax.Array) -> jax.Array:
    """1.0 where x > 0 else 0.0; derivative of a box-filtered step of width `tau`."""
    return jnp.where(x > 0, 1.0, 0.0).astype(x.dtype)


@step.defjvp
def _step_jvp(primals, tangents):
    x, tau = primals
    dx, _ = tangents
    tau = jnp.maximum(tau, 1e-6)
    return step(x, tau), jnp.where(jnp.abs(x) < 0.5 * tau, dx / tau, 0.0)


@jax.custom_jvp
def step_ge(x: jax.Array, tau: jax.Array) -> jax.Array:
    """1.0 where x >= 0 else 0.0; same surrogate derivative as `step`."""
    return jnp.where(x >= 0, 1.0, 0.0).astype(x.dtype)


@step_ge.defjvp
def _step_ge_jvp(primals, tangents):
    x, tau = primals
    dx, _ = tangents
    tau = jnp.maximum(tau, 1e-6)
    return step_ge(x, tau), jnp.where(jnp.abs(x) < 0.5 * tau, dx / tau, 0.0)


@jax.custom_jvp
def floor(x: jax.Array, tau: jax.Array) -> jax.Array:
    """floor(x); derivative: a box of width `tau` (height 1/tau) at each integer."""
    return jnp.floor(x)


@floor.defjvp
def _floor_jvp(primals, tangents):
    x, tau = primals
    dx, _ = tangents
    tau = jnp.maximum(tau, 1e-6)
    near = jnp.abs(x - jnp.round(x)) < 0.5 * tau
    return floor(x, tau), jnp.where(near, dx / tau, 0.0)


# Small-vector helpers, written component by component. The library evaluates one
# vertex or pixel under `jax.vmap` with the batch on the LAST axis (structure of
# arrays); component-wise expressions then become fused loops over contiguous rows,
# whereas reductions, `jnp.dot` or `jnp.cross` over a 3-wide axis run many times slower
# on XLA's CPU backend.


def comps(v: jax.Array) -> list[jax.Array]:
    """The components of a (k,) value as k scalars."""
    return [v[i] for i in range(v.shape[0])]


def csum(v: jax.Array) -> jax.Array:
    """Sum of the components of a (k,) value, as a scalar."""
    out = v[0]
    for i in range(1, v.shape[0]):
        out = out + v[i]
    return out


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """Scalar dot product of two (k,) values."""
    return csum(a * b)


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    """(3,) cross product of the first three components."""
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _safe_norm(v: jax.Array) -> jax.Array:
    # sqrt with a finite gradient at 0
    sq = dot(v, v)
    return jnp.where(sq > _EPS, jnp.sqrt(jnp.where(sq > _EPS, sq, 1.0)), 0.0)


def _normalize(v: jax.Array) -> jax.Array:
    n = _safe_norm(v)
    return v / jnp.where(n > 0, n, 1.0)


def _vecmat(v: jax.Array, m: jax.Array, k: int, n: int, stride: int) -> jax.Array:
    """Row vector v (k,) times the k x n upper-left block of a flat row-major matrix."""
    return jnp.stack([csum(jnp.stack([v[r] * m[r * stride + c] for r in range(k)]))
                      for c in range(n)])  # fmt: skip


def _m44(v: jax.Array, m: jax.Array) -> jax.Array:
    if v.shape[0] == 3:
        v = jnp.concatenate([v, jnp.ones((1,), v.dtype)])
    return _vecmat(v, m, 4, 4, 4)


def _m33(v: jax.Array, m: jax.Array) -> jax.Array:
    return _vecmat(v, m, 3, 3, 4 if m.shape[0] == 16 else 3)


def _pack(s: jax.Array) -> jax.Array:
    # Minko 2's pack: comp = frac(s·(256³, 256², 256, 1)); rgba = comp − comp.xxyz·(0, 1/256…)
    comp = s * jnp.array([256.0**3, 256.0**2, 256.0, 1.0])
    comp = comp - jnp.floor(comp)
    prev = jnp.stack([comp[0], comp[0], comp[1], comp[2]])
    return comp - prev * jnp.array([0.0, 1 / 256, 1 / 256, 1 / 256])


def _unpack(c: jax.Array) -> jax.Array:
    return dot(c, jnp.array([1 / 256.0**3, 1 / 256.0**2, 1 / 256.0, 1.0]))[None]


def _construct(args, attrs):
    flat = [x for a in args for x in comps(a)]
    return jnp.stack([flat[i] for i in attrs[0]])


def _overwrite(args, attrs):
    v, x = args
    out = comps(v)
    for j, i in enumerate(attrs[0]):
        out[i] = x[0] if x.shape[0] == 1 else x[j]
    return jnp.stack(out)


def extract(v: jax.Array, idx) -> jax.Array:
    return jnp.stack([v[i] for i in idx])


def _rsqrt(x):
    return jax.lax.rsqrt(x)


SIMPLE = {
    "add": jnp.add,
    "subtract": jnp.subtract,
    "multiply": jnp.multiply,
    "divide": jnp.divide,
    "negate": jnp.negative,
    "reciprocal": jnp.reciprocal,
    "absolute": jnp.abs,
    "saturate": lambda x: jnp.clip(x, 0.0, 1.0),
    "min": jnp.minimum,
    "max": jnp.maximum,
    "clamp": lambda v, lo, hi: jnp.maximum(lo, jnp.minimum(hi, v)),
    "power": jnp.power,
    "exp": jnp.exp,
    "exp2": jnp.exp2,
    "log": jnp.log,
    "log2": jnp.log2,
    "sqrt": jnp.sqrt,
    "rsqrt": _rsqrt,
    "sin": jnp.sin,
    "cos": jnp.cos,
    "tan": jnp.tan,
    "asin": jnp.arcsin,
    "acos": jnp.arccos,
    "atan": jnp.arctan,
    "atan2": jnp.arctan2,
    "equal": lambda a, b: jnp.where(a == b, 1.0, 0.0),
    "not_equal": lambda a, b: jnp.where(a != b, 1.0, 0.0),
    "logical_and": lambda a, b: jnp.where((a != 0) & (b != 0), 1.0, 0.0),
    "logical_or": lambda a, b: jnp.where((a != 0) | (b != 0), 1.0, 0.0),
    "logical_not": lambda a: jnp.where(a == 0, 1.0, 0.0),
    "mix": lambda a, b, f: a + f * (b - a),
    "ternary": lambda c, a, b: b + c * (a - b),
    "smoothstep": lambda e0, e1, x: (lambda t: t * t * (3.0 - 2.0 * t))(
        jnp.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    ),
    "linstep": lambda e0, e1, x: jnp.clip((x - e0) / (e1 - e0), 0.0, 1.0),
    "dot_product2": lambda a, b: dot(a[:2], b[:2])[None],
    "dot_product3": lambda a, b: dot(a[:3], b[:3])[None],
    "dot_product4": lambda a, b: dot(a[:4], b[:4])[None],
    "cross_product": cross,
    "normalize": _normalize,
    "length": lambda v: _safe_norm(v)[None],
    "reflect": lambda v, n: v - 2.0 * dot(v, n) * n,
    "multiply4x4": _m44,
    "multiply3x3": _m33,
    "pack": _pack,
    "unpack": _unpack,
}

# Step-like operations: (x, tau) -> value, where x is the quantity whose sign matters.
STEPS = {
    "less_than": lambda a, b, tau: step(b - a, tau),
    "greater_than": lambda a, b, tau: step(a - b, tau),
    "greater_equal": lambda a, b, tau: step_ge(a - b, tau),
    "less_equal": lambda a, b, tau: step_ge(b - a, tau),
    "floor": lambda x, tau: floor(x, tau),
    "ceil": lambda x, tau: -floor(-x, tau),
    "fractional": lambda x, tau: x - floor(x, tau),
    "sign": lambda x, tau: step(x, tau) - step(-x, tau),
    "modulo": lambda x, b, tau: b * ((x / b) - floor(x / b, tau / jnp.abs(b))),
}


def step_argument(op: str, args):
    """The quantity whose pixel footprint sets tau for step-like `op`."""
    if op in ("less_than", "less_equal"):
        return args[1] - args[0]
    if op in ("greater_than", "greater_equal"):
        return args[0] - args[1]
    if op == "modulo":
        return args[0]
    return args[0]
