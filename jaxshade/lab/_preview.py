"""The lab's renders: the shader's image and its nodes' values, each one compiled call.

`Scene` holds the shader of one graph version and draws, under one `jax.jit` each:

- `image(params)`: the file's scene (`LoadedShader.render_scene`) at the lab's size;
  parameter values are arguments of the compiled function, so a new value never
  recompiles (`traces` counts the traces, for tests and the page);
- `values(nodes, params)`: the values of any nodes per pixel from ONE compiled
  function per graph version: the selector shader (`_graph.selector_document`) draws
  the node its index parameter names (a vertex-stage node interpolated), so previewing
  one node or all of them, in any order, never compiles again; each node is one call.
  Where any node is NaN or infinite the selector's sums are too (0 * NaN); then the
  requested nodes are drawn exactly, one draw per node in one jit compiled per set of
  nodes (`_graph.preview_documents`), so a NaN is reported at the node that makes it.

`colorize` turns a value image into what the page shows: a scalar as grey scaled to its
range, 2 to 4 components as colour (clamped to [0, 1]), NaN and infinities in the
warning colour `WARNING`, and the background as a dark checker.
"""

from __future__ import annotations

import base64
import io
import threading
import time as _time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxshade as js

from . import _graph


__all__ = ["WARNING", "Scene", "colorize", "png_data_url"]

WARNING = (1.0, 0.0, 1.0)
"""Magenta: pixels whose value is NaN or infinite."""


