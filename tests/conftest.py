"""Shared test configuration: CPU-sized scenes and a few tiny shaders."""

import gc
import os
import sys

import pytest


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

# No persistent XLA cache for the run as a whole: it wrote every executable (compressed),
# which cost 8-10% on two compile-bound files run alone (test_states and test_antialias),
# for 2-9 s of programs that two files happened to share; over the whole suite the
# difference was within the machine's noise (2026-12-25). The tests that need one (an
# executable must reach it) take the `xla_cache` fixture.


@pytest.fixture
def xla_cache(tmp_path):
    """JAX's persistent compilation cache on, in a directory of the test's own, for every
    compile however quick or small; off again (and JAX's cache object dropped) after."""
    import jax
    from jax._src import compilation_cache

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")  # fmt: skip
    old = {n: getattr(jax.config, n) for n in names}
    compilation_cache.reset_cache()
    for n, v in zip(names, (str(tmp_path / "xla"), 0.0, 0), strict=True):
        jax.config.update(n, v)
    yield tmp_path / "xla"
    for n, v in old.items():
        jax.config.update(n, v)
    compilation_cache.reset_cache()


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


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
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
