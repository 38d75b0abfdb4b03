"""Euclidean norm with a finite gradient at 0 (double-where), for ||x2||, ||p'||, ||v|| in eqs. (28)-(29)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def safe_norm(x: Array) -> Array:
    """||x||, whose derivative at x = 0 is 0 instead of NaN."""
    sq = jnp.sum(x * x)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
