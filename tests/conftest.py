"""Shared test configuration: CPU-sized scenes and a few tiny shaders."""

import gc
import os
import sys


sys.path.insert(0, os.path.dirname(__file__))  # tests/reference.py, tests/gl_reference.py
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAXSHADE_NO_CACHE", "1")  # tests stay hermetic: no on-disk XLA cache
# One compile per draw: tiered compilation (jaxshade._tiered) compiles a draw called
# again a second time, optimised, in the background; test_tiered turns it on itself.
os.environ.setdefault("JAXSHADE_TIERED", "0")
# Tests are compile-bound (tiny images, many distinct draws): XLA's CPU backend at LLVM
# optimisation level 0 compiles about twice as fast. It changes speed, not values (no
# fast-math either way), and the benchmarks run at the default level.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    os.environ["XLA_FLAGS"] = flags.strip()
# And without XLA's CPU fusion emitters (the quick tier of `jaxshade._tiered`): about 40%
# less compile time. Two different programs (sharded and not, a selector and per-node
# draws) then agree to ~1e-5 rather than bit for bit, so the tests comparing programs
# compare at 1e-4, far below what a wrong view, shard or node changes (> 0.05).
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false"
    os.environ["XLA_FLAGS"] = flags.strip()

# One XLA compilation cache per test run, shared by its processes: the xdist workers and
# the subprocesses tests start inherit it through the environment (JAX reads these
# variables when it is imported). Under `--dist loadfile` two files that draw the same
# program (an effect at 24 x 24 in test_cli's demo, test_effects_seed2 and test_glsl) may
# land on different workers; the second then loads the executable instead of compiling
# it again. It starts empty and is removed when the run ends (by the process that made it:
# the controller, or the only process without xdist), so runs stay hermetic.
if "JAXSHADE_TEST_XLA_CACHE" not in os.environ:
    import atexit
    import shutil
    import tempfile

    _cache = tempfile.mkdtemp(prefix="jaxshade-tests-xla-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAXSHADE_TEST_XLA_CACHE"] = _cache
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # eager ops too
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
if "jax" in sys.modules and os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # imported first
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# The files of 8 s or more, longest first (measured 2026-12-24; the others keep their
# order after them): `--dist loadfile` hands a worker one file at a time, so a long file
# started last would keep one worker busy while the other has finished. Order within a
# file is unchanged.
LONGEST_FIRST = (
    "test_gradients.py",
    "test_fit.py",
    "test_shard.py",
    "test_render.py",
    "test_lab_browser.py",
    "test_lab_waves_browser.py",
    "test_states.py",
    "test_examples.py",
    "test_antialias.py",
    "test_effects_seed2.py",
    "test_fit_starts.py",
    "test_composite.py",
    "test_heap.py",
    "test_lab.py",
    "test_fit_scene.py",
    "test_share.py",
    "test_glsl.py",
    "test_rasterize.py",
    "test_fit_success.py",
    "test_tiered.py",
    "test_effects.py",
    "test_lm.py",
    "test_fit_callback.py",
    "test_meshio.py",
    "test_texture.py",
    "test_gl_default.py",
    "test_shaderfile.py",
)


# Files that draw what longer files compile (the demo's 12 effects at 24 x 24, also in
# test_effects_seed2 and test_glsl): run last, they load those programs from the run's
# cache instead of compiling them at the same time on the other worker (measured
# 2026-12-25: both workers compiled 4 multi-pass programs, 8.7 s, twice).
LAST = ("test_cli.py",)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    rank.update({name: len(LONGEST_FIRST) + 1 + i for i, name in enumerate(LAST)})
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))


# Python's cyclic garbage collector, tuned for a process that traces thousands of
# programs: each trace allocates hundreds of thousands of short-lived objects, so with
# the default thresholds (700, 10, 10) tests/test_render.py ran 1,720 young and 14 full
# collections, 3.4 s of its 55 s, the full ones scanning the whole imported heap (JAX,
# SciPy, jaxshade: about 200 ms each). Collected less often (cycles are still
# collected), and with the heap that exists once the tests are imported moved out of
# the collector's sight (`gc.freeze`), it took 1.0-1.2 s.
gc.set_threshold(50_000, 20, 100)


def pytest_collection_finish(session):
    gc.collect()
    gc.freeze()  # what collection imported lives until the end
