"""What the fixed-step integrators share: the nested ``lax.scan`` (outer: blocks of steps, one output sample
each; inner: the steps of a block), the time grid with its node on the fault onset (``time_grid``), the
time-only signals of a block computed at once, and the metrics observed at every step.

At the start of each block the time-only signals of all its steps (``Exogenous`` at the start, midpoint and end
of every step) are computed vectorised, then split per joint; the loop state is carried in per-joint form
(``closed_loop``) and stacked only for output samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from dataclasses import replace
from typing import Any, Callable, ClassVar, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import Array, lax

from ..closed_loop import Exogenous, LoopState, closed_loop_rates, exogenous, initial_state
from ..controllers import Controller
from ..execution import Execution
from ..gains import Gains
from ..joints import join, split
from ..metrics import Metrics, MetricsCarry, finalize, init_carry, observe_control, observe_state
from ..plant import Plant
from ..scenario import Scenario
from ..time_grid import OnsetGrid, is_faulted, node_time, onset_grid, simpson_weights
from ..trajectory import Trajectory, all_finite, snapshot
from .base import AbstractIntegrator, RunLength
from .kvaerno5 import Kvaerno5


class StepInputs(NamedTuple):
    """Exogenous signals of one step (leading axis: steps) at its start, midpoint and end, in its fault regime."""

    start: Exogenous
    mid: Exogenous
    end: Exogenous


def step_inputs(steps: Array, dt: float, gains: Gains, scenario: Scenario, grid: OnsetGrid, dtype,
                fractions: tuple[float, ...] = (0.0, 0.5, 1.0)) -> tuple[Exogenous, ...]:
    """The exogenous signals of the steps ``steps`` (k -> k + 1) at the given fractions of each step (0: its
    start, 1: its end), in its fault regime, vectorised over the steps."""
    t0 = node_time(steps, dt, grid, dtype)
    t1 = node_time(steps + 1, dt, grid, dtype)
    faulted = is_faulted(steps, grid)
    at = jax.vmap(exogenous, in_axes=(0, None, None, 0))
    times = [t0 if f == 0 else t1 if f == 1 else t0 + (t1 - t0) * f for f in fractions]
    return tuple(at(t, gains, scenario, faulted) for t in times)


def accept(m: MetricsCarry, x: LoopState, x_new: LoopState, end: Exogenous,
           onset: Array) -> tuple[LoopState, MetricsCarry]:
    """Observe the state after a step; keep it only if the run goes on (finite, and inside the envelope for a
    law that ends at a crossing: ``metrics.observe_state``)."""
    p_e = tuple(x_new.plant.p[i] - end.pd[i] for i in range(len(end.pd)))
    m = observe_state(m, end.t, p_e, end.alpha, all_finite(x_new), onset)
    return jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), x_new, x), m


def stage(field: Callable, checkpoint: bool) -> Callable:
    """The vector field as the RK4 stages evaluate it: with ``checkpoint`` (reverse mode) each stage is a
    ``jax.checkpoint`` of its own, so the recomputation of a block stores only the stages' inputs and the
    backward pass recomputes each stage's linearisation beside its transpose (docs/numerics.md, "Throughput and
    gradients")."""
    return jax.checkpoint(field, prevent_cse=False) if checkpoint else field


