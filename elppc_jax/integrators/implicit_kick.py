"""``ImplicitKick(dt)``: a fixed-step integrator of the continuous-time loop that is implicit in the control
torque, for the gains where the near-sign terms of eq. (28) make explicit RK4 chatter across x2 = 0 (or diverge).

One step of length h is the Richardson extrapolation 2 Phi_{h/2}(Phi_{h/2}(x)) - Phi_h(x) of a first-order
splitting Phi_h = kick(h/2) . bristle(h/2) . drift(h) . bristle(h/2) . kick(h/2) (applied right to left):

- kick(tau): p' alone moves. With p, v, theta, mu_hat, the fault regime and the non-control forces frozen,
  backward Euler on M (x2' ) = B u(x2) + r_d, u = u0 - (K + s(||x2||)) x2 (``ImplicitGain``; the near-sign terms
  of eq. 28 are in s): the n-dimensional equation (M + tau B (K + s(r))) x2+ = M x2 + tau r_d reduces to one
  scalar equation in r = ||x2+||, solved by Newton from the root of the linear part (which lies above it); the
  iterations carry no derivative and one final Newton step carries the implicit-function-theorem derivative.
  The torque it applies is u(x2+): the discrete law of implicit sliding-mode control, which does not chatter.
- bristle(tau): the LuGre state w (49) integrated exactly for p' frozen (w' is linear in w then), and its
  damping torque -chi1 w' applied as its exact impulse -chi1 (w+ - w) on p'.
- drift(h): p moves exactly (p' frozen), the TD (30), the adaptive laws (29) and the ISE/IAE integrals by the
  explicit midpoint rule with p' and w frozen. The fuel integral of a step is h ||(u_a + u_b) / 2||^2 over its two
  kick torques.

Phi_h is first order (backward Euler kicks); its leading error term is cancelled by the extrapolation, which is
second order and keeps backward Euler's damping of the stiff modes (the stability function of extrapolated
backward Euler vanishes at infinity), so the step stays free of numerical chatter. docs/numerics.md gives the
measured order, error and cost against RK4 and Kvaerno5. Trust metrics: the x2 sign-change fraction (on the x2
each first kick solves for) and the fuel gap, here the extrapolation's correction to the fuel integral.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax
from jax.ad_checkpoint import checkpoint_name

from ..closed_loop import Exogenous, LoopState, PlantState, controller_signals
from ..controllers import ControllerState, ImplicitGain
from ..friction import LuGreParams, stribeck
from ..metrics import observe_control
from ..norms import safe_norm
from ..plant import dynamics, solve
from ._fixed_step import FixedStep, accept
from .rk4 import axpy

NEWTON_ITERATIONS = 8
"""Newton iterations of the kick's scalar equation before the final differentiated one (docs/numerics.md)."""
KICK_ROOT = "kick_root"
"""The name of the kick's root before its differentiated Newton step: reverse mode stores it, so that the
backward pass's recomputation of a step skips the ``NEWTON_ITERATIONS`` (``ImplicitKick.saved_names``)."""


def phi1(z: Array) -> Array:
    """(exp(z) - 1) / z, 1 at z = 0 (finite value and gradient there)."""
    small = jnp.abs(z) < 1e-6
    safe = jnp.where(small, 1.0, z)
    return jnp.where(small, 1 + z / 2, jnp.expm1(safe) / safe)


class KickProblem(NamedTuple):
    """(M + tau B (K + s(r)) ) x = q with r = ||x||: rows of M + tau B K, the diagonal tau B, q, and s."""

    rows: tuple
    tau_b: tuple
    q: tuple
    gain: ImplicitGain

    def solution(self, s: Array) -> tuple[tuple, tuple]:
        """x(s) and the matrix rows it was solved with."""
        n = len(self.q)
        rows = tuple(tuple(self.rows[i][j] + (self.tau_b[i] * s if i == j else 0) for j in range(n))
                     for i in range(n))
        return solve(rows, self.q), rows

    def residual(self, r: Array) -> tuple[Array, Array]:
        """phi(r) = ||x(s(r))|| - r and phi'(r)."""
        x, rows = self.solution(self.gain.s(r))
        dx_ds = solve(rows, tuple(-self.tau_b[i] * x[i] for i in range(len(x))))
        norm = safe_norm(x)
        slope = sum(x[i] * dx_ds[i] for i in range(len(x))) / jnp.maximum(norm, jnp.finfo(norm.dtype).tiny)
        return norm - r, slope * self.gain.ds_dr(r) - 1


def _newton(problem: KickProblem, r: Array) -> Array:
    value, slope = problem.residual(r)
    return jnp.maximum(r - value / jnp.where(slope < 0, slope, -1.0), 0.0)


