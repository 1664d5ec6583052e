"""The one XLA flag jaxshade sets for JAX's CPU backend: no YNNPACK fusions.

XLA's CPU backend (jax 0.10) hands small reductions to YNNPACK (`ynn_fusion` thunks).
A fragment stage is per-pixel arithmetic batched over 16,384 pixels with 3-, 4- and
12-element reductions inside (interpolation, dot products and the reverse pass's sums
over a triangle's vertices), and there those library calls cost several times XLA's own
loops: cel shading's `value_and_grad` at 20,480 triangles, 512², 336 -> 124 ms, Lambert's
forward 27.7 -> 18.9 ms (one core of the 2-core benchmark machine, interleaved with
llvmpipe; BENCHMARKS.md). Nothing else changes: the same operations, in XLA's loops.

`apply()` runs when `jaxshade` is imported: it appends `--xla_cpu_experimental_ynn_fusion_type=`
(no fusion type handed to YNNPACK) to `XLA_FLAGS` unless

- `JAXSHADE_XLA_FLAGS=0` (leave XLA's defaults alone), or
- `XLA_FLAGS` already sets that flag (the user's value is kept), or
- JAX's backends are already running (a flag set then would be ignored).

In the last case jaxshade's own draws still compile with the option (`COMPILER_OPTIONS`,
passed per compile by `jaxshade._tiered`); the user's own `jax.jit` of a render does not.
`STATUS` says which case applied.
"""

from __future__ import annotations

import os
from typing import Any


FLAG = "--xla_cpu_experimental_ynn_fusion_type="
COMPILER_OPTIONS: dict[str, Any] = {"xla_cpu_experimental_ynn_fusion_type": ""}
STATUS = "not applied yet"


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX without that module: assume not started
        return False
    return bool(xla_bridge.backends_are_initialized())


def switch(name: str, default: bool) -> bool:
    """The on/off environment variable `name`: "0", "false", "no" are off, "1", "true",
    "yes" on (any case), unset or anything else `default`."""
    value = os.environ.get(name, "").strip().lower()
    if value in ("0", "false", "no"):
        return False
    return True if value in ("1", "true", "yes") else default


def apply() -> str:
    """Add `FLAG` to `XLA_FLAGS` (see the module docstring); returns and records why or
    why not, in `STATUS`."""
    global STATUS
    flags = os.environ.get("XLA_FLAGS", "")
    if not switch("JAXSHADE_XLA_FLAGS", True):
        STATUS = "off: JAXSHADE_XLA_FLAGS=0"
    elif "xla_cpu_experimental_ynn_fusion_type" in flags:
        STATUS = "kept: XLA_FLAGS already sets xla_cpu_experimental_ynn_fusion_type"
    elif _backends_started():
        STATUS = "too late: JAX's backends were started before jaxshade was imported"
    else:
        os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
        STATUS = "set"
    return STATUS
