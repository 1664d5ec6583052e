"""Whole compiled draws on disk, so that a later process skips tracing them too.

JAX's persistent compilation cache skips XLA's compile, but a new process still traces
and lowers the draw to find its key: for the multi-pass effects that is most of a
second process's first call (explosion: 1.7 s of tracing and 0.95 s of lowering for a
0.3 s load). So the tiered draws (`jaxshade._tiered`) also keep each executable they
compile here, serialized whole (`jax.experimental.serialize_executable`), under a key
computed without tracing:

- the drawing function's name and the *static* arguments, written out by `stable`
  (which knows how `Program` and jaxshade's frozen dataclasses compare: equal keys
  only for statics that `jax.jit` would also treat as equal, so the same program);
- the dynamic arguments' tree, shapes, dtypes, weak types and devices;
- the source of every file of the jaxshade package, and the versions of the packages
  whose code is traced (jax, jaxlib, equinox, numpy);
- the backend (platform, its version, the devices), the CPU's model and feature flags,
  Python's version, `XLA_FLAGS`, JAX's configuration values that change a trace (as
  the calling thread sees them), and the compiler options of the tier.

A static argument `stable` does not know makes the draw uncached here (it is traced as
before). A file that cannot be read or loaded is ignored and replaced. Files neither
written nor loaded for 30 days (an older jaxshade's: every edit of its source is a new
key) are removed by the first write of a process. Files are
written whole (a temporary file renamed into place). It lives in the persistent
cache's directory (`jaxshade-exec/`): without one (`JAXSHADE_NO_CACHE=1` and no
directory of your own), or with JAX's cache turned off, nothing is kept.

Loading a serialized executable runs whatever it holds: like JAX's own cache, this
directory must be one only you write to.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import os
import pickle
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np


FORMAT = 1  # the payload's layout: a new value makes every older file a miss
MAX_AGE_DAYS = 30.0  # files neither written nor loaded for this long are removed (`prune`)
_PRUNED: list[int] = []  # `prune` has run in this process
_PACKAGES = ("jax", "jaxlib", "equinox", "numpy")
# JAX settings that only say where or whether to cache, log or report: not part of a key.
_NOT_KEYED = ("cache", "log_", "explain", "traceback", "source_url", "hlo_source", "pgle",
              "share_binary", "debug_leaked", "captured_constants")  # fmt: skip
_SOURCE: list[str] = []  # the package's source digest, computed once
_VERSIONS: list[tuple[str, str | None]] = []  # (package, version), read once
_CPU: list[str] = []  # the CPU's description, read once


class Unstable(TypeError):
    """A static argument with no stable text (its draw is not cached on disk)."""


def stable(obj: Any) -> str:
    """A text for `obj`, the same in every process, that two objects share only if they
    are equal (unequal texts for equal objects only cost a miss): type-tagged `repr`s of
    Python scalars and strings, NumPy values by dtype, shape and bytes, tuples, lists,
    dicts and frozensets element by element, a `Program` by its comparison key, and a
    frozen dataclass of jaxshade by the fields it compares. Anything else raises
    `Unstable`."""
    from ._compile import Program

    if obj is None or isinstance(obj, bool | int | float | complex | str | bytes):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, tuple | list):
        return f"{type(obj).__name__}(" + ",".join(stable(x) for x in obj) + ")"
    if isinstance(obj, dict):
        items = sorted((stable(k), stable(v)) for k, v in obj.items())
        return "dict(" + ",".join(f"{k}={v}" for k, v in items) + ")"
    if isinstance(obj, frozenset):
        return "frozenset(" + ",".join(sorted(stable(x) for x in obj)) + ")"
    if isinstance(obj, np.ndarray | np.generic):
        a = np.asarray(obj)
        return f"ndarray:{a.dtype.str}:{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}"
    if isinstance(obj, Program):  # compared by its key (the listing's sites are not in it)
        return "Program" + stable(obj.key)
    cls = type(obj)
    params = getattr(cls, "__dataclass_params__", None)
    if (
        params is not None
        and params.frozen
        and params.eq
        and cls.__module__.startswith("jaxshade.")
        and _generated_eq(cls)
    ):
        fields = [f for f in dataclasses.fields(obj) if f.compare]
        inner = ",".join(f"{f.name}={stable(getattr(obj, f.name))}" for f in fields)
        return f"{cls.__module__}.{cls.__qualname__}({inner})"
    raise Unstable(f"no stable text for a {cls.__module__}.{cls.__qualname__}")


def _generated_eq(cls: type) -> bool:
    """Whether `cls` compares with the `__eq__` `dataclasses` wrote (field by field), not
    one of its own (the generated one is compiled from a string)."""
    code = getattr(cls.__dict__.get("__eq__"), "__code__", None)
    return code is not None and code.co_filename == "<string>"


def _source_digest() -> str:
    if not _SOURCE:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
        _SOURCE.append(h.hexdigest())
    return _SOURCE[0]


def _versions() -> tuple:
    if not _VERSIONS:
        for name in _PACKAGES:
            try:
                _VERSIONS.append((name, importlib.metadata.version(name)))
            except importlib.metadata.PackageNotFoundError:
                _VERSIONS.append((name, None))
    return tuple(_VERSIONS)


def _cpu() -> str:
    """The host CPU's model and feature flags (Linux): code compiled for one CPU's
    instruction set must not be loaded on another's (a cache directory shared by
    machines)."""
    if not _CPU:
        try:
            with open("/proc/cpuinfo") as f:
                lines = [ln for ln in f if ln.startswith(("model name", "flags"))][:2]
            _CPU.append("".join(lines))
        except OSError:
            _CPU.append(platform.machine() + platform.processor())
    return _CPU[0]


def environment() -> str:
    """What a key takes from the process: package versions, the backend and its devices,
    the CPU, `XLA_FLAGS`, JAX's configuration (as this thread sees it)."""
    versions = _versions()
    backend = jax.devices()[0].client
    devices = tuple((d.id, d.platform, d.device_kind) for d in jax.devices())
    config = tuple(
        (name, repr(value))
        for name, value in sorted(jax.config.values.items())
        if not any(word in name for word in _NOT_KEYED)
    )
    return repr((versions, sys.version, backend.platform, backend.platform_version, devices,
                 _cpu(), os.environ.get("XLA_FLAGS", ""),
                 config))  # fmt: skip


