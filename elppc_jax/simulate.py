"""Entry point: simulate a batch of scenarios with one set of gains (jit + vmap here, and only here)."""

from __future__ import annotations

from functools import partial, wraps
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .gains import Gains
from .integrate import Trajectory, integrate_fixed_step
from .metrics import Metrics
from .plant import TWO_LINK, Plant
from .scenario import Scenario
from .sim_config import SimConfig
from .validation import validate_inputs


class SimResult(NamedTuple):
    """Batched trajectories (None when not recorded) and per-scenario metrics, leading axis = scenario."""

    trajectory: Optional[Trajectory]
    metrics: Metrics


def _simulate_one(plant: Plant, config: SimConfig, record: bool, gains: Gains, scenario: Scenario):
    if config.integrator == "kvaerno5":
        from .accurate import integrate_adaptive
        return integrate_adaptive(plant, config, gains, scenario, record)
    return integrate_fixed_step(plant, config, gains, scenario, record)


DEVICE_CHUNK = SimConfig().device_chunk
"""Default of ``SimConfig.device_chunk``: most scenarios one device advances together in the fixed-step scan; a
device's larger share of the batch runs as a sequence of such chunks (``lax.map``). Why: each RK4 step passes
~100 per-scenario arrays between its kernels, which stay in the core's caches only while they are short.
Measured (2 host devices, multi-output fusion, 2 s, scenario-steps per second at 256 / 512 / 1,024 / 2,048
scenarios per device in one vmap): float32 1.93e7 / 1.92e7 / 1.84e7 / 1.76e7, float64 8.81e6 / 8.71e6 / 8.56e6
/ 8.36e6; in chunks of 256, 2,048 per device ran at 2.04e7 / 9.27e6 (bench/throughput.py: the paired ratio)."""


def _in_chunks(one_scenario, chunk: int, gains: Gains, scenarios: Scenario):
    """``one_scenario(gains, scenario)`` vmapped over the scenarios, as ``lax.map`` over equal chunks of at most
    ``chunk`` (the batch padded by repeating its last row to a multiple of the chunk length, then trimmed)."""
    n = int(np.shape(scenarios.p0)[0])
    vmapped = jax.vmap(one_scenario, in_axes=(None, 0))
    if n <= chunk:
        return vmapped(gains, scenarios)
    size = -(-n // -(-n // chunk))           # equal chunks: ceil(n / number of chunks)
    padded = _pad_batch(scenarios, n, size)
    chunks = jax.tree.map(lambda x: x.reshape((-1, size) + x.shape[1:]), padded)
    out = jax.lax.map(lambda chunk: vmapped(gains, chunk), chunks)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:n], out)


ACCURATE_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
"""XLA options for the programs of the accurate path (Kvaerno5): XLA:CPU's current fusion emitters abort the
process while compiling diffrax's solve when multi-output fusion is on (the CLI's host flags,
``tuning.cli.MULTI_OUTPUT_FUSION``: "symbolic_map.cc: Check failed: GetNumDims() == other.GetNumResults()",
jax 0.10.2); its legacy emitters compile it. A per-program option (XLA reads the fusion flag once per
process), so the fast RK4 programs keep the fusion emitters (0.68x without them)."""


def _simulate_batch(gains: Gains, scenarios: Scenario, *, plant: Plant, config: SimConfig,
                    record: bool) -> tuple[Optional[Trajectory], Metrics]:
    """Jitted (``simulate_batch``; the Kvaerno5 path ``simulate_batch_accurate``), vmapped over the leading axis
    of ``scenarios``; inputs must already have the config's dtype. Gains and scenarios are traced arrays: new
    values do not recompile.

    With several devices the fixed-step batch is split over them by ``shard_map`` (padded to a multiple of the
    device count inside, trimmed on return): each device runs its own scan with no cross-device traffic inside
    it, and a reverse-mode gradient with respect to the (replicated) gains is summed over the devices once, at the
    end. Measured (2 host devices, 12 scenarios x 2 s): value-and-gradient 0.34 s, against 0.52 s on one device
    and 1.5 s when XLA's SPMD partitioner splits the differentiated scan itself. A device's share of more than
    ``config.device_chunk`` scenarios runs in chunks (``_in_chunks``, ``DEVICE_CHUNK``)."""
    one_scenario = partial(_simulate_one, plant, config, record)
    if config.integrator == "kvaerno5":         # one vmap: lineax's solves do not trace under shard_map
        return jax.vmap(one_scenario, in_axes=(None, 0))(gains, scenarios)
    one_device = partial(_in_chunks, one_scenario, config.device_chunk)
    devices = jax.devices()
    if len(devices) == 1:
        return one_device(gains, scenarios)
    n_batch = int(np.shape(scenarios.p0)[0])
    scenarios = _pad_batch(scenarios, n_batch, len(devices))
    batch = jax.sharding.PartitionSpec("batch")
    split = jax.shard_map(one_device, mesh=jax.sharding.Mesh(np.array(devices), ("batch",)),
                          in_specs=(jax.sharding.PartitionSpec(), batch), out_specs=batch, check_vma=False)
    return jax.tree.map(lambda x: x[:n_batch], split(gains, scenarios))


def _fast_batch(gains: Gains, scenarios: Scenario, *, plant: Plant, config: SimConfig, record: bool):
    if config.integrator == "kvaerno5":
        raise ValueError("integrator = 'kvaerno5': use elppc_jax.simulate, or simulate_batch_accurate (compiled "
                         "with ACCURATE_COMPILER_OPTIONS), not simulate_batch")
    return _simulate_batch(gains, scenarios, plant=plant, config=config, record=record)


