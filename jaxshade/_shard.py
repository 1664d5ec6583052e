"""Batches sharded over devices with JAX's own SPMD: a 1-D device mesh and `shard_map`.

A batch of B items (views, frames, parameter sets) is padded to a multiple of the
device count D (the last item repeated, so padded slots compute finite values that are
dropped), placed with `NamedSharding(mesh, P("batch"))` so each device holds B / D
items, and evaluated by `jax.shard_map` over the mesh axis "batch" with `jax.vmap` (or
`jax.lax.map`, for effects whose frames are data-dependent loops) over each device's
items. `shard_map` rather than a jit of a vmap with in/out shardings: the rasterizer's
while-loops, conds, sorts and scatters then run per device on its own items, with no
partitioning decision left to the compiler (see BENCHMARKS.md, "Scale-out").

Several processes (one per host, `jax.distributed.initialize`): `jax.devices()` is then
every process's devices; the batch is a global array built from the same host values on
every process (`jax.make_array_from_callback`), each process computes its devices'
items, and `gather` collects the whole batch on every process
(`multihost_utils.process_allgather`). No scheduler of our own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P


AXIS = "batch"  # the mesh's one axis name

_MESHES: dict[tuple, Mesh] = {}


def resolve_devices(devices: int | Sequence[Any] | None = None) -> list:
    """The devices a batch is sharded over.

    `devices`: None (every device of `jax.devices()`, over every process), an int n
    (the first n of them), or a sequence of `jax.Device`s. Raises ValueError naming
    `devices` when n is out of range or the sequence is empty."""
    every = jax.devices()
    if devices is None:
        return list(every)
    if isinstance(devices, bool | str) or not isinstance(devices, int | Sequence):
        raise TypeError(f"`devices` must be None, an int or a list of jax devices, got {devices!r}")
    if isinstance(devices, int):
        if not 1 <= devices <= len(every):
            raise ValueError(
                f"`devices` must be between 1 and {len(every)} (the devices of "
                f"jax.devices()), got {devices}; for more CPU devices set XLA_FLAGS="
                f"--xla_force_host_platform_device_count=N before jax is imported"
            )
        return list(every[:devices])
    out = list(devices)
    if not out:
        raise ValueError("`devices` is an empty list; pass None for every device")
    return out


def device_mesh(devices: int | Sequence[Any] | None = None) -> Mesh:
    """A 1-D `Mesh` with axis "batch" over `resolve_devices(devices)` (cached)."""
    devs = resolve_devices(devices)
    key = tuple(d.id for d in devs)
    mesh = _MESHES.get(key)
    if mesh is None:
        mesh = _MESHES[key] = Mesh(np.array(devs), (AXIS,))
    return mesh


def padded_length(n: int, mesh: Mesh) -> int:
    """n rounded up to a multiple of the mesh's device count."""
    d = mesh.devices.size
    return -(-n // d) * d


def pad_batch(tree, n_to: int):
    """Every leaf (B, ...) of `tree` padded to (n_to, ...) by repeating its last item,
    as NumPy arrays (host values: the same on every process)."""

    def pad(x):
        x = np.asarray(x)
        extra = n_to - x.shape[0]
        return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)]) if extra else x

    return jax.tree_util.tree_map(pad, tree)


def place(tree, mesh: Mesh, spec: P):
    """Host arrays (the same values on every process) as global arrays sharded by
    `NamedSharding(mesh, spec)`: each device receives only its own block."""
    sharding = NamedSharding(mesh, spec)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(put, tree)


def shard_vmap(fn: Callable, batch, shared=(), *, mesh: Mesh, sequential: bool = False):
    """`fn(item, shared)` for every item of `batch` (arrays, possibly traced, each
    (B, ...) with B a multiple of the mesh's device count), by `jax.shard_map` over the
    mesh's "batch" axis with `jax.vmap` (or `jax.lax.map` if `sequential`) over each
    device's B / D items. Usable inside a jit (and under `jax.jacfwd`). Returns `fn`'s
    outputs with a leading (B,) axis, sharded along it."""

    def local(items, shared):
        one = lambda item: fn(item, shared)
        return jax.lax.map(one, items) if sequential else jax.vmap(one)(items)

    # check_vma=False: the rasterizer's loops start from constants (unvarying) and
    # carry per-device values; every output is per-device (P("batch")) anyway.
    mapped = jax.shard_map(local, mesh=mesh, in_specs=(P(AXIS), P()), out_specs=P(AXIS),
                           check_vma=False)  # fmt: skip
    return mapped(batch, shared)


