"""The closed-loop vector field of ``closed_loop`` in per-joint form: the fast path of the RK4 scan.

Every per-joint vector (p, p', w, z1, z2, mu_hat, the costs; the controller's v, x2, u) is a tuple of per-joint
values instead of an (n,) array, so that under vmap each is one (B,)-long row and nothing is ever stacked. Why:
XLA on CPU turns every ``jnp.stack`` of the vector form into a concatenate that its fused loops evaluate element
by element, choosing an operand each time; the vector form had 36 of them per RK4 step and they were most of its
cost (an RK4 step of this form is 2.4x faster at batch 256; bench/throughput.py reports the end-to-end ratio).

The paper's controller has one implementation, per joint (``controller.paper_law_per_joint``; its vector form
stacks its outputs); plant, friction and faults are the same per-joint pieces as the vector form (eqs. 2, 49 and
the plant's ``acceleration_per_joint``, which for the 2-link arm shares ``plant.two_link_terms`` with M, C, G).
tests/test_per_joint.py checks this field against ``closed_loop.closed_loop_rates`` to rounding on random states
for every controller and both plants. Laws and plants without a per-joint form are used through their vector
form (stacking there: correct, without the speed-up).
"""

from __future__ import annotations

import jax.numpy as jnp

from .closed_loop import Exogenous, LoopState, PlantState, Signals
from .controller import ControllerLaw
from .controllers import PER_JOINT_LAWS, controller_law
from .faults import actual_torque
from .friction import LuGreParams, lugre
from .gains import Gains
from .joints import join, split
from .norms import PerJoint
from .plant import Plant, acceleration
from .scenario import Scenario

__all__ = ["closed_loop_rates_per_joint", "join", "law_per_joint", "split"]


def _vector_law_per_joint(law: ControllerLaw):
    """A vector-form law used per joint: inputs stacked, outputs split (correct, without the speed-up)."""
    def per_joint(p, pdot, pd, pd_dot, alpha, alpha_dot, b_low, gravity, state, gains):
        vectors = (jnp.stack([v[i] for i in range(len(v))]) for v in (p, pdot, pd, pd_dot, alpha, alpha_dot))
        out, rates = law(*vectors, b_low, jnp.stack(gravity()), join(state), gains)
        return split(out), split(rates)
    return per_joint


def law_per_joint(name: str):
    """The per-joint form of the controller registered under ``name``: native where ``PER_JOINT_LAWS`` has one,
    else its vector form adapted."""
    return PER_JOINT_LAWS.get(name) or _vector_law_per_joint(controller_law(name))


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
