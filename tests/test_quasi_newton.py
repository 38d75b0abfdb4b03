"""The tuner's projected L-BFGS phase (tuning.quasi_newton): the BFGS update's analytic properties on quadratics,
the bound rule, the descent fallback, and the phase switch in a tuning run (with resume across it)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import elppc_jax as ej
from tuning.quasi_newton import FIRST_STEP, direction, held_coordinates, inverse_hessian, keep_pair
from tuning.tune import tune
from tuning.tune_settings import TuneConfig


def _quadratic(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ np.diag(np.geomspace(1.0, 100.0, n)) @ Q.T        # condition number 100
    return A, rng.normal(size=n)


def test_bfgs_secant_condition_and_positive_definite():
    """H built from curvature pairs of a quadratic (y = A s) satisfies the secant condition H y = s for the newest
    pair and is symmetric positive definite; with n conjugate pairs (A-orthogonal steps) it is A^-1 exactly
    (the hereditary property of BFGS, Nocedal and Wright, thm. 6.4)."""
    n = 5
    A, _ = _quadratic(n)
    rng = np.random.default_rng(1)
    pairs = ()
    for _ in range(3):
        s = rng.normal(size=n)
        pairs = keep_pair(pairs, s, A @ s)
    H = inverse_hessian(pairs)
    s, y = pairs[-1]
    np.testing.assert_allclose(H @ y, s, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(H, H.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(H) > 0)
    w, V = np.linalg.eigh(A)                   # eigenvectors: A-orthogonal steps
    pairs = ()
    for k in range(n):
        pairs = keep_pair(pairs, V[:, k], A @ V[:, k])
    np.testing.assert_allclose(inverse_hessian(pairs), np.linalg.inv(A), rtol=1e-9, atol=1e-12)


def test_exact_line_searches_minimise_a_quadratic():
    """Along the L-BFGS directions with exact line searches, a convex quadratic in 6 numbers (condition number
    100) is minimised to |g| < 1e-9 |g0| in a few times n steps; steepest descent needs hundreds."""
    n = 6
    A, b = _quadratic(n, seed=2)
    x, pairs, held = np.zeros(n), (), np.zeros(n, dtype=bool)
    g0 = A @ x - b
    for _ in range(3 * n):
        g = A @ x - b
        if np.linalg.norm(g) < 1e-9 * np.linalg.norm(g0):
            break
        d = direction(inverse_hessian(pairs), g, held)
        step = -(g @ d) / (d @ A @ d) * d
        pairs = keep_pair(pairs, step, A @ step)
        x = x + step
    assert np.linalg.norm(A @ x - b) < 1e-9 * np.linalg.norm(g0)


def test_bounds_hold_outward_coordinates_and_fallback_descends():
    lo, hi = np.zeros(3), np.ones(3)
    theta = np.array([0.0, 1.0, 0.5])
    grad = np.array([1.0, -1.0, 1.0])                    # pushes 0 below lo and 1 above hi
    assert held_coordinates(theta, grad, lo, hi).tolist() == [True, True, False]
    assert held_coordinates(theta, -grad, lo, hi).tolist() == [False, False, False]   # inward: free
    held = held_coordinates(theta, grad, lo, hi)
    indefinite = np.diag([1.0, 1.0, -1.0])               # -H g would be an ascent direction
    d = direction(indefinite, grad, held)
    assert d[0] == d[1] == 0 and d @ grad < 0 and np.isclose(np.linalg.norm(d), FIRST_STEP)
    assert np.array_equal(direction(None, grad, held), d)


def test_pairs_without_curvature_are_skipped_and_memory_is_bounded():
    s = np.array([1.0, 0.0])
    assert keep_pair((), s, -s) == ()                    # s.y < 0
    assert keep_pair((), s, np.array([0.0, 1.0])) == ()  # s.y = 0
    pairs = ()
    for k in range(5):
        pairs = keep_pair(pairs, s * (k + 1), s, memory=3)
    assert [float(p[0][0]) for p in pairs] == [3.0, 4.0, 5.0]


def _scenarios():
    return ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])


# tolerances 1: every iteration counts as stable, so Adam converges after one iteration, the L-BFGS phase follows
# and converges after one more
SWITCH = TuneConfig(sim=ej.SimConfig(horizon=0.5), iterations=3, tolerance=1.0, quasi_newton_tolerance=1.0,
                    patience=1)


def test_the_quasi_newton_phase_follows_adams_convergence():
    result = tune(SWITCH, _scenarios())
    assert [row["phase"] for row in result.history] == ["adam", "bfgs"]
    assert result.status == "converged"
    assert result.history[1]["loss"] < result.history[0]["loss"] and result.history[1]["feasible"]
    adam_only = tune(replace(SWITCH, quasi_newton=False), _scenarios())
    assert [row["phase"] for row in adam_only.history] == ["adam"] and adam_only.status == "converged"


def test_the_quasi_newton_phase_has_its_own_tolerance():
    """Adam converges at its tolerance; the L-BFGS phase, at tolerance 0, goes on to the iteration limit."""
    result = tune(replace(SWITCH, quasi_newton_tolerance=0.0), _scenarios())
    assert [row["phase"] for row in result.history] == ["adam", "bfgs", "bfgs"]
    assert result.status == "max_iterations"
    assert all(row["feasible"] for row in result.history)
    with pytest.raises(ValueError, match="tune.quasi_newton_tolerance = -1"):
        replace(SWITCH, quasi_newton_tolerance=-1.0)


@pytest.mark.slow   # 3 short tuning runs
def test_resume_across_the_phase_switch_equals_uninterrupted(tmp_path):
    """Killed just after the switch: the checkpoint carries the phase and the curvature pairs."""
    full = tune(SWITCH, _scenarios())
    ckpt = tmp_path / "checkpoint.npz"
    tune(replace(SWITCH, iterations=1), _scenarios(), checkpoint=ckpt)
    resumed = tune(SWITCH, _scenarios(), checkpoint=ckpt)
    assert [row["phase"] for row in resumed.history] == ["adam", "bfgs"]
    for name in ("K1", "K2", "gamma", "sigma0"):
        np.testing.assert_allclose(getattr(resumed.gains, name), getattr(full.gains, name), rtol=1e-12)