def runner(fn: Callable, mesh: Mesh, sequential: bool = False) -> Callable:
    """A compiled `run(batch, shared)` evaluating `fn(item, shared)` for every item of
    `batch`, sharded over `mesh` (one compilation per batch shape; call it per batch).

    **Arguments:**

    - `fn`: a function of one item (a pytree of arrays without the batch axis) and
      `shared`; it is traced once per batch structure.
    - `mesh`: a `device_mesh`.
    - `sequential`: `jax.lax.map` over each device's items instead of `jax.vmap` (for
      effects whose data-dependent loops `vmap` would turn into selects).

    `run(batch, shared)`: `batch` a pytree of host arrays, each (B, ...) with B a multiple
    of the mesh's device count (`pad_batch`); `shared` a pytree of host arrays every item
    sees (replicated on every device). **Returns** the pytree of `fn`'s outputs with a
    leading (B,) axis, global arrays sharded by `NamedSharding(mesh, P("batch"))`: each
    device holds (and computed) B / D items.
    """

    compiled = jax.jit(lambda b, sh: shard_vmap(fn, b, sh, mesh=mesh, sequential=sequential))

    def run(batch, shared=()):
        return compiled(place(batch, mesh, P(AXIS)), place(shared, mesh, P()))

    return run


_RUNNERS: dict[tuple, Callable] = {}


def map_batch(fn: Callable, batch, shared=(), *, mesh: Mesh, key, sequential: bool = False):
    """`runner(fn, mesh, sequential)(batch, shared)`, the runner cached under
    (`key`, mesh, sequential): `key` must name everything `fn` closes over, so that
    later calls with the same key compile nothing new."""
    cache_key = (key, mesh, sequential)
    run = _RUNNERS.get(cache_key)
    if run is None:
        if len(_RUNNERS) > 32:
            _RUNNERS.clear()
        run = _RUNNERS[cache_key] = runner(fn, mesh, sequential)
    return run(batch, shared)


def gather(x: jax.Array) -> np.ndarray:
    """A global array as one NumPy array on this process (every process gets all of it:
    `multihost_utils.process_allgather` when several processes share the mesh)."""
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def distributed_init(
    coordinator: str, num_processes: int, process_id: int, *, local_device_ids=None
) -> None:
    """Join this process to a `jax.distributed` run: one process per host (or several
    on one machine), every one calling this with the same `coordinator` and
    `num_processes` and its own `process_id`, before any JAX computation.

    **Arguments:**

    - `coordinator`: "HOST:PORT" of process 0 (which listens there).
    - `num_processes`: the number of processes, >= 1.
    - `process_id`: this process's index in 0 .. num_processes - 1.
    - `local_device_ids`: passed to `jax.distributed.initialize` (None: every local device).

    Afterwards `jax.devices()` lists every process's devices, so `render_batch`,
    `animate` and `fit` shard their batches over all of them and every process gets the
    whole result. On CPU the cross-process collectives are gloo's
    (`jax_cpu_collectives_implementation`). See docs/scale-out.md.
    """
    if ":" not in str(coordinator):
        raise ValueError(f"`coordinator` must be 'HOST:PORT', got {coordinator!r}")
    if int(num_processes) < 1 or not 0 <= int(process_id) < int(num_processes):
        raise ValueError(
            f"`process_id` must be in 0 .. num_processes - 1 and `num_processes` >= 1, got "
            f"process_id={process_id!r}, num_processes={num_processes!r}"
        )
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=str(coordinator),
        num_processes=int(num_processes),
        process_id=int(process_id),
        local_device_ids=local_device_ids,
    )
