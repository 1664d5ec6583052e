"""`render_batch`: a batch of views, parameter sets or times rendered sharded over devices."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _shard
from ._camera import Camera
from ._ops import canonical_name
from ._render import _render_image, render_args


def _stack_cameras(cameras) -> tuple[Camera, int]:
    """A list of cameras, or one camera whose arrays have a leading (N,) axis, as one
    camera of host arrays with a leading (N,) axis; and N."""
    if isinstance(cameras, Camera):
        n = np.shape(cameras.eye)[0] if np.ndim(cameras.eye) == 2 else 0
        if not n:
            raise ValueError(
                "`cameras` must be a list of Cameras or a Camera batched along a leading "
                f"axis (eye of shape (N, 3)), got a Camera with eye of shape "
                f"{np.shape(cameras.eye)}; pass a single camera as `camera`"
            )
        return jax.tree_util.tree_map(np.asarray, cameras), n
    cams = list(cameras)
    if not cams or not all(isinstance(c, Camera) for c in cams):
        raise TypeError("`cameras` must be a non-empty list of jaxshade.Camera")
    if len({c.ortho for c in cams}) > 1:
        raise ValueError("`cameras` mixes perspective and orthographic cameras; batch each kind")
    return jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *cams), len(cams)


def _batch_params(prog, params_batch: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """{canonical name: (N, size) float32} of `params_batch` {name: (N, ...)}."""
    infos = {p.name: p for p in prog.params}
    out = {}
    for raw, value in params_batch.items():
        name = canonical_name(str(raw))
        if name not in infos:
            valid = ", ".join(sorted(infos)) or "(this shader has none)"
            raise ValueError(f"unknown parameter {raw!r} in `params_batch`; valid: {valid}")
        arr = np.asarray(value, np.float32)
        if arr.ndim == 0 or arr.reshape(arr.shape[0], -1).shape[1] != infos[name].size:
            raise ValueError(
                f"`params_batch[{raw!r}]` must be (N, ...) with {infos[name].size} "
                f"component(s) per item (shape {infos[name].shape or '()'}), got shape "
                f"{arr.shape}"
            )
        out[name] = arr.reshape(arr.shape[0], -1)
    return out


def render_batch(
    shader,
    mesh,
    camera: Camera | None = None,
    size: tuple[int, int] = (256, 256),
    params: Mapping[str, Any] | None = None,
    textures: Mapping[str, Any] | None = None,
    background=(0.0, 0.0, 0.0, 1.0),
    *,
    cameras: Sequence[Camera] | Camera | None = None,
    params_batch: Mapping[str, Any] | None = None,
    times=None,
    time=0.0,
    transform=None,
    culling: str | None = None,
    antialias: bool | str = True,
    devices: int | Sequence[Any] | None = None,
) -> jax.Array:
    """Render N images that differ by camera, parameters and/or time, the batch sharded
    over devices (each device renders N / D of them under `jax.vmap`; one compilation).

    The arguments are `render`'s; what varies along the batch is given by:

    - `cameras`: a list of N `Camera`s (all perspective or all orthographic), or one
      `Camera` whose arrays have a leading (N,) axis; replaces `camera`.
    - `params_batch`: {name: (N, ...) array}, the values of those parameters per image;
      they override `params` (which holds the values shared by every image).
    - `times`: (N,) float times in seconds; replaces `time`.

    At least one of them must be given, and all given must have the same N.
    `devices`: None (every device of `jax.devices()`, over every process in a
    `jax.distributed` run), an int n (the first n), or a list of `jax.Device`s. The
    batch is padded to a multiple of the device count by repeating its last image
    (computed, then dropped).

    **Returns:** (N, H, W, 4) float32, equal to N calls of `render`. In one process a
    global `jax.Array` sharded along N by `NamedSharding(Mesh(devices, ("batch",)),
    P("batch"))` when N is a multiple of the device count (`.addressable_shards` lists
    each device's block); with several processes, every process gets the whole batch
    (gathered) on its default device.
    """
    stacked, n_sizes = None, {}
    if cameras is not None:
        stacked, n_sizes["cameras"] = _stack_cameras(cameras)
    if times is not None:
        times = np.asarray(times, np.float32)
        if times.ndim != 1 or not len(times):
            raise ValueError(f"`times` must be a non-empty (N,) array, got shape {times.shape}")
        n_sizes["times"] = len(times)
    pb_raw = dict(params_batch or {})
    for k, v in pb_raw.items():
        shape = np.shape(v)
        if not shape or not shape[0]:
            raise ValueError(f"`params_batch[{k!r}]` must have a leading (N,) axis, got {shape}")
        n_sizes[f"params_batch[{k!r}]"] = shape[0]
    if not n_sizes:
        raise ValueError(
            "render_batch needs a batch: give `cameras`, `params_batch` and/or `times`"
        )
    if len(set(n_sizes.values())) > 1:
        raise ValueError(f"the batch lengths differ: {n_sizes}; give every one the same N")
    n = next(iter(n_sizes.values()))

    # Validate everything as `render` does, on the first image of the batch.
    first_cam = camera if stacked is None else jax.tree_util.tree_map(lambda x: x[0], stacked)
    first_params = {**dict(params or {}), **{k: np.asarray(v)[0] for k, v in pb_raw.items()}}
    first_time = time if times is None else times[0]
    args = render_args(shader, mesh, first_cam, size, first_params, textures, background,
                       first_time, transform, culling, antialias)  # fmt: skip
    prog, wh, states, pvals, attrs, tri, cam, tex, bg, t0, xf, nbr = args
    pb = _batch_params(prog, pb_raw)

    batch: dict[str, Any] = {"params": pb}
    if stacked is not None:
        batch["camera"] = stacked
    if times is not None:
        batch["time"] = times
    shared = {
        "params": {k: np.asarray(v) for k, v in pvals.items() if k not in pb},
        "attrs": {k: np.asarray(v) for k, v in attrs.items()},
        "tri": np.asarray(tri),
        "textures": {k: np.asarray(v) for k, v in tex.items()},
        "bg": np.asarray(bg),
        "xf": np.asarray(xf),
        "nbr": nbr,
    }
    if stacked is None:
        shared["camera"] = jax.tree_util.tree_map(np.asarray, cam)
    if times is None:
        shared["time"] = np.asarray(t0)

    def one(item, sh):
        return _render_image(
            prog, wh, states, {**sh["params"], **item["params"]}, sh["attrs"], sh["tri"],
            item.get("camera", sh.get("camera")), sh["textures"], sh["bg"],
            item.get("time", sh.get("time")), sh["xf"], sh["nbr"],
        )  # fmt: skip

    mesh_ = _shard.device_mesh(devices)
    padded = _shard.pad_batch(batch, _shard.padded_length(n, mesh_))
    key = ("render_batch", prog, wh, states)
    out = _shard.map_batch(one, padded, shared, mesh=mesh_, key=key)
    if not out.is_fully_addressable:
        return jnp.asarray(_shard.gather(out)[:n])
    return out if out.shape[0] == n else out[:n]
