"""`jaxshade bench`: compile time, steady state, gradients and memory, beside OpenGL.

What is measured (see benchmarks/README.md for how to read the output):

* **The table.** A standard scene, an icosphere of 1,280 / 20,480 / 81,920 triangles
  (`meshes.icosphere(3 / 5 / 6)`) filling about 60% of a square viewport (the camera
  distance is derived analytically and the coverage measured with `rasterize`), at 256²,
  512² and 1024², shaded by (a) `Lambert`, per-pixel Lambert written in the DSL, and (b)
  the `cel-shading` effect. Each cell runs in a FRESH Python process (so cells cannot
  pollute each other's memory or caches, and jax's persistent compilation cache is off):

  - *first call*: the first `render` in the process (graph build + trace + XLA compile +
    one frame), a real cold compile;
  - *forward*: one `render` frame, `block_until_ready`;
  - *value_and_grad*: of the mean squared difference to a fixed target image, with
    respect to every parameter of the effect (one jit);
  - *jacfwd*: of the image with respect to 3 parameters (Lambert: the light direction;
    cel: thickness, ambient and the light's x component);
  - *llvmpipe*: the same mesh, camera and Lambert shading in GLSL through moderngl on
    Mesa's llvmpipe (`benchmarks/gl_lambert.py`), draw + `fbo.read` of the float32 RGBA
    buffer;
  - *peak RSS* (`ru_maxrss`) of the process after the jaxshade work, before OpenGL
    starts.

  After warm-up, the forward, value_and_grad, jacfwd and llvmpipe frames are timed in
  interleaved rounds (the order rotates every round), so that machine noise hits them
  alike. Times are medians over the rounds; ratios (jaxshade/llvmpipe, vg/forward,
  jacfwd/forward) are medians of the per-round ratios, i.e. of measurements taken seconds
  apart in the same process.

* **Batch**: 8 views in one batch against 8 sequential `render` calls (512², 20,480
  triangles), interleaved: `jax.vmap` over cameras and over a parameter (Lambert), over
  time (waves), `render_batch` over cameras and times (the batched path of `fit`'s
  sharded views and `animate`), and a `vmap` of `value_and_grad` over cameras.
* **First call of every registered effect** at 512²: `FIRST_CALL_SAMPLES` fresh
  processes each, interleaved across effects; the table and the targets take the median.
  Then a **second process**: two more processes per effect sharing a new persistent
  cache, the first rendering a few frames (as a loop would), the second's first call
  timed: what a user pays the next time a script runs.
* **Linearity**: time(2T)/time(T) at fixed resolution (per doubling, from the 16x and 4x
  steps of the table: (t2/t1) ** (log 2 / log(T2/T1))) and time(4P)/time(P) at fixed
  triangle count, from the forward column.
* **Adversarial scenes**, each first checked against the NumPy reference rasterizer
  (`tests/reference.py`) at 32x32 (tri_id equal everywhere except at pixels the
  reference flags as z-fighting or, for the near-plane scene, within 1/8 pixel of an edge,
  and the distinct visible triangle ids counted on both sides), then timed at 512² beside
  the standard 20k scene's rasterization in the same process: one triangle covering the
  screen, 1M sub-pixel triangles, 100k triangles inside one 4x4-pixel tile, and a close-up
  whose near plane cuts most triangles of a bumpy wall.

`main(quick, out, sizes, markdown)` is what `jaxshade bench` and `benchmarks/run.py` call.
The per-cell work runs in subprocesses started as
`python -m jaxshade._bench --worker KIND --spec JSON --result PATH`.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import functools
import importlib.util
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np


# --------------------------------------------------------------------------------------
# Configuration

TRIANGLES = {1280: 3, 20480: 5, 81920: 6}  # triangle count -> icosphere subdivisions
FULL_SIZES = (256, 512, 1024)
QUICK_SIZES = (256, 512)
FULL_TRIANGLES = (1280, 20480, 81920)
QUICK_TRIANGLES = (1280, 20480)
COVERAGE = 0.60  # fraction of the viewport the sphere should cover
FOV_Y = 45.0  # degrees
LIGHT = (1.0, -1.0, -1.0)  # the direction the light travels
DIFFUSE = (1.0, 0.8, 0.6, 1.0)
BACKGROUND = (0.0, 0.0, 0.0, 1.0)
ROUNDS = 12  # interleaved timing rounds per cell (>= 10)
QUICK_ROUNDS = 10
BATCH = 8
BATCH_SIZE, BATCH_TRIANGLES = 512, 20480
ADVERSARIAL_SIZE = 512
CHECK_SIZE = 32
CELL_TIMEOUT_S = 1800.0

# Targets from the issue: (key, description, limit).
TARGET_GL_RATIO = 2.0
TARGET_VG_RATIO = 3.0
TARGET_JAC_RATIO = 4.0
TARGET_FIRST_CALL_S = 3.0  # single-pass effects
TARGET_FIRST_CALL_MULTI_S = 6.0  # multi-pass effects (their own scene, `render_scene`)
TARGET_SECOND_PROCESS_S = 1.0  # any effect's first call in a process after the first
TARGET_COARSE_GL_RATIO = 3.0  # Lambert at 1,280 triangles, every size
TARGET_CEL_OVER_LAMBERT = 1.5  # cel shading's forward over Lambert's, same mesh and size
TARGET_VMAP_OVER_SEQUENTIAL = 1.0  # a vmap of 8 views against 8 calls
TARGET_RSS_MB = 2048.0
LINEARITY_SLACK = 1.10  # a 10% margin for timing noise on top of exact linearity
# Fresh processes per effect for the first-call table, interleaved across effects; the
# table and the targets take the median (one sample varied by +-30% on the 2-core
# benchmark machine: waves read 2.37-3.17 s and the blended scenes 5.2-7.9 s, same code).
FIRST_CALL_SAMPLES = 3


def _repo_root() -> str:
    """The directory holding `jaxshade/` (a source checkout has tests/ and benchmarks/)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_file_module(name: str, relpath: str):
    """Import a module from a file of the source checkout, or return None if absent."""
    path = os.path.join(_repo_root(), relpath)
    if not os.path.isfile(path):
        return None
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def load_reference():
    """`tests/reference.py` (the NumPy reference rasterizer), or None outside a checkout."""
    return _load_file_module("_jaxshade_bench_reference", os.path.join("tests", "reference.py"))


def load_gl_peer():
    """`benchmarks/gl_lambert.py` (the OpenGL peer), or None outside a checkout."""
    return _load_file_module("_jaxshade_bench_gl", os.path.join("benchmarks", "gl_lambert.py"))


def gl_unavailable_reason() -> str | None:
    """None when the OpenGL peer can run, else why not (moderngl, EGL or the file)."""
    gl = load_gl_peer()
    if gl is None:
        return "benchmarks/gl_lambert.py not found (run from a source checkout)"
    return gl.gl_unavailable_reason()


# --------------------------------------------------------------------------------------
# The standard scene


def _lambert_class():
    import jaxshade as js

    class Lambert(js.Shader):
        """Per-pixel Lambert: diffuse * saturate(-dot(normalize(light), n))."""

        def output_position(self):
            return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

        def output_color(self):
            n = self.normalize(self.interpolate(self.vertex_normal))
            light = self.normalize(self.param("light direction", LIGHT))
            lambert = self.saturate(-self.dot_product3(light, n))
            diffuse = self.param("diffuse color", DIFFUSE)
            return self.float4(diffuse.rgb * lambert, diffuse.a)

    return Lambert


_LAMBERT: Any = None


def lambert_shader():
    """The benchmark's Lambert shader (a `jaxshade.Shader`; one class per process)."""
    global _LAMBERT
    if _LAMBERT is None:
        _LAMBERT = _lambert_class()
    return _LAMBERT()


def camera_distance(coverage: float = COVERAGE, fov_y: float = FOV_Y, radius: float = 1.0):
    """Eye distance at which a sphere covers `coverage` of a square viewport.

    The sphere's silhouette is a disc of NDC radius r = tan(a) / tan(fov/2) with
    sin(a) = radius / distance; its area fraction of the [-1, 1]² square is pi r² / 4.
    """
    r = math.sqrt(4.0 * coverage / math.pi)
    a = math.atan(r * math.tan(math.radians(fov_y) / 2.0))
    return radius / math.sin(a)


def standard_camera(eye_direction=(0.0, 0.0, 1.0)):
    """The standard camera: looking at the origin from `camera_distance()` along a direction."""
    import jaxshade as js

    d = np.asarray(eye_direction, np.float64)
    eye = d / np.linalg.norm(d) * camera_distance()
    return js.Camera.look_at(eye=tuple(eye), target=(0.0, 0.0, 0.0), fov_y=FOV_Y)


def standard_mesh(n_tri: int):
    """The standard icosphere of `n_tri` triangles (1280, 20480 or 81920)."""
    import jaxshade as js

    if n_tri not in TRIANGLES:
        raise ValueError(f"triangle count must be one of {sorted(TRIANGLES)}, got {n_tri}")
    return js.meshes.icosphere(TRIANGLES[n_tri])


def coverage_mask(shader, mesh, cam, size: int, params=None) -> np.ndarray:
    """(size, size) bool: the pixels `rasterize` covers with `mesh` seen by `cam`.

    The clip positions come from `shader`'s vertex stage (with `params`); one jit.
    """
    import jax

    import jaxshade as js

    def ids(p):
        clip = js.evaluate_vertices(shader, mesh, cam, params=p)["position"]
        return js.rasterize(clip, mesh.triangles, (size, size)).tri_id

    return np.asarray(jax.jit(ids)(params)) >= 0


