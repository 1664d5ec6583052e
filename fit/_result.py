"""`FitResult`: what `fit` returns, and how a parameter's flat values read back.

`FitResult` is a plain dataclass (floats, ints, tuples and lists; NumPy arrays for
scene variables and the fitted objects in `scene`, `fit._scene`), so it prints, pickles
and compares without JAX. `_value` turns one parameter's flat float
array back into what the user gave: an int (integer parameter), a float (a scalar) or a
tuple of floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


__all__ = ["FLOOR_RTOL", "FitResult"]

FLOOR_RTOL = 0.05
"""The default success floor, relative to the target's half-pixel loss (the loss of a
render whose every edge is half a pixel out of place, `fit._problem._shift_loss`): a
converged fit whose loss is above 5% of it is reported as stuck. Measured
(BENCHMARKS.md, "Defaults that work"): cel fits that recover the hidden values end at
0 to 3% of it (3% at 48², one sample a pixel, thickness 0.6% off), those stuck in a
wrong band count at 8% to 47%. (Relative to the target's variance the two overlap: the
half-pixel loss is about 5% of it at 96² and 10% at 48².)"""

QUANTISATION = (1 / 255) ** 2 / 12
"""The mean squared error of rounding to 8 bits, (1/255)^2 / 12: the least floor (an
8-bit target cannot be matched better, and a target of one colour has no variance)."""


@dataclass
class FitResult:
    """What `fit` found.

    - `params`: {name: value} of the fitted parameters: a float, a tuple of floats, or an
      int for an integer parameter; for a scene variable (a dotted name, `fit._scene`)
      a float32 NumPy array of the variable's shape.
    - `loss`: the final mean squared error over the used pixels (a float; NaN or inf
      only when `success` is False).
    - `steps`: solver steps taken, every phase and pyramid level together.
    - `success`: the fit found what it was asked to find: the solver converged (see
      `converged`), the loss is finite, AND the loss is at the level the image allows:
      at most `floor` (by default `FLOOR_RTOL` = 5% of the loss of the target against
      itself moved half a pixel, or 8-bit quantisation noise, whichever is larger). A
      fit that converges above it (stuck in a local minimum: a wrong band count, a
      light direction traded against it) is not a success; its `status` starts with
      "stuck" and says what to try. Integer parameters count too: the last integer scan
      makes each fitted integer the best of every candidate at the solved continuous
      values. (With the first-order solver,
      `success` is `converged`: a stochastic loss has no floor to compare.)
    - `converged`: the solver's own verdict: optimistix reported success for the last
      solve (or the stall rule ended it), whatever the loss.
    - `floor`: the loss below which a converged fit counts as a success (`fit`'s
      `floor`, or the default above).
    - `variance`: the target's variance: the mean squared difference of its used pixels
      from their mean, per channel and view, weighted as the loss is (the loss of a fit
      that only matched the mean colour). `loss / variance` is the share of the image
      the fit leaves unexplained.
    - `history`: the loss after each step (index 0: the start). A coarse pyramid level
      logs the loss of its own (box-filtered) images.
    - `renders`: image evaluations, derivatives included (see the module docstring).
    - `render_counts`: the cumulative `renders` at each `history` entry.
    - `history_sizes`: the (W, H) pyramid level of each `history` entry (losses of
      different levels are of differently filtered images: compare full-size ones).
    - `status`: a readable sentence saying how the fit ended.
    - `insensitive`: fitted parameters whose derivative was exactly zero at every pixel
      at the start; they keep their start values and the solve goes on without them.
    - `start`: {name: value} of every shader parameter at the start (init over defaults).
    - `seconds`: wall time of the fit, compilation included.
    - `forward`: the image the loss compared, `render`'s `antialias` mode: "derivative"
      (the aliased image a GPU draws, the target's kind, with silhouette derivatives:
      the default when a fitted variable can move geometry), "off" (the same image
      without them: the default when none can) or "blend" (antialiased images).
    - `mesh`, `camera`, `transform`, `textures` (properties): the scene with the fitted
      scene variables put in (the given objects where none was fitted), ready for
      `render(shader, res.mesh, res.camera, size, res.all_params(), res.textures,
      transform=res.transform)`.
    - `solver`: the solver that ran (what solver="auto" chose).
    - `start_losses`: with `fit(starts=N)`, N > 1, the loss of each start point at the
      first pyramid level (index 0: the given start), scored in one batch; else [].
    - `start_index`: the start the fit went on from (the least of `start_losses`).
    """

    params: dict[str, Any]
    loss: float
    steps: int
    success: bool
    history: list[float]
    renders: int
    status: str
    insensitive: list[str] = field(default_factory=list)
    start: dict[str, Any] = field(default_factory=dict)
    render_counts: list[int] = field(default_factory=list)
    seconds: float = 0.0
    history_sizes: list[tuple[int, int]] = field(default_factory=list)
    forward: str = "derivative"
    solver: str = ""
    scene: dict[str, Any] = field(default_factory=dict, repr=False)  # `fit._scene` objects
    converged: bool = False
    start_losses: list[float] = field(default_factory=list)
    start_index: int = 0
    floor: float = 0.0
    variance: float = 0.0

    def all_params(self) -> dict[str, Any]:
        """{name: value} of every shader parameter: the start values, then the fitted
        (scene variables left out: see `mesh`, `camera`, `transform`, `textures`)."""
        return {**self.start, **{k: v for k, v in self.params.items() if "." not in k}}

    @property
    def mesh(self):
        """The `jaxshade.Mesh` with the fitted `mesh.positions` / `mesh.colors` (NumPy
        arrays; the given mesh when neither was fitted)."""
        return self.scene.get("mesh")

    @property
    def camera(self):
        """The `jaxshade.Camera` with the fitted `camera.*` values (the first view's
        camera when none was fitted)."""
        return self.scene.get("camera")

    @property
    def transform(self):
        """(4, 4) float32 local-to-world: the fitted pose T R S times the given
        `transform` (the given one, or None, when no `transform.*` was fitted)."""
        return self.scene.get("transform")

    @property
    def textures(self) -> dict[str, Any]:
        """{name: (H, W, C) float32} the given textures with the fitted `texture.*`."""
        return self.scene.get("textures") or {}

    def __str__(self) -> str:
        vals = ", ".join(f"{k}={_fmt(v)}" for k, v in self.params.items())
        return (
            f"FitResult({vals}; loss={self.loss:.3g}, steps={self.steps}, "
            f"renders={self.renders}, success={self.success}, forward={self.forward}: "
            f"{self.status})"
        )


def _fmt(v) -> str:
    if isinstance(v, np.ndarray):  # a scene variable: its values when few, else its shape
        if v.size <= 4:
            return _fmt(tuple(float(x) for x in v.reshape(-1)))
        return f"<{'x'.join(map(str, v.shape))} array>"
    if isinstance(v, tuple):
        return "(" + ", ".join(f"{x:.5g}" for x in v) + ")"
    return f"{v:.5g}" if isinstance(v, float) else str(v)


def _value(arr, info) -> Any:
    """A flat array as the user sees the parameter: int, float or tuple of floats."""
    flat = np.asarray(arr, np.float64).reshape(-1)
    if info.integer:
        return int(round(float(flat[0])))
    return float(flat[0]) if info.size == 1 and not info.shape else tuple(float(v) for v in flat)


def _floor(shift_loss: float, floor: float | None) -> float:
    """The success floor: `floor` when given, else the larger of `FLOOR_RTOL` x the
    target's half-pixel loss (`fit._problem._shift_loss`) and `QUANTISATION`."""
    if floor is None:
        return max(FLOOR_RTOL * shift_loss, QUANTISATION)
    floor = float(floor)
    if not floor >= 0:
        raise ValueError(f"`floor` must be a loss >= 0 (or None for the default), got {floor!r}")
    return floor


def _verdict(
    converged: bool, status: str, loss: float, variance: float, floor: float
) -> tuple[bool, str]:
    """(success, status): a converged fit whose loss is above `floor` is stuck, and its
    status says so, by how much, and what to try."""
    if not converged or not math.isfinite(loss) or loss <= floor:
        return converged and math.isfinite(loss), status
    share = f" ({100 * loss / variance:.2g}% of the target's variance)" if variance > 0 else ""
    return False, (
        f"stuck in a local minimum: the solver converged but the loss {loss:.3g}"
        f"{share} is above the floor {floor:.3g} that a fit matching the image reaches; "
        "try pyramid='auto' (coarse to fine), another `init` near the expected values, "
        "or supersample=2; if the target is a real photograph, pass floor= its noise "
        f"variance. The solver said: {status}"
    )
