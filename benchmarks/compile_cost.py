"""Compile cost a user meets: meshes of many sizes, and a second process.

1. A folder of assets: `--meshes N` meshes of different vertex and triangle counts
   (uv spheres, tori and planes of random resolutions, 200 to 20,000 triangles) rendered
   one after the other at 128² in one process. Reports the number of compiled draws
   (`jaxshade._render.TRACES`), the number of distinct (V, T) shapes (what an unpadded
   draw would compile) and the seconds.
2. A second process: the same effect rendered at 512² in two fresh processes sharing a
   new persistent-cache folder; the first call's seconds in each.

Usage: python benchmarks/compile_cost.py [--meshes 40] [--effect cel-shading]
Prints a markdown table (for BENCHMARKS.md). No timing is asserted anywhere.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def folder(n: int, seed: int = 0) -> dict:
    import numpy as np
    from tqdm import tqdm

    import jaxshade as js
    from jaxshade import _render, effects

    rng = np.random.default_rng(seed)
    shader = effects.get("cel-shading")
    cam = js.Camera.look_at(eye=(0.0, 0.5, 3.2))
    shapes, t0, first = set(), time.perf_counter(), None
    traces0 = _render.TRACES["render"]
    for i in tqdm(range(n), desc="meshes", file=sys.stderr):
        kind = i % 3
        if kind == 0:
            mesh = js.meshes.uv_sphere(int(rng.integers(10, 100)), int(rng.integers(10, 100)))
        elif kind == 1:
            rings, segments = int(rng.integers(10, 100)), int(rng.integers(8, 60))
            mesh = js.meshes.torus(rings=rings, segments=segments)
        else:
            k = int(rng.integers(10, 100))
            mesh = js.meshes.plane(k, int(rng.integers(10, 100)))
        shapes.add((mesh.positions.shape[0], mesh.triangles.shape[0]))
        js.render(shader, mesh, cam, (128, 128)).block_until_ready()
        if first is None:
            first = time.perf_counter() - t0
    return {
        "meshes": n,
        "shapes": len(shapes),
        "compiles": _render.TRACES["render"] - traces0,
        "seconds": time.perf_counter() - t0,
        "first": first,
    }


_CHILD = """
import time, sys
t0 = time.perf_counter()
import jaxshade as js
from jaxshade import effects
fx = effects.get(sys.argv[1])
mesh, cam = js.meshes.icosphere(3), js.Camera.look_at(eye=(0.0, 0.5, 3.0))
t1 = time.perf_counter()
js.render(fx, mesh, cam, (512, 512)).block_until_ready()
print(time.perf_counter() - t1, t1 - t0)
"""


def second_process(effect: str) -> tuple[float, float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "JAXSHADE_CACHE_DIR": cache, "JAX_PLATFORMS": "cpu"}
        env.pop("JAXSHADE_NO_CACHE", None)
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", _CHILD, effect], env=env, check=True,
                                 capture_output=True, text=True)  # fmt: skip
            out.append([float(x) for x in res.stdout.split()])
    return out[0][0], out[1][0], out[1][1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=40)
    ap.add_argument("--effect", default="cel-shading")
    args = ap.parse_args()
    os.environ.setdefault("JAXSHADE_NO_CACHE", "1")  # part 1 measures real compiles
    f = folder(args.meshes)
    cold, warm, imp = second_process(args.effect)
    print("| measure | value |\n|---|---|")
    print(f"| meshes rendered (128², cel-shading) | {f['meshes']} |")
    print(f"| distinct (V, T) shapes (compiles without padding) | {f['shapes']} |")
    print(f"| compiled draws with size classes | {f['compiles']} |")
    print(f"| seconds for all (first one: compile) | {f['seconds']:.1f} ({f['first']:.1f}) |")
    print(f"| {args.effect} 512², first call, new process, empty cache | {cold:.2f} s |")
    print(f"| the same, second process (persistent cache) | {warm:.2f} s (import {imp:.1f} s) |")


if __name__ == "__main__":
    main()
