"""Tuning objective: batch cost of tracking error, torque and chattering, subject to a requirement envelope.

Per scenario b, relative to the paper's gains (so every scenario and every term counts in the same units):
    c_b = w_e ISE_b / ISE0_b + w_u fuel_b / fuel0_b + w_tv TV_b / TV0_b.
Aggregated over the batch by the mean, CVaR at level beta (mean of the worst (1 - beta) share) or a smooth max.

Constraint: |p_e,i(t)| <= (1 - m) alpha_req,i(t) for all t, i, b, with alpha_req(t) = (a0 - a_inf) exp(-g t) +
a_inf. Handled by an interior-point log barrier on a soft-min of the margin g_{b,t,i} = 1 - |p_e| / ((1 - m)
alpha_req): loss = J - mu log(softmin g) (the paper's gains start strictly feasible). The soft-min
(-1/k logsumexp(-k g)) is below the true min, so the barrier is conservative; the hard margin (true min on the
output grid, plus the controller's own crossing flag) decides feasibility and is what is reported.

Fuel budget: the mean fuel over the set, relative to the initial gains', must stay <= fuel_cap. A quadratic
penalty fuel_penalty * max(0, ratio - (cap - fuel_slack))^2 aims a little inside the budget, and a step over the
cap is infeasible and rejected, so every accepted iterate respects it. The requirements (``tuning.requirements``:
settling, recovery, peak torque, torque variation, fuel, late envelope at the mean and quantiles, relative to the
initial gains or absolute) are constraints of the same form on their smooth statements over the set: a penalty
``requirements.penalty * max(0, value / bound - (1 - requirements.slack))^2`` each (penalties only: the start sits
on every relative bound at once, where a rejection rule stalls the tuner); the held-out sign-off decides. Why
these choices: docs/tuning.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import Array

from elppc_jax import Metrics, Trajectory

from .schema import NON_NEGATIVE, NUMBER, OPEN_UNIT, POSITIVE, STRING, Check, check_options, option
from .requirements import RequirementSettings, constraint_bounds, constraint_scenario_values, constraint_values, \
    cvar, surrogates

AGGREGATES = ("mean", "cvar", "smoothmax")
BUDGET_TOLERANCE = 1e-9   # the start re-simulated by another program may differ from the reference in the last bits


@dataclass(frozen=True)
class ObjectiveConfig:
    """Weights, aggregate, the requirement envelope, the fuel budget and the requirements. Defaults: the paper's
    envelope alpha0 = 4, alpha_inf = 0.1, gamma = 0.3 with margin m = 0.05; ISE, fuel and TV weighted 1, 0.3, 0.2
    relative to the initial gains; no hard fuel budget (``fuel_cap`` inf: the requirements hold fuel no worse than
    the initial gains' at the mean, q90 and q99; a finite cap adds the budget's rejection rule)."""

    w_ise: float = option(1.0, NUMBER, NON_NEGATIVE, help="weight of ISE (relative to the paper gains')")
    w_fuel: float = option(0.3, NUMBER, NON_NEGATIVE, help="weight of fuel (relative to the paper gains')")
    w_tv: float = option(0.2, NUMBER, NON_NEGATIVE,
                         help="weight of the torque total variation (relative to the paper gains')")
    aggregate: str = option("mean", STRING, choices=AGGREGATES, help="over the batch: mean, CVaR or smooth max")
    cvar_level: float = option(0.8, NUMBER, OPEN_UNIT, help="beta of CVaR: the mean of the worst (1 - beta) share")
    smoothmax_temperature: float = option(20.0, NUMBER, POSITIVE, help="temperature of the smooth max")
    requirement_alpha0: float = option(4.0, NUMBER, POSITIVE, "rad", help="required envelope at t = 0")
    requirement_alpha_inf: float = option(0.1, NUMBER, POSITIVE, "rad", help="required envelope as t -> infinity, "
                                          "< requirement_alpha0")
    requirement_gamma: float = option(0.3, NUMBER, POSITIVE, "1/s", help="rate of the required envelope")
    margin: float = option(0.05, NUMBER, Check(lambda x: 0 <= x < 1, "[0, 1)"), help="m: |p_e| <= (1 - m) alpha_req")
    barrier_weight: float = option(0.01, NUMBER, NON_NEGATIVE, help="mu of the log barrier on the soft-min margin")
    softmin_sharpness: float = option(200.0, NUMBER, POSITIVE, help="k of the soft-min of the margin")
    fuel_cap: float = option(float("inf"), NUMBER, Check(lambda x: x > 0, "> 0 (inf: no budget)"),
                             help="hard fuel budget, relative to the initial gains' mean fuel (default none: the "
                                  "requirements carry fuel)")
    fuel_penalty: float = option(1000.0, NUMBER, NON_NEGATIVE,
                                 help="weight of the quadratic penalty near the fuel budget")
    fuel_slack: float = option(0.02, NUMBER, NON_NEGATIVE, help="how far inside the budget the penalty starts")
    requirements: RequirementSettings = field(default_factory=RequirementSettings)

    def __post_init__(self):
        check_options(self, "objective")
        if not self.requirement_alpha_inf < self.requirement_alpha0:       # the one cross-field rule
            raise ValueError(f"objective.requirement_alpha_inf = {self.requirement_alpha_inf:g}: allowed range is "
                             f"< requirement_alpha0 = {self.requirement_alpha0:g}")


class CostScale(NamedTuple):
    """Per-scenario ISE, fuel, TV and requirement surrogates (B, M) at the reference (initial) gains."""

    ise: Array
    fuel: Array
    tv: Array
    requirements: Array


class Evaluation(NamedTuple):
    loss: Array
    cost: Array            # aggregate J
    ise: Array             # batch means
    fuel: Array
    tv: Array
    soft_margin: Array
    hard_margin: Array
    feasible: Array
    trust: Array           # (B, 2): x2 chatter fraction and fuel quadrature gap per scenario (RK4's trust)
    fuel_ratio: Array      # mean fuel / the reference gains' mean fuel on the same set
    requirements: Array    # (C,) each requirement constraint's value / its bound (<= 1: met), then
                           # each on_constraints metric's worst ratio over the constraint scenarios


def trust_metrics(metrics: Metrics) -> Array:
    """(B, 2): RK4's two trust metrics per scenario, x2 chatter fraction and fuel quadrature gap."""
    return jnp.stack([metrics.x2_sign_change_fraction, metrics.fuel_quadrature_gap], axis=-1)