@dataclass
class EffectSetup:
    """How one effect is benchmarked: shader, parameters, target and the 3 jacfwd inputs."""

    name: str
    shader: Any
    params: dict[str, np.ndarray]  # every parameter, float32
    target: dict[str, np.ndarray]  # the parameters of the fixed target image
    jac_names: tuple[str, ...]  # what the 3 jacfwd inputs are
    jac_x0: np.ndarray  # (3,)
    jac_params: Callable[[Any], dict[str, Any]]  # x (3,) -> params
    mesh_fn: Callable[[Any], Any]  # prepare a mesh for the effect


def effect_setup(name: str) -> EffectSetup:
    """The benchmark configuration of effect `name` ("lambert" or "cel-shading")."""
    if name == "lambert":
        return _lambert_setup()
    if name == "cel-shading":
        return _cel_setup()
    raise ValueError(f"unknown benchmark effect {name!r}; valid: lambert, cel-shading")


def _lambert_setup() -> EffectSetup:
    import jax.numpy as jnp

    shader = lambert_shader()
    params = {
        "light_direction": np.array(LIGHT, np.float32),
        "diffuse_color": np.array(DIFFUSE, np.float32),
    }
    target = {
        "light_direction": np.array([0.8, -1.1, -0.9], np.float32),
        "diffuse_color": np.array([0.9, 0.85, 0.5, 1.0], np.float32),
    }

    def jac_params(x):
        return {"light_direction": x, "diffuse_color": jnp.asarray(params["diffuse_color"])}

    return EffectSetup(
        "lambert", shader, params, target, ("light_x", "light_y", "light_z"),
        params["light_direction"].copy(), jac_params, lambda m: m,
    )  # fmt: skip


def _cel_setup() -> EffectSetup:
    import jax.numpy as jnp

    from jaxshade import effects

    defaults = effects.get("cel-shading").parameters  # a throwaway instance builds its graph
    shader = effects.get("cel-shading")  # so that the first render builds this one's
    params = {k: np.atleast_1d(np.asarray(v, np.float32)) for k, v in defaults.items()}
    params = {k: v.reshape(()) if v.size == 1 else v for k, v in params.items()}
    target = dict(params)
    target["thickness"] = np.asarray(params["thickness"] * 1.25, np.float32)
    target["ambient"] = np.asarray(params["ambient"] + 0.1, np.float32)
    target["light_direction"] = params["light_direction"] + np.float32(0.1) * np.array(
        [0.0, 1.0, -3.0], np.float32
    )

    def jac_params(x):
        out: dict[str, Any] = {k: jnp.asarray(v) for k, v in params.items()}
        out["thickness"] = x[0]
        out["ambient"] = x[1]
        out["light_direction"] = out["light_direction"].at[0].set(x[2])
        return out

    x0 = np.array(
        [params["thickness"], params["ambient"], params["light_direction"][0]], np.float32
    )
    return EffectSetup(
        "cel-shading", shader, params, target, ("thickness", "ambient", "light_x"), x0,
        jac_params, shader.prepare_mesh,
    )  # fmt: skip


def effects_available() -> str | None:
    """None when `jaxshade.effects` (with cel-shading) imports, else the reason."""
    try:
        from jaxshade import effects

        effects.get("cel-shading")
    except Exception as exc:  # an ImportError, or a broken effect
        return f"jaxshade.effects is not usable ({type(exc).__name__}: {exc})"
    return None


# --------------------------------------------------------------------------------------
# Timing helpers


def _ready(out: Any) -> Any:
    """Wait for every JAX array in `out` (other leaves, e.g. GL bytes, are already done)."""
    import jax

    for leaf in jax.tree_util.tree_leaves(out):
        wait = getattr(leaf, "block_until_ready", None)
        if wait is not None:
            wait()
    return out


def clock(fn: Callable[[], Any]) -> float:
    """Seconds of one call of `fn`, including waiting for its JAX results."""
    t0 = time.perf_counter()
    _ready(fn())
    return time.perf_counter() - t0


def interleaved(
    fns: dict[str, Callable[[], Any]], rounds: int, warmup: int = 2
) -> dict[str, list[float]]:
    """Time every function once per round, rotating the order every round.

    `warmup` untimed calls of each function come first. Interleaving makes slow phases of a
    noisy machine hit all functions alike, so per-round ratios stay meaningful.
    """
    names = list(fns)
    for _ in range(warmup):
        for n in names:
            _ready(fns[n]())
    samples: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        k = r % len(names)
        for n in names[k:] + names[:k]:
            samples[n].append(clock(fns[n]))
    return samples


def summary(xs: Sequence[float]) -> dict[str, Any]:
    """Median, min, max, quartiles and the raw samples (seconds)."""
    xs = [float(x) for x in xs]
    if not xs:
        return {"n": 0}
    q = np.percentile(xs, [25, 75]) if len(xs) > 1 else (xs[0], xs[0])
    return {
        "n": len(xs),
        "median": statistics.median(xs),
        "min": min(xs),
        "max": max(xs),
        "q1": float(q[0]),
        "q3": float(q[1]),
        "samples": xs,
    }


def paired_ratio(a: Sequence[float], b: Sequence[float]) -> float:
    """Median over rounds of a[i] / b[i] (the two measured in the same round)."""
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (Linux ru_maxrss is KiB)."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def calibration_kernel() -> Callable[[], Any]:
    """A fixed CPU workload (about 10 ms) timed beside every measurement.

    Its time tracks how fast the (shared, noisy) machine is at that moment; dividing a
    cell's forward time by it, round by round, makes times from different cells (and
    different processes) comparable: `linearity` uses these calibrated times.
    """
    import jax
    import jax.numpy as jnp

    x = jnp.asarray(np.random.default_rng(0).standard_normal((256, 256)), jnp.float32)
    y = jnp.asarray(np.random.default_rng(1).standard_normal(1 << 16), jnp.float32)

    @jax.jit
    def work(x, y):
        for _ in range(2):
            x = jnp.tanh(x @ x * (1.0 / 256))
        return x.sum() + jnp.sort(y)[::1024].sum()

    _ready(work(x, y))
    return lambda: work(x, y)


# --------------------------------------------------------------------------------------
# Workers (each runs in its own process)


def optimised(call: Callable[[], Any]) -> None:
    """Call a draw again and wait for its optimised executable (`jaxshade._tiered`): a
    draw's first call is compiled quickly, its second starts the optimising compile in
    the background; steady-state frames are timed once it has replaced the quick one."""
    from jaxshade import _tiered

    _ready(call())
    _tiered.wait()


def worker_cell(spec: dict) -> dict:
    """One table cell: first call, forward, value_and_grad, jacfwd, llvmpipe, peak RSS.

    spec: effect, triangles, size, rounds, and optionally grad / jac / gl (default True:
    whether to measure value_and_grad, jacfwd and the llvmpipe peer) and warmup.
    """
    import jax
    import jax.numpy as jnp

    import jaxshade as js

    size, n_tri, rounds = int(spec["size"]), int(spec["triangles"]), int(spec["rounds"])
    res: dict[str, Any] = {"rss_start_mb": rss_mb()}
    setup = effect_setup(spec["effect"])
    mesh = setup.mesh_fn(standard_mesh(n_tri))
    cam = standard_camera()
    shader = setup.shader
    params = {k: jnp.asarray(v) for k, v in setup.params.items()}

    def render(p):
        return js.render(shader, mesh, cam, (size, size), params=p, background=BACKGROUND)

    res["first_call_s"] = clock(lambda: render(params))
    optimised(lambda: render(params))
    fns: dict[str, Callable[[], Any]] = {"forward": lambda: render(params)}
    if spec.get("grad", True):
        target = _ready(render({k: jnp.asarray(v) for k, v in setup.target.items()}))

        def loss(p):
            return jnp.mean((render(p) - target) ** 2)

        vg = jax.jit(jax.value_and_grad(loss))
        res["vg_first_call_s"] = clock(lambda: vg(params))
        res["grad_params"] = sorted(params)
        fns["value_and_grad"] = lambda: vg(params)
    if spec.get("jac", True):
        x0 = jnp.asarray(setup.jac_x0)
        jac = jax.jit(jax.jacfwd(lambda x: render(setup.jac_params(x))))
        res["jacfwd_first_call_s"] = clock(lambda: jac(x0))
        res["jacfwd_params"] = list(setup.jac_names)
        fns["jacfwd"] = lambda: jac(x0)
    res["rss_mb"] = rss_mb()  # jaxshade's peak, before OpenGL starts

    gl = None
    if spec.get("gl", True):
        reason = gl_unavailable_reason()
        if reason is None:
            gl_peer = load_gl_peer()
            assert gl_peer is not None
            gl_mesh = standard_mesh(n_tri)
            gl = gl_peer.GLLambert(
                np.asarray(gl_mesh.positions), np.asarray(gl_mesh.normals),
                np.asarray(gl_mesh.triangles), (size, size),
            )  # fmt: skip
            mvp = np.asarray(cam.world_to_clip())
            fns["llvmpipe"] = lambda: gl.frame(mvp, LIGHT, DIFFUSE)
        else:
            res["gl_note"] = reason
    fns["calibration"] = calibration_kernel()
    samples = interleaved(fns, rounds, warmup=int(spec.get("warmup", 2)))
    res["times"] = {k: summary(v) for k, v in samples.items()}
    res["forward_over_calibration"] = paired_ratio(samples["forward"], samples["calibration"])
    if "value_and_grad" in samples:
        res["vg_over_forward"] = paired_ratio(samples["value_and_grad"], samples["forward"])
    if "jacfwd" in samples:
        res["jacfwd_over_forward"] = paired_ratio(samples["jacfwd"], samples["forward"])

    mask = coverage_mask(shader, mesh, cam, size, params)
    res["coverage"] = float(mask.mean())
    if gl is not None:
        res["jaxshade_over_llvmpipe"] = paired_ratio(samples["forward"], samples["llvmpipe"])
        if spec["effect"] == "lambert":  # the peer renders the very same image
            ref = gl.render(np.asarray(cam.world_to_clip()), LIGHT, DIFFUSE)
            diff = np.abs(np.asarray(render(params))[..., :3] - ref[..., :3])
            res["gl_mean_abs_diff"] = float(diff[_interior(mask)].mean())
        gl.release()
    return res


