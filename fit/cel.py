"""Round trip for `cel-shading`: render a target with hidden values, fit them back.

    python -m jaxshade.fit.cel --size 48 --report cel-fit.png

The hidden values are away from the seed's defaults and the start is about 40% away
from them (the light direction about 23 degrees). Fitted together: `thickness`
(bounded below by 0), `levels` (an integer in [1, 32], searched as `fit.fit` describes),
`light direction` and `ambient`. The target and the fit use 2 x 2 supersampling by
default: the outline mask and the cel bands are step functions of the pixel, and at one
sample a pixel the loss is a staircase in `thickness` on which a Gauss-Newton step can
stall (see `fit.fit`'s `supersample`).
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

import jaxshade as js

from ._cli import round_trip_main
from ._fit import round_trip_fit


__all__ = ["HIDDEN", "START", "errors", "main", "round_trip"]

HIDDEN = {"thickness": 0.08, "levels": 4, "light_direction": (0.6, -1.0, -0.5), "ambient": 0.3}
"""The values the target is rendered with (defaults: 0.04, 6, (1, -1, 0), 0.2)."""

START = {"thickness": 0.048, "levels": 6, "light_direction": (0.84, -0.6, -0.3), "ambient": 0.18}
"""The start of the fit: about 40% from `HIDDEN` (the light about 23 degrees)."""

BOUNDS = {"thickness": (0.0, None), "levels": (1, 32)}


def angle_degrees(a, b) -> float:
    """The angle between two 3-vectors, in degrees."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def errors(params: dict) -> dict[str, float]:
    """{name: error} of fitted `params` against `HIDDEN`: thickness relative, levels
    absolute difference, light direction the angle in degrees, ambient absolute."""
    return {
        "thickness": abs(params["thickness"] / HIDDEN["thickness"] - 1.0),
        "levels": float(abs(params["levels"] - HIDDEN["levels"])),
        "light_direction": angle_degrees(params["light_direction"], HIDDEN["light_direction"]),
        "ambient": abs(params["ambient"] - HIDDEN["ambient"]),
    }


def round_trip(
    size: int = 48,
    supersample: int = 2,
    solver: str = "levenberg-marquardt",
    max_steps: int = 100,
    subdivisions: int = 3,
    progress: bool = False,
    report: str | None = None,
    pyramid: int | str = "auto",
    start: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Render the target with `HIDDEN`, fit from `start` (default `START`); return
    {"result", "errors", "seconds"} (the fit's `FitResult`, `errors(...)`, the fit's
    wall time)."""
    from jaxshade import effects

    shader = effects.get("cel-shading")
    mesh = js.meshes.icosphere(subdivisions)
    start = START if start is None else start
    res, seconds = round_trip_fit(shader, mesh, size, HIDDEN, start, supersample=supersample,
                                  bounds=BOUNDS, solver=solver, max_steps=max_steps,
                                  pyramid=pyramid,  # coarse to fine (~12 px): light first
                                  progress=progress, report=report)  # fmt: skip
    return {"result": res, "errors": errors(res.params), "seconds": seconds}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted values and their errors."""
    return round_trip_main(
        argv,
        "python -m jaxshade.fit.cel",
        __doc__,
        round_trip,
        lambda out: "\n".join(
            f"{name}: fitted {value} (hidden {HIDDEN[name]}), error {out['errors'][name]:.4g}"
            for name, value in out["result"].params.items()
        ),
        supersample=2,
        mesh_option=("--subdivisions", 3, "of the icosphere"),
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
