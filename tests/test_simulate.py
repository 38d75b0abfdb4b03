"""Batching, compilation, isolation of failing scenarios, fault-schedule edge cases and input validation."""

from __future__ import annotations

import numpy as np
import pytest

import elppc_jax as ej

SHORT = ej.SimConfig(horizon=2.0)


def _paper_batch():
    return ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])


def test_batch_equals_one_by_one():
    gains = ej.paper_gains()
    batch = ej.simulate(gains, _paper_batch(), SHORT)
    for i, case in enumerate(ej.PAPER_CASES):
        single = ej.simulate(gains, ej.paper_case(case), SHORT)
        for name in ej.METRIC_NAMES:
            np.testing.assert_allclose(np.asarray(getattr(batch.metrics, name)[i]),
                                       np.asarray(getattr(single.metrics, name)), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.asarray(batch.trajectory.p[i]), np.asarray(single.trajectory.p), rtol=1e-12)


@pytest.mark.slow
def test_chunked_batch_equals_one_vmap():
    """A device's share of the batch run as lax.map over chunks (Execution.device_chunk) gives the results of one
    vmap: 7 scenarios on the suite's 2 devices are 4 per device (one padded), i.e. 2 chunks of 2 with
    device_chunk = 3 and 4 chunks of 1 with device_chunk = 1; metrics, trajectories and a reverse-mode gradient."""
    import jax
    import jax.numpy as jnp
    from elppc_jax.simulate import cast_tree

    gains = ej.paper_gains()
    cases = [ej.paper_case(c) for c in ej.PAPER_CASES]
    batch = ej.stack_scenarios([cases[i % 3] for i in range(7)])
    batch = batch._replace(p0=batch.p0 * np.linspace(0.5, 1.0, 7)[:, None])
    whole = ej.simulate(gains, batch, ej.SimConfig(horizon=0.5))
    for chunk in (3, 1):
        chunked = ej.simulate(gains, batch, ej.SimConfig(horizon=0.5), execution=ej.Execution(device_chunk=chunk))
        for name in ej.METRIC_NAMES:
            np.testing.assert_allclose(np.asarray(getattr(chunked.metrics, name)),
                                       np.asarray(getattr(whole.metrics, name)), rtol=1e-12, atol=1e-14)
        for name in ("p", "u", "mu_hat"):
            np.testing.assert_allclose(np.asarray(getattr(chunked.trajectory, name)),
                                       np.asarray(getattr(whole.trajectory, name)), rtol=1e-12, atol=1e-14)

    def loss(K1, execution):
        metrics = ej.simulate_batch(gains._replace(K1=K1), cast_tree(batch, jnp.float64),
                                    config=ej.SimConfig(horizon=0.2), execution=execution)[1]
        return jnp.sum(metrics.ise + 1e-4 * metrics.fuel)

    K1 = jnp.asarray(gains.K1, jnp.float64)
    grads = [jax.jit(jax.grad(loss), static_argnums=1)(K1, ej.Execution(checkpoint=True, device_chunk=c))
             for c in (256, 3)]
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-10)
    assert np.all(np.abs(grads[0]) > 0)


def test_execution_settings_change_results_by_rounding_at_most():
    """The paper cases under two Execution settings (chunks of one scenario and gradient checkpointing, against
    the defaults): every metric and the trajectories equal to rounding."""
    config = ej.SimConfig(horizon=20.0)
    base = ej.simulate(ej.paper_gains(), _paper_batch(), config)
    other = ej.simulate(ej.paper_gains(), _paper_batch(), config,
                        execution=ej.Execution(device_chunk=1, checkpoint=True))
    for name in ej.METRIC_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(other.metrics, name)), np.asarray(getattr(base.metrics, name)),
                                   rtol=1e-12, atol=1e-14, err_msg=name)
    np.testing.assert_allclose(np.asarray(other.trajectory.p), np.asarray(base.trajectory.p), rtol=0, atol=1e-12)


