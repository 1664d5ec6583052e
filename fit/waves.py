"""Round trip for `waves`: render a target with hidden wave amplitudes, fit them back.

    python -m jaxshade.fit.waves --size 48 --report waves-fit.png

Three directional Gerstner waves (`effects.get("waves", kinds=("directional",) * 3)`) on
`meshes.plane(32, 32, size=(4, 4))`: their `amplitude` vector is rendered at
(0.045, 0.02, 0.03) and fitted from about 40% away. The amplitudes move the geometry
(the silhouette against the sky and the normals), so this exercises the vertex-stage
and the antialiasing gradients.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

import jaxshade as js

from ._cli import round_trip_main
from ._fit import round_trip_fit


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
    pyramid: int | str = 1,
) -> dict[str, Any]:
    """Render the target with `HIDDEN`, fit from `START`; return {"result", "errors"
    ((3,) relative errors of the amplitudes), "seconds"}."""
    from jaxshade import effects

    shader = effects.get("waves", kinds=KINDS)
    mesh = js.meshes.plane(grid, grid, size=(4.0, 4.0))
    res, seconds = round_trip_fit(shader, mesh, size, HIDDEN, START, supersample=supersample,
                                  solver=solver, max_steps=max_steps, progress=progress,
                                  pyramid=pyramid, report=report)  # fmt: skip
    # pyramid=1: one level converges at 48² and 128² (44 and 48 renders, amplitudes within
    # 5e-6); "auto" needs about twice the renders for the same result.
    err = np.abs(np.asarray(res.params["amplitude"]) / np.asarray(HIDDEN["amplitude"]) - 1.0)
    return {"result": res, "errors": err, "seconds": seconds}


def main(argv=None) -> int:
    """Command line: run `round_trip` and print the fitted amplitudes and their errors."""
    return round_trip_main(
        argv,
        "python -m jaxshade.fit.waves",
        __doc__,
        round_trip,
        lambda out: (
            "amplitude: fitted ("
            + ", ".join(f"{a:.5g}" for a in out["result"].params["amplitude"])
            + f") (hidden {HIDDEN['amplitude']}), relative errors "
            f"{np.array2string(out['errors'], precision=3)}"
        ),
        supersample=1,
        mesh_option=("--grid", 32, "plane subdivisions per side"),
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
