"""Subprocess side of tests/test_fit_starts.py (run as a script, never imported by
pytest): `python starts_worker.py OUT.json`, with XLA_FLAGS forcing 4 host devices (set
by the caller before jax is imported).

The cel fit of tests/test_fit_success.py (48², hidden values as far from the effect's
defaults as the round trips' starts) from the defaults, with the retries of a stuck
integer turned off (`fit._integers.RETRIES = 0`), twice: 16 starts on 4 devices (their
integers drawn too, `fit._starts.KEEP_INTEGERS = False`), and the same 16 starts scored
on 1 device (the fit stopped by its callback right after). With one start, this fit ends
in the 12-band minimum: tests/test_fit_success.py runs it (one start on 4 devices is the
same program: one view, nothing to shard). Writes each result,
the scores and the shards (device, shape) of the batch the sharded scoring saw.
"""

from __future__ import annotations

import json
import sys
from typing import Any


HIDDEN = {"thickness": 0.0539, "levels": 4, "light_direction": (0.8086, -1.0324, 0.5294)}
SIZE = 48
STARTS = 16


def main(out_path: str) -> None:
    import jax
    from jaxshade.fit import _integers, _starts, cel  # pyright: ignore[reportMissingImports]

    import jaxshade as js
    from jaxshade import effects, fit

    _integers.RETRIES = 0  # the old fit: a stuck integer is not retried
    # The drawn starts draw `levels` too (uniform in [1, 32]): with the default draw,
    # which keeps integers at their start, 16 (or 64) starts do not leave this minimum.
    _starts.KEEP_INTEGERS = False
    seen: list = []
    sharded = _starts._scores_sharded

    def spy(problem, zs, data, mesh):
        seen.append([[s.device.id, list(s.data.shape)] for s in zs.addressable_shards])
        return sharded(problem, zs, data, mesh)

    _starts._scores_sharded = spy
    shader = effects.get("cel-shading")
    mesh, cam, kw = js.meshes.icosphere(3), shader.default_camera(), shader.render_kwargs()
    target = fit.render_target(shader, mesh, cam, (SIZE, SIZE), HIDDEN, **kw)

    def run(starts, devices, **extra):
        res = fit.fit(shader, mesh, cam, target, params=list(HIDDEN), progress=False,
                      starts=starts, devices=devices, **extra, **kw)  # fmt: skip
        light = cel.angle_degrees(res.params["light_direction"], HIDDEN["light_direction"])
        return {"levels": res.params["levels"], "light_error": light,
                "thickness": res.params["thickness"], "success": res.success,
                "status": res.status, "start_losses": res.start_losses,
                "start_index": res.start_index, "renders": res.renders}  # fmt: skip

    out: dict[str, Any] = {"devices": [d.id for d in jax.devices()]}
    out["many"] = run(STARTS, 4)
    out["shards"] = seen
    out["single"] = run(STARTS, 1, callback=lambda p: True)  # scored, then stopped
    with open(out_path, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1])
