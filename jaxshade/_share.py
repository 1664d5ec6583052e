"""`jaxshade share`: one self-contained HTML page that draws an effect live in WebGL2.

The page holds everything inline (no network access at view time): the GLSL ES 3.00
sources of `to_glsl`, the mesh arrays and textures as base64, the uniform values and the
camera as JSON, and a small runtime written for this page (no library). It animates the
`time` built-in when the shader reads it, and orbits the camera around its target when
the canvas is dragged. The built-in matrices are recomputed in the page from the camera
exactly as `jaxshade._render._builtins` computes them (same look-at and projection).

Page URL options, after ``#``: ``t=SECONDS`` freezes the time (no animation), e.g.
``page.html#t=0.5``. The page exposes ``window.jaxshade`` = {``ready`` (true after the
first frame), ``frames``, ``error``, ``orbit(dx, dy)``, ``setTime(t)``,
``setParam(name, value)``, ``draw()``} for tests and embedding pages. With ``controls``,
a slider under the canvas sets each scalar parameter.

Known limits: particle effects sort their quads back to front in Python each frame; the
page draws them in the order sorted for the initial camera and time. Multi-pass effects
are not covered (`to_glsl` raises).
"""

from __future__ import annotations

import base64
import html
import json
from typing import Any

import numpy as np

from ._glsl import to_glsl


__all__ = ["iframe_snippet", "share_page"]


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _camera_dict(cam) -> dict:
    return {
        "eye": [float(x) for x in np.asarray(cam.eye)],
        "target": [float(x) for x in np.asarray(cam.target)],
        "up": [float(x) for x in np.asarray(cam.up)],
        "fov_y": float(np.asarray(cam.fov_y)),
        "aspect": float(np.asarray(cam.aspect)),
        "near": float(np.asarray(cam.near)),
        "far": float(np.asarray(cam.far)),
        "ortho": bool(cam.ortho),
        "width": float(np.asarray(cam.width)) if cam.ortho else 0.0,
    }


def share_page(
    effect,
    size: tuple[int, int] = (256, 256),
    *,
    params: dict | None = None,
    time: float | None = None,
    title: str | None = None,
    controls: bool = False,
) -> str:
    """The HTML text of the live page for `effect` (a registered effect instance: its
    default mesh, camera, background and textures are used) at canvas `size` (W, H).

    `params` override parameter values; `time` is the start time (default the effect's
    `render_kwargs()` time, or 0); `controls` adds a slider under the canvas for each
    scalar parameter (range: its bounds, else around its default; integers step by 1;
    `slider_count` of them). Raises `GLSLExportError` for multi-pass effects.
    """
    w_img, h_img = (int(s) for s in size)
    glsl = to_glsl(effect, dialect="webgl2")
    kw = dict(effect.render_kwargs()) if hasattr(effect, "render_kwargs") else {}
    t0 = float(kw.get("time", 0.0) if time is None else time)
    mesh = effect.prepare_mesh(effect.default_mesh())
    cam = effect.default_camera(aspect=w_img / h_img)
    if hasattr(effect, "passes") and hasattr(effect, "render_scene"):
        (draw,) = effect.passes(mesh, cam, params, t0)  # particles: sorted for this view
        mesh = draw.mesh
    arrays = glsl.mesh_arrays(mesh)
    uniforms = glsl.uniform_values(cam, params, time=t0, size=(w_img, h_img))
    background = [float(x) for x in np.asarray(kw.get("background", (0, 0, 0, 1))).reshape(-1)]
    if len(background) == 3:
        background.append(1.0)
    samplers = []
    if glsl.samplers:
        levels = glsl.texture_levels(kw.get("textures") or {})
        for s in glsl.samplers:
            lv = levels[s.name]
            samplers.append(
                {
                    "name": s.name,
                    "unit": s.unit,
                    "min": s.gl_min_filter,
                    "mag": s.gl_mag_filter,
                    "wrap": s.gl_wrap,
                    "levels": [
                        {
                            "w": int(a.shape[1]),
                            "h": int(a.shape[0]),
                            "data": _b64(np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)),
                        }
                        for a in lv
                    ],
                }
            )
    xf = np.eye(4, dtype=np.float32)
    data: dict[str, Any] = {
        "vertex": glsl.vertex,
        "fragment": glsl.fragment,
        "size": [w_img, h_img],
        "attributes": [
            {
                "name": a.name,
                "location": a.location,
                "size": a.size,
                "data": _b64(arrays.attributes[a.name].astype(np.float32)),
            }
            for a in glsl.attributes
        ],  # fmt: skip
        "indices": _b64(arrays.indices.astype(np.uint32)),
        "count": int(arrays.indices.size),
        "uniforms": [
            {
                "name": u.name,
                "kind": u.kind,
                "source": u.source,
                "type": u.type,
                "value": [float(x) for x in uniforms[u.name]],
                "integer": u.integer,
                "range": _slider_range(u.default, u.bounds) if u.size == 1 else None,
            }
            for u in glsl.uniforms
        ],  # fmt: skip
        "samplers": samplers,
        "controls": bool(controls),
        "states": glsl.states,
        "background": background,
        "camera": _camera_dict(cam),
        "transform": [float(x) for x in xf.reshape(-1)],  # row-major, column vectors
        "transform_inverse": [float(x) for x in np.linalg.inv(xf).reshape(-1)],
        "time": t0,
        "animated": "time" in glsl.program.builtins,
    }
    name = title or getattr(effect, "name", None) or type(effect).__name__
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return _PAGE.format(
        title=html.escape(f"jaxshade: {name}"), w=w_img, h=h_img, data=payload, runtime=_RUNTIME
    )


