"""How often the cel fit finds the hidden band count from random starts.

    python benchmarks/cel_starts.py [--size 128] [--seeds 0,1,2,3]

`cel.round_trip` (`cel.HIDDEN`, supersample 2, pyramid "auto") from random
starts as far off as `cel.START`: the light direction turned 23 degrees about a random
axis (and its length scaled by 1.2, which the shader ignores), thickness and ambient
40% up or down, levels one of 2, 3, 6, 7. For each: the levels found, the final loss,
the light direction's error in degrees, the renders to the first full-size loss and in
all, and the fit's seconds.
"""

from __future__ import annotations

import argparse

import numpy as np
from jaxshade.fit import cel  # pyright: ignore[reportMissingImports]
from tqdm import tqdm


def random_start(seed: int) -> dict:
    """A start as far from `cel.HIDDEN` as `cel.START`, in a random direction."""
    rng = np.random.default_rng(seed)
    h = cel.HIDDEN
    d = np.asarray(h["light_direction"], np.float64)
    d /= np.linalg.norm(d)
    axis = rng.normal(size=3)
    axis -= axis @ d * d
    axis /= np.linalg.norm(axis)
    t = np.radians(23.0)
    turned = d * np.cos(t) + np.cross(axis, d) * np.sin(t)
    return {
        "thickness": h["thickness"] * (1 + 0.4 * rng.choice([-1, 1])),
        "levels": int(rng.choice([2, 3, 6, 7])),
        "light_direction": tuple(float(x) for x in 1.2 * turned),
        "ambient": h["ambient"] * (1 + 0.4 * rng.choice([-1, 1])),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seeds", default="0,1,2,3")
    args = ap.parse_args(argv)
    print("| seed | start levels | levels found | final loss | light error (deg) "
          "| renders to first full-size loss | renders | s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for seed in tqdm([int(s) for s in args.seeds.split(",")], desc="starts", unit="fit"):
        start = random_start(seed)
        out = cel.round_trip(size=args.size, start=start)
        res, seconds, err = out["result"], out["seconds"], out["errors"]
        full = (args.size, args.size)
        rows = zip(res.render_counts, res.history_sizes, strict=True)
        first = next((n for n, at in rows if tuple(at) == full), None)
        tqdm.write(
            f"| {seed} | {start['levels']} | {res.params['levels']} | {res.loss:.2g} "
            f"| {err['light_direction']:.3g} | {first} | {res.renders} | {seconds:.0f} |"
        )


if __name__ == "__main__":
    main()