def _interior(mask: np.ndarray) -> np.ndarray:
    """Covered pixels whose 8 neighbours are covered too (silhouette pixels excluded)."""
    m = np.pad(mask, 1, constant_values=False)
    out = mask.copy()
    h, w = mask.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out &= m[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    return out


def orbit_eyes(n: int) -> np.ndarray:
    """(n, 3) eye directions on a tilted ring around the y axis."""
    a = 2 * np.pi * np.arange(n) / n
    d = np.stack([np.sin(a), 0.3 * np.ones(n), np.cos(a)], 1)
    return (d / np.linalg.norm(d, axis=1, keepdims=True) * camera_distance()).astype(np.float32)


# The batches of `worker_batch`, each against as many sequential `render` calls.
BATCH_KINDS = ("cameras", "params", "times", "render_batch views", "render_batch times",
               "value_and_grad cameras")  # fmt: skip


def _batch_kinds(size: int, n_tri: int, n: int) -> dict[str, tuple[str, Callable, Callable]]:
    """{kind: (label, batched call, n sequential calls)} for `worker_batch`: the views
    differ by camera (Lambert), by a parameter (Lambert's light direction) or by time
    (waves, whose vertices move with it); `render_batch` is the batched path `fit`'s
    sharded views and `animate`'s batches run (`jaxshade._shard`); the last is a `vmap`
    of `value_and_grad` (an image MSE, by the light direction) over the cameras."""
    import jax
    import jax.numpy as jnp

    import jaxshade as js
    from jaxshade import effects

    mesh, lam, cam, wh = standard_mesh(n_tri), lambert_shader(), standard_camera(), (size, size)
    waves = effects.get("waves")
    eyes = jnp.asarray(orbit_eyes(n))
    cams = [js.Camera.look_at(eye=tuple(np.asarray(e)), fov_y=FOV_Y) for e in eyes]
    turn = np.arange(n, dtype=np.float32)
    lights = jnp.asarray(np.asarray(LIGHT, np.float32)
                         + 0.2 * np.stack([np.sin(turn), np.cos(turn), 0 * turn], 1))  # fmt: skip
    times = jnp.asarray(np.linspace(0.0, 1.4, n, dtype=np.float32))

    def at_eye(eye):
        return js.render(lam, mesh, js.Camera.look_at(eye=eye, fov_y=FOV_Y), wh)

    def lit(light):
        return js.render(lam, mesh, cam, wh, params={"light_direction": light})

    def at_time(t):
        return js.render(waves, mesh, cam, wh, time=t)

    def loss(light, eye):
        cam_e = js.Camera.look_at(eye=eye, fov_y=FOV_Y)
        return jnp.mean(js.render(lam, mesh, cam_e, wh, params={"light_direction": light}) ** 2)

    light = jnp.asarray(LIGHT, jnp.float32)
    vg = jax.jit(jax.value_and_grad(loss))
    vg_b = jax.jit(jax.vmap(jax.value_and_grad(loss), in_axes=(None, 0)))

    views, lit_b, timed = (jax.jit(jax.vmap(f)) for f in (at_eye, lit, at_time))
    seq_views = lambda: [js.render(lam, mesh, c, wh) for c in cams]
    seq_times = lambda: [at_time(times[i]) for i in range(n)]
    what = f"{n_tri} tris, {size}²"
    return {
        "cameras": (f"vmap over {n} cameras, Lambert, {what}", lambda: views(eyes), seq_views),
        "params": (f"vmap over {n} light directions, Lambert, {what}", lambda: lit_b(lights),
                   lambda: [lit(lights[i]) for i in range(n)]),
        "times": (f"vmap over {n} times, waves, {what}", lambda: timed(times), seq_times),
        "render_batch views": (
            f"render_batch of {n} cameras, Lambert, {what}",
            lambda: js.render_batch(lam, mesh, cameras=cams, size=wh), seq_views),
        "render_batch times": (
            f"render_batch of {n} times, waves, {what}",
            lambda: js.render_batch(waves, mesh, camera=cam, times=list(np.asarray(times)),
                                    size=wh), seq_times),
        "value_and_grad cameras": (
            f"vmap of value_and_grad over {n} cameras, Lambert, {what}",
            lambda: vg_b(light, eyes)[1], lambda: [vg(light, e)[1] for e in eyes]),
    }  # fmt: skip


def worker_batch(spec: dict) -> dict:
    """8 views in one batch against 8 sequential `render` calls, for each of
    `BATCH_KINDS` (or spec["kinds"]): first call, steady-state times interleaved over
    every kind, the largest difference between the batch's images and the calls'.

    The cameras' figures are also kept at the top level (`sequential_over_vmap`, ...),
    as earlier runs wrote them."""
    import jax

    size, n_tri, rounds, n = (int(spec[k]) for k in ("size", "triangles", "rounds", "batch"))
    kinds = _batch_kinds(size, n_tri, n)
    chosen = list(spec.get("kinds", BATCH_KINDS))
    unknown = sorted(set(chosen) - set(kinds))
    if unknown:
        raise ValueError(f"unknown batch kinds {unknown}; valid: {', '.join(BATCH_KINDS)}")
    res: dict[str, Any] = {"batch": n, "kinds": {}}
    fns: dict[str, Callable[[], Any]] = {}
    for kind in chosen:
        label, batched, sequential = kinds[kind]
        out: dict[str, Any] = {"label": label}
        out["sequential_first_call_s"] = clock(lambda s=sequential: s()[0])
        optimised(sequential)  # the calls' optimised executables (jaxshade._tiered)
        out["first_call_s"] = clock(batched)
        got = np.asarray(jax.device_get(batched()))
        want = [np.asarray(x) for x in sequential()]
        out["max_abs_diff"] = float(max(np.abs(got[i] - want[i]).max() for i in range(n)))
        res["kinds"][kind] = out
        fns[f"{kind}:batch"], fns[f"{kind}:sequential"] = batched, sequential
    samples = interleaved(fns, rounds)
    for kind, out in res["kinds"].items():
        b, s = samples[f"{kind}:batch"], samples[f"{kind}:sequential"]
        out["times"] = {"batch": summary(b), "sequential": summary(s)}
        out["sequential_over_batch"] = paired_ratio(s, b)
    cams = res["kinds"].get("cameras")
    if cams is not None:
        res["times"] = {"vmap": cams["times"]["batch"], "sequential": cams["times"]["sequential"]}
        res["sequential_over_vmap"] = cams["sequential_over_batch"]
        res["vmap_first_call_s"] = cams["first_call_s"]
        res["vmap_max_abs_diff"] = cams["max_abs_diff"]
    res["rss_mb"] = rss_mb()
    return res


def worker_first_call(spec: dict) -> dict:
    """The first frame of a registered effect in a fresh process, at size x size.

    Single-pass effects render the standard icosphere (20k) when it has the vertex
    components they read, else their default mesh; multi-pass effects (those with a
    `render_scene` method, as `jaxshade render` uses) render their own scene.
    """
    import jaxshade as js
    from jaxshade import effects

    if spec.get("cache"):  # the second-process jobs: a persistent cache of their own
        import jax

        jax.config.update("jax_enable_compilation_cache", True)
        js.enable_compilation_cache(spec["cache"])
    size = int(spec["size"])
    probe = effects.get(spec["effect"])  # a throwaway instance: its graph is built here
    res: dict[str, Any] = {}
    kw = dict(probe.render_kwargs())
    effect = effects.get(spec["effect"])  # a fresh instance: the first frame builds its graph
    if hasattr(probe, "render_scene"):
        mesh = probe.prepare_mesh(probe.default_mesh())
        res["mesh"] = f"own scene (render_scene; {mesh.num_triangles} triangles)"
        t = kw.get("time", 0.0)
        frame = lambda: effect.render_scene((size, size), params={}, mesh=mesh, time=t)
    else:
        mesh = probe.prepare_mesh(standard_mesh(BATCH_TRIANGLES))
        have = mesh.components()
        if all(name in have for name, _, _ in probe.program.attributes):
            cam, res["mesh"] = standard_camera(), f"icosphere ({BATCH_TRIANGLES} triangles)"
        else:  # e.g. vertex-color needs colours the icosphere lacks
            mesh = probe.prepare_mesh(probe.default_mesh())
            cam = probe.default_camera()
            res["mesh"] = f"default ({mesh.num_triangles} triangles)"
        frame = lambda: js.render(effect, mesh, cam, (size, size), **kw)
    res["first_call_s"] = clock(frame)
    res["second_call_s"] = clock(frame)
    optimised(frame)
    res["optimised_frame_s"] = clock(frame)
    res["rss_mb"] = rss_mb()
    return res


LINEARITY_CONFIGS = ((1280, 512), (20480, 512), (81920, 512), (20480, 256), (20480, 1024))


def worker_linearity(spec: dict) -> dict:
    """Lambert forward frames of several (triangles, size) configurations, interleaved in
    one process, so that their ratios are measured under the same machine conditions.

    Returns the time summaries keyed "T@S" and `pairs`: for each (a, b) of consecutive
    configurations along one axis, the median per-round ratio t(b) / t(a).
    """
    import jaxshade as js

    rounds = int(spec["rounds"])
    configs = [tuple(c) for c in spec.get("configs", LINEARITY_CONFIGS)]
    shader, cam = lambert_shader(), standard_camera()
    fns: dict[str, Callable[[], Any]] = {}
    for n_tri, size in configs:
        mesh = standard_mesh(n_tri)
        fns[f"{n_tri}@{size}"] = lambda m=mesh, s=size: js.render(shader, m, cam, (s, s))
    first = {k: clock(f) for k, f in fns.items()}
    samples = interleaved(fns, rounds, warmup=1)
    pairs = []
    for kind, fixed_index in (("triangles", 1), ("pixels", 0)):
        for fixed in sorted({c[fixed_index] for c in configs}):
            line = sorted(c for c in configs if c[fixed_index] == fixed)
            if kind == "pixels":
                line = sorted(line, key=lambda c: c[1])
            for a, b in zip(line, line[1:], strict=False):
                ka, kb = f"{a[0]}@{a[1]}", f"{b[0]}@{b[1]}"
                x1, x2 = (a[0], b[0]) if kind == "triangles" else (a[1] ** 2, b[1] ** 2)
                pairs.append(
                    {"kind": kind, "fixed": f"{fixed}²" if kind == "triangles" else f"{fixed} tris",
                     "from": x1, "to": x2, "ratio": paired_ratio(samples[kb], samples[ka])}
                )  # fmt: skip
    return {
        "first_call_s": first,
        "times": {k: summary(v) for k, v in samples.items()},
        "pairs": pairs,
        "rss_mb": rss_mb(),
    }


# --------------------------------------------------------------------------------------
# Adversarial scenes: clip-space (pos, tri) with a culling mode


CullingMode = Literal["back", "front", "none"]


@dataclass
class Scene:
    """A raw rasterizer input: clip positions (V, 4) float32, triangles (T, 3) int32."""

    name: str
    pos: np.ndarray
    tri: np.ndarray
    culling: CullingMode
    note: str
    ambiguous_edges: bool = False  # near-plane intersections: allow 1/8-pixel edge cases


def _window_to_clip(xw, yw, z_ndc, w, size) -> np.ndarray:
    wi, hi = size
    xn, yn = 2 * np.asarray(xw) / wi - 1, 1 - 2 * np.asarray(yw) / hi
    return np.stack([xn * w, yn * w, z_ndc * w, w + 0 * xn], -1).astype(np.float32)


def _snap_safe(rng, x) -> np.ndarray:
    """Window coordinates moved to (k + u)/16, |u| <= 0.3: far from the snapping boundaries,
    so float32 (jaxshade) and float64 (the reference) snap them alike."""
    k = np.round(np.asarray(x, np.float64) * 16)
    return (k + rng.uniform(-0.3, 0.3, k.shape)) / 16


def _soup(rng, xy: np.ndarray, size) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3, 2) window vertices -> independent triangles with random z, w = 1."""
    n = len(xy)
    xy = xy.reshape(-1, 2)
    z = rng.uniform(-0.9, 0.9, 3 * n)
    pos = _window_to_clip(_snap_safe(rng, xy[:, 0]), _snap_safe(rng, xy[:, 1]), z, 1.0, size)
    return pos, np.arange(3 * n, dtype=np.int32).reshape(n, 3)


def scene_fullscreen(size: int, seed: int = 0) -> Scene:
    """One (front-facing) triangle whose interior contains the whole screen."""
    del seed
    pos = np.array([[-1, -1, 0.2, 1], [3, -1, 0.2, 1], [-1, 3, 0.2, 1]], np.float32)
    return Scene("fullscreen", pos, np.array([[0, 1, 2]], np.int32), "none", "1 triangle")


def scene_subpixel(size: int, n: int | None = None, seed: int = 0) -> Scene:
    """A random soup of sub-pixel triangles (every vertex within half a pixel of the
    triangle's centre), random orientation and depth, culling none. At 512², 1M triangles;
    at other sizes the same density (about 3.8 per pixel)."""
    rng = np.random.default_rng(seed)
    n = n if n is not None else round(1_000_000 * size * size / 512**2)
    centre = rng.uniform(0, size, (n, 1, 2))
    pos, tri = _soup(rng, centre + rng.uniform(-0.5, 0.5, (n, 3, 2)), (size, size))
    return Scene("subpixel", pos, tri, "none", f"{n:,} sub-pixel triangles")


def scene_one_tile(size: int, n: int | None = None, seed: int = 0) -> Scene:
    """Many small triangles all inside one 4x4-pixel tile (tile-aligned, near the centre),
    random orientation and depth, culling none. At 512², 100k triangles."""
    rng = np.random.default_rng(seed)
    n = n if n is not None else (100_000 if size >= 512 else 2_000)
    x0 = (size // 2) // 4 * 4
    xy = x0 + rng.uniform(0.05, 3.95, (n, 3, 2))
    pos, tri = _soup(rng, xy, (size, size))
    return Scene("one-tile", pos, tri, "none", f"{n:,} triangles in one 4x4 tile")


def scene_near_wall(
    size: int, n_side: int | None = None, seed: int = 0, spikes: bool = False
) -> Scene:
    """A close-up: the camera's near plane cuts through a bumpy wall.

    An n_side x n_side grid (2 triangles per cell) facing the camera at view depth near,
    each vertex moved in depth by up to one cell (uniformly), so that about half the
    vertices lie in front of the near plane and 75% of the triangles cross it and are
    clipped. At 512², 200 x 200 cells (80k triangles), each a few pixels wide.

    `spikes=True` ("near-spikes") moves the vertices by up to 1.5 near instead: a sixth of
    them lie behind the eye (w < 0), and neighbouring vertices differ in depth by far more
    than their spacing, so the triangles are long radial slivers seen nearly edge-on, whose
    bounding boxes span hundreds of tiles: a stress test of bounding-box binning.
    """
    import jaxshade as js

    rng = np.random.default_rng(seed)
    n_side = n_side if n_side is not None else (200 if size >= 512 else 10)
    near, half = 0.1, 1.6 * 0.1
    cam = js.Camera.look_at(
        eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), fov_y=60.0, near=near, far=10.0
    )
    g = np.linspace(-half, half, n_side + 1)
    gx, gy = np.meshgrid(g, g)
    amplitude = 1.5 * near if spikes else 2 * half / n_side
    gz = -near + amplitude * rng.uniform(-1.0, 1.0, gx.shape)
    world = np.stack([gx.ravel(), gy.ravel(), gz.ravel(), np.ones(gx.size)], 1)
    pos = (world @ np.asarray(cam.world_to_clip(), np.float64).T).astype(np.float32)
    idx = np.arange((n_side + 1) ** 2).reshape(n_side + 1, n_side + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()  # row j (y increasing), columns i, i+1
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    d_near = pos[:, 2] + pos[:, 3]  # >= 0 in front of the near plane
    crossing = np.any(d_near[tri] < 0, 1) & np.any(d_near[tri] >= 0, 1)
    note = f"{len(tri):,} triangles, {crossing.mean():.0%} cross the near plane"
    if spikes:
        note += f", {np.mean(pos[:, 3] < 0):.0%} of vertices behind the eye"
    name = "near-spikes" if spikes else "near-wall"
    return Scene(name, pos, tri, "none", note, ambiguous_edges=True)


def scene_near_spikes(size: int, n_side: int | None = None, seed: int = 0) -> Scene:
    """`scene_near_wall` with spikes (long slivers, vertices behind the eye)."""
    return scene_near_wall(size, n_side, seed, spikes=True)


ADVERSARIAL: dict[str, Callable[..., Scene]] = {
    "fullscreen": scene_fullscreen,
    "subpixel": scene_subpixel,
    "one-tile": scene_one_tile,
    "near-wall": scene_near_wall,
    "near-spikes": scene_near_spikes,
}


def pad_scene(scene: Scene, n_vert: int, n_tri: int) -> Scene:
    """`scene` with degenerate triangles (three times its first vertex) and copies of that
    vertex appended up to (n_vert, n_tri): neither rasterizer draws them, and scenes of
    equal padded shapes share one compiled `rasterize`."""
    pos = np.concatenate([scene.pos, np.repeat(scene.pos[:1], n_vert - len(scene.pos), 0)])
    tri = np.concatenate([scene.tri, np.zeros((n_tri - len(scene.tri), 3), np.int32)])
    return Scene(scene.name, pos, tri, scene.culling, scene.note, scene.ambiguous_edges)


@functools.cache
def _raster_ids(size: int, culling: CullingMode) -> Callable[[Any, Any], Any]:
    """jit(rasterize(...).tri_id) at size x size, one per (size, culling) in the process."""
    import jax

    import jaxshade as js

    return jax.jit(lambda p, t: js.rasterize(p, t, (size, size), culling=culling).tri_id)


def check_scene(scene: Scene, size: int) -> dict:
    """Compare `rasterize` with the NumPy reference on `scene` at size x size.

    tri_id must be equal except where the reference flags the outcome as ambiguous:
    z-fighting (two candidate depths within 1e-5) and, for scenes with near-plane
    intersections, pixel centres within 1/8 pixel of an edge. Also counts the distinct
    visible triangle ids on both sides and the triangles the reference draws at all.
    """
    ref = load_reference()
    if ref is None:
        return {"scene": scene.name, "skipped": "tests/reference.py not found"}
    got = np.asarray(_raster_ids(size, scene.culling)(scene.pos, scene.tri))
    want = ref.rasterize_ref(scene.pos, scene.tri, (size, size), scene.culling).tri_id
    allowed = ref.zfight_mask(scene.pos, scene.tri, (size, size), scene.culling)
    if scene.ambiguous_edges:
        allowed = allowed | ref.edge_mask(scene.pos, scene.tri, (size, size), scene.culling)
    differ = got != want
    drawn = {int(f[0]) for f in ref.fragments(scene.pos, scene.tri, (size, size), scene.culling)}
    ids_got = set(np.unique(got[got >= 0]).tolist())
    ids_want = set(np.unique(want[want >= 0]).tolist())
    solid = ~allowed
    missing = set(np.unique(want[solid & (want >= 0)]).tolist()) - ids_got
    return {
        "scene": scene.name,
        "size": size,
        "note": scene.note,
        "triangles": len(scene.tri),
        "mismatch": int((differ & ~allowed).sum()),
        "ambiguous_differ": int((differ & allowed).sum()),
        "ambiguous": int(allowed.sum()),
        "ids_jaxshade": len(ids_got),
        "ids_reference": len(ids_want),
        "ids_missing": len(missing),
        "drawn_reference": len(drawn),
        "ok": bool(not (differ & ~allowed).any() and not missing),
    }


def worker_adversarial_check(spec: dict) -> dict:
    """All adversarial correctness checks at a small size, in one process."""
    size = int(spec["size"])
    scenes = [ADVERSARIAL[name](size) for name in spec.get("scenes", list(ADVERSARIAL))]
    n_vert = max(len(sc.pos) for sc in scenes)
    n_tri = max(len(sc.tri) for sc in scenes)
    out = []
    for sc in scenes:  # padded to equal shapes: one rasterize compile per culling mode
        t0 = time.perf_counter()
        row = check_scene(pad_scene(sc, n_vert, n_tri), size)
        row["triangles"] = len(sc.tri)
        row["seconds"] = time.perf_counter() - t0
        out.append(row)
    return {"checks": out}


def worker_adversarial_time(spec: dict) -> dict:
    """Time one adversarial scene's rasterization at size², beside the standard scene's."""
    import jax
    import jax.numpy as jnp

    import jaxshade as js

    size, rounds = int(spec["size"]), int(spec["rounds"])
    scene = ADVERSARIAL[spec["scene"]](size)
    std_mesh, cam = standard_mesh(BATCH_TRIANGLES), standard_camera()
    vertex_stage = jax.jit(lambda: js.evaluate_vertices(lambert_shader(), std_mesh, cam))
    std_pos = vertex_stage()["position"]
    std_tri = jnp.asarray(std_mesh.triangles)
    pos, tri = jnp.asarray(scene.pos), jnp.asarray(scene.tri)

    def raster(culling):
        return jax.jit(lambda p, t: js.rasterize(p, t, (size, size), culling=culling).tri_id)

    f_scene, f_std = raster(scene.culling), raster("back")
    res: dict[str, Any] = {"scene": scene.name, "size": size, "note": scene.note}
    res["triangles"] = len(scene.tri)
    res["first_call_s"] = clock(lambda: f_scene(pos, tri))
    ids = np.asarray(f_scene(pos, tri))
    res["coverage"] = float((ids >= 0).mean())
    res["ids_visible"] = int(len(np.unique(ids[ids >= 0])))
    clock(lambda: f_std(std_pos, std_tri))
    samples = interleaved(
        {"scene": lambda: f_scene(pos, tri), "standard": lambda: f_std(std_pos, std_tri)},
        rounds,
        warmup=1,
    )
    res["times"] = {k: summary(v) for k, v in samples.items()}
    res["over_standard"] = paired_ratio(samples["scene"], samples["standard"])
    res["rss_mb"] = rss_mb()
    return res


WORKERS: dict[str, Callable[[dict], dict]] = {
    "cell": worker_cell,
    "batch": worker_batch,
    "first-call": worker_first_call,
    "adversarial-check": worker_adversarial_check,
    "adversarial-time": worker_adversarial_time,
    "linearity": worker_linearity,
}


def _worker_main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxshade._bench")
    p.add_argument("--worker", required=True, choices=sorted(WORKERS))
    p.add_argument("--spec", required=True, help="JSON")
    p.add_argument("--result", required=True, help="where to write the JSON result")
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_compilation_cache", False)  # first calls compile for real
    witness = speed_witness_ms(3)  # how fast the machine ran as this job started
    res: dict[str, Any]
    try:
        res = WORKERS[args.worker](json.loads(args.spec))
    except Exception as exc:
        res = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    res["speed_witness_ms"] = witness
    with open(args.result, "w") as f:
        json.dump(res, f)
    return 0


def run_job(kind: str, spec: dict, timeout: float = CELL_TIMEOUT_S) -> dict:
    """Run one worker in a fresh Python process and return its JSON result.

    Failures (a crash, a timeout, an exception in the worker) come back as {"error": ...}.
    """
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    env["PYTHONPATH"] = os.pathsep.join(
        [_repo_root()] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    )
    fd, path = tempfile.mkstemp(prefix="jaxshade-bench-", suffix=".json")
    os.close(fd)
    cmd = [sys.executable, "-m", "jaxshade._bench", "--worker", kind, "--spec", json.dumps(spec)]
    t0 = time.perf_counter()
    res: dict[str, Any]
    try:
        proc = subprocess.run(
            cmd + ["--result", path], env=env, capture_output=True, text=True, timeout=timeout
        )
        with open(path) as f:
            text = f.read()
        if proc.returncode != 0 or not text:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            return {"error": f"worker exited with status {proc.returncode}: {' | '.join(tail)}"}
        res = json.loads(text)
    except subprocess.TimeoutExpired:
        res = {"error": f"timed out after {timeout:.0f} s"}
    finally:
        os.unlink(path)
    res["process_s"] = time.perf_counter() - t0
    return res


# --------------------------------------------------------------------------------------
# Planning and analysis


@dataclass
class Job:
    """One subprocess of the run."""

    kind: str
    spec: dict
    label: str


def parse_sizes(sizes: str | Iterable[int] | None, quick: bool) -> tuple[int, ...]:
    """`--sizes 256,512` (or a list of ints) -> sorted sizes; None -> the mode's defaults."""
    if sizes is None:
        return QUICK_SIZES if quick else FULL_SIZES
    items = sizes.split(",") if isinstance(sizes, str) else list(sizes)
    try:
        out = sorted({int(str(s).strip()) for s in items if str(s).strip()})
    except ValueError:
        raise ValueError(f"--sizes must be comma-separated integers, got {sizes!r}") from None
    if not out or any(s < 8 or s > 4096 for s in out):
        raise ValueError(f"--sizes must be between 8 and 4096, got {sizes!r}")
    return tuple(out)


def _second_process_caches() -> str:
    """The folder of this run's second-process jobs' caches (one per effect), removed
    when the run ends."""
    return os.path.join(tempfile.gettempdir(), f"jaxshade-bench-cache-{os.getpid()}")


def plan(quick: bool, sizes: tuple[int, ...], with_cel: bool) -> list[Job]:
    """The jobs of a run, in order.

    Full: every (effect, triangles, size) cell with all metrics, the batch row, the first
    call of every other registered effect, the adversarial checks and timings. Quick
    (under 2 minutes): Lambert at 1,280 and 20,480 triangles and the requested sizes (up
    to 512²), with value_and_grad and jacfwd only in the largest of these cells (their
    compiles dominate the run); one cel-shading cell (20k, 512²: first call, forward,
    value_and_grad); the adversarial checks at 32x32.
    """
    rounds = QUICK_ROUNDS if quick else ROUNDS
    tris = QUICK_TRIANGLES if quick else FULL_TRIANGLES
    jobs: list[Job] = []
    warmup = 1 if quick else 2
    effects = ["lambert"] + (["cel-shading"] if with_cel and not quick else [])
    for effect in effects:
        for n in tris:
            for s in sizes:
                spec = {"effect": effect, "triangles": n, "size": s, "rounds": rounds}
                spec["warmup"] = warmup
                if quick and (n, s) != (max(tris), max(sizes)):
                    spec.update(grad=False, jac=False)
                jobs.append(Job("cell", spec, f"{effect} {n} {s}²"))
    if with_cel and quick:  # one cel cell: 20k at 512² (or the largest size)
        s = 512 if 512 in sizes else max(sizes)
        spec = {"effect": "cel-shading", "triangles": 20480, "size": s, "rounds": rounds}
        spec.update(warmup=warmup, jac=False)
        jobs.append(Job("cell", spec, f"cel-shading 20480 {s}²"))
    jobs.append(Job("adversarial-check", {"size": CHECK_SIZE}, f"adversarial checks {CHECK_SIZE}²"))
    if quick:
        return jobs
    configs = [c for c in LINEARITY_CONFIGS if c[1] in sizes]
    if len(configs) > 1:
        spec = {"configs": configs, "rounds": rounds}
        jobs.append(Job("linearity", spec, "linearity (one process)"))
    bsize = BATCH_SIZE if BATCH_SIZE in sizes else max(sizes)
    spec = {"size": bsize, "triangles": BATCH_TRIANGLES, "rounds": rounds, "batch": BATCH}
    jobs.append(Job("batch", spec, f"batch {BATCH} x {bsize}²"))
    if with_cel:
        from jaxshade import effects as fx

        for k in range(FIRST_CALL_SAMPLES):  # round-robin: load drift spreads over effects
            for name in fx.names():
                spec = {"effect": name, "size": bsize, "sample": k}
                jobs.append(Job("first-call", spec, f"first {name} ({k + 1}/{FIRST_CALL_SAMPLES})"))
        for name in fx.names():  # then each effect in two processes sharing a new cache
            cache = os.path.join(_second_process_caches(), name)
            for process in (1, 2):
                spec = {"effect": name, "size": bsize, "cache": cache, "process": process}
                jobs.append(Job("first-call", spec, f"{name}, process {process} with a cache"))
    asize = ADVERSARIAL_SIZE if ADVERSARIAL_SIZE in sizes else max(sizes)
    for name in ADVERSARIAL:
        spec = {"scene": name, "size": asize, "rounds": rounds}
        jobs.append(Job("adversarial-time", spec, f"adversarial {name} {asize}²"))
    return jobs


def _cells(results: dict) -> list[dict]:
    return [c for c in results.get("cells", []) if "error" not in c]


def _fwd(cell: dict) -> float:
    return cell["times"]["forward"]["median"]


def _fwd_calibrated(cell: dict) -> float:
    return cell.get("forward_over_calibration", _fwd(cell))


def linearity(results: dict) -> list[dict]:
    """Cost growth of the Lambert / cel forward frame: per triangle doubling, per 4x pixels.

    Two sources. "in-process" rows come from the `linearity` job (Lambert frames of several
    configurations interleaved in one process): `ratio` is the median per-round ratio.
    "table" rows come from the forward column: `ratio` is the step between raw medians
    (taken in different processes), `calibrated` the step between forward times divided,
    round by round, by the calibration kernel's (which cancels part of the machine's load
    changes between cells). `per_step` converts a step to one doubling of T (or 4x P),
    step ** (log 2 / log(T2 / T1)), from the in-process ratio or the calibrated one.
    """
    rows = []
    run = results.get("linearity_run")
    if run and "error" not in run:
        for pr in run["pairs"]:
            unit = 2.0 if pr["kind"] == "triangles" else 4.0
            per = pr["ratio"] ** (math.log(unit) / math.log(pr["to"] / pr["from"]))
            rows.append(
                {"source": "in-process", "effect": "lambert", "calibrated": None,
                 "per_step": per, "limit": unit, **pr}
            )  # fmt: skip
    cells = _cells(results)
    index = {(c["effect"], c["triangles"], c["size"]): c for c in cells}

    def row(effect, kind, fixed, x1, x2, a, b, unit_growth, limit):
        step, cal = _fwd(b) / _fwd(a), _fwd_calibrated(b) / _fwd_calibrated(a)
        per = cal ** (math.log(unit_growth) / math.log(x2 / x1))
        return {"source": "table", "effect": effect, "kind": kind, "fixed": fixed,
                "from": x1, "to": x2, "ratio": step, "calibrated": cal, "per_step": per,
                "limit": limit}  # fmt: skip

    for effect in sorted({c["effect"] for c in cells}):
        sizes = sorted({c["size"] for c in cells if c["effect"] == effect})
        tris = sorted({c["triangles"] for c in cells if c["effect"] == effect})
        for s in sizes:
            for t1, t2 in zip(tris, tris[1:], strict=False):
                a, b = index.get((effect, t1, s)), index.get((effect, t2, s))
                if a and b:
                    rows.append(row(effect, "triangles", f"{s}²", t1, t2, a, b, 2.0, 2.0))
        for t in tris:
            for s1, s2 in zip(sizes, sizes[1:], strict=False):
                a, b = index.get((effect, t, s1)), index.get((effect, t, s2))
                if a and b:
                    rows.append(row(effect, "pixels", f"{t} tris", s1**2, s2**2, a, b, 4.0, 4.0))
    return rows


def _status(value: float | None, limit: float) -> str:
    if value is None or not math.isfinite(value):
        return "not measured"
    return "PASS" if value <= limit else "MISS"


def targets(results: dict) -> list[dict]:
    """The issue's targets with the measured values and PASS / MISS / not measured."""
    cells = _cells(results)
    index = {(c["effect"], c["triangles"], c["size"]): c for c in cells}
    rows = []

    def add(name, limit_text, value, limit, where=""):
        rows.append(
            {"target": name, "limit": limit_text, "value": value, "where": where,
             "status": _status(value, limit)}
        )  # fmt: skip

    for n, s in ((20480, 512), (81920, 1024)):
        c = index.get(("lambert", n, s))
        v = c.get("jaxshade_over_llvmpipe") if c else None
        add(f"forward Lambert / llvmpipe at {n // 1024}k, {s}²", "<= 2x", v, TARGET_GL_RATIO)
    coarse = [c for c in cells if c["effect"] == "lambert" and c["triangles"] == 1280
              and c.get("jaxshade_over_llvmpipe") is not None]  # fmt: skip
    worst = max(coarse, key=lambda c: c["jaxshade_over_llvmpipe"], default=None)
    add("forward Lambert / llvmpipe at 1,280 triangles", f"<= {TARGET_COARSE_GL_RATIO:g}x",
        worst["jaxshade_over_llvmpipe"] if worst else None, TARGET_COARSE_GL_RATIO,
        f"worst: {worst['size']}²" if worst else "")  # fmt: skip
    cel_ratios = []
    for c in cells:
        lam = index.get(("lambert", c["triangles"], c["size"]))
        if c["effect"] == "cel-shading" and lam and "forward" in c.get("times", {}):
            ratio = c["times"]["forward"]["median"] / lam["times"]["forward"]["median"]
            cel_ratios.append((ratio, f"worst: {c['triangles']} {c['size']}²"))
    ratio, where = max(cel_ratios, default=(None, ""))
    add("forward cel shading / Lambert, same mesh and size", f"<= {TARGET_CEL_OVER_LAMBERT:g}x",
        ratio, TARGET_CEL_OVER_LAMBERT, where)  # fmt: skip
    for key, name, limit in (
        ("vg_over_forward", "value_and_grad / forward", TARGET_VG_RATIO),
        ("jacfwd_over_forward", "jacfwd (3 params) / forward", TARGET_JAC_RATIO),
    ):
        worst = max((c for c in cells if key in c), key=lambda c: c[key], default=None)
        v = worst[key] if worst else None
        where = f"worst: {worst['effect']} {worst['triangles']} {worst['size']}²" if worst else ""
        add(name, f"<= {limit:g}x", v, limit, where)
    batch = results.get("batch") or {}
    ratio, where = worst_batch(batch)
    add(f"vmap of {batch.get('batch', 8)} views / as many sequential calls",
        f"<= {TARGET_VMAP_OVER_SEQUENTIAL:g}x", ratio, TARGET_VMAP_OVER_SEQUENTIAL,
        f"worst: {where}" if where else "")  # fmt: skip
    # The first-call jobs' medians for the effects (cel shading among them); the table's
    # single sample for the benchmark's own Lambert shader.
    effects_timed = {f.get("effect") for f in results.get("first_calls", []) if "error" not in f}
    singles = [
        (f"{c['effect']} (20k)", c["first_call_s"])
        for c in cells
        if c["size"] == 512 and c["triangles"] == 20480 and c["effect"] not in effects_timed
    ]
    multis = []
    for f in results.get("first_calls", []):
        if "error" not in f and f.get("size") == 512:
            mesh = f.get("mesh", "")
            kind = multis if mesh.startswith("own scene") else singles
            kind.append((f"{f['effect']} ({mesh})", f["first_call_s"]))
    for label, firsts, limit in (
        ("first call, every single-pass effect, 512²", singles, TARGET_FIRST_CALL_S),
        ("first call, every multi-pass effect, 512²", multis, TARGET_FIRST_CALL_MULTI_S),
    ):
        name, v = max(firsts, key=lambda x: x[1], default=("", None))
        add(label, f"<= {limit:g} s", v, limit, f"worst: {name}" if name else "")
    later = [f for f in results.get("second_process", []) if "error" not in f]
    worst = max(later, key=lambda f: f["second_process_s"], default=None)
    add("first call in a second process, every effect, 512²", f"<= {TARGET_SECOND_PROCESS_S:g} s",
        worst["second_process_s"] if worst else None, TARGET_SECOND_PROCESS_S,
        f"worst: {worst['effect']}" if worst else "")  # fmt: skip
    big = [c for c in cells if c["triangles"] == 81920 and c["size"] == 1024 and "grad_params" in c]
    worst = max(big, key=lambda c: c["rss_mb"], default=None)
    v = worst["rss_mb"] if worst else None
    where = f"worst: {worst['effect']}" if worst else ""
    add("peak RSS at 80k, 1024², with gradients", "<= 2 GB", v, TARGET_RSS_MB, where)
    lin = linearity(results)
    source = "in-process" if any(r["source"] == "in-process" for r in lin) else "table"
    for kind, limit, label in (
        ("triangles", 2.0, "time(2T) / time(T), fixed resolution"),
        ("pixels", 4.0, "time(4P) / time(P), fixed triangles"),
    ):
        rs = [r for r in lin if r["kind"] == kind and r["source"] == source]
        worst = max(rs, key=lambda r: r["per_step"], default=None)
        v = worst["per_step"] if worst else None
        where = (
            f"worst ({source}): {worst['effect']} {_lin_rows({'linearity': [worst]})[0][4]} "
            f"at {worst['fixed']}"
            if worst
            else ""
        )
        add(label, f"<= {limit:g} (+10% noise margin)", v, limit * LINEARITY_SLACK, where)
    return rows


# --------------------------------------------------------------------------------------
# Machine description and output


def speed_witness_ms(repeats: int = 5) -> float:
    """Milliseconds of a fixed pure-Python loop (300,000 multiply-adds), the median of
    `repeats`: how fast this machine runs right now. The 2-core benchmark machine reads
    about 15 ms in its fast state and 25-40 ms in its slow one, and first calls (tracing
    is Python) scale with it; compare runs by it."""
    times = []
    for _ in range(repeats):
        t0, acc = time.perf_counter(), 0
        for i in range(300_000):
            acc += i * i
        times.append((time.perf_counter() - t0) * 1e3)
    return round(statistics.median(times), 1)


def machine_info() -> dict:
    """CPU model, cores, RAM, OS, Python, jax versions, GL renderer, load average."""
    info: dict[str, Any] = {}
    try:
        with open("/proc/cpuinfo") as f:
            models = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        info["cpu"] = models[0] if models else platform.processor()
    except OSError:
        info["cpu"] = platform.processor() or platform.machine()
    info["cores"] = os.cpu_count()
    try:
        with open("/proc/meminfo") as f:
            kb = next(int(ln.split()[1]) for ln in f if ln.startswith("MemTotal"))
        info["ram_gb"] = round(kb / 2**20, 1)
    except (OSError, StopIteration):
        info["ram_gb"] = None
    pretty = None
    try:
        with open("/etc/os-release") as f:
            for ln in f:
                if ln.startswith("PRETTY_NAME="):
                    pretty = ln.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    info["os"] = f"{pretty} ({platform.platform()})" if pretty else platform.platform()
    info["python"] = platform.python_version()
    try:
        import jax
        import jaxlib

        info["jax"] = jax.__version__
        info["jaxlib"] = jaxlib.__version__
        info["jax_backend"] = jax.default_backend()
    except Exception as exc:  # pragma: no cover - jax is a dependency
        info["jax"] = f"unavailable ({exc})"
    reason = gl_unavailable_reason()
    if reason is None:
        gl = load_gl_peer()
        assert gl is not None
        gi = gl.gl_info() or {}
        info["gl"] = f"{gi.get('renderer')} / {gi.get('version')} ({gi.get('backend')})"
    else:
        info["gl"] = f"unavailable: {reason}"
    try:
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        info["load_average"] = None
    info["speed_witness_ms"] = speed_witness_ms()
    from . import _heap, _xlaflags

    info["settings"] = f"XLA flag {_xlaflags.STATUS}; heap {_heap.STATUS}"
    return info


def _spread(results: dict) -> str:
    """'median m (lo-hi) over n' of the jobs' speed witnesses, or '?'."""
    w = [x for x in results.get("speed_witness_jobs", []) if x is not None]
    if not w:
        return "?"
    return f"median {statistics.median(w):.1f} ({min(w):.1f}-{max(w):.1f}) over {len(w)}"


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.1f}"


