"""Errors raised from inside a compiled draw (a fragment budget or a layer count
exceeded), without a host callback where the caller can check them itself.

`equinox.error_if` raises through a host callback, and XLA's executable of a program
holding one is never written to JAX's persistent compilation cache: the multi-pass
effects whose draws blend or peel (explosion, fog, particles, spritesheet), and any
single-pass draw that kills, compiled again in every new process. So the compiled draws
(`render`'s and `render_passes`') trace their body through `outputs_of`, which collects
the checks and returns them as outputs of the program, one bool each, and their callers
raise after the call (`raise_for`). Where the flags are tracers (the user's own `jit`,
`grad` or `vmap`, or `render_batch`'s batch program) the check is `equinox.error_if`
inside the program, as before; so is a check made outside any collecting body.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer


_LOCAL = threading.local()  # per thread: the collectors of the programs being traced
# (a program's statics, its dynamic arguments' shapes) -> its flags' messages: what the
# checks say (and whether there are any: an empty mesh has no budget) depends on shapes.
_MESSAGES: dict[tuple, tuple[str, ...]] = {}


def _shapes(args: Any) -> tuple:
    """The shapes of the arrays in `args` (tracers or concrete; dtypes may differ)."""
    return tuple(tuple(np.shape(x)) for x in jax.tree_util.tree_leaves(args))


def error_if(x: Any, pred: jax.Array, msg: str) -> Any:
    """`x` (a pytree of arrays), raising `msg` where `pred` (a () bool) is true: recorded
    in the innermost `collecting()` if one is open, else `equinox.error_if`.

    Only call it at the trace level of the collecting program's own body (not inside a
    `lax.scan`, `cond`, `vmap` or custom derivative of its own): a collected `pred` is
    returned by that program. A loop body may open a `collecting()` of its own and
    return its flags as outputs (`jaxshade._passes._draw_group`)."""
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


def outputs_of(key: tuple, fn: Callable[..., Any], *args: Any) -> tuple[Any, jax.Array]:
    """(fn(*args), flags (k,) bool): `fn` traced with its `error_if` checks collected, as
    outputs; their messages are recorded under `key` (hashable: the program's statics,
    which begin `args`) and the shapes of the rest of `args`, for `raise_for`. Call it
    inside the jitted function, around its whole body."""
    with collecting() as found:
        out = fn(*args)
    flags, _MESSAGES[(key, _shapes(args[len(key) :]))] = as_outputs(found)
    return out, flags


def raise_for(key: tuple, out: Any, flags: jax.Array, dynamic: Any) -> Any:
    """`check(out, flags, messages)` with the messages `outputs_of` recorded under `key`
    and the shapes of `dynamic` (the arguments after the statics)."""
    return check(out, flags, _MESSAGES[(key, _shapes(dynamic))])


def messages_of(key: tuple, dynamic: Any) -> tuple[str, ...] | None:
    """The messages `outputs_of` recorded under `key` and `dynamic`'s shapes (None if it
    did not run here)."""
    return _MESSAGES.get((key, _shapes(dynamic)))


def remember(key: tuple, dynamic: Any, messages: tuple[str, ...] | None) -> None:
    """Record `messages` under `key` and `dynamic`'s shapes, as `outputs_of` would (a
    program loaded from disk by `jaxshade._tiered`, which was not traced here)."""
    if messages is not None:
        _MESSAGES[(key, _shapes(dynamic))] = tuple(messages)


# The (get, put) pair `jaxshade._tiered.TieredJit` saves beside a program it keeps on disk.
MESSAGES = (messages_of, remember)


def check(out: Any, flags: jax.Array, messages: tuple[str, ...]) -> Any:
    """`out` after raising the first message whose flag (`flags` (k,) bool) is set:
    a RuntimeError for concrete flags, `equinox.error_if` on `out` for traced ones."""
    if isinstance(flags, Tracer):
        for i, msg in enumerate(messages):
            out = eqx.error_if(out, flags[..., i].any(), msg)
        return out
    if np.shape(flags)[-1:] != (len(messages),):  # a program and messages of two traces
        raise RuntimeError(
            f"jaxshade internal error: {np.shape(flags)[-1:]} check flags for "
            f"{len(messages)} messages; please report it"
        )
    if not messages:
        return out
    hit = np.asarray(flags, bool).reshape(-1, len(messages))
    for i, msg in enumerate(messages):
        if bool(hit[:, i].any()):
            raise RuntimeError(msg)
    return out
