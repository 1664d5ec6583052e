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
- `_starts.py`: several start points scored in one batch (`starts=`);
- `_progress.py`: `FitProgress` and the `callback=` hook (stopping at the best point);
- `_firstorder.py`: `Adam` (the first-order solver's options) and its loop;
- `_result.py`: `FitResult`;
- `_params.py`: named parameters <-> the flat unconstrained vector z (bounds);
- `_lm.py`: `LevenbergMarquardt`, the default solver;
- `_report.py`, `_cli.py`: the report PNG, the command lines.
"""

from __future__ import annotations

import math
import os
import time as _time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float
from numpy.typing import ArrayLike

import jaxshade as js
from jaxshade._shader import program_of
from jaxshade._states import antialias_mode

from . import _firstorder, _progress, _scene, _starts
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


MAX_STEPS = 100
"""The most steps of each continuous solve when `max_steps` is None."""

_MOVED = ("steps", "learning_rate", "seed", "view_sampler")  # now fields of `fit.Adam`


def _solver_option(solver) -> tuple[str, _firstorder.Adam | None]:
    """(the solver's name, its `Adam` options or None): `solver` is a name of `SOLVERS`
    ("adam": `Adam()`), an `Adam`, or an optax GradientTransformation."""
    if isinstance(solver, _firstorder.Adam):
        return "adam", solver
    if isinstance(solver, str):
        if solver not in SOLVERS:
            raise ValueError(
                f"unknown solver {solver!r}; valid solvers: {', '.join(SOLVERS)}, or "
                "fit.Adam(...) for the first-order one's options"
            )
        return solver, (_firstorder.Adam() if solver == "adam" else None)
    if hasattr(solver, "init") and hasattr(solver, "update"):  # optax GradientTransformation
        return "adam", _firstorder.Adam(optimiser=solver)
    raise TypeError(
        f"`solver` must be one of {', '.join(SOLVERS)}, a fit.Adam(...) or an optax "
        f"GradientTransformation, got a {type(solver).__name__}"
    )


def _check_options(integer_search, supersample, pyramid, max_steps, kwargs) -> None:
    if integer_search not in ("auto", "fixed"):
        raise ValueError(f"`integer_search` must be 'auto' or 'fixed', got {integer_search!r}")
    if pyramid in ("auto", None):
        pyramid = 1
    for name, v, least in (
        ("supersample", supersample, 1),
        ("pyramid", pyramid, 1),
        ("max_steps", MAX_STEPS if max_steps is None else max_steps, 0),
    ):
        if not isinstance(v, int | np.integer) or v < least:
            also = ' or "auto"' if name == "pyramid" else ""
            raise ValueError(f"`{name}` must be an integer >= {least}{also}, got {v!r}")
    bad = sorted(set(kwargs) - set(_RENDER_KWARGS))
    moved = [k for k in bad if k in _MOVED]
    if moved:
        raise TypeError(
            f"fit() got {', '.join(f'`{k}`' for k in moved)}: the first-order solver's "
            f"options are fields of fit.Adam now: solver=fit.Adam({moved[0]}=...)"
        )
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


def _forward(prog, names, scene_names, render_kwargs) -> str:
    """The `antialias` mode of the fit's renders: the user's, else "derivative" when a
    fitted variable can move geometry and "off" when none can (see `fit`)."""
    if "antialias" in render_kwargs:
        return antialias_mode(render_kwargs["antialias"])
    return "derivative" if _scene.moves_geometry(prog, names, scene_names) else "off"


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
    solver: str | _firstorder.Adam | Any = "auto",
    bounds: Mapping[str, tuple] | None = None,
    mask: Float[ArrayLike, "H W"] | None = None,
    pyramid: int | str | None = None,
    cameras: Sequence[js.Camera] | None = None,
    targets: Sequence[Float[ArrayLike, "H W C"] | str | os.PathLike] | None = None,
    times: Sequence[float] | None = None,
    max_steps: int | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    floor: float | None = None,
    integer_search: str = "auto",
    supersample: int = 1,
    progress: bool = True,
    report: str | os.PathLike | None = None,
    devices: int | Sequence[Any] | None = None,
    callback: Callable[[_progress.FitProgress], bool | None] | None = None,
    starts: int = 1,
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
    - `solver`: a name of `SOLVERS` ("auto", "levenberg-marquardt", "bfgs",
      "nelder-mead", "adam"; see `fit._solve`), or `fit.Adam(steps=..., learning_rate=...,
      seed=..., view_sampler=...)`, the first-order solver with its options (a new
      view every step: `view_sampler`; then no `target`/`targets`/`cameras`), or an
      optax `GradientTransformation` (`fit.Adam(optimiser=it)`).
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
    - `max_steps`: the most steps of each second-order solve (per pyramid level and
      phase); None: `MAX_STEPS` = 100. Not for Adam, which runs its `Adam.steps`.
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
    - `callback`: a function (progress: `FitProgress`) -> bool | None, called on the
      host after every entry of the result's `history` (the start check, every solver
      step of every phase and pyramid level, every integer search, the Adam steps), so
      its `progress.loss` values are `history` in order. Returning True stops the fit at
      once: the result has `success=False`, a `status` starting "stopped by the
      callback", and the best point so far (the least full-size loss logged; before any
      full-size entry, or with a `view_sampler`, the latest), whose full-size `loss` it
      reports (one more render when that point was on a coarse level). An exception it
      raises propagates unchanged. (docs/fitting.md, "Watching and stopping a fit".)
    - `starts`: N >= 1 start points: the start (`init` over the defaults) and N - 1
      drawn inside the bounds (seeded: the same N gives the same points; integers
      keep their start; `fit._starts`), scored in one batched render at the first
      pyramid level (sharded over `devices` like the integer candidates); the fit goes
      on from the best.
      `res.start_losses` has their losses, `res.start_index` the one chosen.
    - `render_kwargs`: `textures`, `time`, `transform`, `culling`, `antialias`, passed
      to `render`. Without `antialias`, the fit picks the forward: "derivative" (the
      aliased image, silhouette derivatives) when a fitted variable can move geometry
      (`fit._scene.moves_geometry`), else "off": silhouettes then stay put, and their
      derivative would only spread colour derivatives across the outline, so "off" is
      the exact derivative of the exact image, and about a forward cheaper.
      `res.forward` says which ran.

    Scene variables (`fit._scene`): besides shader parameters, `params` may name
    "mesh.positions", "mesh.colors", "camera.eye", "camera.target", "camera.fov_y",
    "transform.rotation" (axis-angle), "transform.translation", "transform.scale" and
    "texture.NAME"; `init` and `bounds` take them too (bounds hold elementwise; colours
    and texels default to [0, 1], the field of view to [1, 179] degrees), and
    `res.mesh`, `res.camera`, `res.transform`, `res.textures` are the fitted objects.
    solver="auto" (the default) runs Levenberg-Marquardt for up to `AUTO_LM_MAX` = 64
    fitted scalars and `fit.Adam()` (optax through `optimistix.OptaxMinimiser`) above.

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
    name, adam = _solver_option(solver)
    _check_options(integer_search, supersample, pyramid, max_steps, render_kwargs)
    if isinstance(starts, bool) or not isinstance(starts, int | np.integer) or starts < 1:
        raise ValueError(f"`starts` must be an integer >= 1, got {starts!r}")
    names, values0, bnds, sc_starts, sc_bnds = _scene.split_inputs(
        prog, params, init, bounds, mesh, camera, render_kwargs.get("textures")
    )
    sample = None
    if adam is not None and adam.view_sampler is not None:
        if target is not None or targets is not None or cameras is not None:
            raise ValueError(
                "give either fit.Adam(view_sampler=...) or `target`/`targets`/`cameras`, "
                "not both: the sampler gives every step its view"
            )
        sample, _ = _firstorder.sampler(adam.view_sampler, adam.seed)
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
    base = _base_data(values0, names, mesh, background, render_kwargs)
    fitted_starts = {n: values0[n] for n in names}
    fitted_starts.update({n: v.reshape(-1) for n, v in sc_starts.items()})
    packing, tf, z = pack(fitted_starts, {**bnds, **sc_bnds})
    scene = _scene.Scene.of(sc_starts)
    ran = resolve_solver(name, packing.size, sample is not None)
    first_order = ran == "adam"
    if first_order and adam is None:  # "auto" above AUTO_LM_MAX scalars
        adam = _firstorder.Adam()
    if first_order and max_steps is not None:
        picked = (
            "" if name == "adam" else f" (solver={name!r} picked it for {packing.size} scalars)"
        )
        raise ValueError(
            f"`max_steps` bounds the second-order solvers' solves, not Adam{picked}: give "
            "its number of steps as solver=fit.Adam(steps=...)"
        )
    if pyramid is None:  # the default: coarse to fine, but for the first-order solver
        pyramid = 1 if first_order else "auto"
    if first_order and _level_sizes(full, pyramid) != [full]:
        raise ValueError("`pyramid` is for the second-order solvers; the first-order one "
                         "(adam) runs at full size: pass pyramid=1")  # fmt: skip
    culling = render_kwargs.get("culling") or getattr(shader, "culling", "back")
    tracker = None
    if callback is not None:
        if not callable(callback):
            raise TypeError(
                "`callback` must be a function (FitProgress) -> bool | None, got a "
                f"{type(callback).__name__}"
            )
        shapes = {n: tuple(infos[n].shape) for n in names}
        shapes.update({n: tuple(np.shape(sc_starts[n])) for n in scene.names})

        def natural(zz, tff) -> dict[str, np.ndarray]:
            vals = packing.from_z(jnp.asarray(zz), tff)
            return {n: np.asarray(v, np.float32).reshape(shapes[n]) for n, v in vals.items()}

        tracker = _progress._Tracker(callback, natural, full, sample is None, t_start)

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
        MAX_STEPS if max_steps is None else max_steps,
        channels,
        culling,
        _forward(prog, names, scene.names, render_kwargs),
        supersample,
        bar,
        views_mesh=meshes[0],
        scene=scene,
        candidates_mesh=meshes[1],
        tracker=tracker,
    )
    variance = _target_variance(targets, mask_arr, channels)
    floor_loss = _floor(_shift_loss(targets, mask_arr, channels), floor)
    sess.floor = floor_loss
    ints = [n for n in names if infos[n].integer]
    start_losses, start_index = [], 0
    try:
        if starts > 1:  # one batched render of every start, then the best goes on
            keep = np.zeros(packing.size, bool)  # integers the solve will not search
            if _starts.KEEP_INTEGERS or first_order or integer_search == "fixed":
                for n in ints:
                    keep[packing.slices()[n]] = True
            first = full if first_order else _level_sizes(full, pyramid)[0]
            z, losses, start_index = _starts.choose(sess, z, tf, int(starts), first, keep)
            start_losses = [float(v) for v in losses]
        if first_order:
            assert adam is not None
            out = _first_order(sess, z, tf, ints, adam, sample)
        else:
            out = _run(sess, z, tf, ints, bnds, integer_search, _level_sizes(full, pyramid))
        z, tf, success, status, insensitive, known = out
        # The end check, when the last solve does not know its loss at full size.
        loss = sess.full_loss(z, tf) if known is None else float(known)
    except _progress.Stopped:  # the callback returned True
        assert tracker is not None
        z, tf, success, status, insensitive, loss = _stopped(
            sess, tracker, ints, bnds, sample is not None
        )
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
        start={n: _value(values0[n], infos[n]) for n in infos},
        render_counts=sess.render_counts,
        seconds=_time.perf_counter() - t_start,
        history_sizes=sess.history_sizes,
        forward=sess.statics[2],
        converged=converged,
        start_losses=start_losses,
        start_index=start_index,
        floor=floor_loss,
        variance=variance,
        solver=adam.name if adam is not None else ran,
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


def _stopped(sess, tracker: _progress._Tracker, ints, bnds, sampled: bool):
    """What `_run` returns, for a fit its callback stopped: the best point so far
    (`fit._progress`), its integers rounded, and its loss at full size (one render
    when the kept entry is of a coarse level or had a relaxed integer)."""
    kept = tracker.kept()
    tf, rounded = _round_integers(sess.packing, kept.z, kept.tf, ints, bnds)
    at_full = kept.size == tuple(sess.full) or sampled
    loss = kept.loss if at_full and not rounded else sess.loss(kept.z, tf)
    where = (
        "the latest step's (a view_sampler's views differ)"
        if sampled
        else "the least full-size loss logged"
        if tracker.best is not None
        else f"the latest, at level {kept.size[0]}x{kept.size[1]}"
    )
    status = (
        f"stopped by the callback at {tracker.stopped_at}; the result is the best point "
        f"so far ({where}, {kept.phase})"
    )
    return kept.z, tf, False, status, [], loss


def _round_integers(packing, z, tf, ints, bnds):
    """(tf with each integer of `ints` frozen at its value at z rounded into its bounds,
    whether that changed any: a relaxed integer of a stopped fit)."""
    slices, values, changed = packing.slices(), packing.from_z(jnp.asarray(z), tf), False
    for n in ints:
        v = float(np.asarray(values[n])[0])
        r = float(np.clip(np.round(v), math.ceil(bnds[n][0]), math.floor(bnds[n][1])))
        changed = changed or r != v
        tf = tf.freeze(slices[n], r)
    return tf, changed


def _first_order(sess, z, tf, ints, adam: _firstorder.Adam, sample):
    """The first-order fit (`fit._firstorder.solve`), integers held at their starts
    (rounded): no discrete search runs between gradient steps. Returns what `_run`
    does."""
    notes = []
    if ints:
        slices, x = sess.packing.slices(), sess.packing.from_z(jnp.asarray(z), tf)
        for n in ints:
            tf = tf.freeze(slices[n], float(np.round(np.asarray(x[n])[0])))
        notes.append(f"integer parameters held at their starts: {', '.join(ints)}")
    solver = "adam" if adam.optimiser is None else adam.optimiser
    z, success, status, loss = _firstorder.solve(
        sess, z, tf, steps=adam.n_steps, solver=solver, learning_rate=adam.rate, sample=sample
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
