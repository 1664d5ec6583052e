"""`jaxshade.fit`: fit shader parameters to target images with optimistix.

    from jaxshade import effects, fit

    shader = effects.get("cel-shading")
    res = fit.fit(shader, mesh, camera, target, params=["thickness", "levels"])
    res.params, res.loss, res.steps, res.success

See `fit.fit` for the arguments and `fit._fit` for the modules' jobs: `fit._problem` (the
residuals), `fit._solve` (the solvers and how renders are counted), `fit._integers` (the
integer search), `fit._result` (`FitResult`), `fit._params` (how bounds become
unconstrained variables). `fit.LevenbergMarquardt`
(fit/_lm.py) is the default solver, an optimistix least-squares solver that also runs
under `optimistix.least_squares`.
"""

from ._cli import cli_main as cli_main
from ._firstorder import Adam as Adam
from ._fit import MAX_STEPS as MAX_STEPS, fit as fit
from ._lm import LevenbergMarquardt as LevenbergMarquardt
from ._params import DEFAULT_INTEGER_BOUNDS as DEFAULT_INTEGER_BOUNDS
from ._problem import downsample as downsample, render_target as render_target
from ._progress import FitProgress as FitProgress
from ._report import report_image as report_image
from ._result import FitResult as FitResult
from ._scene import (
    SCENE_FIELDS as SCENE_FIELDS,
    pose_matrix as pose_matrix,
    rotation_matrix as rotation_matrix,
)
from ._solve import (
    AUTO_LM_MAX as AUTO_LM_MAX,
    SOLVERS as SOLVERS,
    pyramid_levels as pyramid_levels,
)


__all__ = [
    "AUTO_LM_MAX",
    "Adam",
    "DEFAULT_INTEGER_BOUNDS",
    "SOLVERS",
    "FitProgress",
    "FitResult",
    "LevenbergMarquardt",
    "MAX_STEPS",
    "SCENE_FIELDS",
    "cli_main",
    "downsample",
    "fit",
    "pose_matrix",
    "pyramid_levels",
    "render_target",
    "report_image",
    "rotation_matrix",
]
