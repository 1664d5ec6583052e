"""Tiered compilation (jaxshade._tiered): a quick first compile, the optimised executable
built in the background from the second call on, the same images from both, a marker
that lets a later process load the optimised one, and the plain jit under a trace."""

import os

import jax
import numpy as np
import pytest
from shaders import Lambert

import jaxshade as js
from jaxshade import _render, _tiered


SIZE = (20, 16)
CAM = js.Camera.look_at(eye=(0.4, 0.5, 2.6))


@pytest.fixture
def tiers(monkeypatch, tmp_path):
    """Tiers on, a persistent cache of this test's own, a fresh tiered draw function."""
    monkeypatch.setenv("JAXSHADE_TIERED", "1")
    old_dir = jax.config.jax_compilation_cache_dir  # pyright: ignore[reportAttributeAccessIssue]
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    monkeypatch.setattr(_render, "_render_jit", _tiered.TieredJit(_render._render_impl, (0, 1, 2)))
    # The optimised tier with fusion emitters on whatever the process's XLA_FLAGS, so that
    # its executable really differs from the quick one.
    monkeypatch.setattr(_tiered, "OPTIMISED_OPTIONS", {"xla_cpu_use_fusion_emitters": True})
    yield tmp_path
    _tiered.wait()
    jax.config.update("jax_compilation_cache_dir", old_dir)


def close(a, b):
    """The same operations fused differently: equal to float32 round-off."""
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def _plain(shader, mesh, params, options=None):
    """The same draw through a plain `jax.jit` (the reference executable), compiled with
    the compiler `options` (None: the process's, as `jax.jit` does)."""
    args = _render.render_args(shader, mesh, CAM, SIZE, params, None, (0, 0, 0, 1), 0.0,
                               None, None, True)  # fmt: skip
    fn = jax.jit(_render._render_impl, static_argnums=(0, 1, 2))  # (image, flags)
    if options is None:
        return np.asarray(fn(*args)[0])
    exe = fn.lower(*args).compile(compiler_options=options)
    return np.asarray(exe(*[a for i, a in enumerate(args) if i > 2])[0])


def test_quick_then_optimised_same_images_no_retrace(tiers):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    counts, traces = dict(_tiered.COUNTS), _render.TRACES["render"]
    first = np.asarray(js.render(shader, mesh, CAM, SIZE))
    assert _tiered.COUNTS["quick"] == counts["quick"] + 1  # the first call: quick compile
    second = np.asarray(js.render(shader, mesh, CAM, SIZE, params={"ambient": 0.3}))
    _tiered.wait()
    assert _tiered.COUNTS["background"] == counts["background"] + 1  # optimised, once
    third = np.asarray(js.render(shader, mesh, CAM, SIZE, params={"ambient": 0.3}))
    close(second, third)  # quick and optimised agree
    assert not np.array_equal(first, third)  # the parameter is an input, traced once:
    assert _render.TRACES["render"] == traces + 1  # both tiers compile one lowering
    for _ in range(3):  # no further compile of either kind
        js.render(shader, mesh, CAM, SIZE, params={"ambient": 0.5})
    _tiered.wait()
    assert _tiered.COUNTS["quick"] == counts["quick"] + 1
    assert _tiered.COUNTS["background"] == counts["background"] + 1
    np.testing.assert_array_equal(first, _plain(shader, mesh, None, _tiered.QUICK_OPTIONS))
    close(third, _plain(shader, mesh, {"ambient": 0.3}))


def test_marker_loads_the_optimised_executable_directly(tiers):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    js.render(shader, mesh, CAM, SIZE)
    js.render(shader, mesh, CAM, SIZE)  # starts the optimising compile
    _tiered.wait()
    markers = os.listdir(tiers / "jaxshade-optimised")
    assert len(markers) == 1
    # A new process would start with an empty table of executables: a fresh TieredJit.
    _render._render_jit = _tiered.TieredJit(_render._render_impl, (0, 1, 2))
    counts = dict(_tiered.COUNTS)
    img = np.asarray(js.render(shader, mesh, CAM, SIZE))
    assert _tiered.COUNTS["optimised"] == counts["optimised"] + 1
    assert _tiered.COUNTS["quick"] == counts["quick"]
    close(img, _plain(shader, mesh, None))


