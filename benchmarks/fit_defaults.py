"""Do `fit`'s defaults recover hidden values from an effect's defaults? (issue 17)

    python benchmarks/fit_defaults.py [--effect cel] [--size 96] [--seeds 0,...,7]
        [--options '{"pyramid": 1}']

For each seed: hidden values drawn as far from the effect's defaults as the round trips'
starts are from their hidden values (fit/cel.py, fit/waves.py, fit/wireframe.py): every
fitted scalar 40% up or down (a factor 1 +- U(0.3, 0.5)), a light direction turned 23
degrees about a random axis, cel's `levels` 2 or 3 bands away from the default 6. The
target is rendered with them, then `fit.fit(shader, mesh, camera, target, params=NAMES,
background=...)` runs from the effect's defaults with nothing else but `--options`.
One row per seed: the errors (cel: levels, light in degrees, thickness relative; waves:
the largest relative amplitude error; wireframe: the relative width error), whether they
are within the issue's limits (levels exact, light < 1 degree, thickness < 2%, waves and
wireframe < 2%), `success`, the final loss relative to the target's variance, renders,
and the fit's seconds (compiled code is reused from the first seed on: the first row
includes compilation).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from jaxshade.fit import cel  # pyright: ignore[reportMissingImports]
from jaxshade.fit._problem import _shift_loss  # pyright: ignore[reportMissingImports]

import jaxshade as js
from jaxshade import effects, fit
from jaxshade._shader import program_of


NAMES = {
    "cel": ["thickness", "levels", "light_direction"],
    "waves": ["amplitude"],
    "wireframe": ["wire_width"],
}


def setup(effect: str):
    """(shader, mesh) of the benchmark's `effect`, as the round-trip scripts build them."""
    if effect == "cel":
        return effects.get("cel-shading"), js.meshes.icosphere(3)
    if effect == "waves":
        shader = effects.get("waves", kinds=("directional",) * 3)
        return shader, js.meshes.plane(32, 32, size=(4.0, 4.0))
    return effects.get("wireframe"), js.meshes.icosphere(2)


def _turned(d, rng, degrees: float) -> tuple[float, ...]:
    d = np.asarray(d, np.float64)
    n = np.linalg.norm(d)
    d = d / n
    axis = rng.normal(size=3)
    axis -= axis @ d * d
    axis /= np.linalg.norm(axis)
    t = math.radians(degrees)
    return tuple(float(x) for x in n * (d * math.cos(t) + np.cross(axis, d) * math.sin(t)))


def hidden_values(effect: str, shader, seed: int) -> dict:
    """The hidden values of `seed`: as far from the defaults as the round trips' starts."""
    rng = np.random.default_rng(seed)
    defaults = {p.name: np.asarray(p.default, np.float64) for p in program_of(shader).params}
    out = {}
    for name in NAMES[effect]:
        d = defaults[name]
        if name == "levels":
            out[name] = int(d[0] + rng.choice([-1, 1]) * rng.choice([2, 3]))
        elif name == "light_direction":
            out[name] = _turned(d, rng, 23.0)
        else:
            f = 1 + rng.choice([-1, 1], size=d.shape) * rng.uniform(0.3, 0.5, size=d.shape)
            v = d * f
            out[name] = float(v[0]) if v.size == 1 else tuple(float(x) for x in v)
    return out


def errors(effect: str, hidden: dict, found: dict) -> tuple[dict[str, float], bool]:
    """({name: error}, within the issue's limits)."""
    if effect == "cel":
        err = {
            "levels": float(abs(found["levels"] - hidden["levels"])),
            "light": cel.angle_degrees(found["light_direction"], hidden["light_direction"]),
            "thickness": abs(found["thickness"] / hidden["thickness"] - 1),
        }
        return err, err["levels"] == 0 and err["light"] < 1.0 and err["thickness"] < 0.02
    name = NAMES[effect][0]
    h, f = np.atleast_1d(hidden[name]), np.atleast_1d(found[name])
    err = {name: float(np.max(np.abs(f / h - 1)))}
    return err, err[name] < 0.02


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--effect", default="cel", choices=sorted(NAMES))
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--seeds", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--options", default="{}", help="fit keywords, as JSON")
    args = ap.parse_args(argv)
    options = json.loads(args.options)
    shader, mesh = setup(args.effect)
    cam, kw = shader.default_camera(), shader.render_kwargs()
    size = (args.size, args.size)
    print(f"{args.effect} {args.size}² options={options}")
    print("| seed | hidden | found | errors | within | success | loss / var | loss / half-pixel "
          "loss | renders | s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    ok = 0
    seeds = [int(s) for s in args.seeds.split(",")]
    for seed in seeds:
        hidden = hidden_values(args.effect, shader, seed)
        target = fit.render_target(shader, mesh, cam, size, hidden, **kw)
        t0 = time.perf_counter()
        res = fit.fit(shader, mesh, cam, target, params=NAMES[args.effect], progress=False,
                      **kw, **options)  # fmt: skip
        seconds = time.perf_counter() - t0
        err, within = errors(args.effect, hidden, res.params)
        ok += within
        var = float(target.var(axis=(0, 1)).mean())
        shift = _shift_loss([target], np.ones(target.shape[:2], np.float32), target.shape[-1])
        fmt = lambda d: ", ".join(  # noqa: E731
            f"{k}={np.round(v, 4).tolist() if not isinstance(v, int) else v}" for k, v in d.items()
        )
        print(
            f"| {seed} | {fmt(hidden)} | {fmt(res.params)} | "
            + ", ".join(f"{k} {v:.3g}" for k, v in err.items())
            + f" | {'yes' if within else 'NO'} | {res.success} | {res.loss / var:.2g} "
            f"| {res.loss / shift:.2g} | {res.renders} | {seconds:.1f} |",
            flush=True,
        )
    print(f"within the limits: {ok} of {len(seeds)}")


if __name__ == "__main__":
    main()
