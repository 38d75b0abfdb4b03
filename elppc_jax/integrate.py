"""Fixed-step integration of the closed loop: RK4 in a nested ``lax.scan`` (outer: blocks of steps, one output
sample each; inner: steps), for the continuous-time loop and for the sampled-data loop (zero-order-hold
controller). At the start of each block the time-only signals of all its steps are computed at once
(``Exogenous`` at the start, midpoint and end of every step), so their transcendentals run vectorised. The
continuous-time scan carries the state per joint (``per_joint``: tuples of per-joint rows, nothing stacked inside
the steps; 1.35x the vector form, same numbers to rounding); the sampled-data loop uses the vector form."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import Array, lax

from .closed_loop import Exogenous, LoopState, PlantState, Signals, closed_loop_rates, controller_signals, \
    cost_rates, exogenous, initial_state, plant_rates
from .controller import ControllerLaw, ControllerState
from .controllers import controller_law
from .differentiator import td_zoh_matrices
from .faults import actual_torque
from .gains import Gains
from .metrics import Metrics, MetricsCarry, finalize, init_carry, observe_control, observe_state
from .per_joint import closed_loop_rates_per_joint, join, law_per_joint, split
from .plant import Plant
from .rk4 import rk4_step_inputs
from .scenario import Scenario
from .sim_config import SimConfig
from .time_grid import OnsetGrid, is_faulted, node_time, onset_grid, simpson_weights


class Trajectory(NamedTuple):
    """Decimated outputs; leading axis = samples (t = 0, every sample_every steps, and T)."""

    t: Array
    p: Array
    pdot: Array
    pd: Array
    pe: Array
    alpha: Array
    u: Array
    u_actual: Array
    mu_hat: Array
    z1: Array
    z2: Array
    w: Array


_ENDED_WITH_RUN = ("p", "pdot", "pe", "u", "u_actual", "mu_hat", "z1", "z2", "w")


class StepInputs(NamedTuple):
    """Exogenous signals of one step (leading axis: steps) at its start, midpoint and end, in its fault regime."""

    start: Exogenous
    mid: Exogenous
    end: Exogenous


def _all_finite(tree) -> Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(tree)]))


def _snapshot(t: Array, x: LoopState, s: Signals, alive: Array) -> Trajectory:
    """One output sample. Once the run has ended (envelope crossed or diverged) the closed-loop signals are NaN
    (the metrics say why and when); t, p_d and alpha stay defined."""
    tr = Trajectory(t, x.plant.p, x.plant.pdot, s.pd, s.p_e, s.alpha, s.u, s.u_actual, x.ctrl.mu_hat,
                    x.ctrl.z1, x.ctrl.z2, x.plant.w)
    return tr._replace(**{f: jnp.where(alive, getattr(tr, f), jnp.nan) for f in _ENDED_WITH_RUN})


def _step_inputs(steps: Array, config: SimConfig, gains: Gains, scenario: Scenario, grid: OnsetGrid,
                 dtype) -> StepInputs:
    """StepInputs for the steps ``steps`` (k -> k + 1), vectorised over them."""
    t0 = node_time(steps, config.dt, grid, dtype)
    t1 = node_time(steps + 1, config.dt, grid, dtype)
    faulted = is_faulted(steps, grid)
    at = jax.vmap(exogenous, in_axes=(0, None, None, 0))
    return StepInputs(at(t0, gains, scenario, faulted), at(t0 + (t1 - t0) / 2, gains, scenario, faulted),
                      at(t1, gains, scenario, faulted))


def _accept(m: MetricsCarry, x: LoopState, x_new: LoopState, end: Exogenous,
            scenario: Scenario) -> tuple[LoopState, MetricsCarry]:
    """Observe the state after a step; keep it only if the run is still inside the envelope and finite."""
    p_e = tuple(x_new.plant.p[i] - end.pd[i] for i in range(len(end.pd)))     # per joint (either form)
    m = observe_state(m, end.t, p_e, end.alpha, _all_finite(x_new), scenario.faults.onset)
    return jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), x_new, x), m


def _stage(field, config: SimConfig):
    """The vector field as the RK4 stages evaluate it: with ``config.checkpoint`` (reverse mode) each stage is a
    ``jax.checkpoint`` of its own, so the block's recomputation stores only the stages' inputs and the backward
    pass recomputes each stage's linearisation beside its transpose, where XLA fuses the two. Measured (12
    scenarios, 2 s, one device, compiled HLO): the recomputed step went from 608 to 268 fusions (it had stored
    every intermediate of the step as a residual) and the value-and-gradient took 0.28 s instead of 0.47-0.51 s
    (bench/gradient.py for the 20 s ratios). The same numbers to rounding."""
    return jax.checkpoint(field, prevent_cse=False) if config.checkpoint else field


def _block_length(config: SimConfig, record: bool) -> int:
    """Steps per outer iteration: the output decimation, or (no outputs) the largest divisor of the step count
    that is <= 64 and a multiple of the controller period (short inner scans are faster)."""
    unit = config.substeps if config.time_model == "sampled" else 1
    if record:
        return config.sample_every
    best = unit
    for k in range(unit, 65, unit):
        if config.n_steps % k == 0:
            best = k
    return best


def _vector_field_per_joint(plant: Plant, law: ControllerLaw, x: LoopState, ex: Exogenous, gains: Gains,
                            scenario: Scenario) -> tuple[LoopState, Signals]:
    """The reference vector form (closed_loop_rates) in the per-joint interface of the scan: stacks its inputs
    and splits its outputs (SimConfig.vector_field = "vector"; same numbers as the per-joint form, slower)."""
    return split(closed_loop_rates(plant, join(x), join(ex), gains, join(scenario), law))


def _continuous_step(rhs, gains: Gains, scenario: Scenario, carry, step: tuple[StepInputs, Array]):
    """One RK4 step of the continuous-time loop with the vector field ``rhs`` (closed_loop_rates_per_joint,
    bound; the state in per-joint form); ``step``: its inputs and the Simpson weight of its first node."""
    x, m = carry
    (start, mid, end), node_weight = step
    x_new, s = rk4_step_inputs(rhs, x, end.t - start.t, start, mid, end, gains,
                               scenario)
    m = observe_control(m, start.t, s.u, s.x2, scenario.faults.onset, node_weight)
    return _accept(m, x, x_new, end, scenario), None


def _plant_rates_held(plant: Plant, xp: tuple[PlantState, Array], ex: Exogenous, u: Array,
                      scenario: Scenario) -> tuple[tuple[PlantState, Array], None]:
    """Plant + LuGre + cost integrands with the commanded torque u held (zero-order hold)."""
    plant_state, costs = xp
    return (plant_rates(plant, plant_state, actual_torque(u, ex.B, ex.u_b), scenario),
            cost_rates(plant_state.p - ex.pd, u, costs.dtype)), None


def _sampled_period(plant: Plant, law: ControllerLaw, config: SimConfig, gains: Gains, scenario: Scenario,
                    zoh: tuple[Array, Array], carry, inputs: StepInputs):
    """One controller period Ts: sample p, p'; compute u (28); update the TD (30) and adaptive laws (29) by their
    exact zero-order-hold discretisation; integrate the plant with u held over Ts / dt RK4 substeps."""
    x, m = carry
    first = jax.tree.map(lambda leaf: leaf[0], inputs.start)
    out, _, s = controller_signals(plant, x.plant, x.ctrl, first, gains, scenario, law)
    m = observe_control(m, first.t, s.u, s.x2, scenario.faults.onset)
    Phi, Gamma = zoh
    z1 = Phi[0, 0] * x.ctrl.z1 + Phi[0, 1] * x.ctrl.z2 + Gamma[0] * out.v
    z2 = Phi[1, 0] * x.ctrl.z1 + Phi[1, 1] * x.ctrl.z2 + Gamma[1] * out.v
    decay = jnp.exp(-jnp.asarray(config.controller_period, x.plant.p.dtype))
    mu_hat = decay * x.ctrl.mu_hat + (1 - decay) * out.adaptive_input
    ctrl = jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), ControllerState(z1, z2, mu_hat), x.ctrl)

    def substep(c, step: StepInputs):
        (plant_state, costs), m = c
        xp_new, _ = rk4_step_inputs(_stage(partial(_plant_rates_held, plant), config), (plant_state, costs),
                                    step.end.t - step.start.t, step.start, step.mid, step.end, out.u, scenario)
        x_new, m = _accept(m, LoopState(plant_state, ctrl, costs), LoopState(xp_new[0], ctrl, xp_new[1]),
                           step.end, scenario)
        return ((x_new.plant, x_new.costs), m), None

    ((plant_state, costs), m), _ = lax.scan(substep, ((x.plant, x.costs), m), inputs)
    return (LoopState(plant_state, ctrl, costs), m), None


def integrate_fixed_step(plant: Plant, config: SimConfig, gains: Gains, scenario: Scenario,
                         record: bool) -> tuple[Optional[Trajectory], Metrics]:
    """Simulate one scenario over [0, T] with fixed steps; returns (trajectory or None, metrics)."""
    dtype = jnp.dtype(config.dtype)
    n_steps = config.n_steps
    grid = onset_grid(scenario.faults.onset, config.dt, n_steps)
    law = controller_law(config.controller)
    x0 = initial_state(gains, scenario, jnp.float64 if jax.config.jax_enable_x64 else dtype, law)
    rhs = partial(closed_loop_rates, plant, law=law)

    def node_inputs(k):
        k = jnp.asarray(k, jnp.int32)
        return exogenous(node_time(k, config.dt, grid, dtype), gains, scenario, is_faulted(k, grid))

    sampled = config.time_model == "sampled"
    block = _block_length(config, record)
    if sampled:
        zoh = td_zoh_matrices(gains.c0, gains.c1, gains.c2, config.controller_period)
        n_sub = config.substeps
        step = partial(_sampled_period, plant, law, config, gains, scenario, zoh)
        shape_units = lambda tree: jax.tree.map(lambda a: a.reshape((block // n_sub, n_sub) + a.shape[1:]), tree)  # noqa: E731
        to_carry, from_carry = (lambda x: x), (lambda x: x)
        signals_at = lambda x, ex: rhs(x, ex, gains, scenario)[1]  # noqa: E731
    else:
        # The state is carried per joint through the whole scan (stacked only for output samples): per_joint.py.
        # Scenario numbers and each block's time-only signals are split per joint once, outside the steps, so that
        # the steps read contiguous rows rather than slicing joints out of (B, n) arrays at every use.
        fast = config.vector_field == "per-joint"
        field = jax.jit(partial(closed_loop_rates_per_joint, plant, law_per_joint(config.controller))) if fast else \
            partial(_vector_field_per_joint, plant, law)
        step = partial(_continuous_step, _stage(field, config), gains, split(scenario))
        shape_units = lambda tree: jax.tree.map(  # noqa: E731
            lambda a: tuple(a[:, j] for j in range(a.shape[1])) if a.ndim == 2 else a, tree)
        to_carry, from_carry = split, join
        # Signals at a node (t = 0, output samples, T) from the same (traced once) field as the steps.
        signals_at = lambda x, ex: join(field(split(x), split(ex), gains, split(scenario))[1])  # noqa: E731

    ex0 = node_inputs(0)
    # u(0) and x2(0) enter the metrics at the first step (its first stage is evaluated at t = 0), so the carry
    # starts from zeros there instead of a separate evaluation of the controller (0.25 s of compile time).
    zeros = jnp.zeros_like(x0.plant.p)
    m0 = init_carry(ex0.t, x0.plant.p - ex0.pd, ex0.alpha, zeros, zeros, scenario.faults.onset, x0.costs.dtype)

    def outer(carry, b):
        x, m = carry
        steps = b * block + jnp.arange(block)
        inputs = _step_inputs(steps, config, gains, scenario, grid, dtype)
        sample = None
        if record:
            start = jax.tree.map(lambda leaf: leaf[0], inputs.start)
            x_vector = from_carry(x)
            sample = _snapshot(start.t, x_vector, signals_at(x_vector, start), m.alive)
        units = shape_units(inputs)
        if not sampled:     # the fuel quadrature gap's node weights (a trust metric of the continuous loop)
            units = (units, simpson_weights(steps, config.dt, grid, n_steps, x0.costs.dtype))
        carry, _ = lax.scan(step, carry, units)
        return carry, sample

    body = jax.checkpoint(outer) if config.checkpoint else outer
    (x, m), samples = lax.scan(body, (to_carry(x0), m0), jnp.arange(n_steps // block))
    x = from_carry(x)
    ex_end = node_inputs(n_steps)
    s_end = signals_at(x, ex_end)
    if not sampled:
        m = observe_control(m, ex_end.t, s_end.u, s_end.x2, scenario.faults.onset,
                            simpson_weights(jnp.asarray(n_steps, jnp.int32), config.dt, grid, n_steps, x0.costs.dtype))
    metrics = finalize(m, x.costs, jnp.max(jnp.abs(s_end.p_e)), scenario.faults.onset, ex_end.t, n_steps,
                       node_quadrature=not sampled)
    trajectory = None
    if record:
        last = _snapshot(ex_end.t, x, s_end, m.alive)
        trajectory = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), samples, last)
    return trajectory, metrics
