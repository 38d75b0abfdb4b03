"""Prescribed-performance envelope, eq. (5), and the normalised error, eq. (7)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def envelope(t: Array, alpha0: Array, alpha_inf: Array, gamma: Array) -> tuple[Array, Array]:
    """Envelope alpha_i(t) and its time derivative, eq. (5).

    alpha_i(t) = (alpha_{i,0} - alpha_{i,inf}) exp(-gamma_i t) + alpha_{i,inf}.
    """
    decay = (alpha0 - alpha_inf) * jnp.exp(-gamma * t)
    return decay + alpha_inf, -gamma * decay


def normalised_error(p_e: Array, alpha: Array) -> Array:
    """x_{1,i} = p_{e,i} / alpha_i, eq. (7); the constraint (6) is |x_{1,i}| < 1."""
    return p_e / alpha
