"""The closed-loop vector field of ``closed_loop`` in per-joint form: the fast path of the RK4 scan.

Every per-joint vector (p, p', w, z1, z2, mu_hat, the costs; the controller's v, x2, u) is a tuple of per-joint
values instead of an (n,) array, so that under vmap each is one (B,)-long row and nothing is ever stacked. Why:
XLA on CPU turns every ``jnp.stack`` of the vector form into a concatenate that its fused loops evaluate element
by element, choosing an operand each time; the vector form had 36 of them per RK4 step and they were most of its
cost (an RK4 step of this form is 2.4x faster at batch 256; bench/throughput.py reports the end-to-end ratio).

The arithmetic is the vector form's, in the same order, built from the same per-joint pieces (eqs. 2, 15, 28-30,
49 and the plant's ``acceleration_per_joint``); tests/test_per_joint.py checks it against ``closed_loop_rates``
to rounding on random states for every controller and plant. Laws and plants without a per-joint form are used
through their vector form (stacking there, correct but without the speed-up).
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from jax import Array

from .closed_loop import Exogenous, LoopState, PlantState, Signals
from .controller import ControllerLaw, ControllerOutput, ControllerState, adaptive_gains, paper_controller_law, \
    virtual_control
from .differentiator import td_rates
from .faults import actual_torque
from .friction import LuGreParams, lugre
from .gains import Gains
from .plant import Plant, acceleration
from .scenario import Scenario

PerJoint = Sequence[Array]


def split(tree):
    """Every array leaf with a leading axis as a tuple of its rows; 0-d leaves unchanged."""
    return jax.tree.map(lambda a: tuple(a[i] for i in range(a.shape[0])) if jnp.ndim(a) else a, tree)


def join(tree):
    """Inverse of ``split``: tuples of rows stacked back into arrays."""
    return jax.tree.map(lambda x: jnp.stack(x) if type(x) is tuple else x, tree, is_leaf=lambda x: type(x) is tuple)


def _norm(values: PerJoint) -> Array:
    """||x|| with a zero derivative at 0 (``norms.safe_norm``, over a tuple)."""
    sq = sum(v * v for v in values)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def paper_law_per_joint(p: PerJoint, pdot: PerJoint, pd: PerJoint, pd_dot: PerJoint, alpha: PerJoint,
                        alpha_dot: PerJoint, b_low: Array, gravity: Callable[[], PerJoint], state: ControllerState,
                        gains: Gains) -> tuple[ControllerOutput, ControllerState]:
    """``controller.paper_controller_law`` (eqs. 15, 28-30) per joint; ``gravity`` is not used."""
    n = len(p)
    p_e = tuple(p[i] - pd[i] for i in range(n))
    v = tuple(virtual_control(p_e[i], pd_dot[i], alpha[i], alpha_dot[i], gains.K1[i]) for i in range(n))
    x2 = tuple(pdot[i] - v[i] for i in range(n))
    theta = _norm(pdot) * _norm(v) + _norm(state.z2) + 1
    nx2 = _norm(x2)
    g1, g2 = adaptive_gains(theta, nx2, gains.sigma0)
    mu1, mu2 = state.mu_hat
    u = tuple(-gains.K2[i] * x2[i] - x2[i] / (4 * b_low) - mu1 * g1 * x2[i] - mu2 * g2 * x2[i] for i in range(n))
    drive = (g1 * nx2 ** 2, g2 * nx2 ** 2)
    td = [td_rates(state.z1[i], state.z2[i], v[i], gains.c0, gains.c1, gains.c2) for i in range(n)]
    rates = ControllerState(tuple(r[0] for r in td), tuple(r[1] for r in td),
                            tuple(-m + d for m, d in zip(state.mu_hat, drive)))
    return ControllerOutput(u, v, x2, tuple(alpha[i] for i in range(n)), p_e, theta, drive), rates


def _vector_law_per_joint(law: ControllerLaw):
    """A vector-form law used per joint: inputs stacked, outputs split (correct, without the speed-up)."""
    def per_joint(p, pdot, pd, pd_dot, alpha, alpha_dot, b_low, gravity, state, gains):
        out, rates = law(*(jnp.stack(tuple(v[i] for i in range(len(v)))) for v in (p, pdot, pd, pd_dot, alpha,
                                                                                   alpha_dot)),
                         b_low, jnp.stack(gravity()), join(state), gains)
        return split(out), split(rates)
    return per_joint


def law_per_joint(law: ControllerLaw):
    """The per-joint form of a vector-form ``ControllerLaw`` (native for the paper's law)."""
    return paper_law_per_joint if law is paper_controller_law else _vector_law_per_joint(law)


def _acceleration(plant: Plant, p: PerJoint, pdot: PerJoint, tau: PerJoint, params) -> PerJoint:
    if plant.acceleration_per_joint is not None:
        return plant.acceleration_per_joint(p, pdot, tau, params)
    return split(acceleration(plant, jnp.stack(p), jnp.stack(pdot), jnp.stack(tau), join(params)))


def closed_loop_rates_per_joint(plant: Plant, law_j, x: LoopState, ex: Exogenous, gains: Gains,
                                scenario: Scenario) -> tuple[LoopState, Signals]:
    """``closed_loop.closed_loop_rates`` with the state ``x``, the exogenous signals ``ex`` and the scenario in
    per-joint form (``split``; arrays indexed by joint work too); returns the rates and the signals in that form.
    ``law_j`` is a per-joint law (``law_per_joint``)."""
    n = plant.n_joints
    pl = x.plant
    gravity = lambda: split(plant.gravity(jnp.stack(pl.p), join(scenario.plant)))  # noqa: E731  (PD uses it)
    out, ctrl_rates = law_j(pl.p, pl.pdot, ex.pd, ex.pd_dot, ex.alpha, ex.alpha_dot, ex.b_low, gravity, x.ctrl,
                            gains)
    u_actual = tuple(actual_torque(out.u[i], ex.B[i], ex.u_b[i]) for i in range(n))
    friction = [lugre(pl.pdot[i], pl.w[i], LuGreParams(*(f[i] for f in scenario.friction))) for i in range(n)]
    tau = tuple(u_actual[i] + friction[i][1] for i in range(n))
    pddot = _acceleration(plant, pl.p, pl.pdot, tau, scenario.plant)
    dtype = x.costs[0].dtype
    costs = (sum(e ** 2 for e in out.p_e).astype(dtype), sum(jnp.abs(e) for e in out.p_e).astype(dtype),
             sum(u ** 2 for u in out.u).astype(dtype))
    rates = LoopState(PlantState(tuple(pl.pdot), tuple(pddot), tuple(f[0] for f in friction)), ctrl_rates, costs)
    pd = tuple(ex.pd[i] for i in range(n))
    return rates, Signals(pd, out.p_e, out.alpha, out.u, u_actual, out.x2)
