"""Per-frame times of the seed's heavier scenes at 512²: shadow mapping and 1,000 particles.

    python benchmarks/seed_scenes.py [--size 512] [--particles 1000]

Each scene: first call (trace + compile + one frame) and the median of 5 further frames
(different times, so nothing is cached), as wall seconds / milliseconds.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxshade import effects


def measure(effect, size, frames=5):
    mesh = effect.prepare_mesh(effect.default_mesh())
    t0 = time.perf_counter()
    jax.block_until_ready(effect.render_scene((size, size), mesh=mesh, time=0.0))
    first = time.perf_counter() - t0
    times = []
    for i in range(frames):
        t0 = time.perf_counter()
        jax.block_until_ready(effect.render_scene((size, size), mesh=mesh, time=0.1 * (i + 1)))
        times.append(time.perf_counter() - t0)
    return first, 1000 * float(np.median(times)), mesh.num_triangles


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--particles", type=int, default=1000)
    args = ap.parse_args(argv)
    rows = [
        ("shadow-mapping (hard)", effects.get("shadow-mapping")),
        ("shadow-mapping (PCF high)", effects.get("shadow-mapping", quality="high")),
        (
            f"particles x{args.particles} (alpha, sorted)",
            effects.get("particles", count=args.particles),
        ),
        (f"explosion x{args.particles} (additive)", effects.get("explosion", count=args.particles)),
    ]
    print("| scene | triangles | size | first call s | per frame ms |")
    print("|---|---|---|---|---|")
    for name, fx in rows:
        first, per, tris = measure(fx, args.size)
        print(f"| {name} | {tris} | {args.size}² | {first:.2f} | {per:.1f} |", flush=True)


if __name__ == "__main__":
    main()
