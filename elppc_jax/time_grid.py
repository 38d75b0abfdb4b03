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


def simpson_weights(k: Array, dt: float, grid: OnsetGrid, n_steps: int, dtype) -> Array:
    """Weight of node k in composite Simpson's rule over the grid's nodes 0..N: pairs of steps (0, 1, 2),
    (2, 3, 4), ..., each by Simpson's rule for unequal steps h0, h1 (they differ beside a moved onset node):
    (h0 + h1) / 6 * [(2 - h1 / h0) f0 + (h0 + h1)^2 / (h0 h1) f1 + (2 - h0 / h1) f2]; an odd last step by the
    trapezoid rule. Depends on k and the grid only, so a scan accumulates sum_k w_k f_k with one multiply-add
    per step (the weights of a block are computed at once, vectorised, with its time-only signals)."""
    h = lambda j: node_time(j + 1, dt, grid, dtype) - node_time(j, dt, grid, dtype)  # noqa: E731  (always > 0)
    paired = n_steps - n_steps % 2                       # the last node covered by Simpson pairs
    hm2, hm1, h0, hp1 = h(k - 2), h(k - 1), h(k), h(k + 1)
    as_middle = (hm1 + h0) ** 3 / (6 * hm1 * h0)
    as_end = jnp.where(k >= 2, (hm2 + hm1) / 6 * (2 - hm2 / hm1), 0.0)
    as_start = jnp.where(k <= paired - 2, (h0 + hp1) / 6 * (2 - hp1 / h0), 0.0)
    w = jnp.where(k % 2 == 0, as_end + as_start, as_middle)
    w = jnp.where((k < 0) | (k > paired), 0.0, w)
    if n_steps % 2:
        w = w + jnp.where((k == n_steps - 1) | (k == n_steps), 0.5 * h(jnp.asarray(n_steps - 1, k.dtype)), 0.0)
    return w.astype(dtype)
