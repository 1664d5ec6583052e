"""The progress hook: `fit(..., callback=f)` calls `f(FitProgress(...))` on the host
after every entry of the fit's history.

Every phase logs into the history (`FitResult.history`): the start check, each solver
step of each pyramid level (Levenberg-Marquardt, BFGS, Nelder-Mead, Adam), each integer
search (one entry: its best candidate), the retries of a stuck integer. `_Tracker.log`
is called with each entry (`fit._solve._Session.log`), builds its `FitProgress` and
calls the callback; so the callback sees exactly `FitResult.history`, in order.

A callback that returns True stops the fit at once: `_Tracker.log` raises `Stopped`,
which `fit` catches and turns into a `FitResult` with `success=False`, a status saying
the callback stopped it, and the best point so far (`_Tracker.best`). An exception the
callback raises propagates unchanged (nothing catches it).

"The best point so far": the entry of least loss among those at full size (a coarse
pyramid level's loss is of box-filtered images, not comparable), or, before any
full-size entry (and with a view sampler, whose losses are of different views), the
latest entry.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


__all__ = ["FitProgress", "Stopped"]


@dataclass(frozen=True)
class FitProgress:
    """One entry of a fit's history, handed to `fit`'s `callback`.

    - `step`: int, solver steps taken so far, every phase and pyramid level together
      (`FitResult.steps` at the end; the start check and the integer searches take no
      step, so their entries repeat the count).
    - `index`: int, this entry's index in `FitResult.history` (0: the start).
    - `loss`: float, this entry's loss (`FitResult.history[index]`): the mean squared
      error of the images of `level`.
    - `params`: {name: float32 NumPy array} every fitted name (shader parameters and
      dotted scene variables) in natural units (bounds applied), at the point whose
      loss is `loss`: the solver's accepted iterate (Levenberg-Marquardt's loss only
      falls within a solve, so the best of the current solve), an integer search's
      best candidate, or for Adam the point its step started from. Shapes: a scalar
      parameter (), a vector one (n,), a scene variable its own shape. An integer
      parameter being searched shows its candidate; relaxed, its continuous value.
    - `phase`: str, what the fit is doing: "start" (the start check), "solve" (the
      continuous solve), "relaxed integers", "integers fixed", "after an integer
      rescan", "retrying NAME=V", "integer search (NAME)", or "adam" / "optax" (the
      first-order solver).
    - `level`: (W, H) of the pyramid level whose images `loss` compares.
    - `renders`: int, image evaluations so far (`FitResult.renders`' count).
    - `best_loss`: float, the least full-size loss so far (inf before any full-size
      entry; with a view sampler, the latest step's loss): what a stopped fit returns.
    - `seconds`: float, wall time since `fit` was called.
    """

    step: int
    index: int
    loss: float
    params: dict[str, np.ndarray] = field(repr=False)
    phase: str
    level: tuple[int, int]
    renders: int
    best_loss: float
    seconds: float


class Stopped(Exception):
    """Raised by `_Tracker.log` when the callback returned True; caught by `fit`."""


@dataclass
class _Point:
    z: np.ndarray
    tf: Any  # fit._params.Transform
    loss: float
    size: tuple[int, int]
    phase: str


class _Tracker:
    """Calls the callback with each history entry and keeps the best point so far.

    - `callback`: the user's function (FitProgress) -> bool | None.
    - `natural`: (z (k,), tf) -> {name: float32 array of its shape} (`fit` builds it).
    - `full`: (W, H) the full size; `comparable`: False with a view sampler (each step's
      loss is of another view: the latest point is the best known).
    """

    def __init__(
        self,
        callback: Callable[[FitProgress], Any],
        natural: Callable[[Any, Any], dict[str, np.ndarray]],
        full: tuple[int, int],
        comparable: bool = True,
        t0: float | None = None,
    ):
        self.callback, self.natural = callback, natural
        self.full, self.comparable = tuple(full), comparable
        self.t0 = _time.perf_counter() if t0 is None else t0
        self.best: _Point | None = None  # the least full-size loss (when comparable)
        self.latest: _Point | None = None
        self.stopped_at: str | None = None  # the phase and step the callback stopped

    def kept(self) -> _Point:
        """The point a stopped fit returns (module docstring)."""
        point = self.best if self.best is not None else self.latest
        assert point is not None, "a fit logs its start before any callback can stop it"
        return point

    def log(self, sess, loss: float, size, z, tf, phase: str) -> None:
        """Record the entry just appended to `sess.history`, call the callback; raise
        `Stopped` when it returns True."""
        size = (int(size[0]), int(size[1]))
        point = _Point(np.array(z, np.float32), tf, float(loss), size, phase)  # a copy
        self.latest = point
        at_full = size == self.full and math.isfinite(point.loss)
        if not self.comparable:
            self.best = point
        elif at_full and (self.best is None or point.loss < self.best.loss):
            self.best = point
        best_loss = self.best.loss if self.best is not None else math.inf
        progress = FitProgress(
            step=int(sess.steps),
            index=len(sess.history) - 1,
            loss=float(loss),
            params=self.natural(point.z, tf),
            phase=phase,
            level=(size[0], size[1]),
            renders=int(sess.renders),
            best_loss=float(best_loss),
            seconds=_time.perf_counter() - self.t0,
        )
        if self.callback(progress):
            self.stopped_at = f"step {progress.step}, {phase}"
            raise Stopped
