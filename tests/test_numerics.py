"""Agreement of the simulator with an independent stiff integration (tests/reference_model.py, scipy LSODA at
rtol 1e-10, restarted at the fault onset), and the numerical claims of the README."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from tests.reference_model import RefParams, solve_reference

CASE_FLAGS = {"paper-a": (False, False), "paper-b": (True, False), "paper-c": (True, True)}


def _reference(case: str, t: np.ndarray, **overrides) -> np.ndarray:
    faults, tracking = CASE_FLAGS[case]
    return solve_reference(RefParams(faults=faults, tracking=tracking, **overrides), t)


@pytest.fixture(scope="module")
def paper_run():
    scen = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    return ej.simulate(ej.paper_gains(), scen, ej.SimConfig())


@pytest.fixture(scope="module")
def references(paper_run):
    t = np.asarray(paper_run.trajectory.t[0])
    return {case: _reference(case, t) for case in ej.PAPER_CASES}


@pytest.mark.parametrize("index,case", list(enumerate(ej.PAPER_CASES)))
def test_default_dt_matches_stiff_reference(paper_run, references, index, case):
    """At the default dt, p agrees with LSODA to <= 1e-6 rad over 20 s, costs to 1e-6 relative, and the
    envelope holds."""
    ref = references[case]
    tr, m = paper_run.trajectory, paper_run.metrics
    assert np.max(np.abs(np.asarray(tr.p[index]) - ref[:, 0:2])) <= 1e-6
    assert np.max(np.abs(np.asarray(tr.pdot[index]) - ref[:, 2:4])) <= 1e-5
    np.testing.assert_allclose(float(m.ise[index]), ref[-1, 12], rtol=1e-6)
    np.testing.assert_allclose(float(m.fuel[index]), ref[-1, 14], rtol=1e-6)
    assert float(m.margin[index]) > 0 and not bool(m.violated[index]) and bool(m.finite[index])
    assert float(m.x2_sign_change_fraction[index]) == 0.0
    assert float(m.fuel_quadrature_gap[index]) < 1e-6        # measured 2e-7, 7e-8, 7e-8


@pytest.mark.slow
def test_fuel_quadrature_gap_flags_what_the_chatter_metric_misses():
    """A held-out scenario of the default tuning set at gains the tuner reached: x2 never chatters, yet RK4's
    fuel at the default dt is > 1 % off its own value at dt / 5 (5 % off Kvaerno5's, measured); the fuel
    quadrature gap flags it (> 1e-3, against < 1e-6 on the paper's cases)."""
    from tuning.sampling import ScenarioDistribution, sample_scenarios

    gains = ej.paper_gains()._replace(K1=np.array([0.34588, 0.1706]), K2=np.array([33.6833, 31.04086]),
                                      gamma=np.array([0.23368, 1.0151]), sigma0=np.float64(0.00242))
    scen = sample_scenarios(ScenarioDistribution(), 1, [13], ej.paper_gains())
    coarse = ej.simulate(gains, scen, ej.SimConfig(), record=False).metrics
    fine = ej.simulate(gains, scen, ej.SimConfig(ej.RK4(1e-4)), record=False).metrics
    assert float(coarse.x2_sign_change_fraction[0]) == 0.0
    assert abs(float(coarse.fuel[0]) / float(fine.fuel[0]) - 1) > 0.01
    assert float(coarse.fuel_quadrature_gap[0]) > 1e-3
    # like the chatter, a smaller step does not cure it: at dt / 5 fuel is still 3.7 % off and the gap 1.1e-2
    assert float(fine.fuel_quadrature_gap[0]) > 1e-3


@pytest.mark.parametrize("n_steps", [10, 9])
def test_simpson_weights_on_a_moved_onset_grid_are_exact_for_quadratics(n_steps):
    """The node weights of the fuel quadrature gap: Simpson pairs with unequal steps beside the moved onset node
    integrate quadratics exactly; an odd last step by the trapezoid rule leaves exactly its own error -c h^3 / 6."""
    from elppc_jax.time_grid import node_time, onset_grid, simpson_weights

    dt, onset = 0.1, 0.537                   # node 5 moves to 0.537: steps of 0.137 and 0.063 beside it
    grid = onset_grid(jnp.float64(onset), dt, n_steps)
    k = jnp.arange(n_steps + 1)
    t = np.asarray(node_time(k, dt, grid, jnp.float64))
    assert abs(t[5] - onset) < 1e-15
    w = np.asarray(simpson_weights(k, dt, grid, n_steps, jnp.float64))
    f = lambda t: 3 * t ** 2 - 2 * t + 1  # noqa: E731
    F = lambda t: t ** 3 - t ** 2 + t  # noqa: E731
    T = n_steps * dt
    trapezoid_error = -3 * dt ** 3 / 6 if n_steps % 2 else 0.0
    np.testing.assert_allclose(w.sum(), T, rtol=1e-14)
    np.testing.assert_allclose(np.sum(w * f(t)), F(T) - F(0) - trapezoid_error, rtol=1e-13)


def test_dt_1e3_is_wrong_on_tracking_and_flagged(references):
    """The documented reason for the default: RK4 at dt = 1e-3 is off by > 1e-2 rad on paper-c without leaving
    the envelope; the fuel quadrature gap flags it (above the 1e-4 warning threshold; measured 5e-2)."""
    res = ej.simulate(ej.paper_gains(), ej.paper_case("paper-c"), ej.SimConfig(ej.RK4(1e-3)))
    err = np.max(np.abs(np.asarray(res.trajectory.p) - references["paper-c"][:, 0:2]))
    assert err > 1e-2 and not bool(res.metrics.violated)
    assert float(res.metrics.fuel_quadrature_gap) > ej.RK4.gap_threshold


@pytest.mark.parametrize("case", ["paper-b", "paper-c"])
@pytest.mark.slow
def test_onset_off_the_grid(case):
    """An onset that is not a multiple of dt keeps the 1e-6 rad accuracy (the grid node moves onto it)."""
    onset = 10.000371
    scen = ej.paper_case(case)
    scen = scen._replace(faults=scen.faults._replace(onset=np.float64(onset)))
    res = ej.simulate(ej.paper_gains(), scen, ej.SimConfig())
    t = np.asarray(res.trajectory.t)
    ref = _reference(case, t, onset=onset)
    assert np.max(np.abs(np.asarray(res.trajectory.p) - ref[:, 0:2])) <= 1e-6


def test_float32_accuracy(paper_run):
    """float32 stays within 1e-5 rad of float64 in p, and its costs (accumulated in float64) within 1e-5."""
    scen = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    r32 = ej.simulate(ej.paper_gains(), scen, ej.SimConfig(dtype="float32"))
    assert r32.trajectory.p.dtype == np.float32 and r32.metrics.ise.dtype == np.float64
    assert np.max(np.abs(np.asarray(r32.trajectory.p) - np.asarray(paper_run.trajectory.p))) < 1e-5
    for name in ("ise", "fuel"):
        np.testing.assert_allclose(getattr(r32.metrics, name), getattr(paper_run.metrics, name), rtol=1e-5)
    assert np.all(np.asarray(r32.metrics.margin) > 0)


@pytest.mark.slow
def test_sampled_mode_converges_to_continuous(paper_run):
    """Sampled-data loop (zero-order-hold controller): first-order convergence to the continuous loop as
    Ts -> dt, and a too-slow controller (Ts = 2 ms) shows up as violation and exploding TV of u."""
    scen = ej.paper_case("paper-b")
    cont = ej.simulate(ej.paper_gains(), scen, ej.SimConfig(ej.RK4(2.5e-4)))
    errors = []
    for Ts in (1e-3, 5e-4, 2.5e-4):
        res = ej.simulate(ej.paper_gains(), scen, ej.SimConfig(ej.Sampled(Ts, int(round(Ts / 2.5e-4)))))
        errors.append(np.max(np.abs(np.asarray(res.trajectory.p) - np.asarray(cont.trajectory.p))))
        assert not bool(res.metrics.violated)
    assert errors[-1] < 3e-4
    for coarse, fine in zip(errors, errors[1:]):
        assert 1.7 < coarse / fine < 2.3
    slow = ej.simulate(ej.paper_gains(), scen, ej.SimConfig(ej.Sampled(2e-3, 8)),
                       record=False)
    assert bool(slow.metrics.violated) and float(slow.metrics.tv_total) > 10 * float(cont.metrics.tv_total)


@pytest.mark.slow
def test_kvaerno5_where_rk4_is_wrong():
    """At K1 = gamma = 1 RK4 is > 5 % off LSODA in fuel and its trust metric flags it; Kvaerno5 agrees with LSODA
    to 1e-5 relative. At the paper's gains the trust metric is exactly 0 (test above). On paper-b (each paper
    case shows it; one keeps the stiff LSODA reference affordable)."""
    gains = ej.paper_gains()._replace(K1=np.full(2, 1.0), gamma=np.full(2, 1.0))
    cases = ("paper-b",)
    scen = ej.stack_scenarios([ej.paper_case(c) for c in cases])
    fast = ej.simulate(gains, scen, ej.SimConfig(ej.RK4(2e-4)), record=False).metrics
    accurate = ej.simulate(gains, scen, ej.SimConfig(ej.Kvaerno5()), record=False).metrics
    for i, case in enumerate(cases):
        ref = _reference(case, np.array([0.0, 20.0]), K1=np.full(2, 1.0), gamma=np.full(2, 1.0))[-1]
        np.testing.assert_allclose(float(accurate.fuel[i]), ref[14], rtol=1e-5)
        np.testing.assert_allclose(float(accurate.ise[i]), ref[12], rtol=1e-5)
        assert abs(float(fast.fuel[i]) / ref[14] - 1) > 0.05
        assert float(fast.x2_sign_change_fraction[i]) > 0


@pytest.mark.slow
def test_kvaerno5_matches_reference_on_all_paper_cases(references):
    scen = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    res = ej.simulate(ej.paper_gains(), scen, ej.SimConfig(ej.Kvaerno5()))
    for i, case in enumerate(ej.PAPER_CASES):
        assert np.max(np.abs(np.asarray(res.trajectory.p[i]) - references[case][:, 0:2])) <= 1e-6