def _placement(x: Any) -> Any:
    sharding = getattr(x, "sharding", None)
    if sharding is None or not getattr(x, "committed", False):
        return None
    return tuple(sorted(d.id for d in sharding.device_set))


def keys(
    name: str, statics: tuple, tree: Any, leaves: list, tiers: dict[str, dict]
) -> tuple[str, dict[str, str | None]]:
    """(the `environment()` used, {tier: the file name (a hex digest) of the draw's
    executable in that tier}); the names are None where no key can be made (`Unstable`
    statics, an unreadable source file...: the draw is traced as before).

    `name`: the drawing function's qualified name; `statics`: its static arguments;
    `tree`, `leaves`: the dynamic arguments flattened; `tiers`: {tier name: its compiler
    options}. The parts the tiers share are computed once."""
    try:
        env = environment()
        sig = tuple(
            (tuple(np.shape(x)), str(x.dtype), bool(getattr(x, "weak_type", False)),
             _placement(x))
            for x in leaves
        )  # fmt: skip
        common = (FORMAT, name, stable(statics), str(tree), sig, _source_digest(), env)
    except Exception:  # noqa: BLE001 - Unstable statics, an unreadable source file...: trace
        return "", dict.fromkeys(tiers)
    out: dict[str, str | None] = {}
    for tier, options in tiers.items():
        opts = sorted((k, repr(v)) for k, v in options.items())
        out[tier] = hashlib.sha256(repr((common, tier, opts)).encode()).hexdigest()
    return env, out


def directory() -> str | None:
    """`<persistent cache>/jaxshade-exec`, or None without a persistent cache (no
    directory, or JAX's cache turned off: `jax_enable_compilation_cache`)."""
    cache = getattr(jax.config, "jax_compilation_cache_dir", None)
    if not cache or not getattr(jax.config, "jax_enable_compilation_cache", True):
        return None
    if "://" in str(cache):  # a remote cache (gs://...): local files only here
        return None
    return os.path.join(cache, "jaxshade-exec")


def load(digest: str) -> tuple[Any, Any] | None:
    """(compiled executable, the state saved beside it) from the file `digest`, or None
    (no directory, no file, or one that does not load: it is then removed)."""
    folder = directory()
    if folder is None:
        return None
    path = os.path.join(folder, digest)
    try:
        with open(path, "rb") as f:
            payload = pickle.load(f)
    except FileNotFoundError:
        return None
    except Exception:  # noqa: BLE001 - a damaged or foreign file: compile instead
        _remove(path)
        return None
    try:
        from jax.experimental.serialize_executable import deserialize_and_load

        if payload["format"] != FORMAT:
            raise ValueError("another format")
        exe = deserialize_and_load(payload["exe"], payload["in_tree"], payload["out_tree"])
    except Exception:  # noqa: BLE001 - not loadable here: compile instead
        _remove(path)
        return None
    try:
        os.utime(path)  # in use: kept by `prune`
    except OSError:
        pass
    return exe, payload["state"]


def save(digest: str, compiled: Any, state: Any) -> bool:
    """Write `compiled` (a `jax.stages.Compiled`) and `state` (picklable) to the file
    `digest`, whole or not at all. False when it could not (no directory, an executable
    that does not serialize, an unwritable directory)."""
    folder = directory()
    if folder is None:
        return False
    try:
        from jax.experimental.serialize_executable import serialize

        exe, in_tree, out_tree = serialize(compiled)
        payload = {"format": FORMAT, "exe": exe, "in_tree": in_tree, "out_tree": out_tree,
                   "state": state}  # fmt: skip
        data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - e.g. an executable with constants: uncached
        return False
    try:
        os.makedirs(folder, exist_ok=True)
        if not _PRUNED:  # once a process, before its first write
            _PRUNED.append(prune(folder))
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, os.path.join(folder, digest))
        except BaseException:
            _remove(tmp)
            raise
    except OSError:
        return False
    return True


def prune(folder: str, max_age_days: float = MAX_AGE_DAYS) -> int:
    """Remove the files of `folder` not written or loaded for `max_age_days` (an older
    jaxshade's, an edited source's: their keys never come back), and temporary files a
    killed process left. Returns how many were removed."""
    now, removed = time.time(), 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for e in entries:
        try:
            mtime = e.stat().st_mtime
        except OSError:
            continue
        old = mtime < now - max_age_days * 86400.0
        stale_tmp = e.name.startswith(".tmp-") and mtime < now - 3600
        if e.is_file() and (old or stale_tmp):
            _remove(e.path)
            removed += 1
    return removed


def discard(digest: str) -> None:
    """Remove the file `digest` (an executable that loaded but did not run)."""
    folder = directory()
    if folder is not None:
        _remove(os.path.join(folder, digest))


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass
