"""LuGre joint friction, eq. (49), per joint; it enters the torque balance as tau_d."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class LuGreParams(NamedTuple):
    """chi0 stiffness, chi1 bristle damping, chi2 viscous, Fc Coulomb, Fs static, ps Stribeck velocity; (n,)."""

    chi0: Array
    chi1: Array
    chi2: Array
    Fc: Array
    Fs: Array
    ps: Array


def stribeck(pdot: Array, f: LuGreParams) -> Array:
    """rho(p') = Fc + (Fs - Fc) exp(-|p'| / ps), eq. (49) (the paper's first-power form)."""
    return f.Fc + (f.Fs - f.Fc) * jnp.exp(-jnp.abs(pdot) / f.ps)


def lugre(pdot: Array, w: Array, f: LuGreParams) -> tuple[Array, Array]:
    """Bristle rate w' and friction torque tau_d, eq. (49).

    w' = p' - chi0 |p'| w / rho(p'),  tau_d = -chi0 w - chi1 w' - chi2 p'.
    """
    w_dot = pdot - f.chi0 * jnp.abs(pdot) * w / stribeck(pdot, f)
    return w_dot, -f.chi0 * w - f.chi1 * w_dot - f.chi2 * pdot


def steady_state_friction(v: Array, f: LuGreParams) -> Array:
    """tau_d at constant velocity v (w' = 0): -(rho(v) sign(v) + chi2 v), the Stribeck curve."""
    return -(stribeck(v, f) * jnp.sign(v) + f.chi2 * v)