def test_accurate_programs_get_their_compile_options():
    """Kvaerno5 programs are compiled with its compiler_options (XLA's fusion emitters abort on diffrax's solve
    under the host flags), RK4 programs without: one jitted program per set of options."""
    from elppc_jax.simulate import program

    accurate, fast = ej.SimConfig(horizon=0.5, integrator=ej.Kvaerno5()), ej.SimConfig(horizon=0.5)
    assert ej.Kvaerno5.compiler_options == {"xla_cpu_use_fusion_emitters": False}
    assert program(accurate) is not program(fast)
    assert program(fast) is program(ej.SimConfig(integrator=ej.RK4(1e-4)))
    assert not ej.Kvaerno5.shardable and ej.RK4.shardable


def test_new_values_do_not_recompile():
    """Gains and scenario values are traced arrays: changing them reuses the compiled program."""
    config = ej.SimConfig(horizon=0.5)
    scen = _paper_batch()
    ej.simulate(ej.paper_gains(), scen, config, record=False)
    from elppc_jax.simulate import program

    before = program(config)._cache_size()
    gains = ej.paper_gains()._replace(K1=np.full(2, 0.3), K2=np.full(2, 50.0), sigma0=np.float64(0.01))
    scen2 = scen._replace(p0=scen.p0 * 0.5, faults=scen.faults._replace(onset=np.full_like(scen.faults.onset, 0.25)))
    ej.simulate(gains, scen2, config, record=False)
    assert program(config)._cache_size() == before


def test_failing_scenario_is_flagged_and_isolated():
    """A start at 97.5 % of the envelope crosses it at dt = 5e-4: flagged with its time, trajectory NaN after it,
    while the other scenarios of the batch equal their solo runs."""
    gains = ej.paper_gains()
    good = ej.paper_case("paper-b")
    bad = good._replace(p0=np.array([3.9, -3.9]))
    res = ej.simulate(gains, ej.stack_scenarios([good, bad, good]), SHORT)
    m = res.metrics
    assert list(np.asarray(m.violated)) == [False, True, False]
    assert np.isfinite(float(m.violation_time[1])) and float(m.margin[1]) <= 0
    assert np.isinf(float(m.settling_time_005[1]))
    assert np.isnan(np.asarray(res.trajectory.p[1, -1])).all()
    solo = ej.simulate(gains, good, SHORT)
    for i in (0, 2):
        np.testing.assert_allclose(np.asarray(res.trajectory.p[i]), np.asarray(solo.trajectory.p), rtol=1e-12)
        assert np.isfinite(float(m.ise[i])) and np.isfinite(float(m.margin[i]))
    for name in ej.METRIC_NAMES:
        assert not np.isnan(np.asarray(getattr(m, name), dtype=float)).any(), name


def test_onset_edges():
    """Onset <= 0 is faulted from the start, onset beyond T never switches; both match a schedule without a
    switch."""
    case = ej.paper_case("paper-b")
    f = case.faults
    after_only = f._replace(B_before=f.B_after, b_low_before=f.b_low_after, additive_before=f.additive_after)
    before_only = f._replace(B_after=f.B_before, b_low_after=f.b_low_before, additive_after=f.additive_before)
    runs = {name: ej.simulate(ej.paper_gains(), case._replace(faults=sched), SHORT).metrics for name, sched in {
        "at0": f._replace(onset=np.float64(0.0)), "after_only": after_only,
        "late": f._replace(onset=np.float64(50.0)), "inf": f._replace(onset=np.float64(np.inf)),
        "before_only": before_only}.items()}
    np.testing.assert_allclose(runs["at0"].fuel, runs["after_only"].fuel, rtol=1e-12)
    np.testing.assert_allclose(runs["late"].fuel, runs["before_only"].fuel, rtol=1e-12)
    np.testing.assert_allclose(runs["inf"].fuel, runs["before_only"].fuel, rtol=1e-12)


