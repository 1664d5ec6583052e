"""Animation: frames rendered over time as a `jax.vmap`, in batches with a progress bar,
each batch sharded over devices (`jaxshade._shard`)."""

from __future__ import annotations

import numpy as np

from . import _shard
from ._render import render


def animate(
    shader,
    mesh,
    camera=None,
    *,
    size=(192, 192),
    frames: int = 24,
    fps: float = 12.0,
    start: float = 0.0,
    params=None,
    batch: int = 8,
    progress: bool = True,
    devices=None,
    **render_kwargs,
) -> np.ndarray:
    """Render `frames` frames at times start + i / fps (seconds).

    The frames go through one `jax.vmap` over time, `batch` frames at a time (one
    compilation; the batches drive the progress bar). Effects with
    `sequential_frames = True` (the blended particle effects) use `jax.lax.map` over the
    batch instead: same single compilation, frames one after the other. Render keywords
    pass through; an effect's own `default_camera()` / `render_kwargs()` are used when it has them.

    `devices`: each batch is sharded over these devices (`jax.sharding`: every device
    renders batch / D frames of each batch, under `jax.vmap` or, for sequential effects,
    `jax.lax.map`): None (every device of `jax.devices()`, over every process in a
    `jax.distributed` run, each of which gets every frame), an int n (the first n), or
    a list of `jax.Device`s. `batch` is rounded up to a multiple of the device count.

    **Returns:** (frames, H, W, 4) float32 NumPy array.
    """
    if int(frames) != frames or frames < 1:
        raise ValueError(f"`frames` must be a positive int, got {frames!r}")
    if not fps > 0:
        raise ValueError(f"`fps` must be > 0, got {fps!r}")
    kw = dict(getattr(shader, "render_kwargs", dict)())
    kw.update(render_kwargs)
    kw.pop("time", None)
    if camera is None and hasattr(shader, "default_camera"):
        camera = shader.default_camera(aspect=size[0] / size[1])
    mesh_ = _shard.device_mesh(devices)
    batch = _shard.padded_length(max(1, min(int(batch), int(frames))), mesh_)
    times = start + np.arange(int(frames)) / float(fps)
    padded = np.concatenate([times, np.full((-len(times)) % batch, times[-1])])

    def frame(t, _shared):
        if hasattr(shader, "render_scene"):  # a multi-pass effect draws its own scene
            return shader.render_scene(size, params=params, mesh=mesh, time=t)
        return render(shader, mesh, camera, size, params, time=t, **kw)

    # Effects whose frames are mostly data-dependent loops (blended particles: chunks
    # past the last fragment are skipped by `lax.cond`, which `vmap` turns into selects
    # that run every chunk) render their batch frame after frame inside the jit.
    sequential = bool(getattr(shader, "sequential_frames", False))

    run = _shard.runner(frame, mesh_, sequential)

    out = []
    chunks = range(0, len(padded), batch)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, desc="animate", unit="batch", total=len(padded) // batch)
    for i in chunks:
        out.append(_shard.gather(run(padded[i : i + batch].astype(np.float32))))
    return np.concatenate(out)[: len(times)]
