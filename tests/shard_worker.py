"""Subprocess side of tests/test_shard.py (run as a script, never imported by pytest).

`python shard_worker.py devices OUT.json`: with XLA_FLAGS forcing 4 host devices (set by
the caller before jax is imported), render batches and animations sharded over the
devices and unsharded, and a multi-view fit sharded (its unsharded reference is the
test's); write their differences, each output's shards (device, shape) and the fit to
OUT.json.

`python shard_worker.py process OUT.npz HOST:PORT N I`: process I of an N-process
`jax.distributed` run; runs `jaxshade animate` (process 0 writes OUT.gif) and a
multi-view fit, whose result it writes to OUT.npz (every process gets every result).
"""

from __future__ import annotations

import json
import sys
from typing import Any, cast

import numpy as np


SIZE = (16, 16)


def scene():
    import jaxshade as js
    from jaxshade import effects

    fx = effects.get("waves", kinds=("directional",))
    mesh = js.meshes.plane(12, 12, size=(4.0, 4.0))
    cams = [  # around the XY plane, which faces +z
        js.Camera.look_at(eye=(5.0 * np.sin(a), -5.0 * np.cos(a), 4.0), up=(0, 0, 1))
        for a in np.linspace(-0.6, 0.6, 4)
    ]
    return js, effects, fx, mesh, cams


def animate_cli(gif: str) -> list[str]:
    """`jaxshade animate` arguments: 4 frames of waves on a quad at 16²."""
    return ["animate", "waves", "-o", gif, "--frames", "4", "--size", "16x16", "--mesh", "quad"]


def kwargs(fx) -> dict:
    return {k: v for k, v in fx.render_kwargs().items() if k != "time"}


def fit_views(devices=None, solver="auto"):
    """A 4-view fit of Lambert's ambient (icosphere(1), 16²): the targets rendered at
    0.3, the fit started from the default 0.1 (`solver`: fit's)."""
    from shaders import Lambert

    import jaxshade as js
    from jaxshade import fit

    shader, mesh = Lambert(), js.meshes.icosphere(1)
    cams = [js.Camera.look_at(eye=(3.0 * np.sin(a), 0.8, 3.0 * np.cos(a)))
            for a in np.linspace(-1.2, 1.2, 4)]  # fmt: skip
    hidden = {"ambient": 0.3}
    targets = [np.asarray(js.render(shader, mesh, c, SIZE, hidden)) for c in cams]
    return fit.fit(shader, mesh, cameras=cams, targets=targets, times=[0.0, 0.25, 0.5, 0.75],
                   params=["ambient"], size=SIZE, progress=False,
                   max_steps=30 if solver == "auto" else None,
                   antialias=False, devices=devices, solver=solver)  # fmt: skip


def integer_fit():
    """One view, an integer parameter: grey k / 8 (k in [1, 8]) fitted to k = 5 from 2.
    Its integer search scores every candidate of the bounds (1..8, a full-size scan);
    with several devices the candidates split over them (`fit._solve._scan_sharded`)."""
    import jaxshade as js
    from jaxshade import fit

    class Grey(js.Shader):
        def output_position(self):
            return self.multiply4x4(self.vertex_position, self.local_to_screen_matrix)

        def output_color(self):
            k = self.get_named_parameter("k", 2, bounds=(1, 8))
            return self.float4(self.float3(k / 8.0), 1.0)

    shader, mesh = Grey(), js.meshes.quad(1.5)
    target = np.asarray(js.render(shader, mesh, None, SIZE, {"k": 5}))
    return fit.fit(shader, mesh, None, target, params=["k"], size=SIZE, progress=False,
                   pyramid=1)  # fmt: skip


def shards(x):
    return [[s.device.id, list(s.data.shape)] for s in x.addressable_shards]


