"""elppc_jax.rk4_step: order of convergence against an exact solution, exactness on problems where classical RK4
is exact by construction, and pytree states / first-stage aux."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from elppc_jax import rk4_step


def _scalar_rhs(t, y):
    """y' = -y + sin t."""
    return -y + jnp.sin(t), None


def _exact(t):
    """Solution of y' = -y + sin t, y(0) = 1: y = 3/2 e^-t + (sin t - cos t) / 2."""
    return 1.5 * np.exp(-t) + 0.5 * (np.sin(t) - np.cos(t))


def _integrate(f, y0, t_end, n_steps):
    """RK4 path y(h), y(2h), ..., y(T)."""
    h = t_end / n_steps

    def body(y, k):
        y_new, _ = rk4_step(f, k * h, y, h)
        return y_new, y_new

    _, path = lax.scan(body, y0, jnp.arange(n_steps, dtype=jnp.float64))
    return np.asarray(path), h * np.arange(1, n_steps + 1)


def test_order_four_on_forced_linear_ode():
    """Max error over [0, 2] for five step sizes: the log-log slope is 4 (classical RK4). The sup norm is used
    because the leading error coefficient of this problem passes close to zero near t = 2, which makes the
    end-point error alone pre-asymptotic at these step sizes."""
    t_end = 2.0
    steps = np.array([10, 20, 40, 80, 160])
    errors = []
    for n in steps:
        path, t = _integrate(_scalar_rhs, jnp.float64(1.0), t_end, n)
        errors.append(np.max(np.abs(path - _exact(t))))
    errors = np.array(errors)
    slope = np.polyfit(np.log(t_end / steps), np.log(errors), 1)[0]
    assert 3.8 <= slope <= 4.2, (slope, errors)
    assert errors[-1] < 1e-9


def test_step_equals_fourth_order_taylor_polynomial_for_linear_system():
    """For x' = A x one RK4 step is exactly (I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24) x."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, 4))
    x0 = rng.normal(size=4)
    h = 0.3
    x1, _ = rk4_step(lambda t, x, A: (A @ x, None), 0.0, jnp.asarray(x0), h, jnp.asarray(A))
    hA = h * A
    P = np.eye(4) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    np.testing.assert_allclose(np.asarray(x1), P @ x0, rtol=1e-13, atol=1e-13)


def test_quadrature_of_cubic_in_time_is_exact():
    """x' = f(t) reduces RK4 to Simpson's rule, exact for cubics: checks the stage times t, t + h/2, t + h."""
    t0, h = 0.7, 0.4
    f = lambda t, x: (jnp.array([t ** 3 - 2 * t ** 2 + t - 5.0]), None)  # noqa: E731
    x1, _ = rk4_step(f, t0, jnp.zeros(1), h)
    F = lambda t: t ** 4 / 4 - 2 * t ** 3 / 3 + t ** 2 / 2 - 5 * t  # noqa: E731
    np.testing.assert_allclose(float(x1[0]), F(t0 + h) - F(t0), rtol=1e-14)


class Oscillator(NamedTuple):
    q: jax.Array
    v: jax.Array


def _osc_rhs(t, x: Oscillator, omega):
    """Harmonic oscillator on a NamedTuple state; aux is the energy and the time at which it was evaluated."""
    energy = 0.5 * (x.v ** 2 + omega ** 2 * x.q ** 2)
    return Oscillator(x.v, -omega ** 2 * x.q), (t, energy)


def test_pytree_state_matches_flat_state_and_returns_first_stage_aux():
    omega = jnp.float64(2.0)
    x0 = Oscillator(jnp.float64(1.0), jnp.float64(-0.5))
    t0, h = 0.25, 0.05
    x1, aux = rk4_step(_osc_rhs, t0, x0, h, omega)
    assert isinstance(x1, Oscillator)
    # same step on the flat state
    flat = lambda t, y, w: (jnp.stack([y[1], -w ** 2 * y[0]]), None)  # noqa: E731
    y1, _ = rk4_step(flat, t0, jnp.stack([x0.q, x0.v]), h, omega)
    np.testing.assert_allclose([float(x1.q), float(x1.v)], np.asarray(y1), rtol=0, atol=1e-15)
    # aux is that of the first stage: f evaluated at (t0, x0)
    t_aux, e_aux = aux
    assert float(t_aux) == t0
    np.testing.assert_allclose(float(e_aux), 0.5 * (0.25 + 4.0), rtol=1e-15)
    # and the step is accurate against the exact rotation
    q_exact = np.cos(2 * h) * 1.0 + np.sin(2 * h) * (-0.5) / 2
    v_exact = -2 * np.sin(2 * h) * 1.0 + np.cos(2 * h) * (-0.5)
    np.testing.assert_allclose([float(x1.q), float(x1.v)], [q_exact, v_exact], atol=1e-7)


def test_pytree_step_under_jit_and_scan_keeps_structure_and_dtype():
    """Nested pytree (tuple of NamedTuple and array) through jit + scan; float64 preserved."""
    omega = jnp.float64(1.0)

    def f(t, x, w):
        osc, clock = x
        rates, _ = _osc_rhs(t, osc, w)
        return (rates, jnp.ones_like(clock)), None

    @jax.jit
    def run(x0):
        def body(x, k):
            return rk4_step(f, k * 0.01, x, 0.01, omega)[0], None
        return lax.scan(body, x0, jnp.arange(100, dtype=jnp.float64))[0]

    (osc, clock) = run((Oscillator(jnp.float64(1.0), jnp.float64(0.0)), jnp.zeros(3)))
    assert osc.q.dtype == jnp.float64 and clock.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(clock), 1.0, atol=1e-13)
    np.testing.assert_allclose([float(osc.q), float(osc.v)], [np.cos(1.0), -np.sin(1.0)], atol=1e-10)


@pytest.mark.parametrize("h", [0.1, -0.1])
def test_backward_step_inverts_forward_step_to_fifth_order(h):
    """A step of -h after a step of h returns to the start up to O(h^5)."""
    x0 = jnp.float64(0.8)
    x1, _ = rk4_step(_scalar_rhs, 0.0, x0, h)
    x2, _ = rk4_step(_scalar_rhs, h, x1, -h)
    assert abs(float(x2 - x0)) < 10 * abs(h) ** 5
