"""The fixed-step time grid, with one node moved onto the fault onset.

The fault switch at t_f is a discontinuity in time (eq. 50). RK4 across it loses its order, so the grid node
nearest to t_f is moved exactly onto it: node j* = round(t_f / dt) (clipped to 1..N-1) sits at t_f, and every step
k >= j* belongs to the faulted regime. The two steps beside the onset are between dt/2 and 3 dt/2 long (< 2 dt at
the ends); every other node stays at k dt. Onsets <= 0 are faulted from the start; onsets >= T (or inf) never
switch within the horizon.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class OnsetGrid(NamedTuple):
    """Per-scenario grid data: the moved node index j*, whether a node is moved, and t_f."""

    onset_node: Array
    moved: Array
    onset: Array


def onset_grid(onset: Array, dt: float, n_steps: int) -> OnsetGrid:
    inside = (onset > 0) & (onset < n_steps * dt)
    ratio = jnp.where(inside, onset / dt, 0.0)
    j = jnp.clip(jnp.round(ratio), 1, n_steps - 1).astype(jnp.int32)
    j = jnp.where(inside, j, jnp.where(onset <= 0, 0, n_steps + 1)).astype(jnp.int32)
    return OnsetGrid(j, inside, onset)


def node_time(k: Array, dt: float, grid: OnsetGrid, dtype) -> Array:
    """Time of node k: k dt, except node j* which is t_f."""
    nominal = k.astype(dtype) * jnp.asarray(dt, dtype)
    return jnp.where(grid.moved & (k == grid.onset_node), grid.onset.astype(dtype), nominal)


def is_faulted(k: Array, grid: OnsetGrid) -> Array:
    """Whether step k (from node k to k + 1), and node k, belong to the regime after the onset."""
    return k >= grid.onset_node
