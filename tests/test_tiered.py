"""Tiered compilation (jaxshade._tiered): a quick first compile, the optimised executable
built in the background from the second call on, the same images from both, executables
kept whole on disk that a later process loads without tracing (jaxshade._execcache), a
marker that lets it load the optimised one from JAX's cache otherwise, and the plain jit
under a trace."""

import os
import time

import jax
import numpy as np
import pytest
from shaders import Lambert

import jaxshade as js
from jaxshade import _checks, _execcache, _passes, _render, _tiered


SIZE = (20, 16)
CAM = js.Camera.look_at(eye=(0.4, 0.5, 2.6))


@pytest.fixture
def tiers(monkeypatch, tmp_path):
    """Tiers on, a persistent cache of this test's own, a fresh tiered draw function."""
    from jax._src import compilation_cache

    _tiered.wait()  # an earlier test's background compiles and saves: not into this one's
    monkeypatch.setenv("JAXSHADE_TIERED", "1")
    old_dir = jax.config.jax_compilation_cache_dir  # pyright: ignore[reportAttributeAccessIssue]
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    # JAX reads the directory once, at its first compile, and keeps whether it uses a
    # cache: dropped, so that its cache is this directory whatever ran before in the
    # process (a worker that had opened another one answered a compile from there, and
    # nothing was written here).
    compilation_cache.reset_cache()
    monkeypatch.setattr(_render, "_render_jit", _fresh_render_jit())
    monkeypatch.setattr(_passes, "_passes_jit", _fresh_passes_jit())
    # The optimised tier with fusion emitters on whatever the process's XLA_FLAGS, so that
    # its executable really differs from the quick one.
    monkeypatch.setattr(_tiered, "OPTIMISED_OPTIONS", {"xla_cpu_use_fusion_emitters": True})
    yield tmp_path
    _tiered.wait()
    jax.config.update("jax_compilation_cache_dir", old_dir)
    compilation_cache.reset_cache()


def _fresh_render_jit():
    """`render`'s tiered jit as a new process starts it: no executable in memory."""
    return _tiered.TieredJit(_render._render_impl, (0, 1, 2), state=_checks.MESSAGES)


def _fresh_passes_jit():
    return _tiered.TieredJit(_passes._passes_impl, (0, 1), state=_checks.MESSAGES)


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


def test_a_later_process_loads_the_whole_draw_without_tracing(tiers):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    first = np.asarray(js.render(shader, mesh, CAM, SIZE))
    _tiered.wait()  # the quick executable is written in the background
    [name] = os.listdir(tiers / "jaxshade-exec")
    month = time.time() - 31 * 86400
    os.utime(tiers / "jaxshade-exec" / name, (month, month))
    # A new process starts with an empty table of executables: a fresh TieredJit.
    _render._render_jit = _fresh_render_jit()
    counts, traces = dict(_tiered.COUNTS), _render.TRACES["render"]
    again = np.asarray(js.render(shader, mesh, CAM, SIZE))
    assert _tiered.COUNTS["loaded"] == counts["loaded"] + 1
    assert _render.TRACES["render"] == traces  # not traced, not compiled
    assert _tiered.COUNTS["quick"] == counts["quick"]
    assert _tiered.COUNTS["optimised"] == counts["optimised"]
    np.testing.assert_array_equal(again, first)  # the same (quick) executable
    assert os.path.getmtime(tiers / "jaxshade-exec" / name) > month + 86400  # used: kept
    lit = np.asarray(js.render(shader, mesh, CAM, SIZE, params={"ambient": 0.4}))
    _tiered.wait()  # its second call optimises it: lowered from the arguments' shapes
    assert _tiered.COUNTS["background"] == counts["background"] + 1
    assert len(os.listdir(tiers / "jaxshade-exec")) == 2  # the optimised one beside it
    _render._render_jit = _fresh_render_jit()  # a third process: the optimised one
    brighter = np.asarray(js.render(shader, mesh, CAM, SIZE, params={"ambient": 0.4}))
    assert _tiered.COUNTS["loaded"] == counts["loaded"] + 2
    close(brighter, lit)
    close(brighter, _plain(shader, mesh, {"ambient": 0.4}))
    assert not np.allclose(brighter, first)  # the parameter is still an input


