"""Fit a texture from several views, with Adam: an 8 x 8 RGB texture on a square seen
by four cameras at 32 x 32, from a uniform grey start. 192 unknowns are too many for
Levenberg-Marquardt's Jacobians to be cheap, so solver="auto" would pick Adam; its
options (steps, learning rate) are given as `solver=fit.Adam(...)`.

    python examples/texture_fit.py [--steps N] [--size S]

`main()` returns the RMS texel error at the start and the end.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import jaxshade as js
from jaxshade import fit


class Textured(js.Shader):
    """Unlit: each pixel is the texture `albedo` at the interpolated uv (bilinear)."""

    culling = "none"

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        return self.sample_texture("albedo", self.interpolate(self.vertex_uv), "linear",
                                   "none", "clamp")  # fmt: skip


def cameras() -> list[js.Camera]:
    """Four views of the square from the front, left, right and above."""
    eyes = [(0.0, 0.0, 2.2), (-1.2, 0.3, 1.9), (1.2, -0.2, 1.9), (0.2, 1.3, 1.8)]
    return [js.Camera.look_at(eye=e, target=(0, 0, 0), fov_y=40.0) for e in eyes]


def main(steps: int = 300, size: int = 32, texels: int = 8, seed: int = 0,
         progress: bool = True) -> dict:  # fmt: skip
    """Fit, print the errors, return them: {"texel_rms_start", "texel_rms", "loss",
    "seconds"}."""
    rng = np.random.default_rng(seed)
    shader, mesh = Textured(), js.meshes.quad(1.4)
    truth = rng.uniform(0.0, 1.0, (texels, texels, 3)).astype(np.float32)
    start = np.full_like(truth, 0.5)
    cams = cameras()
    targets = [np.asarray(js.render(shader, mesh, c, (size, size), textures={"albedo": truth}))
               for c in cams]  # fmt: skip
    t0 = time.perf_counter()
    res = fit.fit(shader, mesh, cameras=cams, targets=targets, params=["texture.albedo"],
                  textures={"albedo": start}, solver=fit.Adam(steps=steps, learning_rate=0.1),
                  progress=progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    fitted = res.textures["albedo"][..., :3]
    rms = lambda a: float(np.sqrt(np.mean((np.asarray(a) - truth) ** 2)))
    out = {"texel_rms_start": rms(start), "texel_rms": rms(fitted), "loss": res.loss,
           "seconds": seconds, "solver": res.solver}  # fmt: skip
    print(f"texture: {res}")
    print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in out.items()))  # fmt: skip
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--size", type=int, default=32)
    a = ap.parse_args()
    main(steps=a.steps, size=a.size)
