"""The closed loop of section IV as one vector field: plant (3) + LuGre (49) + faults (2, 50) + controller
(15, 28, 29) + tracking differentiator (30), plus the running cost integrands (ISE, IAE, fuel).

The signals that depend on time only (reference, envelope, fault regime) are an explicit input, ``Exogenous``:
the integrators compute them for many steps at once, where their sin/exp run vectorised (inside the vector field
XLA evaluated them in several kernels each; hoisting them halved the cost of an evaluation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .controller import ControllerLaw, ControllerOutput, ControllerState, paper_controller_law
from .envelope import envelope
from .faults import actual_torque, fault_regime
from .friction import lugre
from .gains import Gains
from .norms import joint_sum
from .plant import Plant, acceleration
from .reference import reference
from .scenario import Scenario


class PlantState(NamedTuple):
    """Joint angles p, velocities p' and LuGre bristle states w, each (n,)."""

    p: Array
    pdot: Array
    w: Array


class LoopState(NamedTuple):
    """Everything RK4 integrates: 5n + 2 closed-loop states and the three running cost integrals
    costs = (int ||p_e||^2, int sum |p_e,i|, int ||u||^2), kept in float64 even when the loop runs in float32."""

    plant: PlantState
    ctrl: ControllerState
    costs: Array


class Exogenous(NamedTuple):
    """Time-only signals at time t: reference p_d, p_d' (51), envelope alpha, alpha' (5), fault regime B, u_b,
    b_underline (50)."""

    t: Array
    pd: Array
    pd_dot: Array
    alpha: Array
    alpha_dot: Array
    B: Array
    u_b: Array
    b_low: Array


class Signals(NamedTuple):
    """Signals at one evaluation point, recorded in trajectories and metrics."""

    pd: Array
    p_e: Array
    alpha: Array
    u: Array
    u_actual: Array
    x2: Array


def exogenous(t: Array, gains: Gains, scenario: Scenario, faulted: Array) -> Exogenous:
    """Reference, envelope and the fault regime ``faulted`` at time t."""
    pd, pd_dot = reference(t, scenario.reference)
    alpha, alpha_dot = envelope(t, gains.alpha0, gains.alpha_inf, gains.gamma)
    B, u_b, b_low = fault_regime(t, scenario.faults, faulted)
    return Exogenous(t, pd, pd_dot, alpha, alpha_dot, B, u_b, b_low)


def initial_state(gains: Gains, scenario: Scenario, cost_dtype, law: ControllerLaw = paper_controller_law) -> LoopState:
    """p(0), p'(0) from the scenario; w(0) = 0; z1(0) = v(0), z2(0) = 0 (NOTES.md); mu_hat(0) from the gains.
    (v does not depend on the gravity input of the law, which is passed as zeros here.)"""
    p, pdot = scenario.p0, scenario.pdot0
    t0 = jnp.zeros_like(p[0])
    pd, pd_dot = reference(t0, scenario.reference)
    alpha, alpha_dot = envelope(t0, gains.alpha0, gains.alpha_inf, gains.gamma)
    out, _ = law(p, pdot, pd, pd_dot, alpha, alpha_dot, scenario.faults.b_low_before, jnp.zeros_like(p),
                 ControllerState(jnp.zeros_like(p), jnp.zeros_like(p), gains.mu_hat0), gains)
    return LoopState(PlantState(p, pdot, jnp.zeros_like(p)),
                     ControllerState(out.v, jnp.zeros_like(p), gains.mu_hat0.astype(p.dtype)),
                     jnp.zeros(3, dtype=cost_dtype))


def plant_rates(plant: Plant, state: PlantState, u_actual: Array, scenario: Scenario) -> PlantState:
    """p'' from eq. (3) with tau = u_actual + tau_d, and the bristle rate w' of eq. (49)."""
    w_dot, tau_d = lugre(state.pdot, state.w, scenario.friction)
    pddot = acceleration(plant, state.p, state.pdot, u_actual + tau_d, scenario.plant)
    return PlantState(state.pdot, pddot, w_dot)


def cost_rates(p_e: Array, u: Array, dtype) -> Array:
    """Integrands of ISE, IAE and fuel: (||p_e||^2, sum |p_e,i|, ||u||^2), cast to the accumulator dtype."""
    return jnp.stack([joint_sum(p_e ** 2), joint_sum(jnp.abs(p_e)), joint_sum(u ** 2)]).astype(dtype)


def controller_signals(plant: Plant, plant_state: PlantState, ctrl: ControllerState, ex: Exogenous, gains: Gains,
                       scenario: Scenario, law: ControllerLaw = paper_controller_law,
                       ) -> tuple[ControllerOutput, ControllerState, Signals]:
    """Output of the controller ``law`` for the exogenous signals ``ex``, its state rates, and the recorded
    signals. The law is given the gravity G(p) of the scenario's own plant (XLA drops it for laws that ignore it)."""
    gravity = plant.gravity(plant_state.p, scenario.plant)
    out, rates = law(plant_state.p, plant_state.pdot, ex.pd, ex.pd_dot, ex.alpha, ex.alpha_dot, ex.b_low, gravity,
                     ctrl, gains)
    u_actual = actual_torque(out.u, ex.B, ex.u_b)
    return out, rates, Signals(ex.pd, out.p_e, out.alpha, out.u, u_actual, out.x2)


def closed_loop_rates(plant: Plant, x: LoopState, ex: Exogenous, gains: Gains, scenario: Scenario,
                      law: ControllerLaw = paper_controller_law) -> tuple[LoopState, Signals]:
    """dx/dt of the continuous-time closed loop at the state x and exogenous signals ex, and the signals there."""
    out, ctrl_rates, signals = controller_signals(plant, x.plant, x.ctrl, ex, gains, scenario, law)
    return (LoopState(plant_rates(plant, x.plant, signals.u_actual, scenario), ctrl_rates,
                      cost_rates(out.p_e, out.u, x.costs.dtype)), signals)


def closed_loop_rates_at(plant: Plant, t: Array, x: LoopState, gains: Gains, scenario: Scenario,
                         faulted: Array, law: ControllerLaw = paper_controller_law) -> tuple[LoopState, Signals]:
    """``closed_loop_rates`` at time t in the fault regime ``faulted`` (for adaptive integrators)."""
    return closed_loop_rates(plant, x, exogenous(t, gains, scenario, faulted), gains, scenario, law)
