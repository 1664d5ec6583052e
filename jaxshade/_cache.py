"""Opt-in persistent compilation cache (XLA executables kept on disk between runs)."""

from __future__ import annotations

import os


def default_cache_dir() -> str:
    """`$JAXSHADE_CACHE_DIR`, else `$XDG_CACHE_HOME/jaxshade/xla` (~/.cache/jaxshade/xla)."""
    env = os.environ.get("JAXSHADE_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxshade", "xla")


def enable_compilation_cache(path: str | None = None, min_compile_seconds: float = 0.5) -> str:
    """Keep compiled draws on disk, so a later process skips their compilation.

    A global JAX setting (`jax_compilation_cache_dir`); the `jaxshade` command line turns
    it on (set `JAXSHADE_NO_CACHE=1` to prevent that). Returns the directory used.
    """
    import jax

    path = path or default_cache_dir()
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    return path