def test_under_a_trace_and_when_off_it_is_the_plain_jit(tiers, monkeypatch):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    counts = dict(_tiered.COUNTS)

    def loss(a):
        return js.render(shader, mesh, CAM, SIZE, params={"ambient": a}).mean()

    g = jax.grad(loss)(0.2)
    assert np.isfinite(float(g)) and float(g) > 0  # brighter ambient, brighter image
    monkeypatch.setenv("JAXSHADE_TIERED", "0")
    js.render(shader, mesh, CAM, SIZE)
    js.render(shader, mesh, CAM, SIZE)
    assert _tiered.COUNTS == counts  # neither compiled through the tiers


_FLAG_PROBE = """
import os, sys
if sys.argv[1] == "late":
    import jax.numpy as jnp
    jnp.zeros(1).block_until_ready()  # JAX's backends start before jaxshade is imported
import jax, jax.numpy as jnp
import jaxshade
f = jax.jit(lambda x: jnp.sum(x * 2.0, axis=1))
hlo = f.lower(jnp.ones((4096, 3))).compile().as_text()
print(jaxshade._xlaflags.STATUS, "|", "ynn_fusion" in hlo)
"""


@pytest.mark.parametrize(
    "env, when, status, ynn",
    [({}, "early", "set", False), ({"JAXSHADE_XLA_FLAGS": "0"}, "early", "off", True),
     ({}, "late", "too late", True)],
)  # fmt: skip
def test_cpu_flag_turns_ynnpack_fusions_off_unless_asked_or_too_late(env, when, status, ynn):
    # jaxshade._xlaflags: importing jaxshade before JAX starts its backends hands no
    # reduction to YNNPACK (a process-wide XLA_FLAGS flag); off with JAXSHADE_XLA_FLAGS=0;
    # after the backends started it cannot, and says so (its own draws still compile
    # without them: `jaxshade._tiered` passes the option per compile).
    import subprocess
    import sys

    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXSHADE_XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", _FLAG_PROBE, when], env={**base, **env},
                         capture_output=True, text=True, timeout=120, check=True)  # fmt: skip
    got_status, got_ynn = out.stdout.strip().rsplit("|", 1)
    assert got_status.strip().startswith(status)
    assert got_ynn.strip() == str(ynn)
    assert "ynn_fusion_type" in str(_tiered.QUICK_OPTIONS) + str(_tiered.OPTIMISED_OPTIONS)


@pytest.mark.parametrize(
    "value, on",
    [("1", True), ("true", True), ("YES", True), ("0", False), ("false", False),
     ("No", False), ("", None), ("maybe", None)],
)  # fmt: skip
def test_every_jaxshade_switch_reads_its_value_the_same_way(monkeypatch, value, on):
    # JAXSHADE_TIERED (default on), JAXSHADE_NO_CACHE (default off) and the CLI's cache
    # all through `_xlaflags.switch`: "false" once turned the cache off (any value but
    # "0" did), and the command line kept it off for JAXSHADE_NO_CACHE=0.
    from jaxshade import _cache, _cli

    monkeypatch.setenv("JAXSHADE_TIERED", value)
    assert _tiered.enabled() is (True if on is None else on)  # CPU: tiers where not off
    monkeypatch.setenv("JAXSHADE_NO_CACHE", value)
    cache_on = True if on is None else not on
    assert _cache.wanted() is cache_on
    calls = []
    monkeypatch.setattr(_cache, "enable_compilation_cache", lambda *a: calls.append(a))
    assert _cli.main(["effects"]) == 0
    assert len(calls) == (1 if cache_on else 0)