def test_output_grid():
    res = ej.simulate(ej.paper_gains(), ej.paper_case("paper-a"), ej.SimConfig(horizon=1.0))
    t = np.asarray(res.trajectory.t)
    np.testing.assert_allclose(t, np.arange(101) * 0.01, atol=1e-12)
    assert res.trajectory.mu_hat.shape == (101, 2) and res.trajectory.u.shape == (101, 2)
    np.testing.assert_allclose(np.asarray(res.trajectory.mu_hat[0]), [1.0, 1.0])


def _bad(**changes):
    """(gains, scenario, config, execution) from the paper-b defaults with changes applied: keys gains.X,
    scenario.X, faults.X, config.X, execution.X."""
    gains, scen, config, execution = ej.paper_gains(), ej.paper_case("paper-b"), dict(horizon=1.0), {}
    for key, value in changes.items():
        group, field = key.split(".")
        if group == "gains":
            gains = gains._replace(**{field: value})
        elif group == "scenario":
            scen = scen._replace(**{field: value})
        elif group == "faults":
            scen = scen._replace(faults=scen.faults._replace(**{field: value}))
        elif group == "friction":
            scen = scen._replace(friction=scen.friction._replace(**{field: value}))
        elif group == "execution":
            execution[field] = value
        else:
            config[field] = value
    return gains, scen, ej.SimConfig(**config), ej.Execution(**execution)


BAD_INPUTS = [
    ({"scenario.p0": np.array([4.5, 0.0])}, r"joint 1.*alpha0"),
    ({"scenario.p0": np.array([0.0, -4.0])}, r"joint 2.*alpha0"),
    ({"gains.K1": np.array([0.1, -1.0])}, r"gains\.K1.*joint 2.*> 0"),
    ({"gains.K2": np.array([0.0, 100.0])}, r"gains\.K2"),
    ({"gains.sigma0": np.float64(0.0)}, r"gains\.sigma0"),
    ({"gains.c0": np.float64(-50.0)}, r"gains\.c0"),
    ({"gains.gamma": np.array([0.3, np.nan])}, r"gains\.gamma"),
    ({"faults.b_low_after": np.float64(0.0)}, r"b_low_after.*\(0, 1\]"),
    ({"faults.b_low_before": np.float64(1.5)}, r"b_low_before.*\(0, 1\]"),
    ({"faults.B_after": np.array([0.05, 0.2])}, r"B_after.*joint 1.*b_low_after"),
    ({"faults.B_after": np.array([0.3, 1.2])}, r"B_after.*joint 2"),
    ({"config.integrator": ej.RK4(0.0)}, r"dt.*> 0"),
    ({"config.integrator": ej.RK4(-1e-3)}, r"dt.*> 0"),
    ({"config.horizon": 0.0}, r"horizon.*> 0"),
    ({"config.horizon": 1.00021}, r"horizon.*whole number"),
    ({"config.sample_interval": 0.0071}, r"sample_interval"),
    ({"execution.device_chunk": 0}, r"device_chunk.*>= 1"),
    ({"config.dtype": "float16"}, r"dtype"),
    ({"config.integrator": "euler"}, r"integrator"),
    ({"config.integrator": ej.Sampled(3e-3, 6)}, r"sample_interval.*controller period"),
    ({"scenario.p0": np.array([1.0, 1.0, 1.0])}, r"scenario\.p0.*2 joints"),
    ({"gains.K1": np.array([0.1, 0.1, 0.1])}, r"gains\.K1.*2 joints"),
    ({"friction.ps": np.array([0.1, 0.0])}, r"friction\.ps"),
]


@pytest.mark.parametrize("changes,pattern", BAD_INPUTS, ids=[p for _, p in BAD_INPUTS])
def test_bad_input_is_a_named_value_error(changes, pattern):
    gains, scen, config, execution = _bad(**changes)
    with pytest.raises(ValueError, match=pattern):
        ej.simulate(gains, scen, config, execution=execution)