def _x(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _med(cell: dict, key: str) -> float | None:
    t = cell.get("times", {}).get(key)
    return t["median"] if t else None


TABLE_HEADER = (
    "effect", "tris", "size", "cover", "first s", "fwd ms", "GL ms", "js/GL",
    "vg ms", "vg/fwd", "jac ms", "jac/fwd", "RSS MB",
)  # fmt: skip


def table_rows(results: dict) -> list[list[str]]:
    """The main table as strings, one list per cell."""
    rows = []
    for c in results.get("cells", []):
        head = [c["effect"], str(c["triangles"]), f"{c['size']}²"]
        if "error" in c:
            rows.append(head + [f"error: {c['error']}"] + [""] * (len(TABLE_HEADER) - 4))
            continue
        ratio = c.get("jaxshade_over_llvmpipe")
        rows.append(
            head + [
                f"{c['coverage']:.0%}", f"{c['first_call_s']:.2f}",
                _ms(_med(c, "forward")), _ms(_med(c, "llvmpipe")),
                _x(ratio) + ("*" if ratio is not None and c["effect"] != "lambert" else ""),
                _ms(_med(c, "value_and_grad")), _x(c.get("vg_over_forward")),
                _ms(_med(c, "jacfwd")), _x(c.get("jacfwd_over_forward")), f"{c['rss_mb']:.0f}",
            ]
        )  # fmt: skip
    return rows


def _text_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=False)]
    lines = ["  ".join(str(h).rjust(w) for h, w in zip(header, widths, strict=False))]
    lines.append("  ".join("-" * w for w in widths))
    for r in rows:
        lines.append("  ".join(str(x).rjust(w) for x, w in zip(r, widths, strict=False)))
    return "\n".join(lines)


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def _batch_kinds_of(b: dict) -> dict:
    """The batch job's kinds; from an earlier run's results (the cameras only, at the top
    level), that one kind."""
    if b.get("kinds"):
        return b["kinds"]
    if not b.get("sequential_over_vmap"):
        return {}
    return {"cameras": {
        "label": f"{b['batch']} cameras, {b['triangles']} tris, {b['size']}²",
        "times": {"batch": b["times"]["vmap"], "sequential": b["times"]["sequential"]},
        "sequential_over_batch": b["sequential_over_vmap"],
        "first_call_s": b["vmap_first_call_s"]}}  # fmt: skip


