"""Errors raised from inside a compiled draw (a fragment budget or a layer count
exceeded), without a host callback where the caller can check them itself.

`equinox.error_if` raises through a host callback, and XLA's executable of a program
holding one is never written to JAX's persistent compilation cache: the multi-pass
effects whose draws blend or peel (explosion, fog, particles, spritesheet) compiled
again in every new process. So while `render_passes`' program is traced, its checks
are collected (`collecting`) and become outputs of the program, one bool each, and
`render_passes` raises after the call (`check`). Anywhere else (the single-pass draw,
or `render_passes` under the user's own `jit`, `grad` or `vmap`, where the flags are
tracers) the check is `equinox.error_if`, as before.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer


_LOCAL = threading.local()  # per thread: the collectors of the programs being traced


def error_if(x: Any, pred: jax.Array, msg: str) -> Any:
    """`x` (a pytree of arrays), raising `msg` where `pred` (a () bool) is true: recorded
    in the innermost `collecting()` if one is open, else `equinox.error_if`.

    Only call it at the trace level of the collecting program's own body (not inside a
    `lax.scan`, `cond`, `vmap` or custom derivative of its own): a collected `pred` is
    returned by that program."""
    stack = getattr(_LOCAL, "stack", None)
    if stack:
        stack[-1].append((pred, msg))
        return x
    return eqx.error_if(x, pred, msg)


@contextlib.contextmanager
def collecting() -> Iterator[list[tuple[jax.Array, str]]]:
    """Collect the `error_if` checks of the code traced inside: [(pred () bool, msg)]."""
    stack = _LOCAL.__dict__.setdefault("stack", [])
    found: list[tuple[jax.Array, str]] = []
    stack.append(found)
    try:
        yield found
    finally:
        stack.pop()


def as_outputs(found: list[tuple[jax.Array, str]]) -> tuple[jax.Array, tuple[str, ...]]:
    """The collected checks as (flags (k,) bool, their k messages)."""
    if not found:
        return jnp.zeros((0,), bool), ()
    return jnp.stack([jnp.asarray(p, bool) for p, _ in found]), tuple(m for _, m in found)


def check(out: Any, flags: jax.Array, messages: tuple[str, ...]) -> Any:
    """`out` after raising the first message whose flag (`flags` (k,) bool) is set:
    a RuntimeError for concrete flags, `equinox.error_if` on `out` for traced ones."""
    if isinstance(flags, Tracer):
        for i, msg in enumerate(messages):
            out = eqx.error_if(out, flags[..., i].any(), msg)
        return out
    if not messages:
        return out
    hit = np.asarray(flags, bool).reshape(-1, len(messages))
    for i, msg in enumerate(messages):
        if bool(hit[:, i].any()):
            raise RuntimeError(msg)
    return out
