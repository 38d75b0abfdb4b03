"""The closed loop of section IV as one vector field: plant (3) + LuGre (49) + faults (2, 50) + controller
(15, 28, 29) + tracking differentiator (30), plus the running cost integrands (ISE, IAE, fuel).

The state and every signal are in per-joint form (``joints.split``: each per-joint vector a tuple of n values), so
that under vmap each joint's value is one (B,)-long row and nothing is stacked inside the integration steps: XLA
on CPU evaluates every ``jnp.stack`` inside a fused loop element by element, choosing an operand each time
(docs/numerics.md, "Throughput and gradients"). Integrators whose state must be an array (the adaptive path)
convert at their boundary with ``joints.split`` / ``joints.join``.

The signals that depend on time only (reference, envelope, fault regime) are an explicit input, ``Exogenous``:
the fixed-step integrators compute them for many steps at once, where their transcendentals run vectorised.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .controllers import Controller, ControllerOutput, ControllerState, LawInputs
from .envelope import envelope
from .faults import actual_torque, fault_regime
from .friction import LuGreParams, lugre
from .gains import Gains
from .joints import join, split
from .norms import PerJoint
from .plant import Plant, acceleration
from .reference import reference
from .scenario import Scenario


class PlantState(NamedTuple):
    """Joint angles p, velocities p' and LuGre bristle states w, each per joint."""

    p: Array
    pdot: Array
    w: Array


class LoopState(NamedTuple):
    """Everything the integrators advance: 5n + 2 closed-loop states and the three running cost integrals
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
    """Reference, envelope and the fault regime ``faulted`` at time t, as (n,) arrays (vectorised over t by the
    integrators, then split per joint)."""
    pd, pd_dot = reference(t, scenario.reference)
    alpha, alpha_dot = envelope(t, gains.alpha0, gains.alpha_inf, gains.gamma)
    B, u_b, b_low = fault_regime(t, scenario.faults, faulted)
    return Exogenous(t, pd, pd_dot, alpha, alpha_dot, B, u_b, b_low)


def initial_state(gains: Gains, scenario: Scenario, cost_dtype, controller: Controller) -> LoopState:
    """x(0) as (n,) arrays: p(0), p'(0) from the scenario; w(0) = 0; z1(0) = v(0), z2(0) = 0; mu_hat(0) from the
    gains (docs/model.md). v(0) does not depend on the gravity the law is given (zeros here)."""
    p, pdot = scenario.p0, scenario.pdot0
    ex = exogenous(jnp.zeros_like(p[0]), gains, scenario, jnp.asarray(False))
    zeros = jnp.zeros_like(p)
    inputs = LawInputs(p, pdot, ex.pd, ex.pd_dot, ex.alpha, ex.alpha_dot, scenario.faults.b_low_before, lambda: zeros)
    out, _ = controller(inputs, ControllerState(zeros, zeros, gains.mu_hat0), gains)
    return LoopState(PlantState(p, pdot, zeros),
                     ControllerState(jnp.stack(out.v), zeros, gains.mu_hat0.astype(p.dtype)),
                     jnp.zeros(3, dtype=cost_dtype))


def plant_rates(plant: Plant, state: PlantState, u_actual: PerJoint, scenario: Scenario) -> PlantState:
    """p'' from eq. (3) with tau = u_actual + tau_d, and the bristle rates w' of eq. (49), per joint."""
    n = plant.n_joints
    friction = [lugre(state.pdot[i], state.w[i], LuGreParams(*(f[i] for f in scenario.friction))) for i in range(n)]
    tau = tuple(u_actual[i] + friction[i][1] for i in range(n))
    pddot = acceleration(plant, state.p, state.pdot, tau, scenario.plant)
    return PlantState(tuple(state.pdot), tuple(pddot), tuple(f[0] for f in friction))


def cost_rates(p_e: PerJoint, u: PerJoint, dtype) -> tuple[Array, Array, Array]:
    """Integrands of ISE, IAE and fuel: (||p_e||^2, sum |p_e,i|, ||u||^2), cast to the accumulator dtype."""
    return (sum(e ** 2 for e in p_e).astype(dtype), sum(jnp.abs(e) for e in p_e).astype(dtype),
            sum(v ** 2 for v in u).astype(dtype))


def controller_signals(plant: Plant, controller: Controller, state: PlantState, ctrl: ControllerState, ex: Exogenous,
                       gains: Gains, scenario: Scenario) -> tuple[ControllerOutput, ControllerState, Signals]:
    """Output of ``controller`` for the exogenous signals ``ex``, its state rates, and the recorded
    signals. The law may ask for the gravity G(p) of the scenario's own plant (PD + gravity compensation)."""
    n = plant.n_joints
    gravity = lambda: split(plant.gravity(jnp.stack(state.p), join(scenario.plant)))  # noqa: E731
    inputs = LawInputs(state.p, state.pdot, ex.pd, ex.pd_dot, ex.alpha, ex.alpha_dot, ex.b_low, gravity)
    out, rates = controller(inputs, ctrl, gains)
    u_actual = tuple(actual_torque(out.u[i], ex.B[i], ex.u_b[i]) for i in range(n))
    return out, rates, Signals(tuple(ex.pd[i] for i in range(n)), out.p_e, out.alpha, out.u, u_actual, out.x2)


def closed_loop_rates(plant: Plant, controller: Controller, x: LoopState, ex: Exogenous, gains: Gains,
                      scenario: Scenario) -> tuple[LoopState, Signals]:
    """dx/dt of the continuous-time closed loop at the state x and the exogenous signals ex, and the signals
    there; x, ex and the scenario in per-joint form (``joints.split``)."""
    out, ctrl_rates, signals = controller_signals(plant, controller, x.plant, x.ctrl, ex, gains, scenario)
    rates = LoopState(plant_rates(plant, x.plant, signals.u_actual, scenario), ctrl_rates,
                      cost_rates(out.p_e, out.u, x.costs[0].dtype))
    return rates, signals