_STATIC = ("plant", "config", "record")
simulate_batch = wraps(_simulate_batch)(jax.jit(_fast_batch, static_argnames=_STATIC))
simulate_batch_accurate = jax.jit(_simulate_batch, static_argnames=_STATIC, compiler_options=ACCURATE_COMPILER_OPTIONS)


def _for_integrator(config: SimConfig, fast, accurate):
    """``accurate`` (compiled with ACCURATE_COMPILER_OPTIONS) for the Kvaerno5 path, else ``fast``."""
    return accurate if config.integrator == "kvaerno5" else fast


def batch_program(config: SimConfig):
    """The jitted batch simulation for ``config``: ``simulate_batch``, or ``simulate_batch_accurate`` for
    Kvaerno5."""
    return _for_integrator(config, simulate_batch, simulate_batch_accurate)


def cast_tree(tree, dtype):
    """Every floating leaf to ``dtype`` (as jax arrays)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), tree)


def _pad_batch(tree, n_batch: int, multiple: int):
    """The batch padded to a multiple of ``multiple`` rows by repeating the last one (callers trim the results)."""
    padded = -(-n_batch // multiple) * multiple
    if padded == n_batch:
        return tree
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - n_batch, axis=0)]), tree)


def _shard_batch(tree, n_batch: int):
    """Put the batch axis over every device JAX sees (a 1-D mesh; with jax.distributed, the devices of every
    process: each process passes the same full batch); pads to a multiple of the device count."""
    devices = jax.devices()
    n_dev = len(devices)
    if n_dev == 1:
        return tree, n_batch
    tree = _pad_batch(tree, n_batch, n_dev)
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    return jax.device_put(tree, sharding), n_batch


def _as_batch(scenarios: Scenario) -> Scenario:
    """One scenario as a batch of one (a leading axis); a batch unchanged."""
    if np.ndim(scenarios.p0) == 1:
        return jax.tree.map(lambda x: np.asarray(x)[None], scenarios)
    return scenarios


def _device_batch(scenarios: Scenario, config: SimConfig) -> tuple[Scenario, int]:
    """The batch in the config's dtype, sharded over the devices (padded), and its true size."""
    dtype = jnp.dtype(config.dtype)
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype: float64 needs jax_enable_x64; call jax.config.update('jax_enable_x64', True) "
                         "at program start, or use dtype='float32'")
    return _shard_batch(cast_tree(scenarios, dtype), int(np.shape(scenarios.p0)[0]))


def _local(tree):
    """With several JAX processes (jax.distributed), the batch is sharded over the devices of all of them: gather
    the results so that every process holds all rows (numpy). A no-op for one process."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def simulate(gains: Gains, scenarios: Scenario, config: SimConfig = SimConfig(), plant: Plant = TWO_LINK,
             record: bool = True, validate: bool = True) -> SimResult:
    """Simulate scenarios (one, or a batch with a leading axis) under ``gains``.

    Inputs are validated first (a ValueError names the field, its value and the allowed range); float64 needs
    ``jax.config.update("jax_enable_x64", True)`` at program start. The batch axis is sharded over all devices.
    """
    single = np.ndim(scenarios.p0) == 1
    scenarios = _as_batch(scenarios)
    if validate:
        validate_inputs(gains, scenarios, config, plant)
    scen, n_batch = _device_batch(scenarios, config)
    trajectory, metrics = _local(batch_program(config)(cast_tree(gains, config.dtype), scen, plant=plant,
                                                       config=config, record=record))
    trim = lambda tree: jax.tree.map(lambda x: x[:n_batch], tree)  # noqa: E731
    trajectory, metrics = trim(trajectory), trim(metrics)
    if single:
        trajectory, metrics = jax.tree.map(lambda x: x[0], (trajectory, metrics))
    return SimResult(trajectory, metrics)


def _gain_batch(gains: Gains, scenarios: Scenario, *, plant: Plant, config: SimConfig) -> Metrics:
    """Metrics (G, B) of every gains row (leading axis G) on every scenario: vmap over gains of the batch run."""
    one = partial(_simulate_one, plant, config, False)
    return jax.vmap(lambda g: jax.vmap(one, in_axes=(None, 0))(g, scenarios)[1])(gains)


_simulate_gain_batch = jax.jit(_gain_batch, static_argnames=("plant", "config"))
_simulate_gain_batch_accurate = jax.jit(_gain_batch, static_argnames=("plant", "config"),
                                        compiler_options=ACCURATE_COMPILER_OPTIONS)


def simulate_gains(gains: Gains, scenarios: Scenario, config: SimConfig = SimConfig(), plant: Plant = TWO_LINK,
                   validate: bool = True) -> Metrics:
    """Metrics of G gain settings (every leaf of ``gains`` with a leading axis G) on the same B scenarios, in one
    compiled program: leaves of shape (G, B). For gain grids and sensitivity studies (one compile for the grid;
    the scenario axis is sharded over the devices as in ``simulate``). Each gains row is validated."""
    scenarios = _as_batch(scenarios)
    if validate:
        for g in range(int(np.shape(gains.K1)[0])):
            validate_inputs(jax.tree.map(lambda x: np.asarray(x)[g], gains), scenarios, config, plant)
    scen, n_batch = _device_batch(scenarios, config)
    program = _for_integrator(config, _simulate_gain_batch, _simulate_gain_batch_accurate)
    metrics = _local(program(cast_tree(gains, config.dtype), scen, plant=plant, config=config))
    return jax.tree.map(lambda x: x[:, :n_batch], metrics)


def stack_gains(settings: list[Gains]) -> Gains:
    """G gain settings as one Gains with a leading axis G (for ``simulate_gains``)."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x, dtype=np.float64) for x in xs]), *settings)
