"""What every controller law shares: its state, its output and its signature (``ControllerLaw``).

Laws take and return every per-joint vector in per-joint form (a tuple of n per-joint values; (n,) arrays work
as inputs too, since laws index joints with ``x[i]`` and ``len(x)``): the closed loop carries its state that way
(``elppc_jax.closed_loop``), so that under vmap each joint's value is one (B,)-long row and nothing is stacked
inside the integration steps.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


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


ControllerLaw = Callable[..., tuple[ControllerOutput, ControllerState]]
"""law(p, p', p_d, p_d', alpha, alpha', b_underline, gravity, state, gains) -> (ControllerOutput, state rates),
every per-joint vector in per-joint form; ``gravity`` is a function of no arguments returning the plant's G(p)
per joint (evaluated only by laws that use it: PD + gravity compensation)."""


def stateless_output(u, v, x2, alpha, p_e, state: ControllerState) -> tuple[ControllerOutput, ControllerState]:
    """The output of a law without internal states (the comparison baselines): its TD and adaptive states do
    not move (zero rates), theta = 1, no adaptive input."""
    zeros = lambda tree: jax.tree.map(jnp.zeros_like, tree)  # noqa: E731
    rates = ControllerState(zeros(state.z1), zeros(state.z2), zeros(state.mu_hat))
    return ControllerOutput(tuple(u), tuple(v), tuple(x2), tuple(alpha), tuple(p_e), jnp.ones_like(alpha[0]),
                            zeros(state.mu_hat)), rates
