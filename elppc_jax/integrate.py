"""Fixed-step integration of the closed loop: RK4 in a nested ``lax.scan`` (outer: output samples, inner: steps),
for the continuous-time loop and for the sampled-data loop (zero-order-hold controller)."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import Array, lax

from .closed_loop import LoopState, PlantState, Signals, closed_loop_rates, controller_signals, cost_rates, \
    initial_state, plant_rates
from .controller import ControllerState
from .differentiator import td_zoh_matrices
from .envelope import envelope
from .faults import actual_torque, fault_regime
from .gains import Gains
from .metrics import Metrics, MetricsCarry, finalize, init_carry, observe_control, observe_state
from .plant import Plant
from .reference import reference
from .rk4 import rk4_step
from .scenario import Scenario
from .sim_config import SimConfig
from .time_grid import OnsetGrid, is_faulted, node_time, onset_grid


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


def _all_finite(tree) -> Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(tree)]))


def _snapshot(t: Array, x: LoopState, s: Signals, alive: Array) -> Trajectory:
    """One output sample. Once the run has ended (envelope crossed or diverged) the closed-loop signals are NaN
    (the metrics say why and when); t, p_d and alpha stay defined."""
    tr = Trajectory(t, x.plant.p, x.plant.pdot, s.pd, s.p_e, s.alpha, s.u, s.u_actual, x.ctrl.mu_hat,
                    x.ctrl.z1, x.ctrl.z2, x.plant.w)
    return tr._replace(**{f: jnp.where(alive, getattr(tr, f), jnp.nan) for f in _ENDED_WITH_RUN})


def _error_at(t: Array, p: Array, gains: Gains, scenario: Scenario) -> tuple[Array, Array]:
    pd, _ = reference(t, scenario.reference)
    alpha, _ = envelope(t, gains.alpha0, gains.alpha_inf, gains.gamma)
    return p - pd, alpha


def _accept(m: MetricsCarry, x: LoopState, x_new: LoopState, t_new: Array, gains: Gains,
            scenario: Scenario) -> tuple[LoopState, MetricsCarry]:
    """Observe the state after a step; keep it only if the run is still inside the envelope and finite."""
    p_e, alpha = _error_at(t_new, x_new.plant.p, gains, scenario)
    m = observe_state(m, t_new, p_e, alpha, _all_finite(x_new), scenario.faults.onset)
    return jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), x_new, x), m


def _block_length(config: SimConfig, record: bool) -> int:
    """Steps per outer iteration: the output decimation, or (no outputs) the largest divisor of the step count
    that is <= 64 (short inner scans are faster)."""
    unit = config.substeps if config.time_model == "sampled" else 1
    if record:
        return config.sample_every
    n = config.n_steps
    best = unit
    for k in range(unit, 65, unit):
        if n % k == 0:
            best = k
    return best


def _continuous_step(plant: Plant, config: SimConfig, gains: Gains, scenario: Scenario, grid: OnsetGrid,
                     carry, k: Array):
    """One RK4 step of the continuous-time loop from node k to node k + 1."""
    x, m = carry
    dtype = x.plant.p.dtype
    t, t_next = node_time(k, config.dt, grid, dtype), node_time(k + 1, config.dt, grid, dtype)
    x_new, s = rk4_step(partial(closed_loop_rates, plant), t, x, t_next - t, gains, scenario, is_faulted(k, grid))
    m = observe_control(m, t, s.u, s.x2, scenario.faults.onset)
    return _accept(m, x, x_new, t_next, gains, scenario), None


def _plant_rates_held(plant: Plant, t: Array, xp: tuple[PlantState, Array], u: Array, gains: Gains,
                      scenario: Scenario, faulted: Array) -> tuple[tuple[PlantState, Array], None]:
    """Plant + LuGre + cost integrands with the commanded torque u held (zero-order hold)."""
    plant_state, costs = xp
    B, u_b, _ = fault_regime(t, scenario.faults, faulted)
    p_e, _ = _error_at(t, plant_state.p, gains, scenario)
    return (plant_rates(plant, plant_state, actual_torque(u, B, u_b), scenario),
            cost_rates(p_e, u, costs.dtype)), None


def _sampled_period(plant: Plant, config: SimConfig, gains: Gains, scenario: Scenario, grid: OnsetGrid,
                    zoh: tuple[Array, Array], carry, j: Array):
    """One controller period Ts: sample p, p'; compute u (28); update the TD (30) and adaptive laws (29) by their
    exact zero-order-hold discretisation; integrate the plant with u held over Ts / dt RK4 substeps."""
    x, m = carry
    dtype = x.plant.p.dtype
    n_sub = config.substeps
    k0 = j * n_sub
    t0 = node_time(k0, config.dt, grid, dtype)
    out, _, s = controller_signals(t0, x.plant, x.ctrl, gains, scenario, is_faulted(k0, grid))
    m = observe_control(m, t0, s.u, s.x2, scenario.faults.onset)
    Phi, Gamma = zoh
    z1 = Phi[0, 0] * x.ctrl.z1 + Phi[0, 1] * x.ctrl.z2 + Gamma[0] * out.v
    z2 = Phi[1, 0] * x.ctrl.z1 + Phi[1, 1] * x.ctrl.z2 + Gamma[1] * out.v
    decay = jnp.exp(-jnp.asarray(config.controller_period, dtype))
    mu_hat = decay * x.ctrl.mu_hat + (1 - decay) * out.adaptive_input
    ctrl = jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), ControllerState(z1, z2, mu_hat), x.ctrl)

    def substep(c, k):
        (plant_state, costs), m = c
        t, t_next = node_time(k, config.dt, grid, dtype), node_time(k + 1, config.dt, grid, dtype)
        xp_new, _ = rk4_step(partial(_plant_rates_held, plant), t, (plant_state, costs), t_next - t, out.u,
                             gains, scenario, is_faulted(k, grid))
        x_old = LoopState(plant_state, ctrl, costs)
        x_new, m = _accept(m, x_old, LoopState(xp_new[0], ctrl, xp_new[1]), t_next, gains, scenario)
        return ((x_new.plant, x_new.costs), m), None

    ((plant_state, costs), m), _ = lax.scan(substep, ((x.plant, x.costs), m), k0 + jnp.arange(n_sub))
    return (LoopState(plant_state, ctrl, costs), m), None


def integrate_fixed_step(plant: Plant, config: SimConfig, gains: Gains, scenario: Scenario,
                         record: bool) -> tuple[Optional[Trajectory], Metrics]:
    """Simulate one scenario over [0, T] with fixed steps; returns (trajectory or None, metrics)."""
    dtype = jnp.dtype(config.dtype)
    n_steps = config.n_steps
    grid = onset_grid(scenario.faults.onset, config.dt, n_steps)
    x0 = initial_state(gains, scenario, jnp.float64 if jax.config.jax_enable_x64 else dtype)
    rhs = partial(closed_loop_rates, plant)
    zero = jnp.zeros((), jnp.int32)
    _, s0 = rhs(node_time(zero, config.dt, grid, dtype), x0, gains, scenario, is_faulted(zero, grid))
    m0 = init_carry(jnp.zeros((), dtype), s0.p_e, s0.alpha, s0.u, s0.x2, scenario.faults.onset)

    sampled = config.time_model == "sampled"
    unit = config.substeps if sampled else 1
    if sampled:
        zoh = td_zoh_matrices(gains.c0, gains.c1, gains.c2, config.controller_period)
        step = partial(_sampled_period, plant, config, gains, scenario, grid, zoh)
    else:
        step = partial(_continuous_step, plant, config, gains, scenario, grid)
    block = _block_length(config, record)
    units_per_block = block // unit

    def outer(carry, b):
        x, m = carry
        sample = None
        if record:
            k0 = b * block
            t0 = node_time(k0, config.dt, grid, dtype)
            _, s = rhs(t0, x, gains, scenario, is_faulted(k0, grid))
            sample = _snapshot(t0, x, s, m.alive)
        carry, _ = lax.scan(step, carry, b * units_per_block + jnp.arange(units_per_block))
        return carry, sample

    (x, m), samples = lax.scan(outer, (x0, m0), jnp.arange(n_steps // block))
    k_end = jnp.asarray(n_steps, jnp.int32)
    t_end = node_time(k_end, config.dt, grid, dtype)
    _, s_end = rhs(t_end, x, gains, scenario, is_faulted(k_end, grid))
    if not sampled:
        m = observe_control(m, t_end, s_end.u, s_end.x2, scenario.faults.onset)
    metrics = finalize(m, x.costs, jnp.max(jnp.abs(s_end.p_e)), scenario.faults.onset, t_end, n_steps)
    trajectory = None
    if record:
        last = _snapshot(t_end, x, s_end, m.alive)
        trajectory = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), samples, last)
    return trajectory, metrics
