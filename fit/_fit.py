"""`fit`: recover shader parameters from target images with optimistix.

`fit` is the entry: it checks its input, builds the problem and runs the phases. The
work is split by job, as optimistix splits its own (an entry per problem kind, the
iteration loop, the solution):

- `_problem.py`: the problem: the objective (`_Problem` on `_Data`: renders, box
  filters, weighted residuals whose sum of squares is the loss), the views of a
  pyramid level, the input checks;
- `_solve.py`: the solve: the solvers' compiled steps, the pyramid levels, the session
  of one fit (solves, scans, history, render counts) and its phases (`_run`);
- `_integers.py`: the integer search and the freezing of integers;
- `_result.py`: `FitResult`;
- `_params.py`: named parameters <-> the flat unconstrained vector z (bounds);
- `_lm.py`: `LevenbergMarquardt`, the default solver;
- `_report.py`, `_cli.py`: the report PNG, the command lines.
"""

from __future__ import annotations

import math
import os
import time as _time
from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float
from numpy.typing import ArrayLike

import jaxshade as js
from jaxshade._shader import program_of
from jaxshade._states import antialias_mode

from . import _firstorder, _scene
from ._params import pack
from ._problem import (
    _base_data,
    _check_mask,
    _check_size,
    _shift_loss,
    _target_variance,
    _views,
    _views_input,
    downsample,
    render_target,
)
from ._result import FitResult, _floor, _value, _verdict
from ._solve import SOLVERS, _level_sizes, _run, _Session, pyramid_levels, resolve_solver


__all__ = ["SOLVERS", "FitResult", "downsample", "fit", "pyramid_levels", "render_target"]

_RENDER_KWARGS = ("textures", "time", "transform", "culling", "antialias")


def _check_options(solver, integer_search, supersample, pyramid, max_steps, kwargs) -> None:
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; valid solvers: {', '.join(SOLVERS)}")
    if integer_search not in ("auto", "fixed"):
        raise ValueError(f"`integer_search` must be 'auto' or 'fixed', got {integer_search!r}")
    if pyramid in ("auto", None):
        pyramid = 1
    for name, v, least in (
        ("supersample", supersample, 1),
        ("pyramid", pyramid, 1),
        ("max_steps", max_steps, 0),
    ):
        if not isinstance(v, int | np.integer) or v < least:
            also = ' or "auto"' if name == "pyramid" else ""
            raise ValueError(f"`{name}` must be an integer >= {least}{also}, got {v!r}")
    bad = sorted(set(kwargs) - set(_RENDER_KWARGS))
    if bad:
        raise TypeError(
            f"fit() got unexpected keyword argument(s) {bad}; the render keywords that "
            f"pass through are: {', '.join(_RENDER_KWARGS)}"
        )


def _meshes(devices, n_views: int):
    """(views, candidates): the device mesh the views' renders shard over (several
    views), else the one the integer candidates' scores shard over; None for the other
    (and for both on one device)."""
    from jaxshade import _shard

    mesh = _shard.device_mesh(devices)  # checks `devices` either way
    if mesh.devices.size < 2:
        return None, None
    return (mesh, None) if n_views > 1 else (None, mesh)


