"""Gradient-based fits against Nelder-Mead (a derivative-free baseline) at 128².

    python benchmarks/fit_side_by_side.py [--size 128] [--effects wireframe,waves,...]

The round trips of `jaxshade.fit` (`ROUND_TRIPS`: fit/wireframe.py with and without its
colours, fit/waves.py, fit/cel.py; a target rendered with values away from the
defaults, a start about 40% off) solved with
Levenberg-Marquardt (the default) and with optimistix's Nelder-Mead, which is what a user
of a renderer without gradients would do. For each: the final loss, the renders and wall
seconds to reach the loss that both reach at full size (the larger of the two final
losses, times 1.01; coarse pyramid levels are not compared), steps and the total
renders, counted as `FitResult.renders` does (a forward-mode Jacobian over k parameters
counts as 1 + k renders; integer searches count every candidate scored).
"""

from __future__ import annotations

import argparse
import time

from jaxshade.fit import cel, waves, wireframe  # pyright: ignore[reportMissingImports]
from tqdm import tqdm


ROUND_TRIPS = {
    "wireframe": wireframe.round_trip,
    "wireframe-colors": lambda **kw: wireframe.round_trip(colors=True, **kw),
    "waves": waves.round_trip,
    "cel": cel.round_trip,
}
"""The round trips compared: wireframe-colors fits the line width and both colours."""
STEPS = {"levenberg-marquardt": 100, "nelder-mead": 1500}


def renders_to(res, loss: float, size: tuple[int, int]):
    """(renders, fraction of the fit's wall time) when the loss at full `size` first
    reached `loss` (coarse pyramid levels log losses of filtered images: not compared)."""
    rows = zip(res.history, res.render_counts, res.history_sizes, strict=True)
    for k, (value, n, at) in enumerate(rows):
        if tuple(at) == tuple(size) and value <= loss:
            return n, (k + 1) / len(res.history)
    return None, None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--effects", default=",".join(ROUND_TRIPS))
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.effects.split(",") if n.strip()]
    print(
        "| effect | solver | final loss | renders to common loss | seconds to it (approx.) "
        "| steps | total renders | total s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in tqdm(names, desc="fits", unit="effect"):
        out = {}
        for solver, steps in STEPS.items():
            t0 = time.perf_counter()
            rt = ROUND_TRIPS[name](size=args.size, solver=solver, max_steps=steps)
            out[solver] = (rt["result"], time.perf_counter() - t0)
        common = 1.01 * max(r.loss for r, _ in out.values())
        for solver, (res, seconds) in out.items():
            n, frac = renders_to(res, common, (args.size, args.size))
            at = f"{n}" if n is not None else "never"
            sec = f"{frac * seconds:.1f}" if frac is not None else "-"
            tqdm.write(
                f"| {name} | {solver} | {res.loss:.3g} | {at} | {sec} | {res.steps} "
                f"| {res.renders} | {seconds:.1f} |"
            )


if __name__ == "__main__":
    main()
