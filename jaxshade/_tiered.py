"""Tiered compilation of jaxshade's draws on the CPU: a quick first compile, then the
optimised one in the background.

XLA's CPU backend spends most of a draw's first call generating code with its fusion
emitters; without them (`xla_cpu_use_fusion_emitters=False`, a per-compile option) the
same program compiles in about half the time and runs 10-20% slower (the same
operations, fused differently: equal images on every single-pass effect at the default
settings, in general equal to float32 round-off). So a draw called from Python (not
under a trace) is compiled that quick way on its first call, and on its second call,
when it is evidently being called again, the optimised executable is compiled in a
background thread and replaces the quick one as soon as it is ready. A one-off render
(the command line, `jaxshade demo`) pays the quick compile only; a loop of renders runs
at full speed after a few frames.

A marker in the persistent compilation cache's directory records that a program's
optimised executable is cached there; a later process then loads that executable
directly (a cache hit costs less than the quick compile).

Off with `JAXSHADE_TIERED=0` (every draw is compiled optimised on its first call), and
on backends other than the CPU. `wait()` blocks until the background compiles are done
(the benchmarks call it before timing frames).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import threading
from typing import Any

import jax
from jax.core import Tracer

from ._xlaflags import COMPILER_OPTIONS, switch


# Both tiers without YNNPACK fusions (jaxshade._xlaflags: in case XLA_FLAGS came too late).
QUICK_OPTIONS: dict[str, Any] = {"xla_cpu_use_fusion_emitters": False, **COMPILER_OPTIONS}
OPTIMISED_OPTIONS: dict[str, Any] = dict(COMPILER_OPTIONS)  # otherwise XLA's defaults
_PENDING: list[threading.Thread] = []
_LOCK = threading.Lock()
COUNTS = {"quick": 0, "optimised": 0, "background": 0}  # compiles made, for tests


def enabled() -> bool:
    """Whether draws are compiled in tiers (the CPU backend, `JAXSHADE_TIERED` not 0)."""
    if not switch("JAXSHADE_TIERED", True):
        return False
    return jax.default_backend() == "cpu"


def wait() -> None:
    """Block until every background (optimising) compile has finished."""
    while True:
        with _LOCK:
            pending = [t for t in _PENDING if t.is_alive()]
            _PENDING[:] = pending
        if not pending:
            return
        for t in pending:
            t.join()


atexit.register(wait)


def _marker(lowered) -> str | None:
    """Path of the marker saying this program's optimised executable is on disk, or None
    without a persistent cache."""
    cache = getattr(jax.config, "jax_compilation_cache_dir", None)
    if not cache:
        return None
    text = lowered.as_text() + jax.__version__ + jax.default_backend()
    return os.path.join(cache, "jaxshade-optimised", hashlib.sha256(text.encode()).hexdigest())


class _Entry:
    def __init__(self, exe, lowered, marker, optimised: bool):
        self.exe, self.lowered, self.marker, self.optimised = exe, lowered, marker, optimised
        self.started = False


class TieredJit:
    """`jax.jit(fun, static_argnums)` whose direct calls are compiled in tiers.

    Called with concrete arrays (not under `jit`, `grad` or `vmap`) it keys its
    executables by the static arguments and the dynamic ones' tree, shapes and dtypes,
    as `jax.jit` does; with tiers off, it is the plain `jax.jit`, and under a trace that
    `jit` or, if given, `traced(*args)` (the caller's choice of what to trace).
    """

    def __init__(self, fun, static_argnums: tuple[int, ...], traced=None):
        self.jit = jax.jit(fun, static_argnums=static_argnums)
        self.traced = traced
        self.static = frozenset(static_argnums)
        self.entries: dict[Any, _Entry] = {}

    def __call__(self, *args):
        dyn = [a for i, a in enumerate(args) if i not in self.static]
        leaves, tree = jax.tree_util.tree_flatten(dyn)
        if any(isinstance(x, Tracer) for x in leaves):
            return self.jit(*args) if self.traced is None else self.traced(*args)
        if not enabled():
            return self.jit(*args)
        try:
            sig = tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) for x in leaves)
        except AttributeError:  # a Python number among the arguments: jit converts it
            return self.jit(*args)
        key = (tuple(a for i, a in enumerate(args) if i in self.static), tree, sig)
        entry = self.entries.get(key)
        if entry is None:
            entry = self.entries[key] = self._first(args)
        elif not entry.optimised and not entry.started:
            self._optimise_in_background(entry)
        return entry.exe(*dyn)

    def _first(self, args) -> _Entry:
        lowered = self.jit.lower(*args)
        marker = _marker(lowered)
        if marker is not None and os.path.exists(marker):  # a cache hit: load it
            COUNTS["optimised"] += 1
            return _Entry(lowered.compile(compiler_options=OPTIMISED_OPTIONS), None, marker, True)
        COUNTS["quick"] += 1
        return _Entry(lowered.compile(compiler_options=QUICK_OPTIONS), lowered, marker, False)

    def _optimise_in_background(self, entry: _Entry) -> None:
        entry.started = True
        lowered = entry.lowered

        def run():
            exe = lowered.compile(compiler_options=OPTIMISED_OPTIONS)
            entry.exe, entry.optimised, entry.lowered = exe, True, None
            COUNTS["background"] += 1
            if entry.marker is not None:
                try:
                    os.makedirs(os.path.dirname(entry.marker), exist_ok=True)
                    with open(entry.marker, "w") as f:
                        f.write("optimised executable in this cache\n")
                except OSError:  # an unwritable cache: the next process compiles again
                    pass

        # Waited for at exit (`atexit`: XLA must not be compiling while the interpreter
        # shuts down), which also leaves the optimised executable in the cache.
        t = threading.Thread(target=run, name="jaxshade-optimise", daemon=True)
        with _LOCK:
            _PENDING.append(t)
        t.start()
