"""Where a frame's time goes: the forward pass and the gradients, stage by stage.

The profile behind BENCHMARKS.md's explanations of the targets it misses. Each stage is
jitted on its own and timed (minimum over `--rounds` calls, after two warm-up calls), in
one process, on the benchmark's standard scene (`jaxshade._bench`: icosphere, camera,
Lambert and cel-shading set-ups):

- forward, Lambert: the vertex stage; the rasterizer's set-up of its first pass
  (`_raster._triangles` and `_pass`: culling, near-plane test, edge functions, tile
  counts, prefix sum); the whole rasterization (set-up plus
  the tile loop and its 64-bit scatter); the fragment stage (`_Draw.shade`); the whole
  `render`; and llvmpipe's frame for the same scene (draw + read-back), when moderngl is
  there;
- gradients, cel shading: the forward, `value_and_grad` of the benchmark's loss with
  respect to every parameter and to each parameter alone, with antialiasing on (the
  default: silhouette derivatives) and off.

Usage: python benchmarks/profile_stages.py [--triangles 20480] [--size 512] [--rounds 20]
Prints markdown tables. No timing is asserted anywhere.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _clock(fn, rounds: int) -> float:
    import jax

    from jaxshade import _bench

    jax.block_until_ready(fn())
    _bench.optimised(fn)  # a direct `render`'s optimised executable (jaxshade._tiered)
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def forward_stages(n_tri: int, size: int, rounds: int) -> dict[str, float]:
    """Milliseconds of each forward stage of Lambert (see the module docstring)."""
    import jax
    import jax.numpy as jnp

    from jaxshade import _bench as B, _raster, _render

    setup = B.effect_setup("lambert")
    mesh, cam = B.standard_mesh(n_tri), B.standard_camera()
    params = {k: jnp.asarray(v) for k, v in setup.params.items()}
    args = _render.render_args(setup.shader, mesh, cam, (size, size), params, None,
                               B.BACKGROUND, 0.0, None, None, True)  # fmt: skip
    prog, sz, states, rest = args[0], args[1], args[2], args[3:]

    def draw(r):
        return _render._Draw(prog, sz, states, r[0], r[1], r[2], r[3], r[4], r[6], r[7], r[8])

    vertex = jax.jit(lambda r: draw(r).clip)
    clip = vertex(rest)
    tri = jnp.asarray(rest[2])
    classes = _raster.tile_classes(sz, tri.shape[0])

    def first_pass(c):  # the rasterizer's set-up of its first (usually only) pass
        v, valid, near = _raster._triangles(c, tri, "back", "less")
        return _raster._pass(v, valid, jnp.any(near), tri, jnp.int32(0), sz, _raster.TILE,
                             classes)  # fmt: skip

    setup_fn = jax.jit(first_pass)
    raster = jax.jit(lambda r: draw(r).raster()[0])
    tri_id = raster(rest)
    shade = jax.jit(lambda r, t: draw(r).shade(t)[0])
    out = {
        "vertex stage": _clock(lambda: vertex(rest), rounds),
        "rasterizer set-up (first pass)": _clock(lambda: setup_fn(clip), rounds),
        "rasterization (set-up + tile loop)": _clock(lambda: raster(rest), rounds),
        "fragment stage (shade)": _clock(lambda: shade(rest, tri_id), rounds),
        "render (all)": _clock(lambda: _render._render_jit(*args), rounds),
        "covered pixels": float(np.mean(np.asarray(tri_id) >= 0)),
    }
    if B.gl_unavailable_reason() is None:
        gl_peer = B.load_gl_peer()
        assert gl_peer is not None
        gl = gl_peer.GLLambert(np.asarray(mesh.positions), np.asarray(mesh.normals),
                               np.asarray(mesh.triangles), (size, size))  # fmt: skip
        mvp = np.asarray(cam.world_to_clip())
        out["llvmpipe frame"] = _clock(lambda: gl.frame(mvp, B.LIGHT, B.DIFFUSE), rounds)
        gl.release()
    return out


def gradient_stages(n_tri: int, size: int, rounds: int) -> dict[str, float]:
    """Milliseconds of cel shading's forward and value_and_grad (see the docstring)."""
    import jax
    import jax.numpy as jnp

    import jaxshade as js
    from jaxshade import _bench as B

    setup = B.effect_setup("cel-shading")
    mesh, cam = setup.mesh_fn(B.standard_mesh(n_tri)), B.standard_camera()
    params = {k: jnp.asarray(v) for k, v in setup.params.items()}
    out: dict[str, float] = {}
    for aa in (True, False):
        tag = "antialias on" if aa else "antialias off"

        def render(p, aa=aa):
            return js.render(setup.shader, mesh, cam, (size, size), params=p,
                             background=B.BACKGROUND, antialias=aa)  # fmt: skip

        target = render({k: jnp.asarray(v) for k, v in setup.target.items()})

        def loss(p, render=render, target=target):
            return jnp.mean((render(p) - target) ** 2)

        vg = jax.jit(jax.value_and_grad(loss))
        out[f"forward, {tag}"] = _clock(lambda render=render: render(params), rounds)
        out[f"value_and_grad, every parameter, {tag}"] = _clock(lambda vg=vg: vg(params), rounds)
        for name in params:

            def one(x, name=name, loss=loss):
                return loss({**params, name: x})

            g = jax.jit(jax.value_and_grad(one))
            out[f"value_and_grad, {name} only, {tag}"] = _clock(
                lambda g=g, name=name: g(params[name]), rounds
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--triangles", type=int, default=20480)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=20)
    a = ap.parse_args()
    fwd = forward_stages(a.triangles, a.size, a.rounds)
    print(f"### Forward, Lambert, {a.triangles} triangles, {a.size}²\n")
    print("| stage | ms |\n|---|---|")
    for k, v in fwd.items():
        print(f"| {k} | {v:.1%} |" if k == "covered pixels" else f"| {k} | {v:.2f} |")
    grad = gradient_stages(a.triangles, a.size, max(5, a.rounds // 4))
    base = grad["forward, antialias on"]
    print(f"\n### Gradients, cel shading, {a.triangles} triangles, {a.size}²\n")
    print("| what | ms | / forward (antialias on) |\n|---|---|---|")
    for k, v in grad.items():
        print(f"| {k} | {v:.1f} | {v / base:.2f}x |")


if __name__ == "__main__":
    main()
