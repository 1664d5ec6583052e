"""Fit a cube's vertex positions and colours from random views, as nvdiffrast's cube
sample trains (samples/torch/cube.py): every step renders the reference cube from a new
random camera (the target) and takes one Adam step (`solver=fit.Adam(view_sampler=...)`;
its step size an optax schedule) on the fitted cube seen from the same camera.

The cube has 8 shared vertices, 12 triangles and one colour per vertex; the fit starts
from the vertices moved by Gaussian noise and from random colours. Images are 16 x 16.

    python examples/cube_fit.py [--steps N] [--size S]

`main()` returns the vertex and colour RMS errors at the start and the end.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
import optax

import jaxshade as js
from jaxshade import fit


class VertexColors(js.Shader):
    """Unlit: each pixel is the interpolated vertex colour (the shader of nvdiffrast's
    cube sample)."""

    culling = "none"

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.float4(self.interpolate(self.vertex_rgb), 1.0)


def cube(colors) -> js.Mesh:
    """An 8-vertex unit cube centred at the origin (vertex 4x + 2y + z at corner (x, y, z)
    in {-0.5, 0.5}^3), 12 counter-clockwise triangles, one colour per vertex."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return js.Mesh(corners, np.array(tris), colors=colors)


def random_camera(key) -> js.Camera:
    """A camera at distance 3 in a uniformly random direction, looking at the origin."""
    d = np.array(jax.random.normal(key, (3,)), np.float64)
    d /= np.linalg.norm(d)
    up = (0.0, 1.0, 0.0) if abs(d[1]) < 0.95 else (1.0, 0.0, 0.0)
    return js.Camera.look_at(eye=tuple(3.0 * d), target=(0, 0, 0), up=up, fov_y=45.0)


def main(steps: int = 300, size: int = 16, seed: int = 0, progress: bool = True) -> dict:
    """Fit, print the errors, return them: {"position_rms_start", "position_rms",
    "color_rms_start", "color_rms", "loss", "seconds"}."""
    rng = np.random.default_rng(seed)
    shader = VertexColors()
    reference = cube(rng.uniform(0.0, 1.0, (8, 3)))
    start = cube(rng.uniform(0.0, 1.0, (8, 3)))
    start = start.replace(positions=start.positions + rng.normal(0.0, 0.15, (8, 3)))

    def view(step, key):
        """A random view and the reference cube's image from it."""
        camera = random_camera(key)
        target = js.render(shader, reference, camera, (size, size), antialias=False)
        return camera, np.asarray(target)

    # Adam's step decays from 0.08 to 0.004 (cosine): a constant one keeps the vertices
    # jittering from view to view (vertex RMS 0.030 after 300 steps at 0.05; 0.005 so).
    schedule = optax.cosine_decay_schedule(0.08, steps, alpha=0.05)
    t0 = time.perf_counter()
    res = fit.fit(shader, start, params=["mesh.positions", "mesh.colors"], size=(size, size),
                  solver=fit.Adam(view_sampler=view, steps=steps, learning_rate=schedule),
                  progress=progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    rms = lambda a, b: float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))
    out = {
        "position_rms_start": rms(start.positions, reference.positions),
        "position_rms": rms(res.mesh.positions, reference.positions),
        "color_rms_start": rms(start.colors, reference.colors),
        "color_rms": rms(res.mesh.colors, reference.colors),
        "loss": res.loss,
        "seconds": seconds,
    }
    print(f"cube: {res}")
    print(", ".join(f"{k} {v:.4g}" for k, v in out.items()))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--size", type=int, default=16)
    a = ap.parse_args()
    main(steps=a.steps, size=a.size)
