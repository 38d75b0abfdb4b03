"""The tuner's programs: loss, gradient and acceptance data of gains theta = log(x) on a scenario batch.

Every program runs in two parts: a jitted per-scenario part, dispatched on each device's share of the batch
(``elppc_jax.batching.DeviceShares``: the single-device program on every device, so each scenario's numbers are
bitwise those of a one-device run), and a jitted combine on the first device that forms the loss from the
per-scenario ``Summary`` in a fixed order (``objective.combine``). The gradient is combined the same way: per-scenario
Jacobians (forward mode) or per-scenario vector-Jacobian products (reverse mode) contracted with the loss's
derivative with respect to the summaries. So a run's iterates do not depend on how many devices it ran on. The
jitted parts are module-level functions of arrays whose only static argument is a hashable ``Problem``, so that
new scenario sets or base gains of the same shapes never recompile; ``make_*`` bind them to a run's data
(``Bound``: call it with theta alone).
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from elppc_jax import Execution, Gains, Scenario, SimConfig, simulate_batch
from elppc_jax.batching import DeviceShares, join_shares
from elppc_jax.simulate import cast_tree

from .objective import CostScale, Evaluation, ObjectiveConfig, Summary, combine, summarise
from .parameters import ParameterSpec
from .tune_settings import TuneConfig


ON_SHARE = Execution(spread=False)
"""A share of the batch runs on the device it was placed on (``DeviceShares``)."""
CHECKPOINTED_ON_SHARE = Execution(checkpoint=True, spread=False)
"""The same, over checkpointed blocks (reverse mode)."""
DIFFERENTIATED = ("ise", "fuel", "tv", "softmin_terms", "requirements")
"""The summary fields the loss depends on smoothly (the rest: hard margin, flags, trust)."""


COMBINE_ONLY = ("w_ise", "w_fuel", "w_tv", "aggregate", "cvar_level", "smoothmax_temperature", "barrier_weight",
                "fuel_cap", "fuel_penalty", "fuel_slack")
"""The ``ObjectiveConfig`` fields that ``objective.combine`` reads and ``objective.summarise`` does not
(tests/test_objective.py checks that summarise ignores them)."""



def simulated_objective(objective: ObjectiveConfig) -> ObjectiveConfig:
    """``objective`` with the fields that only ``combine`` reads (``COMBINE_ONLY``) at their defaults: the static
    argument of the simulation programs, so that those compiled for one fuel budget or weighting serve every
    other (a series of budgets tuned one after another compiles them once)."""
    defaults = ObjectiveConfig()
    return replace(objective, **{name: getattr(defaults, name) for name in COMBINE_ONLY})


class Problem(NamedTuple):
    """The settings a program is specialised on (hashable: its static argument). ``cost_count``: only the first
    that many scenarios count in the cost and the fuel budget, the rest are constraint scenarios (None: all
    count; ``objective.combine``)."""

    sim: SimConfig
    objective: ObjectiveConfig
    free: tuple[str, ...]
    cost_count: Optional[int] = None

    @classmethod
    def of(cls, config: TuneConfig, cost_count: Optional[int] = None) -> Problem:
        return cls(config.sim, config.objective, tuple(config.spec.free), cost_count)

    def simulated(self) -> Problem:
        """The problem as the simulation programs see it (``simulated_objective``)."""
        return self._replace(objective=simulated_objective(self.objective))

    def gains(self, theta: jax.Array, base: Gains) -> Gains:
        """``ParameterSpec.unflatten`` (which needs only the tuned fields, not their bounds)."""
        return ParameterSpec(free=self.free).unflatten(theta, base)


class Bound(NamedTuple):
    """A program with its data and static settings bound: ``bound(theta)``."""

    program: Callable
    data: tuple
    static: dict

    def __call__(self, theta):
        return self.program(theta, *self.data, **self.static)


def _summary(theta, base: Gains, scenarios: Scenario, problem: Problem,
             execution: Execution = ON_SHARE) -> Summary:
    """The per-scenario ``Summary`` of one share under the gains theta (log of the tuned fields) over ``base``."""
    tr, m = simulate_batch(problem.gains(theta, base), scenarios, config=problem.sim, execution=execution,
                           record=True)
    return summarise(tr, m, problem.objective, scenarios.faults.onset)


def _differentiated(summary: Summary) -> tuple:
    return tuple(getattr(summary, name) for name in DIFFERENTIATED)


@partial(jax.jit, static_argnames=("sim", "objective"))
def _scale_share(gains: Gains, scenarios: Scenario, sim: SimConfig, objective: ObjectiveConfig) -> CostScale:
    tr, m = simulate_batch(gains, scenarios, config=sim, execution=ON_SHARE, record=True)
    summary = summarise(tr, m, objective, scenarios.faults.onset)
    tiny = 1e-12
    return CostScale(jnp.maximum(m.ise, tiny), jnp.maximum(m.fuel, tiny), jnp.maximum(m.tv_total, tiny),
                     summary.requirements)


def cost_scale(gains: Gains, scenarios: Scenario, sim: SimConfig, objective: ObjectiveConfig) -> CostScale:
    """ISE, fuel, TV and the requirement surrogates per scenario at ``gains`` (the normalisation of the objective
    and the reference of the relative requirements)."""
    shares = DeviceShares.of(cast_tree(scenarios, jnp.float64))
    return shares.map(partial(_scale_share, sim=sim, objective=simulated_objective(objective)),
                      cast_tree(gains, jnp.float64))


@partial(jax.jit, static_argnames=("problem",))
def _jacobian_share(theta, base: Gains, scenarios: Scenario, problem: Problem) -> tuple[Summary, tuple]:
    """(Summary, the Jacobians (b, n) of its ``DIFFERENTIATED`` fields) on one share, forward mode."""
    def fields(th):
        summary = _summary(th, base, scenarios, problem)
        return _differentiated(summary), summary

    jacobians, summary = jax.jacfwd(fields, has_aux=True)(theta)
    return summary, jacobians


def _loss_cotangents(summary: Summary, scale: CostScale, problem: Problem) -> tuple[tuple, Evaluation]:
    """(the loss's derivative with respect to the ``DIFFERENTIATED`` fields of each scenario, Evaluation)."""
    def loss(values):
        ev = combine(summary._replace(**dict(zip(DIFFERENTIATED, values))), scale, problem.objective,
                     problem.cost_count)
        return ev.loss, ev

    return jax.grad(loss, has_aux=True)(_differentiated(summary))


@partial(jax.jit, static_argnames=("problem",))
def _combine_jacobians(summary: Summary, jacobians: tuple, scale: CostScale, problem: Problem):
    """(gradient of the loss, Evaluation): the loss's derivative with respect to the per-scenario summaries
    contracted with their Jacobians, field after field."""
    cotangents, ev = _loss_cotangents(summary, scale, problem)
    grad = sum(jnp.tensordot(c, j, axes=c.ndim) for c, j in zip(cotangents, jacobians))
    return grad, ev


@partial(jax.jit, static_argnames=("problem",))
def _per_scenario_share(thetas, base: Gains, scenarios: Scenario, problem: Problem) -> Summary:
    """The summary of each scenario b of a share under its own copy thetas[b] of theta (so that reverse mode gives
    per-scenario gradients, summed later in a fixed order), over checkpointed blocks."""
    def one(theta, scenario):
        batch = jax.tree.map(lambda x: x[None], scenario)
        summary = _summary(theta, base, batch, problem, CHECKPOINTED_ON_SHARE)
        return jax.tree.map(lambda x: x[0], summary)

    return jax.vmap(one)(thetas, scenarios)


_combine_cotangents = jax.jit(_loss_cotangents, static_argnames=("problem",))


@jax.jit
def _sum_rows(per_scenario):
    return jnp.sum(per_scenario, axis=0)


def value_and_grad_program(theta, shares: DeviceShares, base: Gains, scale: CostScale, problem: Problem,
                           mode: str) -> tuple[jax.Array, Evaluation]:
    """(gradient of the loss, Evaluation) at theta: forward mode (per-scenario Jacobians by jacfwd) or reverse
    mode (per-scenario vector-Jacobian products over checkpointed blocks), combined on the first device."""
    if mode == "forward":
        summary, jacobians = shares.map(partial(_jacobian_share, problem=problem.simulated()), theta, base)
        return _combine_jacobians(summary, jacobians, scale, problem)

    def forward(theta, base, share):
        thetas = jnp.broadcast_to(theta, (jax.tree.leaves(share)[0].shape[0],) + theta.shape)

        def fields(ths):
            summary = _per_scenario_share(ths, base, share, problem.simulated())
            return _differentiated(summary), summary

        _, pullback, summary = jax.vjp(fields, thetas, has_aux=True)
        return summary, pullback

    launched = shares.launch(forward, theta, base)
    summary = join_shares([s for s, _ in launched], shares.size)
    cotangents, ev = _combine_cotangents(summary, scale, problem)
    grads = [pullback(ct) for (_, pullback), ct in zip(launched, shares.split(cotangents))]
    return _sum_rows(join_shares([g for g, in grads], shares.size)), ev


@partial(jax.jit, static_argnames=("problem",))
def _candidates_share(thetas, base: Gains, scenarios: Scenario, problem: Problem) -> Summary:
    return jax.vmap(lambda theta: _summary(theta, base, scenarios, problem))(thetas)


@partial(jax.jit, static_argnames=("problem",))
def _combine_candidates(summaries: Summary, scale: CostScale, problem: Problem) -> Evaluation:
    return jax.vmap(lambda s: combine(s, scale, problem.objective, problem.cost_count))(summaries)


def candidate_losses_program(thetas, shares: DeviceShares, base: Gains, scale: CostScale,
                             problem: Problem) -> Evaluation:
    """Evaluation with a leading axis K of K candidates thetas (K, n), in one vmapped forward simulation per
    device."""
    summaries = shares.map(partial(_candidates_share, problem=problem.simulated()), thetas, base, axis=1)
    return _combine_candidates(summaries, scale, problem)


@partial(jax.jit, static_argnames=("problem",))
def _probe_share(theta, base: Gains, scenarios: Scenario, problem: Problem):
    summary = _summary(theta, base, scenarios, problem)
    return summary.trust, (summary.min_margin > 0) & ~summary.crossed


def trust_probe_program(theta, shares: DeviceShares, base: Gains, problem: Problem):
    """(RK4's trust metrics (B, 2), requirement met (B,)) per scenario. "Requirement met": the hard requirement
    margin on the output grid is > 0 and the controller's barrier was never crossed (the training set's
    feasibility test, per scenario)."""
    return shares.map(partial(_probe_share, problem=problem.simulated()), theta, base)


def _data(base: Gains, scenarios: Scenario) -> tuple:
    return DeviceShares.of(cast_tree(scenarios, jnp.float64)), cast_tree(base, jnp.float64)

def make_value_and_grad(config: TuneConfig, base: Gains, scenarios: Scenario, scale: CostScale, mode: str,
                        cost_count: Optional[int] = None) -> Bound:
    """theta -> (grad, Evaluation) (``value_and_grad_program``) for the chosen gradient mode."""
    return Bound(value_and_grad_program, (*_data(base, scenarios), scale),
                 dict(problem=Problem.of(config, cost_count), mode=mode))


def make_candidate_losses(config: TuneConfig, base: Gains, scenarios: Scenario, scale: CostScale,
                          cost_count: Optional[int] = None) -> Bound:
    """thetas (K, n) -> Evaluation with a leading axis K (``candidate_losses_program``): the line search's
    candidates."""
    return Bound(candidate_losses_program, (*_data(base, scenarios), scale),
                 dict(problem=Problem.of(config, cost_count)))


def make_trust_probe(config: TuneConfig, base: Gains, probe: Optional[Scenario]) -> Optional[Bound]:
    """theta -> (trust (B, 2), requirement met (B,)) on the probe set (``trust_probe_program``); None without
    one."""
    if probe is None:
        return None
    return Bound(trust_probe_program, _data(base, probe), dict(problem=Problem.of(config)))