@dataclass(frozen=True)
class FixedStep(AbstractIntegrator):
    """Base of the fixed-step integrators (``RK4``, ``ImplicitKick``, ``Sampled``): a step of ``dt`` seconds,
    ``steps_per_update`` steps per evaluation of the controller (1: continuous time), and ``make_step`` building
    the scan's step. ``finer`` divides its step; its ``reference`` is Kvaerno5 at the given tolerances, its
    first step this one's (``Sampled`` overrides both)."""

    time_model: ClassVar[str] = "continuous"
    node_quadrature: ClassVar[bool] = True  # the scan's step gets each node's Simpson weight (the fuel gap of RK4)
    fuel_gap: ClassVar[bool] = True         # the carry's fuel_nodes holds a second fuel integral (else gap = 0)
    grouped: ClassVar[bool] = False         # the scan's step is a controller update of steps_per_update steps
    input_fractions: ClassVar[tuple[float, ...]] = (0.0, 0.5, 1.0)    # where in a step its inputs are needed
    checkpoint_each_step: ClassVar[bool] = False  # reverse mode: each step a jax.checkpoint inside its block's
    saved_names: ClassVar[tuple[str, ...]] = ()   # values (checkpoint_name) reverse mode stores, not recomputes

    @property
    def dt(self) -> float:
        raise NotImplementedError

    @property
    def steps_per_update(self) -> int:
        return 1

    def n_steps(self, horizon: float) -> int:
        return int(round(horizon / self.dt))

    def steps_per_sample(self, sample_interval: float) -> int:
        return int(round(sample_interval / self.dt))

    def finer(self, factor: int = 2) -> "FixedStep":
        return replace(self, dt=self.dt / factor)

    def reference(self, rtol: float, atol: float) -> AbstractIntegrator:
        return Kvaerno5(rtol, atol, dt0=self.dt)

    def validate(self, config: RunLength) -> None:
        """ValueError naming the setting unless the horizon and the sample interval are whole numbers of steps."""
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt = {self.dt!r}: allowed range is dt > 0 seconds (finite)")
        for name in ("horizon", "sample_interval"):
            if not (getattr(config, name) > 0 and math.isfinite(getattr(config, name))):
                raise ValueError(f"{name} = {getattr(config, name)!r}: allowed range is > 0 seconds (finite)")
        steps = config.horizon / self.dt
        if abs(steps - round(steps)) > 1e-6 * max(steps, 1) or round(steps) < 1:
            raise ValueError(f"horizon = {config.horizon:g}: must be a whole number (>= 1) of steps of dt = "
                             f"{self.dt:g} s")
        ratio = config.sample_interval / self.dt
        every = round(ratio)
        if every < 1 or abs(ratio - every) > 1e-6 * every:
            raise ValueError(f"sample_interval = {config.sample_interval:g} s: must be a whole multiple of "
                             f"dt = {self.dt:g} s")
        if self.n_steps(config.horizon) % every:
            raise ValueError(f"sample_interval = {config.sample_interval:g} s: must divide the horizon "
                             f"{config.horizon:g} s")

    def make_step(self, plant: Plant, controller: Controller, execution: Execution, gains: Gains,
                  scenario: Scenario, field: Callable) -> Callable:
        """The inner scan's body: (carry, units) -> (carry, None), units being a block's inputs per update."""
        raise NotImplementedError

    def integrate(self, plant: Plant, controller: Controller, config: RunLength, execution: Execution,
                  gains: Gains, scenario: Scenario, record: bool) -> tuple[Optional[Trajectory], Metrics]:
        return integrate_fixed_step(self, plant, controller, config, execution, gains, scenario, record)


def block_length(n_steps: int, sample_every: int, unit: int, record: bool) -> int:
    """Steps per outer iteration: the output decimation, or (no outputs) the largest divisor of the step count
    that is <= 64 and a multiple of ``unit`` steps (short inner scans are faster)."""
    if record:
        return sample_every
    best = unit
    for k in range(unit, 65, unit):
        if n_steps % k == 0:
            best = k
    return best


