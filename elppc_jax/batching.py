"""How a batch of scenarios is spread over the hardware: padded, split over the devices (``shard_map``: each
device runs its own scan, with no cross-device traffic inside it), run on each device in chunks (``lax.map`` of
vmaps), and gathered over processes (``jax.distributed``). Nothing here changes results beyond rounding."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_BATCH = PartitionSpec("batch")


def batch_size(tree) -> int:
    """Rows of a batch (the leading axis of its first leaf)."""
    return int(np.shape(jax.tree.leaves(tree)[0])[0])


def pad_batch(tree, n_batch: int, multiple: int):
    """The batch padded to a multiple of ``multiple`` rows by repeating the last one (callers trim the results)."""
    padded = -(-n_batch // multiple) * multiple
    if padded == n_batch:
        return tree
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - n_batch, axis=0)]), tree)


def in_chunks(fn: Callable, chunk: int, gains, scenarios):
    """``fn(gains, scenario)`` vmapped over the scenarios, as ``lax.map`` over equal chunks of at most ``chunk``
    (the batch padded by repeating its last row to a multiple of the chunk length, then trimmed): the
    per-scenario arrays of a step stay in the core's caches only while a chunk is short."""
    n = batch_size(scenarios)
    vmapped = jax.vmap(fn, in_axes=(None, 0))
    if n <= chunk:
        return vmapped(gains, scenarios)
    size = -(-n // -(-n // chunk))           # equal chunks: ceil(n / number of chunks)
    chunks = jax.tree.map(lambda x: x.reshape((-1, size) + x.shape[1:]), pad_batch(scenarios, n, size))
    out = jax.lax.map(lambda c: vmapped(gains, c), chunks)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:n], out)


def over_devices(fn: Callable, gains, scenarios, scenario_axis: int = 0):
    """``fn(gains, scenarios)`` with the scenarios split over every device (padded to a multiple of the device
    count inside, trimmed on return) and the gains replicated; outputs have their scenario axis at
    ``scenario_axis``. A reverse-mode gradient with respect to the gains is summed over the devices once, at the
    end. One device: ``fn`` itself."""
    devices = jax.devices()
    if len(devices) == 1:
        return fn(gains, scenarios)
    n = batch_size(scenarios)
    out_spec = PartitionSpec(*([None] * scenario_axis + ["batch"]))
    split = jax.shard_map(fn, mesh=Mesh(np.array(devices), ("batch",)), in_specs=(PartitionSpec(), _BATCH),
                          out_specs=out_spec, check_vma=False)
    out = split(gains, pad_batch(scenarios, n, len(devices)))
    return jax.tree.map(lambda x: _trim(x, n, scenario_axis), out)


def _trim(x, n: int, axis: int):
    """The first ``n`` rows of ``x`` along ``axis``."""
    return jax.lax.slice_in_dim(x, 0, n, axis=axis)


def place(tree, n_batch: int):
    """Put the batch axis over every device JAX sees (with jax.distributed, the devices of every process: each
    process passes the same full batch), padded to a multiple of the device count."""
    devices = jax.devices()
    if len(devices) == 1:
        return tree
    tree = pad_batch(tree, n_batch, len(devices))
    return jax.device_put(tree, NamedSharding(Mesh(np.array(devices), ("batch",)), _BATCH))


def gather(tree):
    """With several JAX processes, every process gets all rows (numpy); a no-op for one process."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)
