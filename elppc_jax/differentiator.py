"""Linear tracking differentiator, eq. (30): z1 follows v, z2 estimates v'."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
import jax.scipy.linalg


def td_rates(z1: Array, z2: Array, v: Array, c0: Array, c1: Array, c2: Array) -> tuple[Array, Array]:
    """z1' = z2,  z2' = -c0^2 (c1 (z1 - v) + c2 z2 / c0), eq. (30), per joint."""
    return z2, -c0 ** 2 * (c1 * (z1 - v) + c2 * z2 / c0)


def td_zoh_matrices(c0: Array, c1: Array, c2: Array, Ts: float) -> tuple[Array, Array]:
    """Exact zero-order-hold discretisation of eq. (30) over a period Ts with v held.

    Returns (Phi, Gamma) with [z1, z2](k+1) = Phi [z1, z2](k) + Gamma v(k), where A = [[0, 1], [-c0^2 c1, -c0 c2]],
    Phi = exp(A Ts) and Gamma = A^{-1} (Phi - I) [0, c0^2 c1]^T.
    """
    zero = jnp.zeros_like(c0)
    A = jnp.array([[zero, zero + 1.0], [-c0 ** 2 * c1, -c0 * c2]])
    Phi = jax.scipy.linalg.expm(A * Ts)
    b = jnp.array([zero, c0 ** 2 * c1])
    Gamma = jnp.linalg.solve(A, (Phi - jnp.eye(2, dtype=A.dtype)) @ b)
    return Phi, Gamma
