"""The process's heap, on Linux: keep freed memory for the next call (on by default).

XLA's CPU runtime allocates each call's temporaries as one block, with `malloc`, and
frees it when the call returns. By default JAX dispatches a large CPU program to a
worker thread of XLA's pool, and glibc gives a worker thread's block over 64 MB (the
size of a thread arena's heap), and any block over 32 MB, a fresh `mmap`, which it
`munmap`s on `free`: so every call page-faults its whole working set again, and the
kernel zeroes it page by page. Cel shading's `value_and_grad`, 1,280 triangles, 1024²,
on the 2-core benchmark machine: a 103 MB block, 25,390 minor page faults and 60-70 ms
of kernel time a call.

`apply()` runs when `jaxshade` is imported. With glibc it calls `mallopt` so that no
block is mapped (`M_MMAP_MAX` 0) and the heap keeps what is freed up to 2 GB
(`M_TRIM_THRESHOLD`), and it turns off JAX's asynchronous CPU dispatch
(`jax_cpu_enable_async_dispatch`), so that a program runs in the thread that calls it:
the main thread, whose heap (`brk`) has no size limit. A freed block is then reused by
the next call instead of faulted in again: that `value_and_grad` faults 0 pages a call
(BENCHMARKS.md has the frame times). A multi-device (sharded) program is dispatched as
before (JAX's switch applies to single-device programs). The heap settles in steps: a
small allocation can split the hole a call freed, so that the next call's block lands
past it and grows the heap (faulting its pages in) once more; with the earlier
one-arena form (below), a probe of two 16 MB temporaries (tests/test_heap.py) faulted
its block in on 4 to 9 of 48 calls, the last of them anywhere from the 6th call to the
48th; Lambert at 80k triangles, 1024² (one 33 MB block) faulted it in on 3 to 12 of 22
frames after its first two, in four processes.

The price: memory a call freed stays in the process (its resident size stays at its
peak; the peak itself does not change), as JAX's GPU allocator keeps device memory; and
a call returns when its result is computed (Python does not run ahead of the CPU).
An earlier form of this setting (opt-in) also put every thread on one arena
(`M_ARENA_MAX` 1); that made the compile-heavy start of a process 15-25% slower, as
XLA's compiler threads contended for the arena. Here the threads keep their arenas, and
compile times are unchanged (BENCHMARKS.md).

`JAXSHADE_HEAP=0` turns it off (glibc's defaults, asynchronous dispatch). It changes
nothing where `GLIBC_TUNABLES` sets a `glibc.malloc` tunable or a `MALLOC_*_` variable is
set (the user's choice is kept), or without glibc (macOS, Windows, musl). Where the user
sets `JAX_CPU_ENABLE_ASYNC_DISPATCH`, that is kept, and large programs then run on XLA's
threads (whose big blocks are still mapped per call: "partial"). It works fully when
jaxshade is imported before JAX's backends start (the first JAX computation): the
dispatch is fixed when the CPU backend is made. `STATUS` says which.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys


M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc's malloc.h
KEEP = 2**31 - 1  # bytes of freed heap top kept (mallopt takes an int)
_USER_VARS = ("MALLOC_ARENA_MAX", "MALLOC_MMAP_MAX_", "MALLOC_TRIM_THRESHOLD_",
              "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_")  # fmt: skip
_ASYNC_VAR = "JAX_CPU_ENABLE_ASYNC_DISPATCH"  # JAX's own switch: a user's value is kept
_JAX_FALSE = ("0", "false", "no", "off", "n", "f")  # what JAX reads as false
STATUS = "not applied yet"


def _glibc():
    """glibc's `mallopt`, or None where the C library is not glibc."""
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None


def apply() -> str:
    """Make the settings of the module docstring; returns and records what happened, in
    `STATUS`."""
    global STATUS
    from ._xlaflags import _backends_started, switch

    if not switch("JAXSHADE_HEAP", True):
        STATUS = "off: JAXSHADE_HEAP=0 (glibc's defaults, JAX's asynchronous CPU dispatch)"
    elif "glibc.malloc" in os.environ.get("GLIBC_TUNABLES", "") or any(
        v in os.environ for v in _USER_VARS
    ):
        STATUS = "kept: the environment sets glibc's malloc options"
    elif (mallopt := _glibc()) is None:
        STATUS = "unavailable: the C library is not glibc"
    elif not all(mallopt(opt, val) for opt, val in ((M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, KEEP))):
        STATUS = "unavailable: mallopt refused an option"
    elif os.environ.get(_ASYNC_VAR, "0").strip().lower() not in _JAX_FALSE:
        STATUS = f"partial: {_ASYNC_VAR} asks for asynchronous dispatch (kept)"
    elif _backends_started():
        STATUS = "partial: JAX's backends were started before jaxshade was imported"
    else:
        import jax  # the module only: its backends are made at the first computation

        jax.config.update("jax_cpu_enable_async_dispatch", False)
        STATUS = "set"
    return STATUS
