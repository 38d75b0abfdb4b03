"""The paper's adaptive fault-tolerant BLF controller: virtual control (15), control law (28), adaptive laws (29),
with theta built from the tracking-differentiator output z2 in place of v' (eq. 30)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from ..differentiator import td_rates
from ..envelope import normalised_error
from ..gains import Gains
from ..norms import safe_norm
from ._base import ControllerOutput, ControllerState, LawInputs, ImplicitGain


def barrier_factor(x1: Array) -> Array:
    """1 / (1 - x1^2)^2, guarded: it is only evaluated inside the envelope (|x1| < 1). Outside, the simulator
    has already stopped the scenario; the guard keeps values and gradients finite (double-where)."""
    inside = jnp.abs(x1) < 1
    gap = 1 - jnp.where(inside, x1, 0.0) ** 2
    return jnp.where(inside, 1 / gap ** 2, 0.0)


def virtual_control(p_e: Array, pd_dot: Array, alpha: Array, alpha_dot: Array, K1: Array) -> Array:
    """v_i = -K1_i p_e,i + p_d,i' + (alpha_i'/alpha_i) p_e,i - 2 x1_i / ((1 - x1_i^2)^2 alpha_i), eq. (15)."""
    x1 = normalised_error(p_e, alpha)
    return -K1 * p_e + pd_dot + alpha_dot / alpha * p_e - 2 * x1 * barrier_factor(x1) / alpha


def adaptive_gains(theta: Array, nx2: Array, sigma0: Array) -> tuple[Array, Array]:
    """The gains of the two near-sign terms of eq. (28): theta^2 / (theta ||x2|| + sigma0) and 1 / (||x2|| + sigma0)."""
    return theta ** 2 / (theta * nx2 + sigma0), 1 / (nx2 + sigma0)


def adaptive_rates(mu_hat: Array, adaptive_input: Array) -> Array:
    """mu_hat' = -mu_hat + (theta^2 ||x2||^2/(theta ||x2|| + sigma0), ||x2||^2/(||x2|| + sigma0)), eq. (29)."""
    return -mu_hat + adaptive_input


def paper_law(x: LawInputs, state: ControllerState, gains: Gains) -> tuple[ControllerOutput, ControllerState]:
    """Eqs. (15), (28)-(30) given the envelope alpha, alpha' of eq. (5) at the current time, with every per-joint
    vector given and returned per joint (``ControllerLaw``).

    u_i = -K2_i x2_i - x2_i/(4 b) - mu1 theta^2 x2_i/(theta ||x2|| + sigma0) - mu2 x2_i/(||x2|| + sigma0) (28),
    with theta = ||p'|| ||v|| + ||z2|| + 1 and the TD output z2 standing in for v' (section III-A); the driving
    terms of (29) are (theta^2 ||x2||^2/(theta ||x2|| + sigma0), ||x2||^2/(||x2|| + sigma0)). ``gravity`` (the
    model's G(p), in the common signature ``ControllerLaw``) is not used.
    """
    p, pdot, pd, pd_dot, alpha, alpha_dot, b_low = x.p, x.pdot, x.pd, x.pd_dot, x.alpha, x.alpha_dot, x.b_low
    n = len(p)
    p_e = tuple(p[i] - pd[i] for i in range(n))
    v = tuple(virtual_control(p_e[i], pd_dot[i], alpha[i], alpha_dot[i], gains.K1[i]) for i in range(n))
    x2 = tuple(pdot[i] - v[i] for i in range(n))                              # eq. (12)
    theta = safe_norm(pdot) * safe_norm(v) + safe_norm(state.z2) + 1
    nx2 = safe_norm(x2)
    g1, g2 = adaptive_gains(theta, nx2, gains.sigma0)
    mu1, mu2 = state.mu_hat[0], state.mu_hat[1]
    u = tuple(-gains.K2[i] * x2[i] - x2[i] / (4 * b_low) - mu1 * g1 * x2[i] - mu2 * g2 * x2[i] for i in range(n))
    drive = (g1 * nx2 ** 2, g2 * nx2 ** 2)
    td = [td_rates(state.z1[i], state.z2[i], v[i], gains.c0, gains.c1, gains.c2) for i in range(n)]
    rates = ControllerState(tuple(r[0] for r in td), tuple(r[1] for r in td),
                            tuple(adaptive_rates(state.mu_hat[k], drive[k]) for k in range(2)))
    return ControllerOutput(u, v, x2, tuple(alpha[i] for i in range(n)), p_e, theta, drive), rates


def paper_implicit_gain(out: ControllerOutput, state: ControllerState, gains: Gains, b_low: Array) -> ImplicitGain:
    """The whole of eq. (28) is velocity feedback: u0 = 0, linear K2, s(r) = 1/(4 b) + mu1 theta^2 /
    (theta r + sigma0) + mu2 / (r + sigma0) at the law's theta and mu_hat (``ImplicitGain``)."""
    n = len(out.x2)
    return ImplicitGain(tuple(gains.K2[i] + 0 * out.theta for i in range(n)), 1 / (4 * b_low) + 0 * out.theta,
                        state.mu_hat[0], out.theta, state.mu_hat[1], gains.sigma0)
