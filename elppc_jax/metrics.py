"""Per-scenario metrics, accumulated step by step inside the scan (nothing is stored per step).

Node quantities use every integration node (finer than the 0.01 s output grid): the envelope margin
min_{t,i} (1 - |p_e,i| / alpha_i), the first violation time, settling times, total variation and peak of u, and
the trust metrics of the fixed-step path: the fraction of steps at which some component of x2 changes sign for
the second step in a row (chatter across x2 = 0 under the near-sign terms of eq. 28; isolated zero crossings of
a physical transient are not counted), and the fuel quadrature gap (``quadrature_gap``). What they detect and
their thresholds: docs/numerics.md, "Trust metrics".
"""

from __future__ import annotations

from functools import reduce
from typing import NamedTuple, Optional

import jax.numpy as jnp
from jax import Array

from .norms import PerJoint

SETTLING_TOLERANCES = (0.05, 0.02)


class Metrics(NamedTuple):
    """One row per scenario. Times are seconds; inf means "never" (no violation, never settled)."""

    ise: Array                      # int ||p_e||^2 dt
    iae: Array                      # int sum_i |p_e,i| dt
    fuel: Array                     # int ||u||^2 dt (commanded torque, eq. 28)
    tv_fault_window: Array          # total variation of u on [t_f, t_f + 1]
    tv_after_window: Array          # total variation of u on [t_f + 1, T]
    tv_total: Array                 # total variation of u on [0, T]
    peak_u: Array                   # max_{t,i} |u_i|
    margin: Array                   # min_{t,i} (1 - |p_e,i| / alpha_i) while the run lasts; <= 0: envelope
                                    # crossed; -1 if a state turned non-finite; a law that ends at a
                                    # crossing: at least -1 (observe_state)
    violation_time: Array           # first time |p_e,i| >= alpha_i or a state turned non-finite
    settling_time_005: Array        # last time max_i |p_e,i| > 0.05 rad
    settling_time_002: Array        # same for 0.02 rad
    settling_pre_fault_005: Array   # last time before t_f that max_i |p_e,i| > 0.05
    recovery_time_005: Array        # (last time after t_f that max_i |p_e,i| > 0.05) - t_f, 0 if never
    x2_sign_change_fraction: Array  # trust metric of the fixed-step path (0 = trusted)
    fuel_quadrature_gap: Array      # second trust metric: |fuel - Simpson's rule of ||u||^2 on the nodes| / fuel
    finite: Array                   # every state stayed finite
    violated: Array                 # the envelope was crossed (at any node) or the run diverged


METRIC_NAMES = Metrics._fields
METRIC_UNITS = {"ise": "rad^2 s", "iae": "rad s", "fuel": "N^2 m^2 s", "tv_fault_window": "N m",
                "tv_after_window": "N m", "tv_total": "N m", "peak_u": "N m", "margin": "1", "violation_time": "s",
                "settling_time_005": "s", "settling_time_002": "s", "settling_pre_fault_005": "s",
                "recovery_time_005": "s", "x2_sign_change_fraction": "1", "fuel_quadrature_gap": "1",
                "finite": "true/false", "violated": "true/false"}
"""The unit of each metric (``Metrics``' fields; "1": dimensionless)."""


# The node observers below take per-joint vectors (an (n,) array or a tuple: ``joints``) and loop over the joints
# explicitly, so that the fast path's per-joint form is never stacked.


def _per_joint(values: PerJoint) -> tuple:
    return tuple(values[i] for i in range(len(values)))


def _max_abs(values: PerJoint) -> Array:
    return reduce(jnp.maximum, [jnp.abs(v) for v in _per_joint(values)])


class MetricsCarry(NamedTuple):
    alive: Array           # the run goes on (its state is integrated further)
    ends_at_crossing: Array  # the law is undefined outside the envelope (a barrier): a crossing ends the run
    crossed: Array         # the envelope was crossed at some node, or a state turned non-finite
    finite: Array
    violation_time: Array
    margin: Array
    peak_u: Array
    tv: tuple              # (fault window, after window, total)
    u_prev: tuple          # per joint
    x2_prev: tuple         # per joint
    flipped_prev: tuple    # per joint: x2_i changed sign at the previous node
    sign_changes: Array
    last_exceed: tuple     # last time above 0.05, above 0.02, above 0.05 before t_f
    last_exceed_post: Array
    fuel_nodes: Array      # sum_k w_k ||u(t_k)||^2, w_k the nodes' Simpson weights (float64, like the costs)


