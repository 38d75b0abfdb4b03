"""The recorded outputs of a run: ``Trajectory``, sampled on the output grid (t = 0, every sample interval, T)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array


class Trajectory(NamedTuple):
    """Decimated outputs; leading axis = samples (t = 0, every sample interval, and T). Angles in rad, velocities
    in rad/s, torques in N m; u is the commanded torque (eq. 28), u_actual = B u + u_b (eq. 2)."""

    t: Array
    p: Array
    pdot: Array
    pd: Array
    pe: Array
    alpha: Array
    u: Array
    u_actual: Array
    mu_hat: Array
    z1: Array
    z2: Array
    w: Array


ENDED_WITH_RUN = ("p", "pdot", "pe", "u", "u_actual", "mu_hat", "z1", "z2", "w")
"""The fields that are NaN after a run has ended (envelope crossed or diverged); t, p_d and alpha stay defined."""


def all_finite(tree) -> Array:
    """Whether every leaf of ``tree`` is finite everywhere."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(tree)]))


def snapshot(t: Array, x, s, alive: Array) -> Trajectory:
    """One output sample from the loop state ``x`` and the signals ``s`` (``closed_loop``, as (n,) arrays). Once
    the run has ended the closed-loop signals are NaN (the metrics say why and when)."""
    tr = Trajectory(t, x.plant.p, x.plant.pdot, s.pd, s.p_e, s.alpha, s.u, s.u_actual, x.ctrl.mu_hat,
                    x.ctrl.z1, x.ctrl.z2, x.plant.w)
    return tr._replace(**{f: jnp.where(alive, getattr(tr, f), jnp.nan) for f in ENDED_WITH_RUN})
