"""How a batch of scenarios is spread over the hardware: padded, split over the devices (``shard_map``: each
device runs its own scan, with no cross-device traffic inside it), run on each device in chunks (``lax.map`` of
vmaps), and gathered over processes (``jax.distributed``). Nothing here changes results beyond rounding.

``DeviceShares`` is the other way to use several devices: the single-device program dispatched on each device's
share. Its per-scenario results are bitwise those of one device running the whole batch (a program partitioned
over two host devices rounds differently in the last bits), which is what makes a tuning run's path independent
of the device count."""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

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


LANES = 8
"""Scenarios per vector register: float64 lanes of a 512-bit vector (``tuning.host`` asks XLA for 512-bit
vectors). A program vmapped over a multiple of this many scenarios gives every scenario the same bits at any
such width; at other widths the derivatives differ in the last bits (measured: widths 8 and 16 agree, 4 does
not)."""


class DeviceShares(NamedTuple):
    """A batch cut into equal contiguous shares, one committed to each local device (padded by repeating its last
    row so that every share is a multiple of ``LANES`` rows; ``size``: the rows before padding)."""

    shares: tuple
    size: int

    @classmethod
    def of(cls, batch, devices: Optional[list] = None) -> DeviceShares:
        """``devices``: default every local device."""
        devices = devices or jax.local_devices()
        n = batch_size(batch)
        padded = pad_batch(batch, n, len(devices) * LANES)
        k = batch_size(padded) // len(devices)
        return cls(tuple(jax.device_put(jax.tree.map(lambda x: x[i * k:(i + 1) * k], padded), d)
                         for i, d in enumerate(devices)), n)

    def split(self, tree) -> tuple:
        """Another batch of ``size`` rows (e.g. per-scenario cotangents), cut and placed like the shares."""
        return DeviceShares.of(tree, self.devices()).shares

    def devices(self) -> list:
        return [jax.tree.leaves(share)[0].devices().pop() for share in self.shares]

    def launch(self, fn: Callable, *shared) -> list:
        """``[fn(*shared, share) for each device's share]`` (the shared arguments copied to each), called in turn
        from this thread: dispatch is asynchronous, so device k computes while device k+1's copy of a new program
        compiles, and all devices run together (docs/tuning.md, *Devices*: why not from parallel threads).
        ``fn`` must run where its inputs are: a jitted function whose simulation does not split over devices
        itself (``Execution(spread=False)``)."""
        return [fn(*jax.device_put(shared, d), share) for d, share in zip(self.devices(), self.shares)]

    def map(self, fn: Callable, *shared, axis: int = 0):
        """``launch``'s outputs joined along ``axis`` on the first device and trimmed to ``size`` rows."""
        return join_shares(self.launch(fn, *shared), self.size, axis)


def join_shares(outs: list, size: int, axis: int = 0):
    """Per-device outputs joined along ``axis`` on the first device, trimmed to ``size`` rows."""
    first = jax.tree.leaves(outs[0])[0].devices().pop()
    outs = [jax.device_put(out, first) for out in outs]
    joined = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=axis), *outs) if len(outs) > 1 else outs[0]
    return jax.tree.map(lambda x: _trim(x, size, axis), joined)