def fit(
    shader,
    mesh,
    camera: js.Camera | None = None,
    target: Float[ArrayLike, "H W C"] | str | os.PathLike | None = None,
    params: Sequence[str] | str | None = None,
    init: Mapping[str, Any] | None = None,
    size: tuple[int, int] | None = None,
    background: Float[ArrayLike, "4"] = (0.0, 0.0, 0.0, 1.0),
    *,
    solver: Any = "auto",
    bounds: Mapping[str, tuple] | None = None,
    mask: Float[ArrayLike, "H W"] | None = None,
    pyramid: int | str | None = None,
    cameras: Sequence[js.Camera] | None = None,
    targets: Sequence[Float[ArrayLike, "H W C"] | str | os.PathLike] | None = None,
    times: Sequence[float] | None = None,
    max_steps: int = 100,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    floor: float | None = None,
    integer_search: str = "auto",
    supersample: int = 1,
    progress: bool = True,
    report: str | os.PathLike | None = None,
    devices: int | Sequence[Any] | None = None,
    view_sampler: Any = None,
    steps: int | None = None,
    learning_rate: Any = _firstorder.DEFAULT_LEARNING_RATE,
    seed: int = 0,
    **render_kwargs,
) -> FitResult:
    """Fit named parameters of `shader` so that its renders match target images.

    **Arguments:**

    - `shader`: a `jaxshade.Shader` instance (e.g. `jaxshade.effects.get("cel-shading")`).
    - `mesh`, `camera`: as for `jaxshade.render` (`camera` None: `Camera.look_at()`).
    - `target`: (H, W, 4) or (H, W, 3) float array in [0, 1], or an image path (read with
      `jaxshade.load_image`). A 3-channel target compares RGB only.
    - `params`: the names to fit (a list, or one string of comma-separated names);
      default every parameter of the shader.
    - `init`: {name: value} start values; names not given start at the shader's
      defaults. Parameters not fitted stay fixed at their `init` (or default).
    - `size`: (W, H); default the target's. A different size is an error.
    - `background`: RGBA behind the mesh, as for `render`.
    - `solver`: one of `SOLVERS` (see the module docstring).
    - `bounds`: {name: (lo, hi)} (None for an open side), replacing the shader's declared
      bounds. They hold by a smooth change of variables (`jaxshade.fit._params`), so the
      solvers stay unconstrained. An integer parameter without bounds is searched in
      `DEFAULT_INTEGER_BOUNDS` = [1, 32].
    - `mask`: (H, W) float weights >= 0 on the pixel residuals (0 leaves a pixel out).
    - `pyramid`: number of coarse-to-fine levels: level j compares the render
      box-filtered to size / 2^j with the targets (and mask) box-filtered the same way;
      each level's result starts the next, ending at full size. Every level renders at
      full size, so the levels share one compiled solver step (a coarse level's step
      costs a full render; its loss is smoother, not cheaper). "auto": levels down to
      about `COARSEST` = 12 pixels (`pyramid_levels`). None (the default): "auto", or 1
      for the first-order solver (BENCHMARKS.md, "Defaults that work": from the
      effects' defaults, one level found the hidden cel values for 5 of 8 hidden sets
      at 96², "auto" with the integer retries for all 8). A level before the last also
      ends after an accepted step that gains less than `COARSE_RTOL` = 1e-2 (relative;
      Levenberg-Marquardt: a step on an exact Jacobian).
    - `cameras`, `targets`, `times`: several views fitted at once (their residuals are
      stacked): `targets` has one image per view, `cameras` one camera per view (default
      `camera` for all) and `times` one time per view (default the `time` keyword).
    - `max_steps`: the most steps of each continuous solve (per pyramid level and phase).
    - `rtol`, `atol`: the solver's termination tolerances.
    - `floor`: the loss at or below which a converged fit is a success (`FitResult`'s
      `success`); None: 5% (`fit._result.FLOOR_RTOL`) of the loss between the target
      and itself moved half a pixel, or 8-bit quantisation noise, whichever is larger.
      For a noisy photograph give its noise variance; `math.inf` makes `success` the
      solver's convergence alone.
    - `integer_search`: "auto" (integer parameters are searched, see below) or "fixed"
      (they keep their `init`, rounded).
    - `supersample`: s >= 1 renders each image at s x s samples per pixel and box-filters
      it down. Step-like ops (an outline mask, cel bands) are exact per sample while their
      derivative is that of the pixel-area average (`jaxshade._lower`), so at s = 1 the
      loss is a staircase where such an edge moves less than a pixel and a Gauss-Newton
      step can stall on a stair; s = 2 already makes the loss follow the derivative.
      Render the target the same way (a real photograph is area-sampled too).
    - `progress`: show a tqdm progress bar (on stderr).
    - `report`: also write `report_image(...)` of the result to this PNG path.
    - `devices`: with several views, their renders are sharded over these devices
      (`jax.sharding`, docs/scale-out.md): None (every device of `jax.devices()`, over
      every process of a `jax.distributed` run), an int n (the first n), or a list of
      `jax.Device`s. One device, or one view: the views are rendered one after another.
    - `view_sampler`: a new view every step, for the first-order solver: a callable
      (step: int, key: a JAX PRNG key) -> (camera, target (H, W, C)), or a sequence of
      (camera, target) pairs drawn at random (`fit._firstorder.sampler`; `seed` seeds
      the keys). Not with `target`/`targets`/`cameras`: the start and final losses are
      then the mean over held-out sampled views.
    - `steps`: the first-order solver's number of steps (default 200); `learning_rate`:
      its step size in the unconstrained variables (a float or an optax schedule).
    - `render_kwargs`: `textures`, `time`, `transform`, `culling`, `antialias`, passed
      to `render`.

    Scene variables (`fit._scene`): besides shader parameters, `params` may name
    "mesh.positions", "mesh.colors", "camera.eye", "camera.target", "camera.fov_y",
    "transform.rotation" (axis-angle), "transform.translation", "transform.scale" and
    "texture.NAME"; `init` and `bounds` take them too (bounds hold elementwise; colours
    and texels default to [0, 1], the field of view to [1, 179] degrees), and
    `res.mesh`, `res.camera`, `res.transform`, `res.textures` are the fitted objects.
    solver="auto" (the default) runs Levenberg-Marquardt for up to `AUTO_LM_MAX` = 64
    fitted scalars and "adam" (optax through `optimistix.OptaxMinimiser`) above, or
    with a `view_sampler`; an optax `GradientTransformation` is accepted as `solver` too.

    Integer parameters (`ParamInfo.integer`, e.g. cel shading's `levels`), with
    integer_search="auto": a relaxed solve (each integer a continuous value), a local
    search of each integer near its relaxed value, the continuous solve with the
    integers fixed, then a scan of every candidate in the bounds and, if it moves an
    integer, one more solve; a fit that converges above its success `floor` then
    retries each integer at a half, a third and its neighbours, solving the continuous
    values again through the pyramid, and keeps the best (`jaxshade.fit._integers`).
    The result's integers are always integral. The search is global in the integers at
    the solved values but local in the continuous values.

    **Returns:** a `FitResult`.

    **Raises:** `ValueError` for an unknown parameter or solver name (the message lists
    the valid ones), a target whose size differs from `size` (it says both), a target
    with NaN values, a mask of the wrong shape, or a start outside its bounds; `TypeError`
    for an unknown keyword.
    """
    t_start = _time.perf_counter()
    prog = program_of(shader)  # a shader's own graph-build errors reach the user as they are
    infos = {p.name: p for p in prog.params}
    optax_solver = not isinstance(solver, str)  # an optax GradientTransformation
    _check_options("adam" if optax_solver else solver, integer_search, supersample, pyramid,
                   max_steps, render_kwargs)  # fmt: skip
    names, starts, bnds, sc_starts, sc_bnds = _scene.split_inputs(
        prog, params, init, bounds, mesh, camera, render_kwargs.get("textures")
    )
    sample = None
    if view_sampler is not None:
        if target is not None or targets is not None or cameras is not None:
            raise ValueError(
                "give either `view_sampler` or `target`/`targets`/`cameras`, not both: the "
                "sampler gives every step its view"
            )
        sample, _ = _firstorder.sampler(view_sampler, seed)
        camera, target = sample(0)
    cameras, targets, times = _views_input(camera, target, cameras, targets, times, render_kwargs)
    if any(n.startswith("camera.") for n in sc_starts) and (len(cameras) > 1 or sample):
        raise ValueError(
            "camera variables are fitted for one view; with several views (`cameras` or "
            "`view_sampler`) fit the model's `transform.*` instead"
        )
    full = _check_size(size, targets)
    mask_arr = _check_mask(mask, full[1], full[0])
    channels = targets[0].shape[-1]
    base = _base_data(starts, names, mesh, background, render_kwargs)
    fitted_starts = {n: starts[n] for n in names}
    fitted_starts.update({n: v.reshape(-1) for n, v in sc_starts.items()})
    packing, tf, z = pack(fitted_starts, {**bnds, **sc_bnds})
    scene = _scene.Scene.of(sc_starts)
    ran = "adam" if optax_solver else resolve_solver(solver, packing.size, sample is not None)
    first_order = ran == "adam"
    if pyramid is None:  # the default: coarse to fine, but for the first-order solver
        pyramid = 1 if first_order else "auto"
    if first_order and _level_sizes(full, pyramid) != [full]:
        raise ValueError("`pyramid` is for the second-order solvers; the first-order one "
                         "(adam) runs at full size: pass pyramid=1")  # fmt: skip
    if not first_order and (sample is not None or steps is not None):
        what = "`view_sampler`" if sample is not None else "`steps`"
        raise ValueError(
            f"{what} is for the first-order solver (solver='adam'), not {ran!r}; "
            "use max_steps to bound the other solvers"
        )
    culling = render_kwargs.get("culling") or getattr(shader, "culling", "back")

    from tqdm.auto import tqdm

    bar = tqdm(total=None, disable=not progress, unit="step", leave=False)
    meshes = _meshes(devices, len(cameras))
    sess = _Session(
        prog,
        packing,
        base,
        lambda s: _views(cameras, targets, times, mask_arr, s, full, channels),
        full,
        ran,
        rtol,
        atol,
        max_steps,
        channels,
        culling,
        antialias_mode(render_kwargs.get("antialias", True)),
        supersample,
        bar,
        views_mesh=meshes[0],
        scene=scene,
        candidates_mesh=meshes[1],
    )
    variance = _target_variance(targets, mask_arr, channels)
    floor_loss = _floor(_shift_loss(targets, mask_arr, channels), floor)
    sess.floor = floor_loss
    try:
        ints = [n for n in names if infos[n].integer]
        if first_order:
            z, tf, success, status, insensitive, loss = _first_order(
                sess,
                z,
                tf,
                ints,
                steps,
                solver if optax_solver else "adam",
                learning_rate,
                sample,
            )
        else:
            z, tf, success, status, insensitive, loss = _run(
                sess, z, tf, ints, bnds, integer_search, _level_sizes(full, pyramid)
            )
        if loss is None:  # the end check: the loss at full size
            loss = sess.jacobian(z, tf).loss
    finally:
        bar.close()
    values = {n: np.asarray(v) for n, v in packing.from_z(jnp.asarray(z), tf).items()}
    if not math.isfinite(loss):
        success = False
        if "non-finite" not in status:
            status = f"{status}; the final loss is not finite ({loss})"
    converged = bool(success)
    if not first_order:  # a stochastic first-order loss has no floor to compare
        success, status = _verdict(converged, status, loss, variance, floor_loss)
    fitted = {n: _value(values[n], infos[n]) for n in names}
    fitted.update({n: values[n].astype(np.float32).reshape(np.shape(sc_starts[n]))
                   for n in scene.names})  # fmt: skip
    res = FitResult(
        params=fitted,
        loss=loss,
        steps=sess.steps,
        success=bool(success),
        history=sess.history,
        renders=sess.renders,
        status=status,
        insensitive=insensitive,
        start={n: _value(starts[n], infos[n]) for n in infos},
        render_counts=sess.render_counts,
        seconds=_time.perf_counter() - t_start,
        history_sizes=sess.history_sizes,
        forward=sess.statics[2],
        converged=converged,
        floor=floor_loss,
        variance=variance,
        solver=ran if not optax_solver else "optax",
        scene=scene.objects(
            values, mesh, cameras[0], render_kwargs.get("textures"), render_kwargs.get("transform")
        ),  # fmt: skip
    )
    if report is not None:
        from ._report import report_image

        kw = {k: v for k, v in render_kwargs.items() if k != "time"}
        report_image(
            res,
            shader,
            mesh,
            cameras[0],
            targets[0],
            report,
            background=background,
            time=times[0],
            supersample=supersample,
            **kw,
        )
    return res


