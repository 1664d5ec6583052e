"""Round trip for `wireframe`: render a target with a hidden line width, fit it back.

    python -m jaxshade.fit.wireframe --size 48 --report wire-fit.png

The "window" method's `wire width` (1.0 by default, in pixels) is rendered at 1.5 on
`meshes.icosphere(2)` (the CLI's `--mesh icosphere`) and fitted from 0.9 (40% below).
The intensity exp2(-2 (d / width)^2) is even in the width, so no bound is needed.
"""

from __future__ import annotations

import sys
from typing import Any

import jaxshade as js

from ._cli import round_trip_main
from ._fit import round_trip_fit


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
    res, seconds = round_trip_fit(shader, mesh, size, HIDDEN, START, supersample=supersample,
                                  solver=solver, max_steps=max_steps, progress=progress,
                                  report=report)  # fmt: skip
    error = abs(res.params["wire_width"] / HIDDEN["wire_width"] - 1.0)
    return {"result": res, "error": error, "seconds": seconds}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted width and its error."""
    return round_trip_main(
        argv,
        "python -m jaxshade.fit.wireframe",
        __doc__,
        round_trip,
        lambda out: (
            f"wire_width: fitted {out['result'].params['wire_width']:.5g} (hidden "
            f"{HIDDEN['wire_width']}), relative error {out['error']:.3g}"
        ),
        supersample=1,
        mesh_option=("--subdivisions", 2, "of the icosphere"),
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
