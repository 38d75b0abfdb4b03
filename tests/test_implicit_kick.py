"""The implicit-kick integrator against the independent NumPy model integrated by LSODA (tests/reference_model.py):
its error and order on the paper's cases, no numerical chattering at gains where RK4 is off, gradients that
match central differences there, float32, and its scalar kick equation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from elppc_jax.controllers import ImplicitGain
from elppc_jax.integrators.implicit_kick import KickProblem, solve_kick
from tests.reference_model import RefParams, solve_reference

HORIZON = 2.0      # the largest error is in the first 0.05 s (the initial torque spike), docs/numerics.md
CASES = ("paper-b", "paper-c")


PAPER = ej.paper_gains()
STIFF = PAPER._replace(K1=np.ones(2), gamma=np.ones(2))     # where the tuner goes and RK4 chatters


def _references(gains) -> np.ndarray:
    t = np.round(np.arange(0, HORIZON + 1e-9, 0.01), 10)
    return np.stack([solve_reference(RefParams(faults=True, tracking=(case == "paper-c"), K1=gains.K1,
                                               gamma=gains.gamma), t) for case in CASES])


def _run(gains, integrator, dtype="float64"):
    scen = ej.stack_scenarios([ej.paper_case(c) for c in CASES])
    return ej.simulate(gains, scen, ej.SimConfig(integrator=integrator, horizon=HORIZON, dtype=dtype))


@pytest.fixture(scope="module")
def paper_reference():
    return _references(PAPER)


@pytest.fixture(scope="module")
def stiff_reference():
    return _references(STIFF)


def _errors(result, ref):
    p_err = np.max(np.abs(np.asarray(result.trajectory.p) - ref[:, :, 0:2]), axis=(1, 2))
    fuel_err = np.abs(np.asarray(result.metrics.fuel) / ref[:, -1, 14] - 1)
    return p_err, fuel_err


def test_second_order_on_the_paper_cases(paper_reference):
    """At dt 1e-3 within 2.5e-5 rad and 2e-4 in fuel of LSODA (measured 1.0e-5 / 2.1e-5 rad, 1.1e-4 / 1.2e-4);
    halving dt divides the error by >= 3.3 (order >= 1.7)."""
    coarse = _errors(_run(PAPER, ej.ImplicitKick(1e-3)), paper_reference)
    fine = _errors(_run(PAPER, ej.ImplicitKick(5e-4)), paper_reference)
    assert np.all(coarse[0] < 2.5e-5) and np.all(coarse[1] < 2e-4)
    assert np.all(coarse[0] / fine[0] > 3.3) and np.all(coarse[1] / fine[1] > 3.3)


def test_no_chatter_where_rk4_is_off(stiff_reference):
    """At K1 = gamma = 1 RK4 at its default dt is > 5 % off LSODA in fuel (chatter across x2 = 0); the
    implicit kick at 2 x RK4's step is within 1e-3 relative and 1e-4 rad (measured 6e-4, 5e-5), and never flags
    chatter."""
    gains = STIFF
    rk4 = _errors(_run(gains, ej.RK4()), stiff_reference)
    kick = _run(gains, ej.ImplicitKick(1e-3))
    p_err, fuel_err = _errors(kick, stiff_reference)
    assert np.max(rk4[1]) > 0.05
    assert np.all(p_err < 1e-4) and np.all(fuel_err < 1e-3), (p_err, fuel_err)
    assert np.all(np.asarray(kick.metrics.x2_sign_change_fraction) == 0)
    assert not np.any(np.asarray(kick.metrics.violated))


def _stiff_loss(checkpoint: bool = False):
    """ISE + 1e-6 fuel over the first 0.1 s of paper-c (the torque spike) at K1 = gamma = scale, jitted."""
    scen = ej.stack_scenarios([ej.paper_case("paper-c")])
    config = ej.SimConfig(integrator=ej.ImplicitKick(1e-3), horizon=0.1)

    def loss(scale):
        gains = PAPER._replace(K1=jnp.full(2, scale), gamma=jnp.full(2, scale))
        _, m = ej.simulate_batch(gains, scen, config=config, execution=ej.Execution(checkpoint=checkpoint))
        return m.ise[0] + 1e-6 * m.fuel[0]

    return loss


@pytest.mark.slow
def test_gradient_matches_central_differences_at_stiff_gains():
    """d loss / d scale along K1 = gamma = scale at (1, 1) by forward mode equals the central difference at
    h = 1e-4 to 1e-5 relative: the loss is smooth there (RK4's is not, bench/roughness.py)."""
    loss = _stiff_loss()
    h = 1e-4
    value = jax.jit(loss)
    central = (value(1.0 + h) - value(1.0 - h)) / (2 * h)
    np.testing.assert_allclose(float(jax.jit(jax.jacfwd(loss))(1.0)), float(central), rtol=1e-5)


@pytest.mark.slow
def test_reverse_mode_equals_forward_mode():
    """Checkpointed reverse mode gives forward mode's derivative (its compilation takes minutes: slow)."""
    forward = jax.jit(jax.jacfwd(_stiff_loss()))(1.0)
    reverse = jax.jit(jax.grad(_stiff_loss(checkpoint=True)))(1.0)
    np.testing.assert_allclose(float(reverse), float(forward), rtol=1e-9)


def test_float32_within_its_precision(paper_reference):
    """float32 at dt 1e-3 stays within 1e-3 rad of LSODA on the paper cases, finite and inside the envelope."""
    result = _run(PAPER, ej.ImplicitKick(1e-3), dtype="float32")
    p_err, fuel_err = _errors(result, paper_reference)
    assert np.all(p_err < 1e-3) and np.all(fuel_err < 1e-3), (p_err, fuel_err)
    assert np.all(np.asarray(result.metrics.finite)) and not np.any(np.asarray(result.metrics.violated))


@pytest.mark.parametrize("q_scale", [1e-8, 1e-4, 1.0, 1e2])
def test_kick_equation_solved(q_scale):
    """x2+ solves (M + tau B (K + s(||x2+||))) x2+ = q to 1e-10 relative, from deep inside the boundary layer of
    the near-sign terms (||q|| << sigma0) to far outside it, with an unequal fault B."""
    rng = np.random.default_rng(0)
    m = np.array([[2.3, 0.9], [0.9, 0.96]])
    tau, B, K = 5e-4, np.array([0.3, 0.2]), np.array([40.0, 60.0])
    gain = ImplicitGain((K[0], K[1]), jnp.float64(2.5), jnp.float64(1.3), jnp.float64(80.0), jnp.float64(0.7),
                        jnp.float64(1e-3))
    for _ in range(5):
        q = q_scale * rng.normal(size=2)
        rows = tuple(tuple(m[i, j] + (tau * B[i] * K[i] if i == j else 0.0) for j in range(2)) for i in range(2))
        x, s = solve_kick(KickProblem(rows, (tau * B[0], tau * B[1]), (q[0], q[1]), gain))
        x = np.array([float(x[0]), float(x[1])])
        r = np.linalg.norm(x)
        A = m + tau * np.diag(B * (K + float(gain.s(r))))
        np.testing.assert_allclose(A @ x, q, rtol=1e-10, atol=1e-14 * q_scale)
