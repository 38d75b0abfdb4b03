"""``RK4(dt)``: classical fourth-order Runge-Kutta with a fixed step on the continuous-time loop (the paper's
analysis), the fast path. Its trust metrics: the x2 sign-change fraction and the fuel quadrature gap
(``metrics``); where they flag a scenario, check it with ``Kvaerno5``."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, Callable, ClassVar, Optional

import jax
from jax import Array

from ..metrics import observe_control
from ._fixed_step import FixedStep, StepInputs, accept, stage

VectorField = Callable[..., tuple[Any, Any]]


def axpy(x: Any, h: Array, k: Any) -> Any:
    """x + h k, leaf by leaf (pytrees of the same structure)."""
    return jax.tree.map(lambda a, b: a + h * b, x, k)


def rk4_step_inputs(f: VectorField, x: Any, h: Array, w_start: Any, w_mid: Any, w_end: Any,
                    *args: Any) -> tuple[Any, Any]:
    """One RK4 step of x' = f(x, w(t), *args)[0] over a step of length h, where the exogenous input w(t) (any
    pytree, e.g. signals that depend on time only) is given at the start, the midpoint and the end of the step.

    ``f`` returns (rates, aux); the aux of the first stage (the signals at the start) is returned with x(t + h).
    Precomputing w for many steps at once lets its transcendentals run vectorised, outside the vector field.
    """
    k1, aux = f(x, w_start, *args)
    k2, _ = f(axpy(x, h / 2, k1), w_mid, *args)
    k3, _ = f(axpy(x, h / 2, k2), w_mid, *args)
    k4, _ = f(axpy(x, h, k3), w_end, *args)
    x_new = jax.tree.map(lambda x0, a, b, c, d: x0 + h / 6 * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4)
    return x_new, aux


def rk4_step(f: VectorField, t: Array, x: Any, h: Array, *args: Any) -> tuple[Any, Any]:
    """One RK4 step of x' = f(t, x, *args)[0] from t to t + h; returns (x(t + h), aux of the first stage).

    ``f`` returns (rates, aux); aux at the first stage is the set of signals at (t, x), which the caller
    records without a further evaluation.
    """
    return rk4_step_inputs(lambda y, s, *a: f(s, y, *a), x, h, t, t + h / 2, t + h, *args)


def _continuous_step(rhs, gains, scenario, carry, step: tuple[StepInputs, object]):
    """One RK4 step with the vector field ``rhs`` (the state in per-joint form); ``step``: its inputs and the
    Simpson weight of its first node."""
    x, m = carry
    (start, mid, end), node_weight = step
    x_new, s = rk4_step_inputs(rhs, x, end.t - start.t, start, mid, end, gains, scenario)
    m = observe_control(m, start.t, s.u, s.x2, scenario.faults.onset, node_weight)
    return accept(m, x, x_new, end, scenario.faults.onset), None


@dataclass(frozen=True)
class RK4(FixedStep):
    """Fixed-step RK4 of the continuous-time closed loop, step ``dt`` seconds. The default 5e-4 s is safe on the
    paper's three cases (error ~1e-9 rad against Kvaerno5); 1e-3 is 0.04 rad off on paper-c (docs/numerics.md)."""

    dt: float = 5e-4
    name: ClassVar[str] = "rk4"
    option: ClassVar[str] = "rk4"
    label: ClassVar[str] = "fixed-step RK4"
    summary: ClassVar[str] = "fixed-step RK4, the fast path"
    trust_metrics: ClassVar[tuple[str, ...]] = ("x2_sign_change_fraction", "fuel_quadrature_gap")
    gap_threshold: ClassVar[float] = 1e-4    # fuel quadrature gap above which RK4 is suspect (<= 4e-5 at the
                                             # paper's gains on 200 scenarios, docs/numerics.md)
    gap_tolerance: ClassVar[float] = 1e-3    # the rise of the gap the tuner accepts in a step
    alternative: ClassVar[Optional[str]] = "implicit-kick"   # implicit in the torque: it does not chatter
    fuel_gap_meaning: ClassVar[str] = "RK4's fuel integral and Simpson's rule on the step nodes differ"

    def make_step(self, plant, controller, execution, gains, scenario, field):
        return partial(_continuous_step, stage(field, execution.checkpoint), gains, scenario)
