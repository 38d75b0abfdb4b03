"""What every controller law shares: its state, its output and its signature (``ControllerLaw``).

Laws take and return every per-joint vector in per-joint form (a tuple of n per-joint values; (n,) arrays work
as inputs too, since laws index joints with ``x[i]`` and ``len(x)``): the closed loop carries its state that way
(``elppc_jax.closed_loop``), so that under vmap each joint's value is one (B,)-long row and nothing is stacked
inside the integration steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..norms import PerJoint


class ControllerState(NamedTuple):
    """TD states z1, z2 (per joint) and the adaptive estimates mu_hat = (mu1_hat, mu2_hat) of eq. (29)."""

    z1: Array
    z2: Array
    mu_hat: Array


class ControllerOutput(NamedTuple):
    """u (commanded torque, eq. 28) and the intermediate signals the metrics and plots need."""

    u: Array
    v: Array
    x2: Array
    alpha: Array
    p_e: Array
    theta: Array
    adaptive_input: Array   # (mu1, mu2) driving terms of eq. (29)


class LawInputs(NamedTuple):
    """What a law is given at one time, every per-joint vector in per-joint form: the joint angles and
    velocities, the reference and its rate, the envelope and its rate (eq. 5), the bound b_underline of the
    actuator effectiveness the controller is told, and ``gravity``, a function of no arguments returning the
    plant's G(p) per joint (evaluated only by laws that use it: PD + gravity compensation)."""

    p: PerJoint
    pdot: PerJoint
    pd: PerJoint
    pd_dot: PerJoint
    alpha: PerJoint
    alpha_dot: PerJoint
    b_low: Array
    gravity: Callable[[], PerJoint]


ControllerLaw = Callable[..., tuple[ControllerOutput, ControllerState]]
"""law(inputs: LawInputs, state: ControllerState, gains) -> (ControllerOutput, state rates)."""


def stateless_output(u, v, x2, alpha, p_e, state: ControllerState) -> tuple[ControllerOutput, ControllerState]:
    """The output of a law without internal states (the comparison baselines): its TD and adaptive states do
    not move (zero rates), theta = 1, no adaptive input."""
    zeros = lambda tree: jax.tree.map(jnp.zeros_like, tree)  # noqa: E731
    rates = ControllerState(zeros(state.z1), zeros(state.z2), zeros(state.mu_hat))
    return ControllerOutput(tuple(u), tuple(v), tuple(x2), tuple(alpha), tuple(p_e), jnp.ones_like(alpha[0]),
                            zeros(state.mu_hat)), rates


class ImplicitGain(NamedTuple):
    """The velocity feedback of a law's torque that the implicit-kick integrator treats implicitly: with p, v,
    theta, mu_hat frozen, u_i = u0_i - (linear_i + s(||x2||)) x2_i, where
    s(r) = scalar + near1 theta^2 / (theta r + sigma0) + near2 / (r + sigma0) (the near-sign terms of eq. 28)
    and u0 (the rest of the torque) does not depend on x2. Fields: ``linear`` per joint, the rest ()."""

    linear: tuple
    scalar: Array
    near1: Array
    theta: Array
    near2: Array
    sigma0: Array

    def s(self, r: Array) -> Array:
        """s(r) for r = ||x2|| >= 0."""
        return (self.scalar + self.near1 * self.theta ** 2 / (self.theta * r + self.sigma0)
                + self.near2 / (r + self.sigma0))

    def ds_dr(self, r: Array) -> Array:
        """s'(r) (<= 0 for non-negative coefficients)."""
        return (-self.near1 * self.theta ** 3 / (self.theta * r + self.sigma0) ** 2
                - self.near2 / (r + self.sigma0) ** 2)


def linear_gain(out: ControllerOutput, state: ControllerState, gains, b_low: Array) -> ImplicitGain:
    """The implicit part of a law whose velocity feedback is -K2 x2 (the comparison baselines): s = 0."""
    zero = jnp.zeros_like(out.theta)
    return ImplicitGain(tuple(gains.K2[i] + zero for i in range(len(out.x2))), zero, zero, zero + 1, zero, zero + 1)


ImplicitGainFn = Callable[[ControllerOutput, ControllerState, Any, Array], ImplicitGain]
"""(output, state, gains, b_underline) -> ImplicitGain."""


@dataclass(frozen=True)
class Controller:
    """A controller as the integrators take it: its ``law`` (called through the value: ``controller(inputs,
    state, gains)``), what the implicit-kick integrator solves for implicitly (``implicit_gain``), and whether a
    run ends where the error crosses the envelope (``ends_at_crossing``: laws with a barrier, undefined outside
    it; False for a law that stays defined there, whose run goes on to the horizon). Hashable: integrators
    specialise their programs on it."""

    name: str
    law: ControllerLaw
    implicit_gain: ImplicitGainFn = linear_gain
    ends_at_crossing: bool = True
    summary: str = ""

    def __call__(self, inputs: LawInputs, state: ControllerState, gains) -> tuple[ControllerOutput, ControllerState]:
        return self.law(inputs, state, gains)
