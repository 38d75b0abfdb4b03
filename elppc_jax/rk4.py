"""Classical fourth-order Runge-Kutta step, generic over pytree states."""

from __future__ import annotations

from typing import Any, Callable

import jax
from jax import Array

VectorField = Callable[..., tuple[Any, Any]]


def _axpy(x: Any, h: Array, k: Any) -> Any:
    return jax.tree.map(lambda a, b: a + h * b, x, k)


def rk4_step(f: VectorField, t: Array, x: Any, h: Array, *args: Any) -> tuple[Any, Any]:
    """One RK4 step of x' = f(t, x, *args)[0] from t to t + h; returns (x(t + h), aux of the first stage).

    ``f`` returns (rates, aux); aux at the first stage is the set of signals at (t, x), which the caller
    records without a further evaluation.
    """
    k1, aux = f(t, x, *args)
    k2, _ = f(t + h / 2, _axpy(x, h / 2, k1), *args)
    k3, _ = f(t + h / 2, _axpy(x, h / 2, k2), *args)
    k4, _ = f(t + h, _axpy(x, h, k3), *args)
    x_new = jax.tree.map(lambda x0, a, b, c, d: x0 + h / 6 * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4)
    return x_new, aux
