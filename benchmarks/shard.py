"""Scale-out: batches sharded over 1, 2 and 4 devices (issue 17, item 4).

One fresh process per device count D, with `--xla_force_host_platform_device_count=D`
on the CPU (or the real devices with `--gpu`), measures the steady state (median of
`--repeats` calls after a warm-up that compiles) of:

- `render_batch` of 8 views of cel-shading on an icosphere(4) at `--size`², sharded
  with `jax.shard_map` (what jaxshade does; the whole call, then its compiled
  shard_map alone on a placed batch) and, for comparison, with a jit of a vmap whose
  input and output shardings are `NamedSharding(mesh, P("batch"))` (left to XLA's SPMD
  partitioner), on the same placed batch;
- `animate`'s runner: 16 frames of waves in 2 batches of 8 at `--size`² (and one whole
  `js.animate` call, whose compilation is most of it).

Usage: python benchmarks/shard.py [--size 128] [--repeats 5] [--devices 1,2,4] [--gpu]
Prints a markdown table (for BENCHMARKS.md). No timing is asserted anywhere. Forced
host devices split one CPU's cores: the speed-up is bounded by the cores, not by D.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def _median(f, repeats: int) -> float:
    f()  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[len(ts) // 2]


def cell(size: int, repeats: int) -> dict:
    import jax
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec as P

    import jaxshade as js
    from jaxshade import _render, _shard, effects

    fx = effects.get("cel-shading")
    mesh = js.meshes.icosphere(4)
    cams = [
        js.Camera.look_at(eye=(3.0 * np.sin(a), 0.6, 3.0 * np.cos(a)))
        for a in np.linspace(0.0, 2.0, 8)
    ]
    out: dict = {"devices": len(jax.devices()), "kind": jax.devices()[0].platform}
    out["render_batch"] = _median(
        lambda: js.render_batch(fx, mesh, cameras=cams, size=(size, size)).block_until_ready(),
        repeats,
    )

    # The same batch through a jit of a vmap with in/out shardings (GSPMD).
    args = _render.render_args(fx, mesh, cams[0], (size, size), None, None, (0, 0, 0, 1), 0.0,
                               None, None, True)  # fmt: skip
    prog, wh, states, pvals, attrs, tri, _, tex, bg, t0, xf, nbr = args
    stacked = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *cams)
    mesh_ = _shard.device_mesh()
    batch = NamedSharding(mesh_, P("batch"))
    one = lambda c: _render._render_image(
        prog, wh, states, pvals, attrs, tri, c, tex, bg, t0, xf, nbr
    )
    gspmd = jax.jit(jax.vmap(one), in_shardings=batch, out_shardings=batch)
    placed = _shard.place(stacked, mesh_, P("batch"))
    ref = np.asarray(js.render_batch(fx, mesh, cameras=cams, size=(size, size)))
    got = gspmd(placed)
    out["gspmd_equal"] = bool(np.abs(np.asarray(got) - ref).max() < 1e-6)
    out["gspmd_shards"] = sorted({s.device.id for s in got.addressable_shards})
    out["gspmd"] = _median(lambda: gspmd(placed).block_until_ready(), repeats)
    # The shard_map that render_batch runs, on the same placed batch (no validation).
    sm = jax.jit(lambda b: _shard.shard_vmap(lambda c, _: one(c), b, (), mesh=mesh_))
    out["shard_map"] = _median(lambda: sm(placed).block_until_ready(), repeats)

    waves = effects.get("waves")
    wmesh = js.meshes.plane(32, 32, size=(4.0, 4.0))
    # `animate` compiles its frame function once per call: its steady state is the
    # runner it builds (`_shard.runner`) over its batches, timed here for 2 batches of 8.
    kw = {k: v for k, v in waves.render_kwargs().items() if k != "time"}
    wcam = waves.default_camera()
    run = _shard.runner(lambda t, _: js.render(waves, wmesh, wcam, (size, size), time=t, **kw),
                        mesh_)  # fmt: skip
    times = np.arange(16, dtype=np.float32) / 12.0
    frames = lambda: [_shard.gather(run(times[i : i + 8])) for i in (0, 8)]
    out["animate"] = _median(frames, repeats)
    t1 = time.perf_counter()
    js.animate(waves, wmesh, size=(size, size), frames=16, batch=8, progress=False)
    out["animate_call"] = time.perf_counter() - t1  # compile included
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--devices", default="1,2,4")
    p.add_argument("--gpu", action="store_true", help="the real devices (one row)")
    p.add_argument("--cell", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.cell:
        print(json.dumps(cell(a.size, a.repeats)))
        return 0
    rows = []
    counts = [0] if a.gpu else [int(d) for d in a.devices.split(",")]
    for d in counts:
        env = dict(os.environ, JAXSHADE_NO_CACHE="1")
        if d:
            env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={d}"
            env["JAX_PLATFORMS"] = "cpu"
        cmd = [sys.executable, __file__, "--cell", "--size", str(a.size), "--repeats",
               str(a.repeats)]  # fmt: skip
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if res.returncode:
            print(res.stderr[-3000:], file=sys.stderr)
            return 1
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(f"{rows[-1]}", file=sys.stderr)
    base = rows[0]
    print(f"| devices | render_batch 8 views {a.size}² | speed-up | its shard_map alone | "
          f"jit of vmap with shardings (GSPMD) | animate 16 frames {a.size}² | speed-up | "
          f"one js.animate call, compile included |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['devices']} {r['kind']} | {r['render_batch'] * 1e3:.0f} ms | "
            f"{base['render_batch'] / r['render_batch']:.2f}x | {r['shard_map'] * 1e3:.0f} ms | "
            f"{r['gspmd'] * 1e3:.0f} ms "
            f"(equal: {r['gspmd_equal']}) | {r['animate'] * 1e3:.0f} ms | "
            f"{base['animate'] / r['animate']:.2f}x | {r['animate_call']:.1f} s |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