def solve_kick(problem: KickProblem) -> tuple[tuple, Array]:
    """x2+ and s(||x2+||): ``NEWTON_ITERATIONS`` steps from the linear root without derivatives, then one
    differentiated step (its derivative is the implicit-function-theorem one at the converged root)."""
    frozen = lax.stop_gradient(problem)
    r0 = safe_norm(frozen.solution(frozen.gain.scalar)[0])
    r = r0
    for _ in range(NEWTON_ITERATIONS):     # unrolled: a loop inside the time scan's body would not fuse
        r = _newton(frozen, r)
    r = _newton(problem, checkpoint_name(r, KICK_ROOT))
    s = problem.gain.s(r)
    return problem.solution(s)[0], s


class KickSignals(NamedTuple):
    """The torque a kick applied and the x2 it solved for (the metrics' node signals: smooth where the explicit
    evaluation of eq. (28) at the node is not, in the boundary layer of its near-sign terms)."""

    u: tuple
    x2: tuple


def kick(plant, controller, tau: Array, x: LoopState, ex: Exogenous, gains, scenario) -> tuple[tuple, KickSignals]:
    """Backward Euler of p' alone over tau (module docstring): (p'+, ``KickSignals``). Per-joint form."""
    n = plant.n_joints
    state = x.plant
    out, _, _ = controller_signals(plant, controller, state, x.ctrl, ex, gains, scenario)
    gain = controller.implicit_gain(out, x.ctrl, gains, ex.b_low)
    s_node = gain.s(safe_norm(out.x2))
    u0 = tuple(out.u[i] + (gain.linear[i] + s_node) * out.x2[i] for i in range(n))
    d = dynamics(plant, state.p, state.pdot, scenario.plant)
    f = scenario.friction
    r_d = tuple(ex.B[i] * u0[i] + ex.u_b[i] - f.chi0[i] * state.w[i] - f.chi2[i] * state.pdot[i] - d.bias[i]
                for i in range(n))
    q = tuple(sum(d.mass[i][j] * out.x2[j] for j in range(n)) + tau * r_d[i] for i in range(n))
    tau_b = tuple(tau * ex.B[i] for i in range(n))
    rows = tuple(tuple(d.mass[i][j] + (tau_b[i] * gain.linear[i] if i == j else 0) for j in range(n))
                 for i in range(n))
    x2_new, s = solve_kick(KickProblem(rows, tau_b, q, gain))
    u = tuple(u0[i] - (gain.linear[i] + s) * x2_new[i] for i in range(n))
    v = tuple(state.pdot[i] - out.x2[i] for i in range(n))
    return tuple(v[i] + x2_new[i] for i in range(n)), KickSignals(u, x2_new)


def bristle(plant, tau: Array, state: PlantState, scenario) -> PlantState:
    """LuGre w over tau exactly for p' frozen, w+ = w e^{-lambda tau} + p' tau phi1(-lambda tau) with
    lambda = chi0 |p'| / rho(p') (49), and the impulse -chi1 (w+ - w) of its damping torque on p'."""
    n = plant.n_joints
    w_new, impulse = [], []
    for i in range(n):
        f = LuGreParams(*(leaf[i] for leaf in scenario.friction))
        decay = -f.chi0 * jnp.abs(state.pdot[i]) / stribeck(state.pdot[i], f) * tau
        w_i = state.w[i] * jnp.exp(decay) + state.pdot[i] * tau * phi1(decay)
        w_new.append(w_i)
        impulse.append(-f.chi1 * (w_i - state.w[i]))
    mass = dynamics(plant, state.p, state.pdot, scenario.plant).mass
    dv = solve(mass, tuple(impulse))
    return PlantState(state.p, tuple(state.pdot[i] + dv[i] for i in range(n)), tuple(w_new))


class DriftState(NamedTuple):
    ctrl: ControllerState
    ise: Array
    iae: Array


def _drift_rates(plant, controller, y: DriftState, inputs: tuple[Exogenous, tuple], state: PlantState, gains,
                 scenario) -> tuple[DriftState, None]:
    """TD, adaptive-law and ISE/IAE rates at p = ``inputs[1]`` with p' and w of ``state`` frozen."""
    ex, p = inputs
    out, rates, _ = controller_signals(plant, controller, state._replace(p=p), y.ctrl, ex, gains, scenario)
    dtype = y.ise.dtype
    return DriftState(rates, sum(e ** 2 for e in out.p_e).astype(dtype),
                      sum(jnp.abs(e) for e in out.p_e).astype(dtype)), None


