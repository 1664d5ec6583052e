"""Fit the teapot's pose (rotation and translation) from one image, with
Levenberg-Marquardt (what solver="auto" picks for six numbers): the model transform is
T(translation) R(rotation), the rotation an axis-angle vector.

The target is the teapot lit by a directional light (normals rotated with the model, so
the shading moves with the pose), seen from a fixed camera at 48 x 48; the fit starts
from the identity pose, 18 degrees and 0.18 units away, and solves at 24 x 24 first
(`pyramid=2`: from one image at full size alone it crawls along a valley).

    python examples/pose_fit.py [--steps N] [--size S]

`main()` returns the rotation angle error (degrees) and the translation error at the
start and the end.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import jaxshade as js
from jaxshade import fit


class LitInWorld(js.Shader):
    """Lambert shading with normals taken to world space by the model transform."""

    def output_position(self):
        return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

    def output_color(self):
        n = self.normalize(self.multiply3x3(self.interpolate(self.vertex_normal),
                                            self.local_to_world_matrix))  # fmt: skip
        light = self.normalize(self.param("light direction", (-0.5, -0.7, -1.0)))
        lam = self.saturate(-self.dot_product3(light, n))
        return self.float4(self.param("color", (1.0, 0.75, 0.45)) * (lam * 0.85 + 0.15), 1.0)


TRUE_ROTATION = (0.15, -0.25, 0.1)  # axis-angle, radians (about 18 degrees)
TRUE_TRANSLATION = (0.12, -0.08, 0.1)


def angle_between(r1, r2) -> float:
    """The angle, in degrees, of the rotation taking axis-angle r1 to axis-angle r2."""
    a, b = np.asarray(fit.rotation_matrix(r1)), np.asarray(fit.rotation_matrix(r2))
    c = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def main(steps: int = 40, size: int = 48, progress: bool = True) -> dict:
    """Fit, print the errors, return them: {"angle_deg_start", "angle_deg",
    "translation_start", "translation", "loss", "seconds"}."""
    shader, mesh = LitInWorld(), js.meshes.teapot(4)
    camera = js.Camera.look_at(eye=(0.0, 1.0, 3.2), target=(0.0, 0.0, 0.0), fov_y=40.0)
    pose = fit.pose_matrix(TRUE_ROTATION, TRUE_TRANSLATION)
    target = np.asarray(js.render(shader, mesh, camera, (size, size), transform=pose))
    t0 = time.perf_counter()
    res = fit.fit(shader, mesh, camera, target, params=["transform.rotation",
                  "transform.translation"], pyramid=2, max_steps=steps,
                  progress=progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    rot = np.asarray(res.params["transform.rotation"])
    trans = np.asarray(res.params["transform.translation"])
    out = {
        "angle_deg_start": angle_between((0, 0, 0), TRUE_ROTATION),
        "angle_deg": angle_between(rot, TRUE_ROTATION),
        "translation_start": float(np.linalg.norm(TRUE_TRANSLATION)),
        "translation": float(np.linalg.norm(trans - np.asarray(TRUE_TRANSLATION))),
        "loss": res.loss,
        "seconds": seconds,
    }
    print(f"pose: {res}")
    print(", ".join(f"{k} {v:.4g}" for k, v in out.items()))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--size", type=int, default=48)
    a = ap.parse_args()
    main(steps=a.steps, size=a.size)