def _batch_rows(results: dict) -> list[list[str]]:
    b = results.get("batch")
    if not b:
        return []
    if "error" in b:
        return [["error: " + b["error"], "", "", "", "", ""]]
    return [
        [
            k["label"], _ms(_med(k, "batch")), _ms(_med(k, "sequential")),
            _x(k["sequential_over_batch"]), f"{k['first_call_s']:.2f}", f"{b['rss_mb']:.0f}",
        ]
        for k in _batch_kinds_of(b).values()
    ]  # fmt: skip


def worst_batch(batch: dict) -> tuple[float | None, str]:
    """(the largest batch time / sequential time over the batch kinds, which kind)."""
    kinds = _batch_kinds_of(batch).values()
    ratios = [(1.0 / k["sequential_over_batch"], k["label"]) for k in kinds
              if k.get("sequential_over_batch")]  # fmt: skip
    return max(ratios, default=(None, ""))


BATCH_HEADER = ("batch", "batched ms", "sequential ms", "seq/batched", "batched first s",
                "RSS MB")  # fmt: skip


def _check_rows(results: dict) -> list[list[str]]:
    rows = []
    for r in results.get("adversarial_checks", []):
        if "skipped" in r or "error" in r:
            rows.append([r.get("scene", "?"), r.get("skipped", r.get("error", ""))] + [""] * 5)
            continue
        rows.append(
            [r["scene"], r["note"], f"{r['size']}²", f"{r['mismatch']}",
             f"{r['ambiguous_differ']} / {r['ambiguous']}",
             f"{r['ids_jaxshade']} / {r['ids_reference']} (drawn {r['drawn_reference']})",
             "ok" if r["ok"] else "FAIL"]
        )  # fmt: skip
    return rows


