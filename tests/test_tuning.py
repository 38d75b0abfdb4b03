"""Gradient tuning: exact gradients (forward = reverse = finite differences), the optimiser loop, rejection of
bad steps, and resume after a kill."""

from __future__ import annotations

import math

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from tuning.objective import ObjectiveConfig, evaluate, requirement_margins, summarise
from tuning.requirements import RequirementSettings
from tuning.parameters import ParameterSpec
from tuning.acceptance import ascent_reason, chaos_reason, probe_reason
from tuning.programs import cost_scale, make_value_and_grad
from tuning.tune import resolve_mode, tune
from tuning.tune_settings import TuneConfig, TuneRunConfig

SHORT = ej.SimConfig(horizon=1.5)


def _scenarios():
    return ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])


def central_differences(config, base, scen, scale, theta, eps: float = 1e-5) -> np.ndarray:
    """Central differences of the tuner's loss (on the SHORT simulation) at theta, one per tuned number."""
    scen64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), scen)

    @jax.jit
    def loss(th):
        tr, m = ej.simulate_batch(config.spec.unflatten(th, jax.tree.map(jnp.asarray, base)), scen64,
                                  config=SHORT, record=True)
        return evaluate(tr, m, scale, config.objective, scen64.faults.onset).loss

    return np.array([(loss(theta.at[i].add(eps)) - loss(theta.at[i].add(-eps))) / (2 * eps)
                     for i in range(theta.size)])


@pytest.fixture(scope="module")
def gradient_setup():
    # no fuel budget and no requirements here: the start sits on their bounds, where the one-sided quadratic
    # penalty puts an O(penalty * eps) error into a central difference, and the requirements' statements are
    # maxima over scenarios that tie (paper-a and paper-b agree until the fault); this test is about the gradient
    # through the simulation
    config = TuneConfig(sim=SHORT, objective=ObjectiveConfig(fuel_cap=math.inf,
                                                             requirements=RequirementSettings(requirements=())))
    base, scen = ej.paper_gains(), _scenarios()
    scale = cost_scale(base, scen, SHORT, config.objective)
    theta = jnp.asarray(config.spec.flatten(base))
    return config, base, scen, scale, theta


