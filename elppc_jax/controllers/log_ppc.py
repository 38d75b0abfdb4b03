"""The log-transformation prescribed-performance controller of Bechlioulis and Rovithakis (2008), for the same
envelope alpha(t) of eq. (5), as a comparison baseline for the paper's BLF controller.

Prescribed performance by error transformation: the normalised error x1 = p_e / alpha (7) is mapped to the
unconstrained transformed error eps = T^{-1}(x1) = (1/2) ln((1 + x1) / (1 - x1)) (their symmetric case,
M_underline = M_bar = 1), which is finite exactly while |x1| < 1; keeping eps bounded keeps the error inside the
envelope. Their neural approximator is not reproduced: the unknown dynamics (M, C, G, friction, faults) are
dominated robustly by the gain on the velocity error, as in the later approximation-free designs of the same
authors. Backstepping on V = eps^2 / 2 + x2' M x2 / 2 (r = d eps / d x1 = 1 / (1 - x1^2)):

    eps' = (r / alpha) (p_e' - (alpha' / alpha) p_e)
    v    = p_d' + (alpha' / alpha) p_e - K1 alpha eps / r     (so that eps' = -K1 eps + (r / alpha) x2)
    u    = -K2 x2 - (r / alpha) eps                            (cancels the cross term of V')

with x2 = p' - v. The controller has no internal states: their rates are zero.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..envelope import normalised_error
from ..gains import Gains
from ._base import ControllerOutput, ControllerState, LawInputs, stateless_output


def transformed_error(x1: Array) -> tuple[Array, Array]:
    """eps = artanh(x1) and r = 1 / (1 - x1^2), evaluated only inside the envelope (double-where); outside,
    where the simulator has already stopped the scenario, both are 0 with finite gradients."""
    inside = jnp.abs(x1) < 1
    safe = jnp.where(inside, x1, 0.0)
    return jnp.where(inside, jnp.arctanh(safe), 0.0), jnp.where(inside, 1 / (1 - safe ** 2), 0.0)


def log_ppc_law(x: LawInputs, state: ControllerState, gains: Gains) -> tuple[ControllerOutput, ControllerState]:
    """u of the log-transformation PPC (module docstring), joint by joint; uses K1, K2 and the envelope of the
    gains."""
    p, pdot, pd, pd_dot, alpha, alpha_dot = x.p, x.pdot, x.pd, x.pd_dot, x.alpha, x.alpha_dot
    p_e, v, x2, u = [], [], [], []
    for i in range(len(p)):
        e = p[i] - pd[i]
        x1 = normalised_error(e, alpha[i])
        eps, r = transformed_error(x1)
        v_i = pd_dot[i] + alpha_dot[i] / alpha[i] * e - gains.K1[i] * alpha[i] * eps * (1 - x1 ** 2)  # 1/r = 1 - x1^2
        x2_i = pdot[i] - v_i
        p_e.append(e), v.append(v_i), x2.append(x2_i)
        u.append(-gains.K2[i] * x2_i - r / alpha[i] * eps)
    return stateless_output(u, v, x2, [alpha[i] for i in range(len(p))], p_e, state)
