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

Each executable is also kept whole on disk (`jaxshade._execcache`, in the persistent
cache's directory), keyed without tracing: a later process loads the optimised one if
an earlier process made it, else the quick one, and traces nothing (explosion's first
frame at 512² in a second process: 2.2-2.3 s -> 0.9-1.2 s, of which 0.6 s is the
frame). Where the static arguments have no stable text, a marker in the persistent
cache's directory records that a program's optimised executable is in JAX's cache; a
later process then traces the draw and loads that executable (a cache hit costs less
than the quick compile).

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
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer

from . import _execcache as execcache
from ._xlaflags import COMPILER_OPTIONS, switch


# Both tiers without YNNPACK fusions (jaxshade._xlaflags: in case XLA_FLAGS came too late).
QUICK_OPTIONS: dict[str, Any] = {"xla_cpu_use_fusion_emitters": False, **COMPILER_OPTIONS}
OPTIMISED_OPTIONS: dict[str, Any] = dict(COMPILER_OPTIONS)  # otherwise XLA's defaults
_PENDING: list[threading.Thread] = []
_LOCK = threading.Lock()
# Compiles made, executables loaded from and saved to disk (jaxshade._execcache), and
# compiles that JAX's persistent cache answered (so not saved): for tests.
COUNTS = {
    "quick": 0,
    "optimised": 0,
    "background": 0,
    "loaded": 0,
    "saved": 0,
    "from_jax": 0,
    "discarded": 0,
}
_HITS = threading.local()  # JAX's persistent-cache hits seen by this thread


def _on_event(event: str, **_: Any) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _HITS.count = getattr(_HITS, "count", 0) + 1


jax.monitoring.register_event_listener(_on_event)


def _compile(lowered, options: dict[str, Any]) -> tuple[Any, bool]:
    """(executable, fresh): `fresh` is False when JAX's persistent cache supplied it.

    Why: an executable that JAX loaded from its own cache does not serialize whole (on
    the CPU, jaxlib 0.10.2: loaded again in a later process, it fails on its first call
    with "Function ... not found"), so only fresh compiles are kept in
    `jaxshade._execcache`. The hit is seen through JAX's monitoring event, recorded in
    the compiling thread."""
    before = getattr(_HITS, "count", 0)
    exe = lowered.compile(compiler_options=options)
    fresh = getattr(_HITS, "count", 0) == before
    if not fresh:
        COUNTS["from_jax"] += 1
    return exe, fresh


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


FOLD_LIMIT = 16384  # elements: smaller arrays (a camera, a small mesh) may still be folded


def hide_constants(args: tuple, static: frozenset) -> tuple:
    """`args` with each concrete array of `FOLD_LIMIT` or more elements among the dynamic
    ones passed through `jax.lax.optimization_barrier`, for a call under a trace.

    Why: a mesh, camera or texture that a traced function closes over (a loss under
    `jax.jit(jax.grad(...))`) is a constant of the program, and XLA folds what follows
    from constants at compile time, slowly: Lambert's `value_and_grad` with the mesh
    closed over compiled in 14-18 s at 81,920 triangles, 1024² (XLA's constant folder
    evaluating the vertex stage and the rasterizer's set-up), 7 s with the barrier; the
    render alone compiles in 1.8 s. XLA does not fold through the barrier, which costs
    nothing at run time."""
    out = list(args)
    for i, a in enumerate(args):
        if i not in static:
            out[i] = jax.tree.map(_hide, a)
    return tuple(out)


def _hide(x):
    if isinstance(x, Tracer) or not isinstance(x, (np.ndarray, jax.Array)):
        return x
    if x.size < FOLD_LIMIT:
        return x
    return jax.lax.optimization_barrier(jnp.asarray(x))


class _Entry:
    def __init__(self, exe, lowered, marker, optimised: bool, abstract=None, disk=None,
                 state=None):  # fmt: skip
        self.exe, self.lowered, self.marker, self.optimised = exe, lowered, marker, optimised
        self.abstract = abstract  # the arguments as shapes, to lower later (loaded from disk)
        self.disk = disk or {}  # tier -> file name in jaxshade._execcache (None: not kept)
        self.state = state  # what `TieredJit.state` saves beside this program
        self.environment = ""  # JAX's settings where it was called first (see `_optimise`)
        self.started = False
        self.untried = False  # loaded from disk and not yet run (see `TieredJit._run_loaded`)


class TieredJit:
    """`jax.jit(fun, static_argnums)` whose direct calls are compiled in tiers.

    Called with concrete arrays (not under `jit`, `grad` or `vmap`) it keys its
    executables by the static arguments and the dynamic ones' tree, shapes and dtypes,
    as `jax.jit` does; with tiers off, it is the plain `jax.jit`, and under a trace that
    `jit` or, if given, `traced(*args)` (the caller's choice of what to trace).

    Each executable it compiles is also kept whole on disk (`jaxshade._execcache`), and
    a later process loads it without tracing: the optimised one if it is there, else the
    quick one. `state`, if given, is a pair (get, put) of what the trace leaves beside
    the program that its caller needs (the checks' messages): `get(statics, dynamic)`,
    read right after this program's trace, is saved with the executable, and
    `put(statics, dynamic, value)` restores it on loading (`dynamic`: the list of the
    other arguments).
    """

    def __init__(self, fun, static_argnums: tuple[int, ...], traced=None, state=None):
        self.jit = jax.jit(fun, static_argnums=static_argnums)
        self.traced = traced
        self.static = frozenset(static_argnums)
        self.name = f"{fun.__module__}.{fun.__qualname__}"
        self.state = state
        self.entries: dict[Any, _Entry] = {}

    def __call__(self, *args):
        dyn = [a for i, a in enumerate(args) if i not in self.static]
        leaves, tree = jax.tree_util.tree_flatten(dyn)
        if any(isinstance(x, Tracer) for x in leaves):
            args = hide_constants(args, self.static)
            return self.jit(*args) if self.traced is None else self.traced(*args)
        if not enabled():
            return self.jit(*args)
        try:
            sig = tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) for x in leaves)
        except AttributeError:  # a Python number among the arguments: jit converts it
            return self.jit(*args)
        statics = tuple(a for i, a in enumerate(args) if i in self.static)
        key = (statics, tree, sig)
        entry = self.entries.get(key)
        if entry is None:
            entry = self.entries[key] = self._first(args, statics, dyn, tree, leaves)
        elif not entry.optimised and not entry.started:
            self._optimise_in_background(entry)
        if entry.untried:
            return self._run_loaded(key, entry, args, statics, dyn, tree, leaves)
        return entry.exe(*dyn)

    def _run_loaded(self, key, entry: _Entry, args, statics, dyn, tree, leaves):
        """The first call of an executable loaded from disk. One that does not run (an
        XLA runtime error: a file that deserializes but is not whole) is removed, and the
        draw compiled here instead."""
        try:
            out = entry.exe(*dyn)
        except jax.errors.JaxRuntimeError:
            for digest in entry.disk.values():
                if digest is not None:
                    execcache.discard(digest)
            COUNTS["discarded"] += 1
            fresh = self._first_entry(args, statics, dyn, tree, leaves,
                                      dict.fromkeys(entry.disk))  # fmt: skip
            fresh.environment = entry.environment
            self.entries[key] = fresh
            return fresh.exe(*dyn)
        entry.untried = False
        return out

    def _first(self, args, statics, dyn, tree, leaves) -> _Entry:
        tiers = {"optimised": OPTIMISED_OPTIONS, "quick": QUICK_OPTIONS}
        env, disk = "", dict.fromkeys(tiers)
        if execcache.directory() is not None:
            env, disk = execcache.keys(self.name, statics, tree, leaves, tiers)
        entry = self._first_entry(args, statics, dyn, tree, leaves, disk)
        entry.environment = env
        return entry

    def _first_entry(self, args, statics, dyn, tree, leaves, disk) -> _Entry:
        for tier in disk:  # kept whole by an earlier process: no trace at all
            digest = disk[tier]
            found = execcache.load(digest) if digest is not None else None
            if found is not None:
                exe, state = found
                if self.state is not None:
                    self.state[1](statics, dyn, state)
                COUNTS["loaded"] += 1
                abstract = None if tier == "optimised" else self._abstract(args, tree, leaves)
                entry = _Entry(exe, None, None, tier == "optimised", abstract, disk, state)
                entry.untried = True
                return entry
        lowered = self.jit.lower(*args)
        state = self.state[0](statics, dyn) if self.state is not None else None  # this trace's
        marker = _marker(lowered)
        if marker is not None and os.path.exists(marker):  # a cache hit: load it
            COUNTS["optimised"] += 1
            exe, fresh = _compile(lowered, OPTIMISED_OPTIONS)
            if fresh:
                self._save(disk["optimised"], exe, state)
            return _Entry(exe, None, marker, True, None, disk, state)
        COUNTS["quick"] += 1
        exe, fresh = _compile(lowered, QUICK_OPTIONS)
        if fresh:
            self._save(disk["quick"], exe, state)
        return _Entry(exe, lowered, marker, False, None, disk, state)

    def _abstract(self, args, tree, leaves) -> tuple:
        """`args` with the dynamic arrays replaced by their shapes (for a later `lower`)."""
        shapes = [
            jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=getattr(x, "weak_type", False))
            for x in leaves
        ]
        dyn = iter(jax.tree_util.tree_unflatten(tree, shapes))
        return tuple(a if i in self.static else next(dyn) for i, a in enumerate(args))

    def _save(self, digest: str | None, exe, state) -> None:
        """Write `exe` and `state` to the disk cache in a background thread (waited for at
        exit)."""
        if digest is None:
            return

        def run():
            if execcache.save(digest, exe, state):
                COUNTS["saved"] += 1

        _start(run, "jaxshade-save")

    def _optimise_in_background(self, entry: _Entry) -> None:
        entry.started = True
        lowered, abstract = entry.lowered, entry.abstract

        def run():
            nonlocal lowered
            if lowered is None:  # loaded from disk, never traced here
                # Traced in this thread, which sees JAX's global settings only: where the
                # caller's differ (a `with jax.enable_x64():` ...), keep the quick one.
                if abstract is None or execcache.environment() != entry.environment:
                    return
                lowered = self.jit.lower(*abstract)
                entry.marker = _marker(lowered)
            exe, fresh = _compile(lowered, OPTIMISED_OPTIONS)
            entry.exe, entry.optimised, entry.lowered, entry.abstract = exe, True, None, None
            entry.untried = False
            COUNTS["background"] += 1
            digest = entry.disk.get("optimised")
            if fresh and digest is not None and execcache.save(digest, exe, entry.state):
                COUNTS["saved"] += 1
            if entry.marker is not None:
                try:
                    os.makedirs(os.path.dirname(entry.marker), exist_ok=True)
                    with open(entry.marker, "w") as f:
                        f.write("optimised executable in this cache\n")
                except OSError:  # an unwritable cache: the next process compiles again
                    pass

        _start(run, "jaxshade-optimise")


def _start(run, name: str) -> None:
    # Waited for at exit (`atexit`: XLA must not be compiling while the interpreter shuts
    # down), which also leaves the optimised executable in the cache.
    t = threading.Thread(target=run, name=name, daemon=True)
    with _LOCK:
        _PENDING.append(t)
    t.start()