@pytest.mark.slow
def test_forward_reverse_and_finite_differences_agree(gradient_setup):
    config, base, scen, scale, theta = gradient_setup
    g_fwd, ev = make_value_and_grad(config, base, scen, scale, "forward")(theta)
    g_rev, _ = make_value_and_grad(config, base, scen, scale, "reverse")(theta)
    np.testing.assert_allclose(np.asarray(g_fwd), np.asarray(g_rev), rtol=1e-8, atol=1e-12)

    fd = central_differences(config, base, scen, scale, theta)
    assert np.all(np.isfinite(np.asarray(g_fwd)))
    np.testing.assert_allclose(np.asarray(g_fwd), fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


@pytest.mark.slow
def test_differentiator_and_initial_estimates_gradients_match_finite_differences(gradient_setup):
    """The fields beyond the default free set (c0, c1, c2 of eq. 30, mu_hat0) carry exact gradients too."""
    setup, base, scen, scale, _ = gradient_setup
    extra = tuple(f for f in ej.TUNABLE_FIELDS if f not in ParameterSpec().free)
    assert set(extra) == {"c0", "c1", "c2", "mu_hat0"}
    config = TuneConfig(sim=SHORT, spec=ParameterSpec(free=extra), objective=setup.objective)
    theta = jnp.asarray(config.spec.flatten(base))
    assert theta.size == 5
    g, _ = make_value_and_grad(config, base, scen, scale, "forward")(theta)
    fd = central_differences(config, base, scen, scale, theta)
    assert np.all(np.abs(fd) > 0)      # each field moves the loss
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


@pytest.mark.slow
def test_new_scenarios_do_not_recompile(gradient_setup):
    """The tuner's programs take the scenarios and base gains as arguments (only the settings are static): a new
    scenario set of the same shape, and new base gains, reuse the compiled programs (every jitted program of
    ``tuning.programs``: the per-device shares' and the combines)."""
    from tuning import programs as prog
    from tuning.programs import make_candidate_losses, make_trust_probe
    config, base, scen, _, theta = gradient_setup
    jitted = {name: f for name, f in vars(prog).items() if hasattr(f, "_cache_size")}

    def run(gains, scenarios):
        scale = cost_scale(gains, scenarios, SHORT, config.objective)
        bound = (make_value_and_grad(config, gains, scenarios, scale, "forward"),
                 make_candidate_losses(config, gains, scenarios, scale), make_trust_probe(config, gains, scenarios))
        for f, x in zip(bound, (theta, jnp.stack([theta, theta]), theta)):
            jax.block_until_ready(f(x))
        return {name: f._cache_size() for name, f in jitted.items()}

    before = run(base, scen)
    assert {"_scale_share", "_jacobian_share", "_candidates_share", "_probe_share"} <= {
        name for name, size in before.items() if size > 0}
    scen2 = scen._replace(p0=scen.p0 * 0.5, faults=scen.faults._replace(onset=np.full_like(scen.faults.onset, 0.25)))
    base2 = base._replace(c0=np.float64(40.0), mu_hat0=np.full(2, 0.9))
    assert run(base2, scen2) == before
    # another fuel budget and weighting: the simulation programs are reused, only the cheap combines compile
    config = replace(config, objective=replace(config.objective, fuel_cap=1.1, w_fuel=0.5, barrier_weight=0.02))
    after = run(base, scen)
    simulating = ("_scale_share", "_jacobian_share", "_candidates_share", "_probe_share")
    assert {name: after[name] for name in simulating} == {name: before[name] for name in simulating}


@pytest.mark.slow
def test_a_start_apart_from_the_base_is_judged_against_the_base(gradient_setup):
    """``make_tuner(..., start_gains=g)`` starts at g's tuned numbers and evaluates them as the tuner from ``base``
    evaluates that point (the same normalisation and reference): the same gradient and loss, bit for bit."""
    from tuning.tune import make_tuner
    config, base, scen, _, _ = gradient_setup
    start = base._replace(K1=np.array([0.15, 0.2]), K2=np.array([90.0, 60.0]))
    moved, from_base = make_tuner(config, scen, base, start_gains=start), make_tuner(config, scen, base)
    np.testing.assert_array_equal(moved.theta0, config.spec.flatten(start))
    grad, ev = from_base.value_and_grad(jnp.asarray(config.spec.flatten(start)))
    np.testing.assert_array_equal(np.asarray(moved.start[0]), np.asarray(grad))
    assert float(moved.start[1].loss) == float(ev.loss) != float(from_base.start[1].loss)


def test_constraint_scenarios_count_only_in_the_margin():
    """evaluate(cost_count=n): the cost, the means and the fuel ratio are those of the first n scenarios alone;
    the margins (soft and hard) are those of the whole batch, the constraint scenarios included."""
    from tuning.objective import CostScale

    run = ej.simulate(ej.paper_gains(), _scenarios(), ej.SimConfig(ej.RK4(1e-3), horizon=1.0))
    tr, m, obj = run.trajectory, run.metrics, ObjectiveConfig()
    onset = _scenarios().faults.onset
    reference = summarise(tr, m, obj, onset).requirements
    scale = CostScale(1.1 * m.ise, 0.9 * m.fuel, m.tv_total, 1.2 * reference)   # any positive per-scenario scale
    first = lambda tree: jax.tree.map(lambda x: x[:2], tree)  # noqa: E731
    joint = evaluate(tr, m, scale, obj, onset, cost_count=2)
    alone = evaluate(first(tr), first(m), first(scale), obj, onset[:2])
    for field in ("cost", "ise", "fuel", "tv", "fuel_ratio", "requirements"):
        np.testing.assert_allclose(np.asarray(getattr(joint, field)), np.asarray(getattr(alone, field)), rtol=1e-12)
    g = np.asarray(requirement_margins(tr, obj))
    assert float(joint.hard_margin) == pytest.approx(float(g.min()), rel=1e-12)
    assert float(joint.soft_margin) < float(alone.soft_margin)      # the third scenario's margins count
    assert float(evaluate(tr, m, scale, obj, onset).fuel) != pytest.approx(float(joint.fuel), rel=1e-6)


def test_auto_gradient_mode():
    """"auto": forward mode for at most 12 tunable numbers at any batch size, reverse otherwise
    (bench/gradient.py measures the crossover); an explicit mode is kept."""
    auto = TuneConfig()
    assert resolve_mode(auto, 7) == "forward"
    assert resolve_mode(auto, 12) == "forward"
    assert resolve_mode(auto, 20) == "reverse"
    assert resolve_mode(replace(auto, gradient_mode="reverse"), 7) == "reverse"
    assert resolve_mode(replace(auto, gradient_mode="forward"), 20) == "forward"


@pytest.mark.slow
def test_gradient_finite_near_the_envelope():
    """A start at 80 % of the envelope: the error passes close to the barrier; the gradient stays finite."""
    config = TuneConfig(sim=ej.SimConfig(ej.RK4(2e-4), horizon=1.0))
    base = ej.paper_gains()
    case = ej.paper_case("paper-b")
    scen = ej.stack_scenarios([case._replace(p0=np.array([3.2, -3.2]))])
    scale = cost_scale(base, scen, config.sim, config.objective)
    grad, ev = make_value_and_grad(config, base, scen, scale, "forward")(jnp.asarray(config.spec.flatten(base)))
    assert bool(ev.feasible) or float(ev.hard_margin) < 0.2
    assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.slow
def test_short_run_lowers_the_loss_and_stays_feasible():
    config = TuneConfig(sim=ej.SimConfig(horizon=3.0), iterations=6, objective=ObjectiveConfig(fuel_cap=1.0))
    result = tune(config, _scenarios())
    losses = [row["loss"] for row in result.history]
    first_loss = result.history[0]["loss"]
    assert losses[-1] < first_loss * 0.97
    assert all(row["feasible"] for row in result.history) and all(row["trust"] == 0 for row in result.history)
    # the fuel budget (here: no more than the initial gains) holds for the result, re-simulated independently
    fuel = lambda g: float(np.mean(ej.simulate(g, _scenarios(), config.sim, record=False).metrics.fuel))  # noqa: E731
    assert fuel(result.gains) <= fuel(ej.paper_gains()) * (1 + 1e-9)


@pytest.mark.parametrize("line_search", [(), (2.0, 1.0, 0.5, 0.25, 0.125, 0.0625)])
@pytest.mark.slow
def test_bad_steps_are_rejected(line_search):
    """A learning rate of 3 in log space (gains x 20 per step) lands infeasible or untrusted: without a line
    search those candidates are rejected and retried with smaller steps; the line search instead picks a step
    shorter than the optimiser's. Every accepted iterate is feasible and trusted. With the fuel budget (off by
    default; the requirements are penalties, which no step breaks outright)."""
    config = TuneConfig(sim=ej.SimConfig(horizon=2.0), iterations=3, learning_rate=3.0, clip_norm=100.0,
                        line_search=line_search, objective=ObjectiveConfig(fuel_cap=1.0))
    result = tune(config, _scenarios())
    if line_search:
        assert all(row["step_scale"] < 1 for row in result.history)
    else:
        assert sum(row["rejected"] for row in result.history) > 0
    assert all(row["feasible"] and row["trust"] == 0 for row in result.history if row["rejected"] <= 5)


def test_line_search_takes_the_lowest_acceptable_loss():
    """Of the candidates of one line search, the acceptable ones (finite, feasible, trusted, not above the best
    loss by more than the tolerance) are tried lowest loss first."""
    from tuning.objective import Evaluation
    from tuning.acceptance import line_search_order, line_search_reason

    loss = np.array([0.5, 0.9, 1.2, 0.8, 0.95])
    feasible = np.array([False, True, True, True, True])
    trust = np.zeros((5, 3, 2))
    trust[3, 1, 0] = 1e-2                          # RK4 chatters on a training scenario there
    one = np.ones(5)
    evs = Evaluation(loss, one, one, one, one, one, np.where(feasible, 0.1, -0.1), feasible, trust, one,
                     np.ones((5, 18)))
    start = jax.tree.map(lambda x: np.asarray(x)[0], evs)._replace(trust=np.zeros((3, 2)))
    config = TuneConfig()
    assert line_search_order(evs, start, config, best_loss=1.0) == [1, 4]   # 1.2: 20 % above best
    assert "infeasible" in line_search_reason(Evaluation(*[np.asarray(x)[:1] for x in evs]), start, config, 1.0)
    with pytest.raises(ValueError, match="tune.line_search"):
        TuneConfig(line_search=(1.0, 1.0))


def test_acceptance_rules():
    """The step-acceptance rules beyond feasibility: loss above the best, a chaotic (exploding or non-finite)
    gradient, more RK4 chatter on a trust-probe scenario than at the start."""
    assert ascent_reason(1.02, 1.0, 0.01) and not ascent_reason(1.005, 1.0, 0.01) and not ascent_reason(0.5, 1.0, 0)
    assert chaos_reason(np.array([300.0, 0.0]), 2.0, 100.0) and not chaos_reason(np.array([3.0, 4.0]), 1.0, 100.0)
    assert "not finite" in chaos_reason(np.array([np.nan, 1.0]), 1.0, 100.0)
    tol = np.array([1e-4, 1e-4])        # (x2 chatter fraction, fuel quadrature gap)
    start = np.array([[0.0, 1e-7], [0.0, 1e-7], [5e-4, 1e-7]])
    assert "2 of 3" in probe_reason(np.array([[0.0, 1e-7], [3e-4, 1e-7], [1e-3, 1e-7]]), start, tol)
    assert "1 of 3" in probe_reason(np.array([[0.0, 5e-3], [0.0, 1e-7], [5e-4, 1e-7]]), start, tol)
    assert not probe_reason(np.array([[0.0, 5e-5], [1e-4, 1e-7], [6e-4, 1e-7]]), start, tol)
    # the requirement on the probe set: lost where the initial gains met it -> rejected; never met -> ignored
    met0 = np.array([True, True, False])
    assert "requirement violated on 1 of 3" in probe_reason(start, start, tol, np.array([True, False, False]), met0)
    assert not probe_reason(start, start, tol, np.array([True, True, False]), met0)


@pytest.mark.slow
def test_trust_probe_holds_for_the_result():
    """Large steps (learning rate 3 in log space) with a trust-probe set of 4 sampled scenarios: the result is
    no less trusted on the probe set than the start, re-simulated independently. Slow (27 s): the rule's logic is
    in ``test_acceptance_rules``."""
    from tuning.sampling import ScenarioDistribution, sample_scenarios

    sim = ej.SimConfig(horizon=1.0)
    probe = sample_scenarios(ScenarioDistribution(), 5, range(4), ej.paper_gains())
    config = TuneConfig(sim=sim, iterations=3, learning_rate=3.0, clip_norm=100.0, line_search=())
    result = tune(config, _scenarios(), trust_probe=probe)

    def trust_and_requirement(gains):
        r = ej.simulate(gains, probe, sim, record=True)
        m = r.metrics
        margin = np.min(np.asarray(requirement_margins(r.trajectory, config.objective)), axis=(1, 2))
        met = (margin > 0) & ~np.asarray(m.violated)
        return np.stack([np.asarray(m.x2_sign_change_fraction), np.asarray(m.fuel_quadrature_gap)], axis=-1), met

    (trust, met), (trust0, met0) = trust_and_requirement(result.gains), trust_and_requirement(ej.paper_gains())
    assert np.all(trust <= trust0 + config.trust_tolerances)
    assert np.all(met | ~met0)
    assert sum(row["rejected"] for row in result.history) > 0


@pytest.mark.slow  # 43 s: three tuning runs; the CLI resume path is in the default run (test_tune_cli)
def test_resume_equals_uninterrupted(tmp_path):
    config = TuneConfig(sim=ej.SimConfig(horizon=0.5), iterations=3)
    full = tune(config, _scenarios())
    ckpt = tmp_path / "checkpoint.npz"
    tune(replace(config, iterations=1), _scenarios(), checkpoint=ckpt)      # killed after iteration 1
    resumed = tune(config, _scenarios(), checkpoint=ckpt)
    for name in ("K1", "K2", "gamma", "sigma0"):
        np.testing.assert_allclose(getattr(resumed.gains, name), getattr(full.gains, name), rtol=1e-12)
    assert [r["iteration"] for r in resumed.history] == [1, 2, 3]


@pytest.mark.slow  # 19 s
def test_tuning_in_the_sampled_data_mode():
    """Tuning for a controller period Ts (zero-order hold): gradients are finite and the loss goes down."""
    sim = ej.SimConfig(ej.Sampled(1e-3, 2), horizon=1.0)
    result = tune(TuneConfig(sim=sim, iterations=3), _scenarios())
    assert result.history[-1]["loss"] < result.history[0]["loss"]
    assert all(np.isfinite(row["grad_norm"]) for row in result.history)


def test_config_errors():
    with pytest.raises(ValueError, match="objective.aggregate"):
        ObjectiveConfig(aggregate="median")
    with pytest.raises(ValueError, match="tune.bounds.K2"):
        ParameterSpec(bounds={"K2": (10.0, 1.0)})
    with pytest.raises(ValueError, match="tune.free"):
        ParameterSpec(free=("K3",))
    with pytest.raises(ValueError, match="tune.bounds.K2 = .1, 50.: excludes the initial gains.K2"):
        ParameterSpec(bounds={"K2": (1.0, 50.0)}).flatten(ej.paper_gains())
    with pytest.raises(ValueError, match=r"tune.accurate_rtol = 2: allowed range is \(0, 1\)"):
        TuneRunConfig(accurate_rtol=2.0)           # from Python as from the [tune] table
