"""The comparison controllers (log-transformation PPC, PD + gravity compensation) in the same harness as the
paper's: the same signature, the same simulator, checked against the independent NumPy model + LSODA."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import elppc_jax as ej
from tests.reference_model import RefParams, solve_reference

CASE_FLAGS = {"paper-a": (False, False), "paper-b": (True, False), "paper-c": (True, True)}


@pytest.fixture(scope="module")
def runs():
    """The paper's three cases under every controller (paper gains, default dt, 20 s)."""
    cases = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    return {name: ej.simulate(ej.paper_gains(), cases, ej.SimConfig(controller=name)) for name in ej.CONTROLLERS}


def test_same_signature():
    reference = inspect.signature(ej.paper_law).parameters
    for name, controller in ej.CONTROLLERS.items():
        assert list(inspect.signature(controller.law).parameters) == list(reference), name
        assert controller.name == name and controller.summary and hash(controller) == hash(ej.controller(name))
    assert tuple(ej.CONTROLLERS) == ej.CONTROLLER_NAMES


@pytest.mark.parametrize("name", ["log-ppc", "pd"])
@pytest.mark.parametrize("index,case", list(enumerate(ej.PAPER_CASES)))
@pytest.mark.slow
def test_baselines_match_independent_integration(runs, name, index, case):
    """RK4 at the default dt against LSODA on the independent NumPy model over the whole horizon (PD leaves the
    envelope and its run goes on: its law is defined there)."""
    res = runs[name]
    t = np.asarray(res.trajectory.t[index])
    keep = np.isfinite(np.asarray(res.trajectory.p[index])).all(axis=-1)
    assert keep.all()
    faults, tracking = CASE_FLAGS[case]
    ref = solve_reference(RefParams(faults=faults, tracking=tracking, controller=name), t[keep])
    assert keep.sum() > 10
    assert np.max(np.abs(np.asarray(res.trajectory.p[index])[keep] - ref[:, 0:2])) <= 1e-6


@pytest.mark.parametrize("index", range(3))
def test_log_ppc_keeps_the_envelope(runs, index):
    """Bechlioulis-Rovithakis: the transformed error stays finite, so |e_i| < alpha_i on all three cases."""
    m = runs["log-ppc"].metrics
    assert not bool(m.violated[index]) and bool(m.finite[index]) and float(m.margin[index]) > 0


def test_pd_leaves_the_envelope_and_is_flagged(runs):
    """PD need not keep the envelope: with the paper's K1 = 0.1 the closed-loop error decays at about
    K1 = 0.1 /s, slower than the envelope's gamma = 0.3 /s, so PD leaves it on every case. The simulator flags
    it (the first crossing's time, margin <= 0) and, since PD is defined outside the envelope, its run goes on
    to the horizon: the margin is the minimum of 1 - |p_e| / alpha over the whole recorded run, the trajectory
    finite throughout, and the first recorded sample outside the envelope is the first after the violation
    time. The barrier laws' runs end at a crossing (``ends_at_crossing``)."""
    res = runs["pd"]
    m = res.metrics
    assert not ej.controller("pd").ends_at_crossing and ej.controller("paper").ends_at_crossing
    assert ej.controller("log-ppc").ends_at_crossing
    assert np.all(np.asarray(m.violated)) and np.all(np.asarray(m.margin) <= 0)
    assert np.all(np.asarray(m.violation_time) > 1.0)
    for i in range(3):
        t = np.asarray(res.trajectory.t[i])
        g = 1 - np.abs(np.asarray(res.trajectory.pe[i])) / np.asarray(res.trajectory.alpha[i])
        assert np.all(np.isfinite(g))
        # the node minimum is at most the recorded samples' minimum and close to it (0.01 s samples)
        assert float(m.margin[i]) <= g.min() + 1e-12 and float(m.margin[i]) >= g.min() - 0.01 * abs(g.min())
        first_outside = t[np.argmax(np.min(g, axis=-1) <= 0)]
        assert float(m.violation_time[i]) <= first_outside < float(m.violation_time[i]) + 0.01 + 1e-9


def test_pd_with_fast_gains_converges_to_the_set_point():
    """Exact gravity compensation: without faults and with a fast PD (K1 = 2), the stabilisation case settles
    inside the envelope; what is left is stiction: LuGre friction at rest holds at most F_s, so the arm sticks
    with |e_i| <= F_s / K_p = F_s / (K1 K2) = 0.39 / 200 (and not at 0: it is just below that bound)."""
    gains = ej.paper_gains()._replace(K1=np.full(2, 2.0))
    res = ej.simulate(gains, ej.paper_case("paper-a"), ej.SimConfig(controller="pd"))
    assert not bool(res.metrics.violated) and float(res.metrics.settling_time_002) < 5.0
    stuck = np.abs(np.asarray(res.trajectory.pe)[-100:])
    bound = np.asarray(ej.paper_case("paper-a").friction.Fs) / (2.0 * 100.0)
    assert np.all(stuck <= bound) and np.all(stuck > 0.5 * bound)


def test_unknown_controller_is_an_error():
    with pytest.raises(ValueError, match=r"controller = 'lqr'.*paper, log-ppc, pd"):
        ej.simulate(ej.paper_gains(), ej.paper_case("paper-a"), ej.SimConfig(controller="lqr"))


@pytest.mark.slow
def test_pd_runs_on_after_the_crossing_under_every_integrator():
    """The continued PD run is the same under RK4, implicit-kick and Kvaerno5: its deepest excursion (the
    margin), the first crossing and the whole run's ISE agree (what falsify's confirmation relies on)."""
    case = ej.paper_case("paper-c")
    runs = {name: ej.simulate(ej.paper_gains(), case, ej.SimConfig(integrator, controller="pd")).metrics
            for name, integrator in (("rk4", ej.RK4(5e-4)), ("implicit-kick", ej.ImplicitKick(1e-3)),
                                     ("kvaerno5", ej.Kvaerno5(1e-8, 1e-10)))}
    reference = runs["kvaerno5"]
    assert bool(reference.violated) and float(reference.margin) < -1
    for m in runs.values():
        assert bool(m.violated) and bool(m.finite)
        assert float(m.margin) == pytest.approx(float(reference.margin), rel=1e-3)
        assert float(m.violation_time) == pytest.approx(float(reference.violation_time), abs=0.011)
        assert float(m.ise) == pytest.approx(float(reference.ise), rel=1e-3)
