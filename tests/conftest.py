"""Shared test configuration: CPU-sized scenes and a few tiny shaders."""

import os
import sys


sys.path.insert(0, os.path.dirname(__file__))  # tests/reference.py, tests/gl_reference.py
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAXSHADE_NO_CACHE", "1")  # tests stay hermetic: no on-disk XLA cache
# Tests are compile-bound (tiny images, many distinct draws): XLA's CPU backend at LLVM
# optimisation level 0 compiles about twice as fast. It changes speed, not values (no
# fast-math either way), and the benchmarks run at the default level.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    os.environ["XLA_FLAGS"] = flags.strip()
