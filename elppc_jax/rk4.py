"""Classical fourth-order Runge-Kutta step, generic over pytree states."""

from __future__ import annotations

from typing import Any, Callable

import jax
from jax import Array

VectorField = Callable[..., tuple[Any, Any]]


def _axpy(x: Any, h: Array, k: Any) -> Any:
    return jax.tree.map(lambda a, b: a + h * b, x, k)


def rk4_step_inputs(f: VectorField, x: Any, h: Array, w_start: Any, w_mid: Any, w_end: Any,
                    *args: Any) -> tuple[Any, Any]:
    """One RK4 step of x' = f(x, w(t), *args)[0] over a step of length h, where the exogenous input w(t) (any
    pytree, e.g. signals that depend on time only) is given at the start, the midpoint and the end of the step.

    ``f`` returns (rates, aux); the aux of the first stage (the signals at the start) is returned with x(t + h).
    Precomputing w for many steps at once lets its transcendentals run vectorised, outside the vector field.
    """
    k1, aux = f(x, w_start, *args)
    k2, _ = f(_axpy(x, h / 2, k1), w_mid, *args)
    k3, _ = f(_axpy(x, h / 2, k2), w_mid, *args)
    k4, _ = f(_axpy(x, h, k3), w_end, *args)
    x_new = jax.tree.map(lambda x0, a, b, c, d: x0 + h / 6 * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4)
    return x_new, aux


def rk4_step(f: VectorField, t: Array, x: Any, h: Array, *args: Any) -> tuple[Any, Any]:
    """One RK4 step of x' = f(t, x, *args)[0] from t to t + h; returns (x(t + h), aux of the first stage).

    ``f`` returns (rates, aux); aux at the first stage is the set of signals at (t, x), which the caller
    records without a further evaluation.
    """
    return rk4_step_inputs(lambda y, s, *a: f(s, y, *a), x, h, t, t + h / 2, t + h, *args)
