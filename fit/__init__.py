"""`jaxshade.fit`: fit shader parameters to target images with optimistix.

    from jaxshade import effects, fit

    shader = effects.get("cel-shading")
    res = fit.fit(shader, mesh, camera, target, params=["thickness", "levels"])
    res.params, res.loss, res.steps, res.success

See `fit.fit` for the arguments, `fit._fit` for the solvers and how renders are counted,
`fit._params` for how bounds become unconstrained variables. `fit.LevenbergMarquardt`
(fit/_lm.py) is the default solver, an optimistix least-squares solver that also runs
under `optimistix.least_squares`.
"""

from ._cli import cli_main as cli_main
from ._fit import (
    SOLVERS as SOLVERS,
    FitResult as FitResult,
    downsample as downsample,
    fit as fit,
    pyramid_levels as pyramid_levels,
    render_target as render_target,
)
from ._lm import LevenbergMarquardt as LevenbergMarquardt
from ._params import DEFAULT_INTEGER_BOUNDS as DEFAULT_INTEGER_BOUNDS
from ._report import report_image as report_image


__all__ = [
    "DEFAULT_INTEGER_BOUNDS",
    "SOLVERS",
    "FitResult",
    "LevenbergMarquardt",
    "cli_main",
    "downsample",
    "fit",
    "pyramid_levels",
    "render_target",
    "report_image",
]
