"""Per-frame times of the seed's heavier scenes at 512²: shadow mapping and 1,000 particles.

    python benchmarks/seed_scenes.py [--size 512] [--particles 1000] [--frames 3]

Each scene: first call (trace + compile + one frame) and the median of `--frames`
further frames (different times, so nothing is cached), as wall seconds / milliseconds.
Particle scenes also report their overdraw: blended fragments per pixel (covered pixels
of every particle, from `jaxshade.rasterize` of each frame's clip positions).

The particle effects' default sizes are made for their default counts (32 particles,
14 for the explosion); at 1,000 particles the rows come twice: "sized" scales ``size
scale`` by sqrt(default count / count), so the screen area is the default scene's, and
"default size" keeps the sizes (an overdraw of tens to hundreds of fragments per pixel).
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import jaxshade as js
from jaxshade import effects


def overdraw(effect, mesh, size, t=0.0, params=None) -> float:
    """Mean blended fragments per pixel of a particle effect's pass at time t."""
    cam = effect.default_camera(aspect=1.0)
    (p,) = effect.passes(mesh, cam, params, t)
    clip = js.evaluate_vertices(p.shader, p.mesh, cam, params=p.params, time=t)["position"]
    tri = jnp.asarray(p.mesh.triangles).reshape(-1, 2, 3)  # a particle's two triangles
    tri = jnp.concatenate([tri, jnp.repeat(tri[-1:], (-len(tri)) % 20, axis=0)])

    @jax.jit
    def covered(group):  # (20, 2, 3): pixels covered by each particle, summed
        one = lambda t: jnp.sum(js.rasterize(clip, t, size, culling="none").tri_id >= 0)
        return jnp.sum(jax.vmap(one)(group))

    n = int(p.mesh.num_triangles) // 2
    total = sum(int(covered(tri[k : k + 20])) for k in range(0, len(tri), 20))
    total -= int(covered(jnp.repeat(tri[-1:], 20, axis=0))) // 20 * (len(tri) - n)
    return total / (size[0] * size[1])


def measure(effect, size, frames=5, params=None):
    mesh = effect.prepare_mesh(effect.default_mesh())
    t0 = time.perf_counter()
    jax.block_until_ready(effect.render_scene((size, size), params, mesh=mesh, time=0.0))
    first = time.perf_counter() - t0
    times = []
    for i in range(frames):
        t0 = time.perf_counter()
        img = effect.render_scene((size, size), params, mesh=mesh, time=0.1 * (i + 1))
        jax.block_until_ready(img)
        times.append(time.perf_counter() - t0)
    return first, 1000 * float(np.median(times)), mesh.num_triangles, mesh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--frames", type=int, default=3)
    args = ap.parse_args(argv)
    n = args.particles
    rows = [
        ("shadow-mapping (hard)", effects.get("shadow-mapping"), None),
        ("shadow-mapping (PCF high)", effects.get("shadow-mapping", quality="high"), None),
    ]
    for name, blend in (("particles", "alpha, sorted"), ("explosion", "additive")):
        cls = type(effects.get(name))
        scale = math.sqrt(cls.COUNT / n)
        rows.append((f"{name} x{n} sized ({blend})", cls(count=n), {"size scale": scale}))
        big = cls(count=n, max_fragments=600 * args.size**2)
        rows.append((f"{name} x{n} default size ({blend})", big, None))
    print("| scene | triangles | size | fragments / pixel | first call s | per frame ms |")
    print("|---|---|---|---|---|---|")
    for name, fx, params in tqdm(rows, desc="seed scenes", unit="scene"):
        try:
            first, per, tris, mesh = measure(fx, args.size, args.frames, params)
        except Exception as e:  # the fragment budget: raised, never truncated
            if "max_fragments" not in str(e):
                raise
            tqdm.write(f"| {name} | - | {args.size}² | over the budget | raised | - |")
            continue
        od = "-"
        if hasattr(fx, "passes") and name.startswith(("particles", "explosion")):
            od = f"{overdraw(fx, mesh, (args.size, args.size), 0.1, params):.1f}"
        tqdm.write(f"| {name} | {tris} | {args.size}² | {od} | {first:.2f} | {per:.1f} |")


if __name__ == "__main__":
    main()
