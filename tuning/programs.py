"""The tuner's jitted programs: loss, gradient and acceptance data of gains theta = log(x) on a scenario batch.

Each program is one module-level jitted function of arrays (theta, base gains, scenarios, cost scale) whose only
static argument is a hashable ``Problem`` (simulation, objective, tuned fields; plus the gradient mode), so that
new scenario sets or base gains of the same shapes never recompile. ``make_*`` bind a program to a run's data
(``Bound``: call it, or ``lower`` it, with theta alone).
"""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from elppc_jax import Execution, Gains, Scenario, SimConfig, simulate_batch
from elppc_jax.simulate import cast_tree

from .objective import CostScale, ObjectiveConfig, evaluate, requirement_margins, trust_metrics
from .parameters import ParameterSpec

if TYPE_CHECKING:
    from .tune import TuneConfig


class Problem(NamedTuple):
    """The settings a program is specialised on (hashable: its static argument). ``cost_count``: only the first
    that many scenarios count in the cost and the fuel budget, the rest are constraint scenarios (None: all
    count; ``objective.evaluate``)."""

    sim: SimConfig
    objective: ObjectiveConfig
    free: tuple[str, ...]
    cost_count: Optional[int] = None

    @classmethod
    def of(cls, config: TuneConfig, cost_count: Optional[int] = None) -> Problem:
        return cls(config.sim, config.objective, tuple(config.spec.free), cost_count)

    def gains(self, theta: jax.Array, base: Gains) -> Gains:
        """``ParameterSpec.unflatten`` (which needs only the tuned fields, not their bounds)."""
        return ParameterSpec(free=self.free).unflatten(theta, base)


class Bound(NamedTuple):
    """A program with its data and static settings bound: ``bound(theta)``, ``bound.lower(theta)``."""

    program: Callable
    data: tuple
    static: dict

    def __call__(self, theta):
        return self.program(theta, *self.data, **self.static)

    def lower(self, theta):
        return self.program.lower(theta, *self.data, **self.static)


@partial(jax.jit, static_argnames=("sim",))
def cost_scale(gains: Gains, scenarios: Scenario, sim: SimConfig) -> CostScale:
    """ISE, fuel and TV per scenario at ``gains`` (the normalisation of the objective)."""
    _, m = simulate_batch(cast_tree(gains, jnp.float64), cast_tree(scenarios, jnp.float64), config=sim)
    tiny = 1e-12
    return CostScale(jnp.maximum(m.ise, tiny), jnp.maximum(m.fuel, tiny), jnp.maximum(m.tv_total, tiny))


@partial(jax.jit, static_argnames=("problem", "mode"))
def value_and_grad_program(theta, base: Gains, scenarios: Scenario, scale: CostScale, problem: Problem, mode: str):
    """(gradient of the loss, Evaluation) at theta; jacfwd in "forward" mode, else reverse mode over checkpointed
    blocks."""
    execution = Execution(checkpoint=(mode == "reverse"))

    def loss(th):
        tr, m = simulate_batch(problem.gains(th, base), scenarios, config=problem.sim, execution=execution,
                               record=True)
        ev = evaluate(tr, m, scale, problem.objective, problem.cost_count)
        return ev.loss, ev

    differentiate = jax.jacfwd if mode == "forward" else jax.grad
    return differentiate(loss, has_aux=True)(theta)


@partial(jax.jit, static_argnames=("problem",))
def candidate_losses_program(thetas, base: Gains, scenarios: Scenario, scale: CostScale, problem: Problem):
    """Evaluation with a leading axis K of K candidates thetas (K, n), in one vmapped forward simulation."""
    def one(theta):
        tr, m = simulate_batch(problem.gains(theta, base), scenarios, config=problem.sim, record=True)
        return evaluate(tr, m, scale, problem.objective, problem.cost_count)

    return jax.vmap(one)(thetas)


@partial(jax.jit, static_argnames=("problem",))
def trust_probe_program(theta, base: Gains, scenarios: Scenario, problem: Problem):
    """(RK4's trust metrics (B, 2), requirement met (B,)) per scenario. "Requirement met": the hard requirement
    margin on the output grid is > 0 and the controller's barrier was never crossed (the training set's
    feasibility test, per scenario)."""
    tr, m = simulate_batch(problem.gains(theta, base), scenarios, config=problem.sim, record=True)
    margin = jnp.min(requirement_margins(tr, problem.objective), axis=(1, 2))
    return trust_metrics(m), (margin > 0) & ~m.violated & m.finite


def _data(base: Gains, scenarios: Scenario) -> tuple:
    return cast_tree(base, jnp.float64), cast_tree(scenarios, jnp.float64)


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
