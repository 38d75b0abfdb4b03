"""Requirements: the exact metrics, their smooth surrogates, the statement levels, the [tune.requirements] reader
and the sign-off statistics."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from elppc_jax import Trajectory
from tuning.objective import ObjectiveConfig, requirement_bound
from tuning.requirements import (METRICS, Requirement, RequirementSettings, constraints, exact_metrics,
                                 exact_statement, smooth_statement, surrogates)
from tuning.signoff import relative_change, requirement_rows, resample_indices


def _trajectory(t: np.ndarray, pe: np.ndarray, u: np.ndarray) -> Trajectory:
    """A batch of one: errors pe (T, 2) and torques u (T, 2) on the grid t; the other fields zeros."""
    zeros = np.zeros_like(pe)[None]
    return Trajectory(t=t[None], p=zeros, pdot=zeros, pd=zeros, pe=pe[None], alpha=zeros, u=u[None],
                      u_actual=zeros, mu_hat=zeros, z1=zeros, z2=zeros, w=zeros)


class _Metrics:
    tv_total = fuel = peak_u = jnp.zeros(1)


def test_soft_last_time_tends_to_the_exact_settling_and_recovery_times():
    """pe_1 = 0.3 exp(-t) leaves the 0.05 rad band at ln 6 = 1.792 s, a bump on joint 2 after a fault at 6 s
    leaves it again at 6.5 s: the smooth settling and recovery times approach 6.5 s and 0.5 s as eps shrinks;
    without the bump, 1.79 s and 0."""
    t = np.arange(0, 10.0001, 0.01)
    pe = np.stack([0.3 * np.exp(-t), np.zeros_like(t)], axis=1)
    pe[:, 1] = np.where((t >= 6.0) & (t <= 6.5), 0.1, 0.0)
    tr = _trajectory(t, pe, np.zeros_like(pe))
    onset = jnp.array([6.0])
    bound = jnp.ones((1, t.size, 2))
    errors = []
    for eps in (0.005, 0.001, 1e-4):
        settings = RequirementSettings(requirements=(Requirement("settling"), Requirement("recovery")), soft_band=eps)
        settling, recovery = np.asarray(surrogates(tr, _Metrics(), onset, bound, settings))[0]
        errors.append((abs(settling - 6.5), abs(recovery - 0.5)))
    assert errors[-1][0] < 0.02 and errors[-1][1] < 0.02
    assert errors[-1][0] <= errors[0][0] and errors[-1][1] <= errors[0][1]
    pe[:, 1] = 0.0
    settings = RequirementSettings(requirements=(Requirement("settling"), Requirement("recovery")), soft_band=1e-4)
    settling, recovery = np.asarray(surrogates(_trajectory(t, pe, pe), _Metrics(), onset, bound, settings))[0]
    assert settling == pytest.approx(math.log(6), abs=0.02) and recovery < 1e-3


def test_surrogates_follow_the_simulators_exact_metrics():
    """On the paper's stabilisation case with faults (RK4, 20 s): each surrogate is within a stated distance of
    its exact metric (soft times within 0.3 s; peak torque, TV and fuel equal; the late envelope's soft max within
    ln(N)/k of the max)."""
    obj = ObjectiveConfig()
    run = ej.simulate(ej.paper_gains(), ej.paper_case("paper-b"), ej.SimConfig(ej.RK4(5e-4), horizon=20.0))
    tr = Trajectory(*(np.asarray(x)[None] for x in run.trajectory))
    m = type(run.metrics)(*(np.asarray(x)[None] for x in run.metrics))
    bound = requirement_bound(tr, obj)
    onset = jnp.asarray([float(ej.paper_case("paper-b").faults.onset)])
    soft = dict(zip(obj.requirements.metrics, np.asarray(surrogates(tr, m, onset, bound, obj.requirements))[0]))
    exact = {k: float(v[0]) for k, v in exact_metrics(tr, m, np.asarray(bound), obj.requirements).items()}
    assert 0 < exact["settling"] < 20 and abs(soft["settling"] - exact["settling"]) < 0.3
    assert abs(soft["recovery"] - exact["recovery"]) < 0.3
    for name in ("peak_torque", "torque_variation", "fuel"):
        assert soft[name] == exact[name]
    n = tr.pe.size
    assert exact["late_envelope"] <= soft["late_envelope"] <= exact["late_envelope"] + math.log(n) / 200


def test_statements():
    """mean, the empirical quantile (an observed value, no interpolation), max; the smooth qXX (CVaR) bounds the
    quantile from above and equals the mean of the worst share."""
    values = np.arange(1.0, 101.0)
    assert exact_statement(values, "q90") == 90.0 and exact_statement(values, "max") == 100.0
    assert exact_statement(np.append(values[:-1], np.inf), "q50") == 50.0
    assert float(smooth_statement(jnp.asarray(values), "q90")) == pytest.approx(np.mean(values[-10:]))
    assert float(smooth_statement(jnp.asarray(values), "q99")) == 100.0
    assert float(smooth_statement(jnp.asarray(values), "q90")) >= exact_statement(values, "q90")


def test_constraint_rows_and_reader_errors():
    from tuning.tune_config import tune_run_from_table

    run = tune_run_from_table({"requirements": {"peak_torque": {"statements": ["q99"], "absolute_limit": 250.0},
                                                "recovery": {"statements": []}}})
    rows = run.tune.objective.requirements.constraints
    assert ("peak_torque", "q99", False, 250.0) in rows and ("peak_torque", "q99", True, 1.0) in rows
    assert not any(c.metric == "recovery" for c in rows)
    assert len(constraints(RequirementSettings().requirements)) == 3 * len(METRICS)
    for table, words in (({"peak_torque": {"statements": ["q98"]}}, "tune.requirements.peak_torque.statements"),
                         ({"settling": {"relative_limit": -1.0}}, "tune.requirements.settling.relative_limit"),
                         ({"setling": {}}, "did you mean 'settling'"),
                         ({"window": -1.0}, "tune.requirements.window")):
        with pytest.raises(ValueError, match=words.replace(".", r"\.").replace("(", r"\(")):
            tune_run_from_table({"requirements": table})


def test_sign_off_pass_rules_and_interval():
    """A paired change is exact where tuned = c x initial (every resample gives c - 1); a relative requirement
    passes at or below its bound's change and fails above; an absolute one on its own interval; the bootstrap
    interval of a noisy paired change covers the true change."""
    rng = np.random.default_rng(0)
    initial = rng.lognormal(size=1000)
    index = resample_indices(1000, 0)
    for factor, passes in ((0.9, True), (1.0, True), (1.05, False)):
        rows = requirement_rows({"fuel": initial}, {"fuel": factor * initial},
                                [constraints([Requirement("fuel", ("q90",))])[0]], index)
        assert rows[0].value == pytest.approx(factor - 1) and rows[0].ci == pytest.approx((factor - 1,) * 2)
        assert rows[0].passed is passes
    upper = np.quantile(np.mean(initial[index], axis=1), 0.975, method="inverted_cdf")
    assert np.mean(initial) < upper
    for limit in (upper, (upper + np.mean(initial)) / 2):     # the mean is below both, the interval below one
        absolute = constraints([Requirement("fuel", ("mean",), math.inf, float(limit))])[0]
        row = requirement_rows({"fuel": initial}, {"fuel": initial}, [absolute], index)[0]
        assert row.passed is bool(limit == upper) and row.ci[1] == pytest.approx(upper)
    noisy = initial * rng.lognormal(mean=-0.1, sigma=0.2, size=1000)
    _, _, change, (low, high) = relative_change(initial, noisy, "mean", index)
    assert low < change < high and low < np.mean(noisy) / np.mean(initial) - 1 < high


@pytest.mark.slow
def test_surrogate_gradients_match_finite_differences():
    """The per-scenario requirement surrogates are differentiable through the simulation: jacfwd against central
    differences in log(K1, K2, gamma, sigma0) on sampled scenarios with a fault at 2 s inside an 8 s horizon (so
    settling, recovery and the late envelope all move)."""
    import jax

    from elppc_jax.simulate import cast_tree
    from tuning.parameters import ParameterSpec
    from tuning.sampling import ScenarioDistribution, sample_scenarios

    obj = ObjectiveConfig()
    sim = ej.SimConfig(ej.RK4(1e-3), horizon=8.0)
    base = cast_tree(ej.paper_gains(), jnp.float64)
    scen = sample_scenarios(ScenarioDistribution(), 5, range(3), ej.paper_gains())
    scen = cast_tree(scen._replace(faults=scen.faults._replace(onset=np.full(3, 2.0))), jnp.float64)
    spec = ParameterSpec()

    @jax.jit
    def values(theta):
        tr, m = ej.simulate_batch(spec.unflatten(theta, base), scen, config=sim, record=True)
        return surrogates(tr, m, scen.faults.onset, requirement_bound(tr, obj), obj.requirements)

    theta = jnp.asarray(spec.flatten(ej.paper_gains()))
    jac = np.asarray(jax.jit(jax.jacfwd(values))(theta))           # (B, M, n)
    eps = 1e-5
    fd = np.stack([(np.asarray(values(theta.at[i].add(eps))) - np.asarray(values(theta.at[i].add(-eps)))) / (2 * eps)
                   for i in range(theta.size)], axis=-1)
    assert np.abs(fd).max() > 0 and np.all(np.isfinite(jac))
    for j, name in enumerate(obj.requirements.metrics):
        scale = np.abs(fd[:, j]).max() + 1e-12
        np.testing.assert_allclose(jac[:, j], fd[:, j], rtol=1e-3, atol=1e-3 * scale, err_msg=name)


def test_constraint_scenarios_hold_the_on_constraints_metric_each():
    """combine with cost_count: the metrics of ``on_constraints`` add one ratio each after the requirement rows,
    the largest over the constraint scenarios of surrogate / initial (floored); the training scenarios' rows are
    those of the training scenarios alone."""
    import jax.numpy as jnp

    from tuning.objective import CostScale, ObjectiveConfig, Summary, combine

    plain = ObjectiveConfig()
    obj = ObjectiveConfig(requirements=RequirementSettings(on_constraints=("settling",)))
    columns = obj.requirements.metrics
    assert columns == plain.requirements.metrics                     # every metric is a requirement already
    B, n, M = 5, 3, len(columns)
    rng = np.random.default_rng(0)
    surrogate = jnp.asarray(rng.uniform(1.0, 4.0, (B, M)))
    initial = jnp.asarray(rng.uniform(1.0, 4.0, (B, M)))
    summary = Summary(jnp.ones(B), jnp.ones(B), jnp.ones(B), jnp.zeros(B), jnp.full(B, 0.3), jnp.zeros(B, bool),
                      jnp.zeros((B, 2)), surrogate)
    scale = CostScale(jnp.ones(B), jnp.ones(B), jnp.ones(B), initial)
    with_metric, without = combine(summary, scale, obj, n), combine(summary, scale, plain, n)
    rows = len(plain.requirements.constraints)
    assert with_metric.requirements.shape == (rows + 1,)
    np.testing.assert_allclose(with_metric.requirements[:rows], without.requirements)
    j = columns.index("settling")
    expected = np.max(np.asarray(surrogate[n:, j]) / np.maximum(np.asarray(initial[n:, j]), 0.01))
    assert float(with_metric.requirements[rows]) == pytest.approx(expected, rel=1e-12)
    assert float(with_metric.loss) >= float(without.loss)
    with pytest.raises(ValueError, match="unknown metric 'speed'"):
        RequirementSettings(on_constraints=("speed",))