def node_margin(p_e: PerJoint, alpha: PerJoint) -> Array:
    """min_i (1 - |p_e,i| / alpha_i) at one node; -inf if non-finite."""
    m = reduce(jnp.minimum, [1 - jnp.abs(p_e[i]) / alpha[i] for i in range(len(p_e))])
    return jnp.where(jnp.isfinite(m), m, -jnp.inf)


def init_carry(t0: Array, p_e0: PerJoint, alpha0: PerJoint, u0: PerJoint, x2_0: PerJoint,
               onset: Array, cost_dtype=None, ends_at_crossing: bool = True) -> MetricsCarry:
    """The carry at the first node t0 = 0 (see ``observe_control`` for u0 and x2_0 given as zeros);
    ``cost_dtype``: that of the cost integrals (default the state's). ``ends_at_crossing``: the control law is
    undefined outside the envelope (the paper's and log-PPC's barriers), so the run ends at a crossing; else
    (PD) the run goes on and the margin is the minimum over the whole horizon (``controllers.ends_at_crossing``)."""
    dtype = p_e0[0].dtype
    wide = cost_dtype or dtype
    inf = jnp.asarray(jnp.inf, dtype)
    zero = jnp.zeros((), dtype)
    err = _max_abs(p_e0)
    exceed = (err > SETTLING_TOLERANCES[0], err > SETTLING_TOLERANCES[1], err > SETTLING_TOLERANCES[0])
    return MetricsCarry(
        alive=jnp.array(True), ends_at_crossing=jnp.array(ends_at_crossing), crossed=jnp.array(False),
        finite=jnp.array(True), violation_time=inf, margin=node_margin(p_e0, alpha0),
        peak_u=_max_abs(u0), tv=(zero, zero, zero), u_prev=_per_joint(u0), x2_prev=_per_joint(x2_0),
        flipped_prev=tuple(jnp.zeros(jnp.shape(x), bool) for x in _per_joint(x2_0)),
        sign_changes=zero, last_exceed=tuple(jnp.where(e, t0, zero) for e in exceed),
        last_exceed_post=jnp.where(t0 >= onset, t0, -inf), fuel_nodes=jnp.zeros((), wide))


def observe_control(m: MetricsCarry, t: Array, u: PerJoint, x2: PerJoint, onset: Array,
                    node_weight: Optional[Array] = None) -> MetricsCarry:
    """Fold the commanded torque and x2 at node t into the carry (only while the run is alive). At t = 0 there is
    no previous node: no total variation is added, whatever the carry's u_prev (``init_carry`` may start it at
    zero, with x2_prev = 0, which flags no sign change). ``node_weight``: the node's Simpson weight
    (``time_grid.simpson_weights``) for the fuel quadrature gap; None (adaptive and sampled-data paths, where the
    gap is not defined) adds nothing. After the run has ended the state is frozen and the gap is inf anyway, so
    the quadrature is not masked."""
    u, x2 = _per_joint(u), _per_joint(x2)
    du = jnp.where(t > 0, sum(jnp.abs(a - b) for a, b in zip(u, m.u_prev)), 0.0)
    window = ((t > onset) & (t <= onset + 1), t > onset + 1, jnp.array(True))
    flipped = tuple(a * b < 0 for a, b in zip(x2, m.x2_prev))
    chatter = reduce(jnp.logical_or, [a & b for a, b in zip(flipped, m.flipped_prev)])
    alive = m.alive
    keep = lambda new, old: tuple(jnp.where(alive, a, b) for a, b in zip(new, old))  # noqa: E731
    fuel_nodes = m.fuel_nodes
    if node_weight is not None:
        wide = fuel_nodes.dtype
        fuel_nodes = fuel_nodes + node_weight.astype(wide) * sum(a.astype(wide) ** 2 for a in u)
    return m._replace(
        fuel_nodes=fuel_nodes,
        peak_u=jnp.where(alive, jnp.maximum(m.peak_u, _max_abs(u)), m.peak_u),
        tv=tuple(jnp.where(alive & w, tv + du, tv) for w, tv in zip(window, m.tv)),
        u_prev=keep(u, m.u_prev), x2_prev=keep(x2, m.x2_prev), flipped_prev=keep(flipped, m.flipped_prev),
        sign_changes=m.sign_changes + jnp.where(alive & chatter, 1, 0).astype(m.sign_changes.dtype))


