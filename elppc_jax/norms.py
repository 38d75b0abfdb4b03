"""Sums and norms over the (few) joints, written as unrolled adds (a reduction over a length-2 axis ends an XLA
fusion under vmap); and the Euclidean norm with a finite gradient at 0 (double-where), for ||x2||, ||p'||, ||v||
in eqs. (28)-(29).
"""

from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
from jax import Array

PerJoint = Sequence[Array]
"""A per-joint vector: an (n,) array or a tuple of n per-joint values (``joints``)."""


def joint_sum(x: PerJoint) -> Array:
    """sum_i x_i over the joints (the first axis of an array, or the entries of a tuple), as a chain of adds."""
    total = x[0]
    for i in range(1, len(x)):
        total = total + x[i]
    return total


def safe_norm(x: PerJoint) -> Array:
    """||x||, whose derivative at x = 0 is 0 instead of NaN."""
    sq = joint_sum([x[i] * x[i] for i in range(len(x))])
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
