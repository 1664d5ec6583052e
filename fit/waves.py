"""Round trip for `waves`: render a target with hidden wave amplitudes, fit them back.

    python -m jaxshade.fit.waves --size 48 --report waves-fit.png

Three directional Gerstner waves (`effects.get("waves", kinds=("directional",) * 3)`) on
`meshes.plane(32, 32, size=(4, 4))`: their `amplitude` vector is rendered at
(0.045, 0.02, 0.03) and fitted from about 40% away. The amplitudes move the geometry
(the silhouette against the sky and the normals), so this exercises the vertex-stage
and the antialiasing gradients.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

import jaxshade as js

from ._fit import SOLVERS, fit, render_target


__all__ = ["HIDDEN", "KINDS", "START", "main", "round_trip"]

KINDS = ("directional", "directional", "directional")
HIDDEN = {"amplitude": (0.045, 0.02, 0.03)}
START = {"amplitude": (0.027, 0.028, 0.018)}


def round_trip(
    size: int = 48,
    supersample: int = 1,
    solver: str = "levenberg-marquardt",
    max_steps: int = 100,
    grid: int = 32,
    progress: bool = False,
    report: str | None = None,
) -> dict[str, Any]:
    """Render the target with `HIDDEN`, fit from `START`; return {"result", "errors"
    ((3,) relative errors of the amplitudes), "seconds"}."""
    from jaxshade import effects

    shader = effects.get("waves", kinds=KINDS)
    mesh = js.meshes.plane(grid, grid, size=(4.0, 4.0))
    camera = shader.default_camera()
    kw = shader.render_kwargs()
    target = render_target(shader, mesh, camera, (size, size), HIDDEN, supersample, **kw)
    t0 = time.perf_counter()
    res = fit(
        shader,
        mesh,
        camera,
        target,
        params=list(HIDDEN),
        init=START,
        solver=solver,
        max_steps=max_steps,
        supersample=supersample,
        progress=progress,
        report=report,
        **kw,
    )
    err = np.abs(np.asarray(res.params["amplitude"]) / np.asarray(HIDDEN["amplitude"]) - 1.0)
    return {"result": res, "errors": err, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted amplitudes and their errors."""
    p = argparse.ArgumentParser(
        prog="python -m jaxshade.fit.waves", description=(__doc__ or "").splitlines()[0]
    )
    p.add_argument("--size", type=int, default=48, help="square image size in pixels")
    p.add_argument("--supersample", type=int, default=1, help="samples per pixel per axis")
    p.add_argument("--solver", default="levenberg-marquardt", choices=SOLVERS)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--grid", type=int, default=32, help="plane subdivisions per side")
    p.add_argument("--report", help="write the report PNG here")
    args = p.parse_args(argv)
    out = round_trip(
        args.size,
        args.supersample,
        args.solver,
        args.max_steps,
        args.grid,
        progress=True,
        report=args.report,
    )
    res = out["result"]
    fitted = ", ".join(f"{a:.5g}" for a in res.params["amplitude"])
    print(
        f"amplitude: fitted ({fitted}) (hidden {HIDDEN['amplitude']}), relative errors "
        f"{np.array2string(out['errors'], precision=3)}"
    )
    print(
        f"loss {res.loss:.3g}, {res.steps} steps, {res.renders} renders, "
        f"{out['seconds']:.1f} s; {res.status}"
    )
    return 0 if res.success else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
