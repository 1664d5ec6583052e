"""`jaxshade fit EFFECT TARGET.png --fit NAME[,NAME] ...`: the command line of `fit`.

`jaxshade._cli` parses the arguments and calls `cli_main` with its own helpers (effect,
size, parameter and mesh parsing), so names are checked and reported the same way as by
`jaxshade render`. Exit status: 0 when the fit succeeded, 1 when it ran but did not
succeed (see the printed status), 2 for a bad name or value (the message lists the
valid ones).
"""

from __future__ import annotations

import sys
import time as _time
from collections.abc import Callable
from typing import Any

from ._firstorder import Adam
from ._fit import fit
from ._params import canonical
from ._solve import SOLVERS


__all__ = ["cli_main"]


def _fail(args, message: str) -> int:
    print(f"jaxshade {getattr(args, 'command', 'fit') or 'fit'}: error: {message}", file=sys.stderr)
    return 2


def _format(value: Any) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(f"{v:.6g}" for v in value) + ")"
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def _or(value, default):
    return default if value is None else value


def _pyramid(text: str) -> int | str:
    """`--pyramid`: "auto" or an integer (`fit` checks that it is >= 1)."""
    if str(text).strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"`--pyramid` must be an integer >= 1 or 'auto', got {text!r}") from None


def cli_main(
    args,
    get_effect: Callable[[str], Any],
    parse_size: Callable[[str], tuple[int, int]],
    parse_params: Callable[[Any, Any], dict],
    get_mesh: Callable[[Any, Any], Any],
) -> int:
    """Run `jaxshade fit` for the parsed `args` and return the exit status.

    **Arguments:**

    - `args`: an argparse namespace with `effect`, `target`, `fit` (comma-separated
      names), `init` (list of NAME=VALUE or None), `mesh`, `solver`, `max_steps`,
      `report` (a PNG path or None), and optionally `supersample` (`--supersample`)
      and `pyramid` (`--pyramid`: an integer or "auto"), `devices` (`--devices`: the
      views shard over the first N devices) and `writer` (False: another process of a
      `jax.distributed` run writes the report).
    - `get_effect(name)`, `parse_size(text)`, `parse_params(items, shader)`,
      `get_mesh(spec, effect)`: the CLI's helpers; they raise its usage error (or
      ValueError) with the valid names.

    The camera is the effect's `default_camera` at the target's aspect ratio and the
    render keywords its `render_kwargs()`. Prints the fitted values, the loss, the steps,
    the renders, the time and the status.
    """
    del parse_size  # the size is the target's
    from jaxshade import _cli as core_cli, load_image

    usage_errors: tuple[type[BaseException], ...] = (ValueError, core_cli.UsageError)
    try:
        effect = get_effect(args.effect)
        names = [canonical(n) for n in str(args.fit).split(",") if n.strip()]
        valid = effect.parameters
        unknown = [n for n in names if n not in valid]
        if unknown or not names:
            what = f"unknown parameter {unknown[0]!r}" if unknown else "--fit names nothing"
            return _fail(args, f"{what}; valid parameters: {', '.join(sorted(valid))}")
        if args.solver not in SOLVERS:
            return _fail(
                args, f"unknown solver {args.solver!r}; valid solvers: {', '.join(SOLVERS)}"
            )
        init = parse_params(args.init, effect)
        mesh = get_mesh(args.mesh, effect)
        try:
            target = load_image(args.target)
        except (OSError, ValueError) as e:
            return _fail(args, f"cannot read the target {args.target!r}: {e}")
        h, w = target.shape[:2]
        camera = effect.default_camera(aspect=w / h)
        # --max-steps: the most steps of each solve, or Adam's number of steps.
        steps = None if getattr(args, "max_steps", None) is None else int(args.max_steps)
        solver: Any = args.solver
        if solver == "adam":
            solver, steps = Adam(steps=steps), None
        t0 = _time.perf_counter()
        res = fit(
            effect,
            mesh,
            camera,
            target,
            params=names,
            init=init,
            solver=solver,
            max_steps=steps,
            report=args.report if getattr(args, "writer", True) else None,
            devices=getattr(args, "devices", None),
            supersample=int(_or(getattr(args, "supersample", None), 1)),
            pyramid=_pyramid(_or(getattr(args, "pyramid", None), "auto")),
            progress=True,
            **effect.render_kwargs(),
        )
        seconds = _time.perf_counter() - t0
    except usage_errors as e:
        return _fail(args, str(e))
    for name, value in res.params.items():
        print(f"{name} = {_format(value)}")
    print(f"loss = {res.loss:.6g}")
    print(f"steps = {res.steps}, renders = {res.renders}, time = {seconds:.2f} s")
    if res.insensitive:
        print(f"insensitive (kept at their start): {', '.join(res.insensitive)}")
    print(f"status: {res.status}")
    if args.report and getattr(args, "writer", True):
        print(f"wrote {args.report}")
    return 0 if res.success else 1


def _dest(flag: str) -> str:
    """argparse's attribute name for an option: "--max-steps" -> "max_steps"."""
    return flag.lstrip("-").replace("-", "_")


def round_trip_main(
    argv,
    prog: str,
    doc: str | None,
    round_trip: Callable[..., dict],
    describe: Callable[[dict], str],
    *,
    supersample: int,
    mesh_option: tuple[str, int, str],
    switches: tuple[tuple[str, str], ...] = (),
) -> int:
    """The command line of a round-trip script (fit/cel.py, fit/wireframe.py, ...).

    Parses --size, --supersample, --solver, --max-steps, the script's mesh option
    (`mesh_option` = (flag, default, help)), its on/off `switches` ((flag, help) pairs,
    passed to `round_trip` as keywords named after the flag) and --report, runs
    `round_trip` with a progress bar, prints `describe(out)` then the loss, steps,
    renders and time. Returns 0 when the fit succeeded.
    """
    import argparse

    flag, default, help_text = mesh_option
    p = argparse.ArgumentParser(prog=prog, description=(doc or "").splitlines()[0])
    p.add_argument("--size", type=int, default=48, help="square image size in pixels")
    p.add_argument("--supersample", type=int, default=supersample,
                   help="samples per pixel per axis")  # fmt: skip
    p.add_argument("--solver", default="levenberg-marquardt", choices=SOLVERS)
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument(flag, type=int, default=default, help=help_text)
    p.add_argument("--report", help="write the report PNG here")
    for switch, switch_help in switches:
        p.add_argument(switch, action="store_true", help=switch_help)
    args = p.parse_args(argv)
    mesh_value = getattr(args, _dest(flag))
    on = {_dest(f): getattr(args, _dest(f)) for f, _ in switches}
    out = round_trip(args.size, args.supersample, args.solver, args.max_steps, mesh_value,
                     progress=True, report=args.report, **on)  # fmt: skip
    res = out["result"]
    print(describe(out))
    print(
        f"loss {res.loss:.3g}, {res.steps} steps, {res.renders} renders, "
        f"{out['seconds']:.1f} s; {res.status}"
    )
    return 0 if res.success else 1