def _slider_range(default, bounds) -> list[float]:
    d = float(default[0]) if default else 0.0
    lo, hi = bounds if bounds is not None else (None, None)
    span = 2.0 * max(abs(d), 1.0)
    lo = (d - span / 2 if d < 0 else 0.0) if lo is None else float(lo)
    hi = lo + span if hi is None else float(hi)
    return [lo, max(hi, lo + 1e-6)]


def slider_count(effect) -> int:
    """The number of sliders `share_page(effect, controls=True)` shows (scalar parameters)."""
    return sum(1 for p in effect.program.params if p.size == 1)


def iframe_snippet(src: str, size: tuple[int, int], title: str) -> str:
    """The ``<iframe>`` tag that embeds the page at `src` (a URL or relative path)."""
    w_img, h_img = (int(s) for s in size)
    return (
        f'<iframe src="{html.escape(src, quote=True)}" width="{w_img}" height="{h_img}" '
        f'style="border:0" title="{html.escape(title, quote=True)}" loading="lazy"></iframe>'
    )


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta name="generator" content="jaxshade share">
<style>html,body{{margin:0;padding:0;background:#000;overflow:hidden}}
canvas{{display:block;width:{w}px;height:{h}px;cursor:grab;touch-action:none}}
#err{{position:absolute;top:0;left:0;color:#f66;font:12px monospace;white-space:pre}}
#controls label{{display:flex;gap:6px;align-items:center;height:26px;color:#ddd;
font:11px sans-serif;padding:0 4px}}#controls input{{flex:1;min-width:0}}</style>
</head><body>
<canvas id="c" width="{w}" height="{h}"></canvas><div id="err"></div><div id="controls"></div>
<script id="jaxshade-data" type="application/json">{data}</script>
<script>
{runtime}
</script>
</body></html>
"""

# The page's runtime: WebGL2, no library. Matrices are computed row-major (math order,
# column vectors, as jaxshade's Camera) and uploaded column-major (transposed).
_RUNTIME = r"""
"use strict";
(function () {
  const D = JSON.parse(document.getElementById("jaxshade-data").textContent);
  const api = { ready: false, frames: 0, error: null };
  window.jaxshade = api;
  function fail(msg) {
    api.error = String(msg);
    document.getElementById("err").textContent = api.error;
    console.error("jaxshade: " + api.error);
  }
  function bytes(b64) {
    const s = atob(b64), out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  const canvas = document.getElementById("c");
  const gl = canvas.getContext("webgl2", { antialias: false, alpha: false, depth: true,
                                          preserveDrawingBuffer: true });
  if (!gl) { fail("WebGL2 is not available in this browser"); return; }

  function shader(type, src) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }
  let prog;
  try {
    prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, D.vertex));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, D.fragment));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
  } catch (e) { fail(e.message || e); return; }
  gl.useProgram(prog);

  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  for (const a of D.attributes) {
    const buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(bytes(a.data).buffer), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(a.location);
    gl.vertexAttribPointer(a.location, a.size, gl.FLOAT, false, 0, 0);
  }
  const ibo = gl.createBuffer();
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibo);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(bytes(D.indices).buffer), gl.STATIC_DRAW);

  for (const s of D.samplers) {
    const tex = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0 + s.unit);
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    s.levels.forEach(function (lv, k) {
      gl.texImage2D(gl.TEXTURE_2D, k, gl.RGBA8, lv.w, lv.h, 0, gl.RGBA, gl.UNSIGNED_BYTE,
                    bytes(lv.data));
    });
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAX_LEVEL, s.levels.length - 1);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl[s.min]);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl[s.mag]);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl[s.wrap]);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl[s.wrap]);
    const loc = gl.getUniformLocation(prog, s.name);
    if (loc) gl.uniform1i(loc, s.unit);
  }

  // --- matrices: row-major 4x4 arrays (m[4 * r + c]), column vectors -------------------
  function mul(a, b) {
    const o = new Array(16).fill(0);
    for (let r = 0; r < 4; r++) for (let c = 0; c < 4; c++)
      for (let k = 0; k < 4; k++) o[4 * r + c] += a[4 * r + k] * b[4 * k + c];
    return o;
  }
  function T(m) {  // row-major -> column-major (GL's upload order)
    const o = [];
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) o.push(m[4 * r + c]);
    return o;
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) {
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function unit(a) { const n = Math.sqrt(dot(a, a)); return [a[0] / n, a[1] / n, a[2] / n]; }
  function view(cam) {  // jaxshade Camera.view_matrix
    const f = unit(sub(cam.target, cam.eye)), s = unit(cross(f, cam.up)), u = cross(s, f);
    const rot = [s, u, [-f[0], -f[1], -f[2]]];
    const m = [];
    for (let r = 0; r < 3; r++) m.push(rot[r][0], rot[r][1], rot[r][2], -dot(rot[r], cam.eye));
    m.push(0, 0, 0, 1);
    return m;
  }
  function projection(cam) {  // jaxshade Camera.projection_matrix
    const n = cam.near, fa = cam.far;
    if (cam.ortho) {
      const h = cam.width / 2, w = h * cam.aspect;
      return [1 / w, 0, 0, 0, 0, 1 / h, 0, 0,
              0, 0, -2 / (fa - n), -(fa + n) / (fa - n), 0, 0, 0, 1];
    }
    const t = 1 / Math.tan(cam.fov_y * Math.PI / 360);
    return [t / cam.aspect, 0, 0, 0, 0, t, 0, 0,
            0, 0, -(fa + n) / (fa - n), -2 * fa * n / (fa - n), 0, 0, -1, 0];
  }

  const cam = D.camera, M = D.transform, Minv = D.transform_inverse;
  const uni = {};
  for (const u of D.uniforms) uni[u.name] = { u: u, loc: gl.getUniformLocation(prog, u.name) };
  function setUniform(e, v) {
    const u = e.u, loc = e.loc;
    if (!loc) return;
    const a = new Float32Array(v);
    if (u.type === "float") gl.uniform1fv(loc, a);
    else if (u.type === "vec2") gl.uniform2fv(loc, a);
    else if (u.type === "vec3") gl.uniform3fv(loc, a);
    else if (u.type === "vec4") gl.uniform4fv(loc, a);
    else if (u.type === "mat3") gl.uniformMatrix3fv(loc, false, a);
    else if (u.type === "mat4") gl.uniformMatrix4fv(loc, false, a);
    else gl.uniform1fv(loc, a);  // float[N]
  }
  for (const k in uni) if (uni[k].u.kind === "parameter") setUniform(uni[k], uni[k].u.value);
  function slider(e) {  // one range input per scalar parameter (--controls)
    const u = e.u, label = document.createElement("label"), input = document.createElement("input");
    const out = document.createElement("span");
    label.textContent = u.source.replace(/_/g, " ");
    input.type = "range"; input.className = "js-slider"; input.dataset.param = u.source;
    input.min = u.range[0]; input.max = u.range[1];
    input.step = u.integer ? 1 : (u.range[1] - u.range[0]) / 200;
    input.value = u.value[0];
    out.textContent = u.value[0].toPrecision(3);
    input.addEventListener("input", function () {
      const v = parseFloat(input.value);
      u.value = [v]; out.textContent = v.toPrecision(3);
      setUniform(e, u.value); draw();
    });
    label.appendChild(input); label.appendChild(out);
    document.getElementById("controls").appendChild(label);
  }
  if (D.controls) {
    for (const k in uni) if (uni[k].u.kind === "parameter" && uni[k].u.range) slider(uni[k]);
  }
  api.setParam = function (name, v) {  // by canonical name; a number or an array
    for (const k in uni) {
      if (uni[k].u.source !== name) continue;
      uni[k].u.value = [].concat(v);
      setUniform(uni[k], uni[k].u.value);
    }
    draw();
  };

  function builtins(t) {  // jaxshade._render._builtins, for the current camera
    const V = view(cam), P = projection(cam), eye4 = [cam.eye[0], cam.eye[1], cam.eye[2], 1];
    const loc = [0, 1, 2, 3].map(function (r) {
      const m = Minv.slice(4 * r, 4 * r + 4);
      return m[0] * eye4[0] + m[1] * eye4[1] + m[2] * eye4[2] + m[3];
    });
    return {
      local_to_screen_matrix: T(mul(P, mul(V, M))), local_to_world_matrix: T(M),
      world_to_local_matrix: T(Minv), world_to_screen_matrix: T(mul(P, V)),
      world_to_view_matrix: T(V), local_to_view_matrix: T(mul(V, M)), projection_matrix: T(P),
      camera_position: eye4, camera_local_position: loc,
      camera_direction: unit(sub(cam.target, cam.eye)), camera_near: [cam.near],
      camera_far: [cam.far], viewport_size: [D.size[0], D.size[1]], time: [t],
    };
  }

  const st = D.states;
  const hash = new URLSearchParams(location.hash.slice(1));
  let frozen = hash.has("t"), time = frozen ? parseFloat(hash.get("t")) : D.time;
  const start = performance.now();
  function draw() {
    try {
      gl.viewport(0, 0, D.size[0], D.size[1]);
      const bg = D.background;
      gl.clearColor(bg[0], bg[1], bg[2], bg[3]);
      gl.clearDepth(1.0);
      gl.depthMask(true);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST); gl.depthFunc(gl.LESS); gl.depthMask(!!st.depth_write);
      gl.frontFace(gl.CCW);
      if (st.culling === "none") gl.disable(gl.CULL_FACE);
      else { gl.enable(gl.CULL_FACE); gl.cullFace(st.culling === "front" ? gl.FRONT : gl.BACK); }
      if (st.gl_blend[0] === "ONE" && st.gl_blend[1] === "ZERO") gl.disable(gl.BLEND);
      else { gl.enable(gl.BLEND); gl.blendFunc(gl[st.gl_blend[0]], gl[st.gl_blend[1]]); }
      const b = builtins(time);
      for (const k in uni) if (uni[k].u.kind === "builtin") setUniform(uni[k], b[uni[k].u.source]);
      gl.drawElements(gl.TRIANGLES, D.count, gl.UNSIGNED_INT, 0);
      api.frames++;
      api.ready = true;
      const err = gl.getError();
      if (err !== gl.NO_ERROR) fail("WebGL error " + err);
    } catch (e) { fail(e.message || e); }
  }
  function frame() {
    if (!frozen && D.animated) time = D.time + (performance.now() - start) / 1000;
    draw();
    if (D.animated && !frozen) requestAnimationFrame(frame);
  }
  // orbit: drag rotates the eye about the target (around `up`, then around the side axis)
  function rotate(v, axis, ang) {  // Rodrigues
    const k = unit(axis), c = Math.cos(ang), s = Math.sin(ang), kv = cross(k, v), kd = dot(k, v);
    return [0, 1, 2].map(function (i) { return v[i] * c + kv[i] * s + k[i] * kd * (1 - c); });
  }
  function orbit(dx, dy) {
    let off = sub(cam.eye, cam.target);
    off = rotate(off, cam.up, -dx * 0.01);
    const side = cross(off, cam.up), next = rotate(off, side, dy * 0.01);
    const cosUp = dot(unit(next), unit(cam.up));
    if (Math.abs(cosUp) < 0.995) off = next;
    cam.eye = [cam.target[0] + off[0], cam.target[1] + off[1], cam.target[2] + off[2]];
    draw();
  }
  let drag = null;
  canvas.addEventListener("pointerdown", function (e) {
    drag = [e.clientX, e.clientY];
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", function (e) {
    if (!drag) return;
    orbit(e.clientX - drag[0], e.clientY - drag[1]);
    drag = [e.clientX, e.clientY];
  });
  canvas.addEventListener("pointerup", function () { drag = null; });
  api.orbit = orbit;
  api.setTime = function (t) { frozen = true; time = t; draw(); };
  api.draw = draw;
  requestAnimationFrame(frame);
})();
"""