def observe_state(m: MetricsCarry, t: Array, p_e: PerJoint, alpha: PerJoint, state_finite: Array,
                  onset: Array) -> MetricsCarry:
    """Fold the tracking error at node t into the carry; a non-finite state ends the run, and so does a crossing
    if the law ends at one (``init_carry``); the first crossing sets the violation time. For such a law the
    margin at the crossing node is floored at -1, the value of a non-finite state: the node is the end of a step
    taken by a law undefined outside the envelope (its barrier's torque can throw the state anywhere, margins of
    -1e55 were seen with RK4 at dt 1e-3), so only its sign is meaningful, and an unfloored value differs between
    two compilations of the same run."""
    margin = jnp.where(state_finite, node_margin(p_e, alpha), -jnp.inf)
    margin = jnp.where(m.ends_at_crossing, jnp.maximum(margin, -1.0), margin)
    crossed = margin <= 0                                  # a non-finite state too (margin -inf)
    bad = ~state_finite | (crossed & m.ends_at_crossing)
    alive = m.alive
    err = _max_abs(p_e)
    exceed = (err > SETTLING_TOLERANCES[0], err > SETTLING_TOLERANCES[1],
              (err > SETTLING_TOLERANCES[0]) & (t < onset))
    return m._replace(
        alive=alive & ~bad, crossed=m.crossed | (alive & crossed), finite=m.finite & (~alive | state_finite),
        violation_time=jnp.where(alive & crossed & ~m.crossed, t, m.violation_time),
        margin=jnp.where(alive, jnp.minimum(m.margin, margin), m.margin),
        last_exceed=tuple(jnp.where(alive & e, t, last) for e, last in zip(exceed, m.last_exceed)),
        last_exceed_post=jnp.where(alive & (t >= onset) & (err > SETTLING_TOLERANCES[0]), t, m.last_exceed_post))


def finalize(m: MetricsCarry, costs: Array, final_error: Array, onset: Array, t_end: Array, n_steps: int,
             fuel_gap: bool = True) -> Metrics:
    """Metrics from the carry at T. A run that ended early, or whose error at T is above a tolerance, never settled.
    ``fuel_gap``: the carry's ``fuel_nodes`` holds a second fuel integral (RK4: Simpson's rule on the step nodes;
    ImplicitKick: its half steps' own fuel); without it (adaptive path, sampled-data mode, where u is held between
    samples) the fuel quadrature gap is not defined: 0."""
    dtype = m.margin.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    settled = [m.alive & (final_error <= tol) for tol in SETTLING_TOLERANCES]
    recovery = jnp.where(jnp.isfinite(onset), jnp.maximum(m.last_exceed_post - onset, 0.0), 0.0)
    settling_005 = jnp.where(settled[0], m.last_exceed[0], inf)
    # Before the onset: a run whose horizon ends first is judged at T like the overall settling time.
    pre_fault = jnp.where(m.alive | (m.violation_time > onset), m.last_exceed[2], inf)
    return Metrics(
        ise=costs[0], iae=costs[1], fuel=costs[2],
        tv_fault_window=m.tv[0], tv_after_window=m.tv[1], tv_total=m.tv[2], peak_u=m.peak_u,
        margin=jnp.where(jnp.isfinite(m.margin), m.margin, -1.0),
        violation_time=m.violation_time,
        settling_time_005=settling_005,
        settling_time_002=jnp.where(settled[1], m.last_exceed[1], inf),
        settling_pre_fault_005=jnp.where(onset >= t_end, settling_005, pre_fault),
        recovery_time_005=jnp.where(settled[0], recovery, inf).astype(dtype),
        x2_sign_change_fraction=m.sign_changes / n_steps,
        fuel_quadrature_gap=(quadrature_gap(costs[2], m.fuel_nodes, m.alive) if fuel_gap
                             else jnp.zeros_like(costs[2])),
        finite=m.finite, violated=m.crossed)


def quadrature_gap(fuel: Array, fuel_nodes: Array, alive: Array) -> Array:
    """|fuel - fuel_nodes| / fuel. For ImplicitKick, fuel_nodes is its half steps' own fuel (the gap is the
    extrapolation's correction). For RK4: its fuel integral (it uses u at the RK4 stages) against Simpson's rule
    on u at the step nodes. Where the steps resolve u both are accurate to O(dt^4); a gap means u at the intermediate
    stages differs from what the nodes say, i.e. a step near its stability limit, and RK4's state is then suspect
    too. inf for a run that ended early or is not finite."""
    gap = jnp.abs(fuel - fuel_nodes) / jnp.maximum(jnp.abs(fuel), jnp.finfo(fuel.dtype).tiny)
    return jnp.where(alive & jnp.isfinite(gap), gap, jnp.inf).astype(fuel.dtype)