def requirement_envelope(t: Array, obj: ObjectiveConfig) -> Array:
    return (obj.requirement_alpha0 - obj.requirement_alpha_inf) * jnp.exp(-obj.requirement_gamma * t) \
        + obj.requirement_alpha_inf


def requirement_bound(trajectory: Trajectory, obj: ObjectiveConfig) -> Array:
    """(B, T, n): the required bound (1 - m) alpha_req on |p_e| on the output grid."""
    return jnp.broadcast_to((1 - obj.margin) * requirement_envelope(trajectory.t, obj)[..., None],
                            trajectory.pe.shape)


def requirement_margins(trajectory: Trajectory, obj: ObjectiveConfig) -> Array:
    """g_{b,t,i} = 1 - |p_e| / ((1 - m) alpha_req) on the output grid; -1 where a run had ended (NaN)."""
    g = 1 - jnp.abs(trajectory.pe) / requirement_bound(trajectory, obj)
    return jnp.where(jnp.isfinite(g), g, -1.0)


def aggregate(costs: Array, obj: ObjectiveConfig) -> Array:
    if obj.aggregate == "mean":
        return jnp.mean(costs)
    if obj.aggregate == "cvar":
        return cvar(costs, obj.cvar_level)
    tau = obj.smoothmax_temperature
    return jax.nn.logsumexp(tau * costs) / tau - jnp.log(costs.shape[0]) / tau


