"""Round trip for `wireframe`: render a target with a hidden line width, fit it back.

    python -m jaxshade.fit.wireframe --size 48 --report wire-fit.png

The "window" method's `wire width` (1.0 by default, in pixels) is rendered at 1.5 on
`meshes.icosphere(2)` (the CLI's `--mesh icosphere`) and fitted from 0.9 (40% below).
The intensity exp2(-2 (d / width)^2) is even in the width, so no bound is needed.
With `colors=True` (`--colors`) the wire and surface colours are fitted too (9 numbers:
the width and two RGBA colours, `HIDDEN_COLORS` from `START_COLORS`, each RGB component
about 40% off; the alphas are fitted as well and start at their true value, 1).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

import jaxshade as js

from ._cli import round_trip_main
from ._fit import round_trip_fit


__all__ = ["HIDDEN", "HIDDEN_COLORS", "START", "START_COLORS", "main", "round_trip"]

HIDDEN = {"wire_width": 1.5}
START = {"wire_width": 0.9}
HIDDEN_COLORS = {"wire_color": (0.9, 0.6, 0.2, 1.0), "surface_color": (0.1, 0.2, 0.35, 1.0)}
"""The colours the target is rendered with when `colors=True` (defaults: white wire on
(0.05, 0.05, 0.1))."""
START_COLORS = {"wire_color": (0.54, 0.84, 0.12, 1.0), "surface_color": (0.14, 0.12, 0.21, 1.0)}
"""Their start: each RGB component 40% away from `HIDDEN_COLORS` (alpha 1 in both)."""


def round_trip(
    size: int = 48,
    supersample: int = 1,
    solver: str = "levenberg-marquardt",
    max_steps: int = 100,
    subdivisions: int = 2,
    progress: bool = False,
    report: str | None = None,
    colors: bool = False,
    pyramid: int | str = 1,
) -> dict[str, Any]:
    """Render the target with `HIDDEN` (and `HIDDEN_COLORS` when `colors`), fit from
    `START` (and `START_COLORS`); return {"result", "error" (relative, of the line
    width), "color_error" (the largest absolute error of a colour component, alpha
    included; 0.0 when the colours are not fitted), "seconds"}."""
    from jaxshade import effects

    shader = effects.get("wireframe")
    mesh = js.meshes.icosphere(subdivisions)
    hidden = {**HIDDEN, **HIDDEN_COLORS} if colors else HIDDEN
    start = {**START, **START_COLORS} if colors else START
    res, seconds = round_trip_fit(shader, mesh, size, hidden, start, supersample=supersample,
                                  solver=solver, max_steps=max_steps, progress=progress,
                                  pyramid=pyramid, report=report)  # fmt: skip
    error = abs(res.params["wire_width"] / HIDDEN["wire_width"] - 1.0)
    color_error = 0.0
    if colors:
        color_error = max(
            float(np.max(np.abs(np.subtract(res.params[n], v)))) for n, v in HIDDEN_COLORS.items()
        )
    return {"result": res, "error": error, "color_error": color_error, "seconds": seconds}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted width and its error."""
    return round_trip_main(
        argv,
        "python -m jaxshade.fit.wireframe",
        __doc__,
        round_trip,
        _describe,
        supersample=1,
        mesh_option=("--subdivisions", 2, "of the icosphere"),
        switches=(("--colors", "fit the wire and surface colours too"),),
    )


def _describe(out: dict[str, Any]) -> str:
    res = out["result"]
    text = (
        f"wire_width: fitted {res.params['wire_width']:.5g} (hidden {HIDDEN['wire_width']}), "
        f"relative error {out['error']:.3g}"
    )
    if "wire_color" in res.params:
        text += f"\ncolours: largest component error {out['color_error']:.3g}"
    return text


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