_SECOND = """
import json, sys
import numpy as np
import jaxshade as js
from jaxshade import _render, _tiered
sys.path.insert(0, sys.argv[1])
from shaders import Lambert
cam = js.Camera.look_at(eye=(0.4, 0.5, 2.6))
img = np.asarray(js.render(Lambert(), js.meshes.icosphere(1), cam, (12, 10)))
_tiered.wait()  # the executable is written in the background (and at exit)
print(json.dumps({"counts": _tiered.COUNTS, "traces": _render.TRACES["render"],
                  "image": img.tolist()}))
"""


def _in_a_new_process(cache_dir, **env_vars) -> dict:
    """`_SECOND` run in a fresh Python process with tiers on and the persistent cache in
    `cache_dir`: its counts, its trace count and its image."""
    import json
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAXSHADE_NO_CACHE"}
    env.update(JAXSHADE_TIERED="1", JAX_COMPILATION_CACHE_DIR=str(cache_dir), JAX_PLATFORMS="cpu",
               **env_vars)  # fmt: skip
    out = subprocess.run([sys.executable, "-c", _SECOND, os.path.dirname(__file__)],
                         env=env, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_python_process_renders_without_tracing(tmp_path):
    # The same render in two fresh processes sharing a new cache: the first traces,
    # compiles and keeps the executable; the second loads it and traces nothing (the key
    # is the same in another process: no addresses, no hash seeds in it).
    first, second = _in_a_new_process(tmp_path), _in_a_new_process(tmp_path)
    assert first["traces"] == 1 and first["counts"]["quick"] == 1
    assert first["counts"]["saved"] == 1  # the quick executable, kept
    assert second["traces"] == 0 and second["counts"]["loaded"] == 1, (first["counts"], second)
    assert second["counts"]["quick"] == second["counts"]["optimised"] == 0
    np.testing.assert_array_equal(second["image"], first["image"])
    assert np.asarray(first["image"])[..., 0].std() > 0.05  # a lit sphere, not a blank


def test_an_executable_from_jax_s_own_cache_is_not_kept(tmp_path):
    # An executable that JAX's persistent cache supplied does not serialize whole: loaded
    # in a later process, it fails on its first call ("Function ... not found"). Two
    # processes share one cache, JAX's cache keeping every compile: the first compiles
    # and keeps the draw; with jaxshade's files removed, the second gets it from JAX's
    # cache, renders the same image and keeps nothing.
    import shutil

    def run():  # JAX's own cache keeps every compile
        return _in_a_new_process(tmp_path, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")

    exe_dir = tmp_path / "jaxshade-exec"
    first = run()
    assert first["counts"]["saved"] == 1 and first["counts"]["from_jax"] == 0
    shutil.rmtree(exe_dir)
    second = run()
    assert second["counts"]["from_jax"] == 1 and second["counts"]["saved"] == 0
    assert not exe_dir.exists() or not os.listdir(exe_dir)
    np.testing.assert_array_equal(second["image"], first["image"])


def test_a_loaded_executable_that_does_not_run_is_compiled_again(tiers, monkeypatch):
    # A file that loads but whose executable fails on its first call (as one that JAX's
    # own cache had supplied did: "Function ... not found") is removed, and the draw is
    # compiled again in the process, with the same image.
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    first = np.asarray(js.render(shader, mesh, CAM, SIZE))
    _tiered.wait()
    (name,) = os.listdir(tiers / "jaxshade-exec")
    monkeypatch.setattr(_render, "_render_jit", _fresh_render_jit())  # a new process
    load = _execcache.load

    def broken(*args):
        raise jax.errors.JaxRuntimeError("NOT_FOUND: Function wrapped_iota not found")

    def loads_broken(digest):
        found = load(digest)
        return None if found is None else (broken, found[1])

    monkeypatch.setattr(_execcache, "load", loads_broken)
    counts = dict(_tiered.COUNTS)
    again = np.asarray(js.render(shader, mesh, CAM, SIZE))
    assert _tiered.COUNTS["loaded"] == counts["loaded"] + 1
    assert _tiered.COUNTS["discarded"] == counts["discarded"] + 1
    assert _tiered.COUNTS["quick"] == counts["quick"] + 1  # compiled here instead
    assert name not in os.listdir(tiers / "jaxshade-exec")  # the file that did not run
    np.testing.assert_array_equal(again, first)  # the same quick compile
    # Its second call may meet the optimised executable, done in the background: equal to
    # round-off (`close`).
    close(np.asarray(js.render(shader, mesh, CAM, SIZE)), first)


def test_a_loaded_draw_still_raises_its_checks(tiers, monkeypatch):
    # The checks' messages are recorded while the program is traced (jaxshade._checks);
    # a program loaded from disk is not, so they are saved beside it.
    from test_composite import soup
    from test_states import VCOLOR

    mesh, *_ = soup(40, seed=5)
    p = js.Pass(VCOLOR, mesh, blending="additive", depth_write=False, antialias=False,
                max_fragments=16)  # fmt: skip
    saved = _tiered.COUNTS["saved"]
    with pytest.raises(RuntimeError, match=r"more than max_fragments=16 fragments"):
        js.render_passes([p], (21, 15))
    _tiered.wait()
    assert _tiered.COUNTS["saved"] == saved + 1  # the quick executable, with its messages
    _passes._passes_jit = _fresh_passes_jit()
    monkeypatch.setattr(_checks, "_MESSAGES", {})  # a new process: nothing traced
    counts = dict(_tiered.COUNTS)
    with pytest.raises(RuntimeError, match=r"more than max_fragments=16 fragments"):
        js.render_passes([p], (21, 15))
    assert _tiered.COUNTS["loaded"] == counts["loaded"] + 1


def test_check_messages_belong_to_the_shapes_they_were_traced_for():
    # What a check says depends on the arguments' shapes (a budget's pair count), so the
    # messages are recorded per statics and shapes: a later trace of other shapes must not
    # replace those of the program being called, nor a program loaded from disk.
    def body(n, x):
        return _checks.error_if(x * 2.0, x.sum() > 100.0, f"{x.shape[0]} values over 100")

    fn = jax.jit(lambda n, x: _checks.outputs_of((n,), body, n, x), static_argnums=0)
    small, large = np.full(2, 60.0, np.float32), np.full(3, 60.0, np.float32)
    out_s, flags_s = fn("k", small)
    out_l, flags_l = fn("k", large)
    with pytest.raises(RuntimeError, match="^2 values over 100"):
        _checks.raise_for(("k",), out_s, flags_s, (small,))
    with pytest.raises(RuntimeError, match="^3 values over 100"):
        _checks.raise_for(("k",), out_l, flags_l, (large,))
    with pytest.raises(RuntimeError, match="internal error"):  # never silently unchecked
        _checks.check(out_s, flags_s, ())


def test_a_damaged_file_is_compiled_again_and_a_cache_turned_off_is_not_read(tiers):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    first = np.asarray(js.render(shader, mesh, CAM, SIZE))
    _tiered.wait()
    [name] = os.listdir(tiers / "jaxshade-exec")
    (tiers / "jaxshade-exec" / name).write_bytes(b"not an executable")
    _render._render_jit = _fresh_render_jit()
    counts = dict(_tiered.COUNTS)
    np.testing.assert_array_equal(np.asarray(js.render(shader, mesh, CAM, SIZE)), first)
    assert _tiered.COUNTS["quick"] == counts["quick"] + 1  # compiled again...
    _tiered.wait()
    assert _execcache.load(name) is not None  # ...and written whole again
    assert not [f for f in os.listdir(tiers / "jaxshade-exec") if f.startswith(".tmp")]
    # JAX's cache turned off (what `jaxshade bench` does, so that its first calls are
    # real compiles): the file is there but neither read nor written.
    was_on = jax.config.jax_enable_compilation_cache  # pyright: ignore[reportAttributeAccessIssue]
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        _render._render_jit = _fresh_render_jit()
        counts = dict(_tiered.COUNTS)
        js.render(shader, mesh, CAM, SIZE)
        _tiered.wait()
        assert _tiered.COUNTS["quick"] == counts["quick"] + 1
        assert _tiered.COUNTS["loaded"] == counts["loaded"]
        assert _tiered.COUNTS["saved"] == counts["saved"]
    finally:
        jax.config.update("jax_enable_compilation_cache", was_on)
    jax.config.update("jax_compilation_cache_dir", None)
    assert _execcache.directory() is None  # no persistent cache: no directory either


def test_files_unused_for_a_month_are_pruned(tmp_path):
    # Every edit of jaxshade's source makes new keys: the old files would stay forever.
    # Loading a file marks it used (its time), so only files nothing loads grow old.
    old, used, fresh, tmp = (tmp_path / n for n in ("old", "used", "fresh", ".tmp-x"))
    for f in (old, used, fresh, tmp):
        f.write_bytes(b"x")
    month = time.time() - 31 * 86400
    for f in (old, used, tmp):
        os.utime(f, (month, month))
    os.utime(used)  # what `load` does to a file it loads
    assert _execcache.prune(str(tmp_path)) == 2
    assert sorted(os.listdir(tmp_path)) == ["fresh", "used"]


def test_the_disk_key_changes_with_what_the_program_depends_on(monkeypatch):
    # Without pixels: equal statics give one text, any difference that `jax.jit` would
    # see gives another; unknown statics are not cached at all.
    a = _render.render_args(Lambert(), js.meshes.icosphere(1), CAM, SIZE, None, None,
                            (0, 0, 0, 1), 0.0, None, None, True)  # fmt: skip
    b = _render.render_args(Lambert(), js.meshes.icosphere(1), CAM, SIZE, None, None,
                            (0, 0, 0, 1), 0.0, None, None, False)  # fmt: skip
    leaves, tree = jax.tree_util.tree_flatten(list(a[3:]))

    def key(statics, leaves=leaves, options=None):
        return _execcache.keys("f", statics, tree, leaves, {"quick": options or {"o": 1}})[1][
            "quick"
        ]

    base = key(a[:3])
    assert base == key(a[:3]) and base is not None  # a new shader instance: the same key
    assert key(b[:3]) != base  # other render states (antialias off)
    assert key((a[0], (12, 12), a[2])) != base  # another size
    assert key(a[:3], leaves=[np.zeros((1,) + np.shape(x), np.float32) for x in leaves]) != base
    assert key(a[:3], options={"o": 2}) != base  # the other tier's compiler options
    weak, strong = jax.numpy.asarray(1.0), jax.numpy.asarray(np.float32(1.0))
    assert key(a[:3], leaves=[weak]) != key(a[:3], leaves=[strong])  # weak types
    assert key(a[:3], leaves=[np.zeros(2, np.float32)]) != key(a[:3], leaves=[np.zeros(2)])
    assert key(a[:3] + (object(),)) is None  # no stable text: not kept on disk
    monkeypatch.setattr(_execcache, "_SOURCE", ["another version of jaxshade"])
    assert key(a[:3]) != base
    assert _execcache.stable(1) != _execcache.stable(1.0) != _execcache.stable("1")


def test_marker_loads_the_optimised_executable_directly(tiers):
    shader, mesh = Lambert(), js.meshes.icosphere(1)
    js.render(shader, mesh, CAM, SIZE)
    js.render(shader, mesh, CAM, SIZE)  # starts the optimising compile
    _tiered.wait()
    markers = os.listdir(tiers / "jaxshade-optimised")
    assert len(markers) == 1
    # Without the executables kept whole (statics with no stable text), a new process
    # traces the draw and loads the optimised executable from JAX's cache.
    for name in os.listdir(tiers / "jaxshade-exec"):
        os.remove(tiers / "jaxshade-exec" / name)
    _render._render_jit = _fresh_render_jit()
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


def test_a_large_mesh_closed_over_by_a_jit_is_not_folded_by_xla():
    # A mesh that a jitted function closes over is a constant of its program; XLA would
    # evaluate the vertex stage and the rasterizer's set-up from it at compile time
    # (Lambert's value_and_grad at 81,920 triangles compiled in 18 s instead of 7).
    # `hide_constants` passes such arrays through an optimization barrier: the compiled
    # program holds the mesh's arrays as they are, and nothing computed from them.
    import re

    import jax.numpy as jnp

    mesh = js.meshes.icosphere(5)  # 10,242 vertices: over FOLD_LIMIT elements
    assert mesh.positions.size >= _tiered.FOLD_LIMIT
    cam = js.Camera.look_at(eye=(0.0, 0.0, 3.0))
    f = jax.jit(lambda light: js.render(Lambert(), mesh, cam, (16, 16),
                                        params={"light direction": light}))  # fmt: skip
    text = f.lower(jnp.array([1.0, -1.0, -1.0])).compile().as_text()
    shapes = set()
    for dtype, dims in re.findall(r"= (\w+)\[([\d,]+)\]\{[^}]*\} constant\(", text):
        n = [int(d) for d in dims.split(",")]
        if np.prod(n) >= _tiered.FOLD_LIMIT:
            shapes.add((dtype, n[-1]))
    # The (padded) positions and normals, 3 floats a vertex, and the triangles, 3
    # indices: no clip positions (4 a vertex) nor set-up tables.
    assert shapes == {("f32", 3), ("s32", 3)}, shapes
