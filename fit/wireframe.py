"""Round trip for `wireframe`: render a target with a hidden line width, fit it back.

    python -m jaxshade.fit.wireframe --size 48 --report wire-fit.png

The "window" method's `wire width` (1.0 by default, in pixels) is rendered at 1.5 on
`meshes.icosphere(2)` (the CLI's `--mesh icosphere`) and fitted from 0.9 (40% below).
The intensity exp2(-2 (d / width)^2) is even in the width, so no bound is needed.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import jaxshade as js

from ._fit import SOLVERS, fit, render_target


__all__ = ["HIDDEN", "START", "main", "round_trip"]

HIDDEN = {"wire_width": 1.5}
START = {"wire_width": 0.9}


def round_trip(
    size: int = 48,
    supersample: int = 1,
    solver: str = "levenberg-marquardt",
    max_steps: int = 100,
    subdivisions: int = 2,
    progress: bool = False,
    report: str | None = None,
) -> dict[str, Any]:
    """Render the target with `HIDDEN`, fit from `START`; return {"result", "error"
    (relative, of the line width), "seconds"}."""
    from jaxshade import effects

    shader = effects.get("wireframe")
    mesh = js.meshes.icosphere(subdivisions)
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
    error = abs(res.params["wire_width"] / HIDDEN["wire_width"] - 1.0)
    return {"result": res, "error": error, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted width and its error."""
    p = argparse.ArgumentParser(
        prog="python -m jaxshade.fit.wireframe", description=(__doc__ or "").splitlines()[0]
    )
    p.add_argument("--size", type=int, default=48, help="square image size in pixels")
    p.add_argument("--supersample", type=int, default=1, help="samples per pixel per axis")
    p.add_argument("--solver", default="levenberg-marquardt", choices=SOLVERS)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--subdivisions", type=int, default=2, help="of the icosphere")
    p.add_argument("--report", help="write the report PNG here")
    args = p.parse_args(argv)
    out = round_trip(
        args.size,
        args.supersample,
        args.solver,
        args.max_steps,
        args.subdivisions,
        progress=True,
        report=args.report,
    )
    res = out["result"]
    print(
        f"wire_width: fitted {res.params['wire_width']:.5g} (hidden "
        f"{HIDDEN['wire_width']}), relative error {out['error']:.3g}"
    )
    print(
        f"loss {res.loss:.3g}, {res.steps} steps, {res.renders} renders, "
        f"{out['seconds']:.1f} s; {res.status}"
    )
    return 0 if res.success else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