def png_data_url(rgba: np.ndarray) -> str:
    """A ``data:image/png;base64,...`` URL of an (H, W, 3 or 4) float image in [0, 1]."""
    from PIL import Image

    u8 = (np.clip(np.nan_to_num(np.asarray(rgba, np.float64)), 0, 1) * 255 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(u8).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def colorize(value: np.ndarray, covered: np.ndarray, size: int) -> tuple[np.ndarray, dict]:
    """What the page draws for a node's value.

    Args:
        value: (H, W, 4) float32, the node's components (then 0s, alpha 1) per pixel.
        covered: (H, W) bool, where a fragment was drawn.
        size: the node's component count, 1 to 4.

    Returns:
        (H, W, 3) float in [0, 1], and {"range": [lo, hi] of the finite covered values
        (None if none), "nonfinite": count of covered NaN/inf pixels, "size": size}.
    """
    v = np.asarray(value, np.float64)[..., :size]
    bad = covered & ~np.all(np.isfinite(v), axis=-1)
    good = covered & ~bad
    lo = hi = None
    if good.any():
        lo, hi = float(v[good].min()), float(v[good].max())
    if size == 1:
        span = (hi - lo) if lo is not None and hi is not None and hi > lo else 1.0
        g = (v[..., 0] - (lo or 0.0)) / span if lo is not None else v[..., 0]
        rgb = np.repeat(g[..., None], 3, axis=-1)
    else:
        rgb = np.zeros(v.shape[:2] + (3,))
        rgb[..., : min(size, 3)] = v[..., :3]
    rgb = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    h, w = covered.shape
    yy, xx = np.mgrid[0:h, 0:w]
    checker = np.where(((yy // 4 + xx // 4) % 2)[..., None] == 0, 0.16, 0.22)
    out = np.where(covered[..., None], rgb, checker)
    out[bad] = WARNING
    return out, {"range": None if lo is None else [lo, hi], "nonfinite": int(bad.sum()),
                 "size": size}  # fmt: skip


def _parse(doc: dict):
    import json

    return js.parse_shader(json.dumps(doc))


class Scene:
    """One graph version's compiled draws (see the module docstring).

    Args:
        file_doc: the graph as a valid shader-file document (`_graph.compile_graph`).
        shader: its `LoadedShader`.
        size: (W, H) of the lab's images.
    """

    def __init__(self, file_doc: dict, shader, size: tuple[int, int]):
        self.doc = file_doc
        self.shader = shader
        self.size = (int(size[0]), int(size[1]))
        self.infos = dict(shader.parameter_info)
        self.traces = 0  # traces of the image function (one per compile)
        self.value_traces = 0
        self._lock = threading.Lock()
        self._image = jax.jit(self._draw)
        self._values: dict[tuple, tuple] = {}
        self._selector: tuple | None = None
        sc = shader.scene or {}
        self.multipass = "passes" in sc

    def rebind(self, file_doc: dict, shader) -> None:
        """Take an edited graph that draws the same image (`_graph.live_key` equal: only
        nodes that reach no output, positions or parameter values differ): the compiled
        image is kept; node values are compiled again on demand (positions moved)."""
        with self._lock:
            self.doc, self.shader = file_doc, shader
            self.infos = dict(shader.parameter_info)
            self._values.clear()
            self._selector = None

    # -- parameters ---------------------------------------------------------------------
    def defaults(self) -> dict[str, list[float]]:
        """{name: flat values}: the scene's values, else the declared defaults."""
        sc = self.shader.scene or {}
        own = dict(sc.get("params") or {})
        out = {}
        for name, info in self.infos.items():
            v = own.get(name, info.default)
            out[name] = [float(x) for x in np.asarray(v, np.float64).reshape(-1)]
        return out

    def arrays(self, params: dict | None) -> dict[str, jax.Array]:
        """Every parameter as a float32 array of its declared shape (`params` override)."""
        vals = self.defaults()
        for k, v in (params or {}).items():
            if k not in self.infos:
                raise ValueError(f"unknown parameter {k!r}; valid: {', '.join(sorted(self.infos))}")
            flat = np.asarray(v, np.float64).reshape(-1)
            if flat.size != len(vals[k]) or not np.all(np.isfinite(flat)):
                raise ValueError(
                    f"parameter {k!r} takes {len(vals[k])} finite number(s), got {v!r}"
                )
            vals[k] = list(flat)
        return {k: jnp.asarray(np.asarray(v, np.float32).reshape(self.infos[k].shape))
                for k, v in vals.items()}  # fmt: skip

    # -- the image ----------------------------------------------------------------------
    def _draw(self, params):
        self.traces += 1
        return self.shader.render_scene(self.size, params=params)

    def image(self, params: dict | None = None) -> tuple[np.ndarray, float]:
        """((H, W, 4) float32 image, milliseconds of the compiled call)."""
        p = self.arrays(params)
        with self._lock:
            t0 = _time.perf_counter()
            img = jax.block_until_ready(self._image(p))
            ms = (_time.perf_counter() - t0) * 1e3
        return np.asarray(img), ms

    # -- node values --------------------------------------------------------------------
    def _draw_args(self):
        """(mesh, camera, render keywords) of the scene's one draw, for previews."""
        sh = self.shader
        kw = dict(sh.render_kwargs())
        kw.pop("background", None)
        sc = sh.scene or {}
        kw.update({k: sc[k] for k in ("transform", "culling") if sc.get(k) is not None})
        return sh.default_mesh(), sh.default_camera(aspect=self.size[0] / self.size[1]), kw

    def _draw_value(self, shader, mesh, cam, kw, params):
        """(H, W, 4) image of a preview shader (`_graph._preview_base`): its one draw, or
        for a multi-pass scene the passes with it as the main pass."""
        if self.multipass:
            return jnp.asarray(shader.render_scene(self.size, params=params))
        own = {p.name for p in shader.program.params}
        return js.render(shader, mesh, cam, self.size,
                         params={k: v for k, v in params.items() if k in own},
                         background=(0.0, 0.0, 0.0, 0.0), antialias=False, **kw)  # fmt: skip

    def _selector_fn(self):
        """(jit of (params, index) -> (H, W, 4) image, drawable nodes, index name)."""
        if self._selector is not None:
            return self._selector
        doc, kept, name = _graph.selector_document(self.doc, self.shader)
        sel = _parse(doc)
        mesh, cam, kw = self._draw_args()

        def f(params, index):
            self.value_traces += 1
            return self._draw_value(sel, mesh, cam, kw, dict(params, **{name: index}))

        self._selector = (jax.jit(f), kept, name)
        return self._selector

    def _values_fn(self, nodes: tuple[int, ...]):
        """The exact path: one jit drawing each node of `nodes` as its own colour."""
        hit = self._values.get(nodes)
        if hit is not None:
            return hit
        docs, kept = _graph.preview_documents(self.doc, self.shader, list(nodes))
        shaders = [_parse(d) for d in docs]
        mesh, cam, kw = self._draw_args()

        def f(params):
            self.value_traces += 1
            return jnp.stack([self._draw_value(s, mesh, cam, kw, params) for s in shaders])

        hit = (jax.jit(f), kept)
        if len(self._values) > 8:
            self._values.clear()
        self._values[nodes] = hit
        return hit

    def drawable(self) -> list[int]:
        """The nodes (positions) a preview can draw: every node of 1 to 4 components that
        is not a constant (a constant's value is its title; matrices have no picture)."""
        return _graph.drawable(self.shader)

    def raw_values(self, nodes: list[int], params: dict | None = None):
        """((len(drawn), H, W, 4) float32 values of the drawable nodes among `nodes`, in
        the order given; (H, W) bool coverage), as `values` computes them."""
        kept, stack = self._evaluate(nodes, params)
        order = [kept.index(int(n)) for n in nodes if int(n) in kept]
        return stack[order], stack[-1, ..., 3] > 0.5

    def _evaluate(self, nodes: list[int], params: dict | None):
        """(kept node ids, (len(kept) + 1, H, W, 4) values, the last being coverage)."""
        info = _graph.node_info(self.shader)
        key = tuple(sorted({int(n) for n in nodes if int(n) in info}))
        p = self.arrays(params)
        with self._lock:
            fn, drawable, _name = self._selector_fn()
            kept = [k for k in key if k in drawable]
            idx = [drawable.index(k) for k in kept] + [-1]  # -1: the coverage
            stack = np.stack([np.asarray(fn(p, jnp.float32(i))) for i in idx])
            if np.all(np.isfinite(stack)):
                return kept, stack
            # a NaN or infinity somewhere leaks into every sum: draw these nodes exactly
            fn, kept = self._values_fn(key)
            return kept, np.asarray(jax.block_until_ready(fn(p)))

    def values(self, nodes: list[int], params: dict | None = None) -> dict[int, dict]:
        """{node: {"png": data URL, "range", "nonfinite", "size"}} of the drawable nodes
        among `nodes` (positions), from one compiled function (see the module docstring)."""
        info = _graph.node_info(self.shader)
        kept, stack = self._evaluate(nodes, params)
        covered = stack[-1, ..., 3] > 0.5
        out: dict[int, Any] = {}
        for k, img in zip(kept, stack[:-1], strict=False):
            rgb, meta = colorize(img, covered, info[k]["size"])
            out[k] = {"png": png_data_url(rgb), **meta}
        return out