def _first_order(sess, z, tf, ints, steps, solver, learning_rate, sample):
    """The first-order fit (`fit._firstorder.solve`), integers held at their starts
    (rounded): no discrete search runs between gradient steps. Returns what `_run`
    does."""
    notes = []
    if ints:
        slices, x = sess.packing.slices(), sess.packing.from_z(jnp.asarray(z), tf)
        for n in ints:
            tf = tf.freeze(slices[n], float(np.round(np.asarray(x[n])[0])))
        notes.append(f"integer parameters held at their starts: {', '.join(ints)}")
    n = _firstorder.DEFAULT_STEPS if steps is None else steps
    if not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"`steps` must be an integer >= 1, got {steps!r}")
    z, success, status, loss = _firstorder.solve(
        sess, z, tf, steps=int(n), solver=solver, learning_rate=learning_rate, sample=sample
    )
    return z, tf, success, "; ".join([status, *notes]), [], loss


def round_trip_fit(shader, mesh, size: int, hidden, start, *, supersample: int = 1, **fit_kw):
    """Render a size x size target with the `hidden` values, fit from `start`.

    The shared body of the round-trip scripts (fit/cel.py, fit/wireframe.py,
    fit/waves.py): camera and render keywords are the effect's defaults; `fit_kw` go to
    `fit` (solver, max_steps, bounds, pyramid, progress, report). Returns (the
    `FitResult`, the fit's wall seconds, not counting the target).
    """
    camera = shader.default_camera()
    kw = shader.render_kwargs()
    target = render_target(shader, mesh, camera, (size, size), hidden, supersample, **kw)
    t0 = _time.perf_counter()
    res = fit(shader, mesh, camera, target, params=list(hidden), init=start,
              supersample=supersample, **fit_kw, **kw)  # fmt: skip
    return res, _time.perf_counter() - t0