def split_step(plant, controller, h: Array, x: LoopState, inputs: tuple[Exogenous, Exogenous, Exogenous],
               gains, scenario) -> tuple[LoopState, KickSignals]:
    """Phi_h (module docstring), first order; the inputs at the step's start, midpoint and end."""
    ex0, ex_mid, ex1 = inputs
    n = plant.n_joints
    pdot_a, node = kick(plant, controller, h / 2, x, ex0, gains, scenario)
    state = bristle(plant, h / 2, x.plant._replace(pdot=pdot_a), scenario)
    p_at = lambda frac: tuple(state.p[i] + frac * h * state.pdot[i] for i in range(n))  # noqa: E731
    rates = partial(_drift_rates, plant, controller)
    y0 = DriftState(x.ctrl, x.costs[0], x.costs[1])
    k1, _ = rates(y0, (ex0, state.p), state, gains, scenario)          # explicit midpoint rule
    k2, _ = rates(axpy(y0, h / 2, k1), (ex_mid, p_at(0.5)), state, gains, scenario)
    y1 = axpy(y0, h, k2)
    state = bristle(plant, h / 2, state._replace(p=p_at(1.0)), scenario)
    x_mid = LoopState(state, y1.ctrl, x.costs)
    pdot_b, end = kick(plant, controller, h / 2, x_mid, ex1, gains, scenario)
    dtype = x.costs[0].dtype
    fuel = x.costs[2] + h.astype(dtype) * sum(((node.u[i] + end.u[i]) / 2).astype(dtype) ** 2 for i in range(n))
    return LoopState(state._replace(pdot=pdot_b), y1.ctrl, (y1.ise, y1.iae, fuel)), node


def extrapolated_step(plant, controller, x: LoopState, inputs: tuple[Exogenous, ...], gains,
                      scenario) -> tuple[LoopState, KickSignals, Array]:
    """2 Phi_{h/2}(Phi_{h/2}(x)) - Phi_h(x) from the inputs at 0, 1/4, 1/2, 3/4 and 1 of the step; the first
    kick's signals, and the fuel increment of the two half steps alone (for the fuel gap)."""
    e0, e1, e2, e3, e4 = inputs
    h = e4.t - e0.t
    full, node = split_step(plant, controller, h, x, (e0, e2, e4), gains, scenario)
    half, _ = split_step(plant, controller, h / 2, x, (e0, e1, e2), gains, scenario)
    half, _ = split_step(plant, controller, h / 2, half, (e2, e3, e4), gains, scenario)
    return jax.tree.map(lambda a, b: 2 * a - b, half, full), node, half.costs[2] - x.costs[2]


def _continuous_step(plant, controller, gains, scenario, carry, inputs: tuple[Exogenous, ...]):
    """One extrapolated step; the metrics see the first kick's torque and x2 at the start node, and the carry's
    ``fuel_nodes`` accumulates the half steps' own fuel: the fuel gap |fuel - fuel_nodes| / fuel is the size of
    the extrapolation's correction to the fuel integral, which measures how well the steps resolve u."""
    x, m = carry
    x_new, node, half_fuel = extrapolated_step(plant, controller, x, inputs, gains, scenario)
    m = observe_control(m, inputs[0].t, node.u, node.x2, scenario.faults.onset)
    m = m._replace(fuel_nodes=jnp.where(m.alive, m.fuel_nodes + half_fuel, m.fuel_nodes))
    return accept(m, x, x_new, inputs[-1], scenario.faults.onset), None


@dataclass(frozen=True)
class ImplicitKick(FixedStep):
    """Fixed-step integrator implicit in the control torque (module docstring), step ``dt`` seconds; second
    order, no numerical chattering. The default 1e-3 s: docs/numerics.md gives its error against Kvaerno5 on the
    paper's cases."""

    dt: float = 1e-3
    name: ClassVar[str] = "implicit-kick"
    option: ClassVar[str] = "implicit-kick"
    label: ClassVar[str] = "fixed-step implicit-kick"
    summary: ClassVar[str] = "fixed step, implicit in the torque: no chatter at stiff gains"
    trust_metrics: ClassVar[tuple[str, ...]] = ("x2_sign_change_fraction", "fuel_quadrature_gap")
    gap_threshold: ClassVar[float] = 0.05     # the extrapolation's fuel correction above which it is suspect
                                              # (its fuel error was <= 2.5 x the square of it, docs/numerics.md)
    gap_tolerance: ClassVar[float] = 0.05     # the rise of that correction the tuner accepts in a step
    fuel_gap_meaning: ClassVar[str] = "the extrapolation corrected the fuel integral"
    input_fractions: ClassVar[tuple[float, ...]] = (0.0, 0.25, 0.5, 0.75, 1.0)
    node_quadrature: ClassVar[bool] = False     # its fuel gap is the extrapolation's correction, not Simpson's
    checkpoint_each_step: ClassVar[bool] = True
    saved_names: ClassVar[tuple[str, ...]] = (KICK_ROOT,)

    def make_step(self, plant, controller, execution, gains, scenario, field):
        return partial(_continuous_step, plant, controller, gains, scenario)