def _per_update(tree: Any, unit: int, grouped: bool) -> Any:
    """A block's inputs (leading axis: its steps) split per joint and, if ``grouped``, grouped by controller
    update (axes: updates, steps of an update)."""
    def one(a):
        lead = 1
        if grouped:
            a, lead = a.reshape((a.shape[0] // unit, unit) + a.shape[1:]), 2
        return tuple(a[..., j] for j in range(a.shape[-1])) if a.ndim == lead + 1 else a
    return jax.tree.map(one, tree)


def integrate_fixed_step(method: FixedStep, plant: Plant, controller: Controller, config: RunLength,
                         execution: Execution, gains: Gains, scenario: Scenario,
                         record: bool) -> tuple[Optional[Trajectory], Metrics]:
    """Simulate one scenario over [0, T] with the fixed steps of ``method``; (trajectory or None, metrics)."""
    dtype = jnp.dtype(config.dtype)
    dt = method.dt
    n_steps = method.n_steps(config.horizon)
    grid = onset_grid(scenario.faults.onset, dt, n_steps)
    x0 = initial_state(gains, scenario, jnp.float64 if jax.config.jax_enable_x64 else dtype, controller)
    scenario_j = split(scenario)
    field = partial(closed_loop_rates, plant, controller)
    step = method.make_step(plant, controller, execution, gains, scenario_j, field)
    policy = jax.checkpoint_policies.save_only_these_names(*method.saved_names) if method.saved_names else None
    remat = partial(jax.checkpoint, policy=policy)
    if execution.checkpoint and method.checkpoint_each_step:
        step = remat(step, prevent_cse=False)
    unit = method.steps_per_update
    block = block_length(n_steps, method.steps_per_sample(config.sample_interval), unit, record)

    def signals_at(x: LoopState, ex: Exogenous):
        """Signals at a node (t = 0, output samples, T) as (n,) arrays."""
        return join(field(split(x), split(ex), gains, scenario_j)[1])

    def node_inputs(k) -> Exogenous:
        k = jnp.asarray(k, jnp.int32)
        return exogenous(node_time(k, dt, grid, dtype), gains, scenario, is_faulted(k, grid))

    ex0 = node_inputs(0)
    # u(0) and x2(0) enter the metrics at the first step (its first stage is evaluated at t = 0), so the carry
    # starts from zeros there instead of a separate evaluation of the controller.
    zeros = jnp.zeros_like(x0.plant.p)
    m0 = init_carry(ex0.t, x0.plant.p - ex0.pd, ex0.alpha, zeros, zeros, scenario.faults.onset, x0.costs.dtype,
                    controller.ends_at_crossing)

    def outer(carry, b):
        x, m = carry
        steps = b * block + jnp.arange(block)
        inputs = step_inputs(steps, dt, gains, scenario, grid, dtype, method.input_fractions)
        if method.input_fractions == (0.0, 0.5, 1.0):
            inputs = StepInputs(*inputs)
        sample = None
        if record:
            start = jax.tree.map(lambda leaf: leaf[0], inputs[0])
            x_vector = join(x)
            sample = snapshot(start.t, x_vector, signals_at(x_vector, start), m.alive)
        units = _per_update(inputs, unit, method.grouped)
        if method.node_quadrature:      # the fuel quadrature gap's node weights (a trust metric)
            units = (units, simpson_weights(steps, dt, grid, n_steps, x0.costs.dtype))
        carry, _ = lax.scan(step, carry, units)
        return carry, sample

    body = remat(outer) if execution.checkpoint else outer
    (x, m), samples = lax.scan(body, (split(x0), m0), jnp.arange(n_steps // block))
    x = join(x)
    ex_end = node_inputs(n_steps)
    s_end = signals_at(x, ex_end)
    if method.node_quadrature:
        m = observe_control(m, ex_end.t, s_end.u, s_end.x2, scenario.faults.onset,
                            simpson_weights(jnp.asarray(n_steps, jnp.int32), dt, grid, n_steps, x0.costs.dtype))
    metrics = finalize(m, x.costs, jnp.max(jnp.abs(s_end.p_e)), scenario.faults.onset, ex_end.t, n_steps,
                       fuel_gap=method.fuel_gap)
    trajectory = None
    if record:
        last = snapshot(ex_end.t, x, s_end, m.alive)
        trajectory = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), samples, last)
    return trajectory, metrics