CHECK_HEADER = (
    "scene", "at small size", "size", "mismatches", "ambiguous differ / flagged",
    "distinct ids js / ref", "verdict",
)  # fmt: skip


def _adv_rows(results: dict) -> list[list[str]]:
    rows = []
    for r in results.get("adversarial_times", []):
        if "error" in r:
            rows.append([r.get("scene", "?"), "error: " + r["error"], "", "", "", "", ""])
            continue
        med = _med(r, "scene")
        per = 1e9 * med / r["triangles"] if med else None
        rows.append(
            [r["scene"], r["note"], f"{r['size']}²", f"{r['first_call_s']:.2f}", _ms(med),
             f"{per:.0f}" if per is not None else "-", _x(r["over_standard"])]
        )  # fmt: skip
    return rows


ADV_HEADER = (
    "scene", "what", "size", "first s", "raster ms", "ns / tri", "x standard 20k raster",
)  # fmt: skip


def merge_first_calls(samples: list[dict]) -> list[dict]:
    """One entry per effect from the first-call jobs' samples (in effect order): the
    medians of `first_call_s`, `second_call_s`, `optimised_frame_s` and `rss_mb`, with every
    sample's first call in `first_call_samples`. An effect whose samples all failed
    keeps the first error; failed samples are otherwise left out (and noted by `main`)."""
    by_effect: dict[str, list[dict]] = {}
    for f in samples:
        by_effect.setdefault(f.get("effect", "?"), []).append(f)
    out = []
    for effect in sorted(by_effect):
        runs = by_effect[effect]
        ok = [f for f in runs if "error" not in f]
        if not ok:
            out.append(runs[0])
            continue
        entry = {k: v for k, v in ok[0].items() if k != "sample"}
        for key in ("first_call_s", "second_call_s", "optimised_frame_s", "rss_mb"):
            values = [f[key] for f in ok if f.get(key) is not None]
            if values:
                entry[key] = float(np.median(values))
        entry["first_call_samples"] = [f["first_call_s"] for f in ok]
        out.append(entry)
    return out


