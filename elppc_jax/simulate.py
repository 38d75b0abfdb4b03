"""The one entry point: simulate a batch of scenarios under one set of gains (or a grid of them) with any
integrator, and its traceable core.

- ``simulate(gains, scenarios, config, ...)``: concrete inputs in, validated, cast to the config's dtype, placed
  over the devices, run by one compiled program (per integrator's compile options), gathered, trimmed.
- ``simulate_batch(gains, scenarios, ...)``: the same computation as a pure, traceable function of arrays, for
  callers that jit, differentiate or vmap it themselves (the tuner): gains and scenarios are arguments, so new
  values never recompile.
"""

from __future__ import annotations

from functools import lru_cache, partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .batching import batch_size, gather, in_chunks, over_devices, place
from .controllers import controller
from .gains import Gains
from .metrics import Metrics
from .plant import TWO_LINK, Plant
from .scenario import Scenario
from .sim_config import Execution, SimConfig
from .trajectory import Trajectory
from .validation import validate_inputs


class SimResult(NamedTuple):
    """Trajectories (None when not recorded) and per-scenario metrics; leading axis = scenario (with a gains axis:
    (gains, scenario))."""

    trajectory: Optional[Trajectory]
    metrics: Metrics


def simulate_batch(gains: Gains, scenarios: Scenario, *, config: SimConfig = SimConfig(), plant: Plant = TWO_LINK,
                   execution: Execution = Execution(), record: bool = False,
                   gains_axis: bool = False) -> tuple[Optional[Trajectory], Metrics]:
    """(trajectories or None, metrics) of every scenario (leading axis) under ``gains``, traceable; inputs must
    already have the config's dtype. ``gains_axis``: every leaf of ``gains`` has a leading axis G and the
    outputs are (G, B). The scenarios are split over the devices when the integrator is ``shardable`` and
    ``execution.spread``."""
    integrator = config.integrator
    one = partial(integrator.integrate, plant, controller(config.controller), config, execution,
                  record=record)
    per_device = partial(in_chunks, one, execution.device_chunk)
    if gains_axis:
        per_device = jax.vmap(per_device, in_axes=(0, None))
    if not (integrator.shardable and execution.spread):
        return per_device(gains, scenarios)
    return over_devices(per_device, gains, scenarios, scenario_axis=1 if gains_axis else 0)


@lru_cache(maxsize=None)
def _program(compiler_options: tuple) -> jax.stages.Wrapped:
    return jax.jit(simulate_batch, static_argnames=("config", "plant", "execution", "record", "gains_axis"),
                   compiler_options=dict(compiler_options) or None)


def program(config: SimConfig) -> jax.stages.Wrapped:
    """The jitted ``simulate_batch`` compiled with the config's integrator's ``compiler_options`` (one per set of
    options, so that ``_cache_size()`` counts the compilations of each)."""
    return _program(tuple(sorted((config.integrator.compiler_options or {}).items())))


def cast_tree(tree, dtype):
    """Every leaf to ``dtype`` (as jax arrays)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), tree)


def as_batch(scenarios: Scenario) -> Scenario:
    """One scenario as a batch of one (a leading axis); a batch unchanged."""
    if np.ndim(scenarios.p0) == 1:
        return jax.tree.map(lambda x: np.asarray(x)[None], scenarios)
    return scenarios


def simulate(gains: Gains, scenarios: Scenario, config: SimConfig = SimConfig(), plant: Plant = TWO_LINK,
             record: bool = True, validate: bool = True, execution: Execution = Execution(),
             gains_axis: bool = False) -> SimResult:
    """Simulate scenarios (one, or a batch with a leading axis) under ``gains`` (with ``gains_axis``: G settings
    stacked by ``stack_gains``, results (G, B)).

    Inputs are validated first (a ValueError names the field, its value and the allowed range); float64 needs
    ``jax.config.update("jax_enable_x64", True)`` at program start.
    """
    single = np.ndim(scenarios.p0) == 1
    scenarios = as_batch(scenarios)
    if validate:
        rows = [jax.tree.map(lambda x: np.asarray(x)[g], gains) for g in range(int(np.shape(gains.K1)[0]))] \
            if gains_axis else [gains]
        for row in rows:
            validate_inputs(row, scenarios, config, plant, execution)
    dtype = jnp.dtype(config.dtype)
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype: float64 needs jax_enable_x64; call jax.config.update('jax_enable_x64', True) "
                         "at program start, or use dtype='float32'")
    n_batch = batch_size(scenarios)
    placed = cast_tree(scenarios, dtype)
    if config.integrator.shardable or not execution.monitor:   # a monitored solve stays on one device: its host
        placed = place(placed, n_batch)                         # callback would gather the batch at every step
    trajectory, metrics = gather(program(config)(cast_tree(gains, dtype), placed, config=config, plant=plant,
                                                 execution=execution, record=record, gains_axis=gains_axis))
    trim = (lambda x: x[:, :n_batch]) if gains_axis else (lambda x: x[:n_batch])
    trajectory, metrics = jax.tree.map(trim, (trajectory, metrics))
    if single:
        index = (slice(None), 0) if gains_axis else 0
        trajectory, metrics = jax.tree.map(lambda x: x[index], (trajectory, metrics))
    return SimResult(trajectory, metrics)


def stack_gains(settings: list[Gains]) -> Gains:
    """G gain settings as one Gains with a leading axis G (``simulate(..., gains_axis=True)``)."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x, dtype=np.float64) for x in xs]), *settings)