class Summary(NamedTuple):
    """What ``combine`` needs of each scenario (leading axis B): a batch's evaluation is a function of these
    alone, so that per-scenario results computed anywhere (one device or several) combine to the same bits."""

    ise: Array
    fuel: Array
    tv: Array
    softmin_terms: Array   # logsumexp over the output grid and joints of -k g_{b,t,i} (k: softmin_sharpness)
    min_margin: Array      # min over the output grid and joints of g_{b,t,i}
    crossed: Array         # bool: the controller's barrier crossed or the run not finite
    trust: Array           # (B, 2): ``trust_metrics``
    requirements: Array    # (B, M): the requirement surrogates (``requirements.surrogates``)


def summarise(trajectory: Trajectory, metrics: Metrics, obj: ObjectiveConfig, onset: Array) -> Summary:
    """The per-scenario ``Summary`` of a batch simulation (trajectories recorded on the output grid); ``onset``
    (B,): each scenario's fault onset, s (inf: none)."""
    g = requirement_margins(trajectory, obj)
    flat = g.reshape(g.shape[0], -1)
    return Summary(metrics.ise, metrics.fuel, metrics.tv_total,
                   jax.nn.logsumexp(-obj.softmin_sharpness * flat, axis=1), jnp.min(flat, axis=1),
                   metrics.violated | ~metrics.finite, trust_metrics(metrics),
                   surrogates(trajectory, metrics, onset, requirement_bound(trajectory, obj), obj.requirements))


def _penalty(ratio: Array, weight: float, slack: float) -> Array:
    """The quadratic penalty of a budget: weight * max(0, ratio - (1 - slack))^2 summed (ratio: value / bound)."""
    return weight * jnp.sum(jnp.maximum(ratio - (1 - slack), 0.0) ** 2)


def combine(summary: Summary, scale: CostScale, obj: ObjectiveConfig, cost_count: Optional[int] = None) -> Evaluation:
    """Loss and its parts from the per-scenario summaries. With ``cost_count``, only the first ``cost_count``
    scenarios enter the cost, the fuel budget and the reported means; the rest are constraint scenarios: their
    requirement margin counts (the barrier and feasibility), and so do the metrics of
    ``requirements.on_constraints``, each no worse than at the initial gains on every one of them (one more
    penalised ratio each, after the requirement rows)."""
    n = cost_count
    ise, fuel, tv = summary.ise[:n], summary.fuel[:n], summary.tv[:n]
    costs = obj.w_ise * ise / scale.ise[:n] + obj.w_fuel * fuel / scale.fuel[:n] + obj.w_tv * tv / scale.tv[:n]
    J = aggregate(costs, obj)
    soft = -jax.nn.logsumexp(summary.softmin_terms) / obj.softmin_sharpness
    crossed = jnp.any(summary.crossed)
    hard = jnp.where(crossed, -1.0, jnp.min(summary.min_margin))
    inside = soft > 0
    barrier = -obj.barrier_weight * jnp.log(jnp.where(inside, soft, 1.0))
    fuel_ratio = jnp.mean(fuel) / jnp.mean(scale.fuel[:n])
    excess = fuel_ratio - obj.fuel_cap
    penalty = obj.fuel_penalty * jnp.maximum(excess + obj.fuel_slack, 0.0) ** 2
    req = obj.requirements
    ratios = constraint_values(summary.requirements[:n], scale.requirements[:n], req) / constraint_bounds(req)
    if n is not None and req.on_constraints:
        ratios = jnp.concatenate([ratios, constraint_scenario_values(summary.requirements[n:],
                                                                     scale.requirements[n:], req)])
    penalty = penalty + _penalty(ratios, req.penalty, req.slack)
    loss = jnp.where(inside & ~crossed, J + barrier + penalty, jnp.inf)
    within_budget = excess <= BUDGET_TOLERANCE
    return Evaluation(loss, J, jnp.mean(ise), jnp.mean(fuel), jnp.mean(tv), soft,
                      hard, (hard > 0) & ~crossed & within_budget, summary.trust, fuel_ratio, ratios)


def evaluate(trajectory: Trajectory, metrics: Metrics, scale: CostScale, obj: ObjectiveConfig, onset: Array,
             cost_count: Optional[int] = None) -> Evaluation:
    """Loss and its parts from a batch simulation: ``combine`` of its ``summarise``."""
    return combine(summarise(trajectory, metrics, obj, onset), scale, obj, cost_count)