def test_gains_axis_equals_one_call_per_setting():
    """A grid of gains in one program gives the metrics of one simulate call per setting (to 1e-11), and a bad
    row is named like any bad gains. The two are different XLA programs (different fusion, hence rounding), so the
    settings are ones where the loop does not amplify rounding: at K1 = 1, gamma = 0.2 it does (paper-c's 1 s ISE
    moves by 1.1e-6 relative, its TV by percents, when p(0) is perturbed by 1e-15 relative; measured)."""
    scen = ej.stack_scenarios([ej.paper_case("paper-b"), ej.paper_case("paper-c")])
    config = ej.SimConfig(horizon=1.0)
    settings = [ej.paper_gains()._replace(K1=np.full(2, k), gamma=np.full(2, g)) for k, g in ((0.1, 0.3), (0.4, 0.5),
                                                                                           (0.25, 0.2))]
    grid = ej.simulate(ej.stack_gains(settings), scen, config, gains_axis=True, record=False).metrics
    assert grid.ise.shape == (3, 2)
    for i, g in enumerate(settings):
        one = ej.simulate(g, scen, config, record=False).metrics
        for name in ("ise", "fuel", "margin", "tv_total", "x2_sign_change_fraction"):
            np.testing.assert_allclose(np.asarray(getattr(grid, name))[i], np.asarray(getattr(one, name)),
                                       rtol=1e-11, err_msg=name)
    bad = ej.stack_gains([settings[0], settings[1]._replace(K2=np.full(2, -1.0))])
    with pytest.raises(ValueError, match="K2"):
        ej.simulate(bad, scen, config, gains_axis=True)


STALLED_AT_ONSET_0_7 = [   # the unit point of the distribution's draws that elppc falsify's ISE search found (stalled)
    1.0, 1.0, 0.32137482233751336, 0.31687460853267846, 0.29913400765044673, 0.6884899769535706, 0.32028226884508404,
    0.722902294305817, 0.06409010575320595, 0.4647883442834127, 0.6082637255127851, 0.8414049350031276,
    0.311341637000833, 0.5169346708147426, 1.0, 1.0, 0.6005629083574937, 0.6099486850209475, 0.623543043893834,
    0.7091501182771954, 0.0, 0.9546625645634779, 0.3803030912784435, 0.6820513002685034, 0.212955728730836,
    0.4696766126194736, 0.41581012625019964, 0.43919574324647953, 0.7736379149324888, 0.12497272766405537,
    0.1583787611180118, 1.0, 0.0, 0.9077230253362941, 0.0, 0.0, 0.3843440258388738, 0.6763474310351666,
    0.2583375627396137, 0.024907909758423386, 0.8949956707307729, 0.4044083327834441, 0.43628049043055606,
    0.3357052990263487, 0.11422561652098939, 0.2254304931786747, 0.6538804242848602, 0.5800748731892325,
    0.5797944437889571, 0.8735784636549182]


def test_kvaerno5_finishes_when_the_onset_is_an_ulp_from_an_output_time():
    """70 x 0.01 s is nextafter(0.7): an output time (a step_ts) one ulp after the onset (the jump_ts) once stalled
    diffrax's solve, every step rejected until max_steps (2e6 steps, about 13 minutes). The output time is moved
    onto the onset: the solve finishes within a small budget and agrees with an onset 1e-9 s later."""
    from tuning.sampling import ScenarioDistribution, scenarios_from_unit

    dist = ScenarioDistribution(onset=(0.3, 0.7))
    u = np.asarray([STALLED_AT_ONSET_0_7])
    scenario = scenarios_from_unit(dist, u, ej.paper_gains())
    sim = ej.SimConfig(ej.Kvaerno5(1e-8, 1e-10, max_steps=20_000), horizon=1.0)
    results = [ej.simulate(ej.paper_gains(), scenario._replace(faults=scenario.faults._replace(
        onset=np.asarray([onset]))), sim) for onset in (0.7, 0.7 + 1e-9)]
    assert all(bool(r.metrics.finite[0]) for r in results)
    for name in ("ise", "margin", "peak_u"):
        np.testing.assert_allclose(np.asarray(getattr(results[0].metrics, name)),
                                   np.asarray(getattr(results[1].metrics, name)), rtol=1e-6, err_msg=name)