def devices_mode(out_path: str) -> None:
    import jax

    js, effects, fx, mesh, cams = scene()
    out: dict = {"devices": [d.id for d in jax.devices()]}
    kw = kwargs(fx)

    # A batch of 4 views over 4 devices: one view per device.
    b = js.render_batch(fx, mesh, cameras=cams, size=SIZE, time=0.5, **kw)
    ref = np.stack([np.asarray(js.render(fx, mesh, c, SIZE, time=0.5, **kw)) for c in cams])
    out["views"] = {
        "diff": float(np.abs(np.asarray(b) - ref).max()),
        "shards": shards(b),
        "shard_diff": max(
            float(np.abs(np.asarray(s.data) - ref[s.index]).max()) for s in b.addressable_shards
        ),
        "spread": float(np.abs(ref[0] - ref[-1]).max()),
    }
    # Parameters and times over 2 devices, N = 3 (padded to 4).
    amps, times = [0.1, 0.2, 0.35], [0.0, 0.3, 0.6]
    b = js.render_batch(fx, mesh, cams[1], SIZE, params_batch={"amplitude": amps},
                        times=times, devices=2, **kw)  # fmt: skip
    ref = np.stack([
        np.asarray(js.render(fx, mesh, cams[1], SIZE, {"amplitude": a}, time=t, **kw))
        for a, t in zip(amps, times, strict=True)
    ])  # fmt: skip
    out["params"] = {"diff": float(np.abs(np.asarray(b) - ref).max()), "shape": list(b.shape),
                     "spread": float(np.abs(ref[0] - ref[-1]).max())}  # fmt: skip

    # Animation: 6 frames in batches of 4 over 4 devices, against frame-by-frame renders.
    # Each batch's frames, as animate hands them to `gather`, are recorded.
    seen, gather = [], js._shard.gather
    js._shard.gather = lambda x: (seen.append(shards(x)), gather(x))[1]
    frames = js.animate(fx, mesh, cams[0], size=SIZE, frames=6, fps=10.0, batch=4,
                        progress=False)  # fmt: skip
    js._shard.gather = gather
    ref = np.stack([np.asarray(js.render(fx, mesh, cams[0], SIZE, time=i / 10.0, **kw))
                    for i in range(6)])  # fmt: skip
    out["animate"] = {"diff": float(np.abs(frames - ref).max()), "shape": list(frames.shape),
                      "batch_shards": seen,
                      "spread": float(np.abs(ref[0] - ref[-1]).max())}  # fmt: skip

    # The sequential path (`lax.map` over each device's frames, as for blended
    # particles), 4 frames over 2 devices: the same waves, flagged sequential.
    fx.sequential_frames = True
    frames = js.animate(fx, mesh, cams[0], size=SIZE, frames=4, fps=10.0, batch=4,
                        progress=False, devices=2)  # fmt: skip
    del fx.sequential_frames
    out["sequential"] = {"diff": float(np.abs(frames - ref[:4]).max()),
                         "spread": float(np.abs(ref[0] - ref[3]).max())}  # fmt: skip

    if "--fit" in sys.argv:
        calls, shard_vmap = [], js._shard.shard_vmap  # record the views' batches
        js._shard.shard_vmap = lambda f, b, *a, mesh, **k: (
            calls.append([int(mesh.devices.size), int(b[1].shape[0])]),
            shard_vmap(f, b, *a, mesh=mesh, **k),
        )[1]
        compiles = []  # the functions compiled, by name: each step compiles once
        jax.monitoring.register_event_duration_secs_listener(
            lambda event, _, fun_name="", **k: compiles.append(fun_name)
            if event.endswith("backend_compile_duration") else None
        )  # fmt: skip
        r = fit_views()  # the single-device reference is computed by the test
        js._shard.shard_vmap = shard_vmap
        out["fit"] = {"ambient": float(r.params["ambient"]), "loss": float(r.loss),
                      "steps": int(r.steps), "success": bool(r.success),
                      "sharded_calls": calls,
                      "step_compiles": compiles.count("jit(_solver_step)")}  # fmt: skip
        del compiles[:]  # the same with Adam (its own compiled step)
        r = fit_views(solver=js.fit.Adam(steps=4))
        out["adam"] = {"loss": float(r.loss), "start": float(r.history[0]),
                       "step_compiles": compiles.count("jit(_step)")}  # fmt: skip

        # An integer search: its candidates split over the devices.
        from jaxshade.fit import _solve

        scans, sharded = [], _solve._scan_sharded
        _solve._scan_sharded = lambda *a: (scans.append(int(a[5].shape[0])), sharded(*a))[1]
        del compiles[:]
        r = integer_fit()
        _solve._scan_sharded = sharded
        out["integer"] = {"k": int(r.params["k"]), "loss": float(r.loss), "scans": scans,
                          "success": bool(r.success),
                          "compiles": compiles.count("jit(_scan_sharded)")}  # fmt: skip
    with open(out_path, "w") as f:
        json.dump(out, f)


def process_mode(out_path: str, coordinator: str, n: int, pid: int) -> None:
    import jax

    from jaxshade._cli import main

    # The command line joins the run (js.distributed_init) and only process 0 writes.
    gif = out_path.replace(".npz", ".gif")
    dist = ["--coordinator", coordinator, "--num-processes", str(n), "--process-id", str(pid)]
    assert main([*animate_cli(gif), *dist]) == 0

    res: dict[str, np.ndarray] = {"devices": np.array(len(jax.devices()))}
    if "--fit" in sys.argv:
        r = fit_views()
        res.update(ambient=np.array(r.params["ambient"]), loss=np.array(r.loss),
                   steps=np.array(r.steps))  # fmt: skip
    np.savez(out_path, **cast(Any, res))  # (names are not savez's keywords)


if __name__ == "__main__":
    if sys.argv[1] == "devices":
        devices_mode(sys.argv[2])
    else:
        process_mode(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