def second_processes(samples: list[dict]) -> list[dict]:
    """One entry per effect from its two processes sharing a cache: {effect, mesh,
    `cached_first_s` (process 1's first call, filling the cache), `second_process_s`
    (process 2's first call)}, or the first error."""
    out = []
    for effect in sorted({f.get("effect", "?") for f in samples}):
        runs = {f.get("process"): f for f in samples if f.get("effect") == effect}
        bad = [f for f in runs.values() if "error" in f]
        if bad or 2 not in runs:
            out.append({"effect": effect, "error": bad[0]["error"] if bad else "no process 2"})
            continue
        out.append({"effect": effect, "mesh": runs[2].get("mesh"),
                    "cached_first_s": runs[1]["first_call_s"] if 1 in runs else None,
                    "second_process_s": runs[2]["first_call_s"]})  # fmt: skip
    return out


def _first_rows(results: dict) -> list[list[str]]:
    rows = []
    second = {f["effect"]: f for f in results.get("second_process", [])}
    for f in results.get("first_calls", []):
        again = second.get(f.get("effect"), {})
        later = "error" if "error" in again else _s(again.get("second_process_s"))
        if "error" in f:
            rows.append([f.get("effect", "?"), "error: " + f["error"], "", "", "", later])
        else:
            first = f"{f['first_call_s']:.2f}"
            many = f.get("first_call_samples") or []
            if len(many) > 1:
                first += f" ({min(many):.2f}-{max(many):.2f})"
            rows.append([
                f["effect"], f["mesh"], first, _ms(f["second_call_s"]),
                _ms(f.get("optimised_frame_s")), later,
            ])  # fmt: skip
    return rows


def _s(x: float | None) -> str:
    return "" if x is None else f"{x:.2f}"


FIRST_HEADER = ("effect", "mesh", "first call s: median (range)", "second call ms",
                "optimised frame ms", "second process s")  # fmt: skip


def _lin_rows(results: dict) -> list[list[str]]:
    def span(r):
        if r["kind"] == "pixels":
            return f"{math.isqrt(r['from'])}² -> {math.isqrt(r['to'])}²"
        return f"{r['from']} -> {r['to']}"

    return [
        [r["source"], r["effect"], r["kind"], r["fixed"], span(r), _x(r["ratio"]),
         _x(r["calibrated"]), _x(r["per_step"]) + (" /2T" if r["kind"] == "triangles" else " /4P")]
        for r in results.get("linearity", [])
    ]  # fmt: skip


LIN_HEADER = (
    "source", "effect", "grows", "at", "step", "ratio", "calibrated", "per 2T or 4P",
)  # fmt: skip


def _target_rows(results: dict) -> list[list[str]]:
    out = []
    for t in results.get("targets", []):
        v = t["value"]
        if v is None:
            text = "-"
        elif "RSS" in t["target"]:
            text = f"{v:.0f} MiB"
        elif "first call" in t["target"]:
            text = f"{v:.2f} s"
        else:
            text = f"{v:.2f}"
        out.append([t["target"], t["limit"], text, t["where"], t["status"]])
    return out


TARGET_HEADER = ("target", "limit", "measured", "where", "status")


def format_report(results: dict) -> str:
    """The printed report: every table as aligned text."""
    parts = [_text_table(TABLE_HEADER, table_rows(results))]
    notes = results.get("notes", [])
    for title, header, rows in (
        ("Batch", BATCH_HEADER, _batch_rows(results)),
        ("First call of every effect", FIRST_HEADER, _first_rows(results)),
        ("Linearity (forward)", LIN_HEADER, _lin_rows(results)),
        ("Adversarial correctness (vs tests/reference.py)", CHECK_HEADER, _check_rows(results)),
        ("Adversarial timing", ADV_HEADER, _adv_rows(results)),
        ("Targets", TARGET_HEADER, _target_rows(results)),
    ):
        if rows:
            parts.append(f"{title}\n" + _text_table(header, rows))
    if notes:
        parts.append("Notes\n" + "\n".join(f"- {n}" for n in notes))
    return "\n\n".join(parts)


def write_markdown(results: dict, path: str) -> None:
    """Write BENCHMARKS.md: machine, date, tables with ratios, targets, adversarial rows."""
    m = results.get("machine", {})
    mode = "`--quick`" if results.get("quick") else "full run"
    lines = [
        "# jaxshade benchmarks",
        "",
        f"Generated by `python benchmarks/run.py` ({mode}) on {results.get('date', '?')}, "
        f"in {results.get('wall_s', 0):.0f} s.",
        "",
        "## Machine",
        "",
        f"- CPU: {m.get('cpu')} ({m.get('cores')} cores)",
        f"- RAM: {m.get('ram_gb')} GB",
        f"- OS: {m.get('os')}",
        f"- Python {m.get('python')}, jax {m.get('jax')} (jaxlib {m.get('jaxlib')}, "
        f"backend {m.get('jax_backend')})",
        f"- OpenGL peer: {m.get('gl')}",
        f"- Load average at start / end: {m.get('load_average')} / "
        f"{results.get('load_average_end')}",
        f"- Speed witness (`_bench.speed_witness_ms`, a fixed Python loop; about 15 ms when "
        f"the 2-core benchmark machine is fast): {m.get('speed_witness_ms')} ms at the start, "
        f"{results.get('speed_witness_end_ms')} at the end, {_spread(results)} in the jobs",
        f"- jaxshade's process settings (jaxshade._xlaflags, jaxshade._heap): "
        f"{m.get('settings', '?')}",
        "",
        "## How it was measured",
        "",
        "Standard scene: an icosphere (1,280 / 20,480 / 81,920 triangles) seen from "
        f"{camera_distance():.3f} units with a {FOV_Y:g}° field of view, so that it covers "
        f"about {COVERAGE:.0%} of the square viewport (`cover`: measured by `rasterize`). "
        "Every cell runs in a fresh process: `first s` is the first `render` call there "
        "(graph build + trace + XLA compile + one frame: a real cold compile, persistent "
        "compilation cache off). After warm-up, the forward frame, `value_and_grad` of an "
        "image MSE with respect to all parameters, `jacfwd` with respect to 3 parameters and "
        "the llvmpipe frame (same mesh, camera, Lambert in GLSL; draw + `fbo.read` of the "
        f"float32 RGBA buffer) are timed in {results.get('rounds')} interleaved rounds; "
        "times are medians, ratios are medians of per-round ratios. `RSS MB` is the peak "
        "RSS of the cell's process after the jaxshade work (before OpenGL starts).",
        "",
        "## Results",
        "",
        _md_table(TABLE_HEADER, table_rows(results)),
        "",
        "`*`: cel-shading against the llvmpipe **Lambert** frame of the same mesh, camera and "
        "size (the GL peer implements Lambert only).",
    ]
    for title, header, rows in (
        ("Batch (8 views in one batch vs 8 sequential calls)", BATCH_HEADER,
         _batch_rows(results)),
        (f"First call of every effect ({FIRST_CALL_SAMPLES} fresh processes each, interleaved)",
         FIRST_HEADER, _first_rows(results)),
        ("Linearity (forward times)", LIN_HEADER, _lin_rows(results)),
        ("Targets", TARGET_HEADER, _target_rows(results)),
        ("Adversarial scenes: correctness against tests/reference.py", CHECK_HEADER,
         _check_rows(results)),
        ("Adversarial scenes: rasterization time", ADV_HEADER, _adv_rows(results)),
    ):  # fmt: skip
        if rows:
            lines += ["", f"## {title}", "", _md_table(header, rows)]
    if results.get("adversarial_times"):
        lines += [
            "",
            "Rasterization only (`jax.jit(rasterize)` on clip positions), median of "
            f"{results.get('rounds')} rounds interleaved with the standard 20k scene's "
            "rasterization at the same size; `x standard` is the median per-round ratio.",
        ]
    notes = results.get("notes", [])
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    text = "\n".join(lines) + "\n"
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------
# Entry point


def main(
    quick: bool = False,
    out: str | None = None,
    sizes: str | Iterable[int] | None = None,
    markdown: str | None = None,
) -> int:
    """Run the benchmark, print the tables, write the JSON (`out`) and markdown files.

    Returns the process exit status (0; 2 for bad arguments).
    """
    from tqdm import tqdm

    try:
        size_list = parse_sizes(sizes, quick)
    except ValueError as exc:
        print(f"jaxshade bench: error: {exc}", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    notes: list[str] = []
    fx_reason = effects_available()
    if fx_reason:
        print(f"note: skipping the cel-shading cells: {fx_reason}")
        notes.append(f"cel-shading skipped: {fx_reason}")
    gl_reason = gl_unavailable_reason()
    if gl_reason:
        print(f"note: no OpenGL peer, llvmpipe columns left empty: {gl_reason}")
        notes.append(f"OpenGL peer unavailable: {gl_reason}")
    if load_reference() is None:
        notes.append("tests/reference.py not found: adversarial correctness checks skipped")
    results: dict[str, Any] = {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "quick": quick,
        "sizes": list(size_list),
        "rounds": QUICK_ROUNDS if quick else ROUNDS,
        "machine": machine_info(),
        "camera_distance": camera_distance(),
        "cells": [],
        "first_calls": [],
        "second_process": [],
        "speed_witness_jobs": [],
        "adversarial_checks": [],
        "adversarial_times": [],
    }
    jobs = plan(quick, size_list, fx_reason is None)
    bar = tqdm(jobs, desc="bench", unit="job", file=sys.stderr)
    for job in bar:
        bar.set_postfix_str(job.label)
        res = run_job(job.kind, job.spec)
        results["speed_witness_jobs"].append(res.get("speed_witness_ms"))
        if "error" in res:
            tqdm.write(f"{job.label}: {res['error']}", file=sys.stderr)
            notes.append(f"{job.label} failed: {res['error']}")
        if job.kind == "cell":
            results["cells"].append({**job.spec, **res})
        elif job.kind == "batch":
            results["batch"] = {**job.spec, **res}
        elif job.kind == "first-call" and "process" in job.spec:
            results["second_process"].append({**job.spec, **res})
        elif job.kind == "first-call":
            results["first_calls"].append({**job.spec, **res})
        elif job.kind == "linearity":
            results["linearity_run"] = {**job.spec, **res}
        elif job.kind == "adversarial-check":
            results["adversarial_checks"] = res.get("checks", [{"scene": "all", **res}])
        else:
            results["adversarial_times"].append({**job.spec, **res})
    bar.close()
    shutil.rmtree(_second_process_caches(), ignore_errors=True)
    results["first_calls"] = merge_first_calls(results["first_calls"])
    results["second_process"] = second_processes(results["second_process"])
    results["linearity"] = linearity(results)
    results["targets"] = targets(results)
    for c in _cells(results):
        if "gl_mean_abs_diff" in c and c["gl_mean_abs_diff"] > 0.02:
            notes.append(
                f"lambert {c['triangles']} {c['size']}²: jaxshade and llvmpipe images differ "
                f"by {c['gl_mean_abs_diff']:.3f} (mean abs, interior pixels)"
            )
    if quick:
        notes.append(
            "quick run: 80k triangles, 1024², most cel cells, the batch row, other effects' "
            "first calls and the adversarial timings are not measured; linearity comes from "
            "the table (cells in separate processes, calibrated), which is noisier than the "
            "full run's in-process measurement"
        )
    results["notes"] = notes
    try:
        results["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        results["load_average_end"] = None
    results["speed_witness_end_ms"] = speed_witness_ms()
    results["wall_s"] = time.perf_counter() - t_start
    if out:  # the files first: a closed stdout must not lose them
        with open(out, "w") as f:
            json.dump(results, f, indent=1)
    if markdown:
        write_markdown(results, markdown)
    print(format_report(results))
    print(f"\n{len(jobs)} jobs in {results['wall_s']:.0f} s")
    for path in (out, markdown):
        if path:
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
