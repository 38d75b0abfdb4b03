"""Worst-case search by gradient (tuning/falsify.py): its gradient is the soft objective's (central
differences); on weak gains it goes below every start it began from and never reports a start worse than it
is; the onset grid never makes a point worse; (slow) the default search's worst agrees with Kvaerno5 and with a
fifth of its step, and the verdict follows Kvaerno5."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from tuning.falsify import FalsifyConfig, search_values, confirm, evaluate_points, falsify, held_columns, refine_onset
from tuning.sampling import ScenarioDistribution, n_draws, unit_draws
from elppc_jax.sim_config import Execution

SHORT = ej.SimConfig(ej.RK4(1e-3), horizon=1.0)     # RK4: its reverse mode compiles in seconds; the search's
# mechanics do not depend on the integrator (implicit-kick, the default, in bench/falsify.py and the slow test)
DIST = ScenarioDistribution(onset=(0.3, 0.7))          # the fault inside the short horizon


def test_held_columns_are_the_family_and_the_onset():
    held = held_columns(2)
    assert held.shape == (n_draws(2),) and held.sum() == 2
    u = unit_draws(0, range(2), 2)
    moved = u.copy()
    moved[:, np.flatnonzero(held)[1]] = [0.0, 1.0]
    from tuning.sampling import scenarios_from_unit
    onset = scenarios_from_unit(DIST, moved, ej.paper_gains()).faults.onset
    np.testing.assert_allclose(onset, DIST.onset)


@pytest.mark.slow
def test_gradient_matches_central_differences():
    config = FalsifyConfig(starts=1, sim=SHORT)
    gains = jax.tree.map(jnp.asarray, ej.paper_gains())
    u0 = jnp.asarray(unit_draws(3, [0], 2))
    held = jnp.asarray(held_columns(2))

    @jax.jit
    def soft(u):
        return jnp.sum(search_values(u, u0, held, gains, DIST, config, Execution()).soft)

    grad = np.asarray(jax.grad(soft)(u0))[0]
    eps = 1e-6
    columns = [0, 1, 2 * 2 + 1, n_draws(2) - 1]       # p0, a reference draw, a LuGre draw
    for c in columns:
        e = jnp.zeros_like(u0).at[0, c].set(eps)
        fd = float(soft(u0 + e) - soft(u0 - e)) / (2 * eps)
        assert grad[c] == pytest.approx(fd, rel=1e-4, abs=1e-9)
    assert np.all(grad[np.flatnonzero(held_columns(2))] == 0)


@pytest.mark.slow
def test_search_goes_below_its_starts_on_weak_gains():
    weak = ej.paper_gains()._replace(K2=np.full(2, 5.0))
    # no screen: the worst of a screen of 64 already crosses on these gains (margin -1, the floor of a crossing)
    config = FalsifyConfig(starts=8, screen=1, iterations=6, learning_rate=0.1, sim=SHORT)
    result = falsify(weak, DIST, config)
    assert np.all(result.hard <= result.start_hard)          # the best of each start, never worse than it
    assert np.all((result.u >= 0) & (result.u <= 1))         # the projection keeps every point in the box
    assert result.history[-1]["best"] <= result.history[0]["best"]
    worst = result.u[result.order[:2]]
    fast = evaluate_points(weak, DIST, worst, config)
    np.testing.assert_allclose(fast, result.hard[result.order[:2]], rtol=1e-9, atol=1e-12)
    assert fast[0] < np.min(result.start_hard)          # the search went below every start it began from
    _, onset_hard = refine_onset(weak, DIST, worst[:1], config, points=4)
    assert onset_hard[0] <= fast[0] + 1e-9               # its own onset is among the candidates


@pytest.mark.slow
def test_the_default_search_is_confirmed_by_kvaerno5_and_a_fifth_of_the_step():
    weak = ej.paper_gains()._replace(K2=np.full(2, 5.0))
    config = FalsifyConfig(starts=4, iterations=3, learning_rate=0.1,
                           sim=ej.SimConfig(ej.ImplicitKick(2e-3), horizon=1.0))
    result = falsify(weak, DIST, config)
    checked = confirm(weak, DIST, result.u[result.order[:1]], config)
    np.testing.assert_allclose(checked.fast, result.hard[result.order[:1]], rtol=1e-9, atol=1e-12)
    assert checked.fine[0] == pytest.approx(checked.accurate[0], abs=2e-3)   # dt 4e-4 against Kvaerno5
    assert checked.fast[0] == pytest.approx(checked.accurate[0], abs=2e-2)
    assert checked.verdict[0] == ("violation" if checked.accurate[0] <= 0 else
                                  "numerical" if min(checked.fast[0], checked.fine[0]) <= 0 else "holds")


def test_a_damaged_search_checkpoint_falls_back_to_the_previous_generation(tmp_path):
    """resume_state: the newest checkpoint cut short -> the previous generation's state; both damaged -> a
    ValueError naming the files; none yet -> the fresh state."""
    from tuning.falsify import initial_state, resume_state, save_state

    config = FalsifyConfig(starts=3)
    fresh = initial_state(config, 2)
    path = tmp_path / "checkpoint.npz"
    assert resume_state(path, fresh) is fresh
    for k in (1, 2):
        save_state(path, fresh._replace(iteration=k, history=[{"iteration": i} for i in range(k + 1)]))
    assert resume_state(path, fresh).iteration == 2
    path.write_bytes(path.read_bytes()[:100])
    assert resume_state(path, fresh).iteration == 1
    (tmp_path / "checkpoint.prev.npz").write_bytes(b"")
    with pytest.raises(ValueError, match=r"checkpoint.npz = damaged .*checkpoint.prev.npz is not usable"):
        resume_state(path, fresh)


@pytest.mark.slow
def test_the_starts_are_the_worst_of_the_screen():
    """screen x starts scenarios of the stream are simulated once; the starts are the worst of them, worst first,
    and the search's first evaluation of them gives the screen's values back (same scenarios, same simulation)."""
    weak = ej.paper_gains()._replace(K2=np.full(2, 5.0))
    config = FalsifyConfig(starts=3, screen=4, iterations=1, learning_rate=0.1, sim=SHORT)
    result = falsify(weak, DIST, config)
    expected = evaluate_points(weak, DIST, unit_draws(config.seed, range(12), 2), config)
    np.testing.assert_allclose(result.screen_hard, expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(result.start_index, np.argsort(expected, kind="stable")[:3])
    np.testing.assert_allclose(result.start_hard, expected[result.start_index], rtol=1e-9, atol=1e-12)
    assert np.all(result.hard <= result.start_hard) and result.hard.min() <= expected.min()
    unscreened = falsify(weak, DIST, FalsifyConfig(starts=3, screen=1, iterations=0, sim=SHORT))
    assert len(unscreened.screen_hard) == 0 and list(unscreened.start_index) == [0, 1, 2]
    np.testing.assert_allclose(unscreened.start_hard, expected[:3], rtol=1e-9, atol=1e-12)


def test_the_pd_search_descends_beyond_the_crossing():
    """PD is defined outside the envelope, so its runs go on after a crossing and the margin is the deepest
    excursion: a crossed start's soft objective is finite with a finite, non-zero gradient (it is not the flat
    -1 of an ended run), it tracks the hard margin (soft_gap), and a few steps go below the screen's worst."""
    sim = ej.SimConfig(ej.RK4(2e-3), horizon=6.0, controller="pd")
    dist = ScenarioDistribution(onset=(1.0, 3.0), p0_fraction=0.8)
    config = FalsifyConfig(starts=4, screen=4, iterations=4, learning_rate=0.1, sim=sim)
    result = falsify(ej.paper_gains(), dist, config)
    assert result.screen_hard.min() < 0                             # PD crosses on this distribution
    assert all(np.isfinite(row["mean_soft"]) for row in result.history)
    sharpness = [row["sharpness"] for row in result.history]           # annealed from 200 to log(N) / 0.01
    assert sharpness[0] == 200.0 and sharpness[-1] == pytest.approx(np.log(601 * 2) / 0.01)
    assert np.all(np.diff(sharpness) > 0)
    assert result.history[-1]["soft_gap"] <= config.gap_tolerance     # the soft-min tracks the hard worst
    assert result.hard.min() < result.screen_hard.min() - 1e-3
    assert result.history[-1]["best"] < result.history[0]["best"]


@pytest.mark.slow     # 85-95 s each (a reverse-mode compilation per objective): the smoothed one of the metrics;
# peak_torque and torque_variation, node metrics, run end to end in tests/test_falsify_cli.py
@pytest.mark.parametrize("objective, metric", [("settling", "settling_time_005")])
def test_requirement_objectives_are_the_tuners_metrics(objective, metric):
    """A requirement objective's hard value is minus the simulator's metric (times censored at the horizon, as
    in the tuner's sign-off), and its soft value is the tuner's surrogate, close to it."""
    from tuning.sampling import scenarios_from_unit

    config = FalsifyConfig(objective=objective, sim=SHORT)
    u = unit_draws(5, range(3), 2)
    hard = evaluate_points(ej.paper_gains(), DIST, u, config)
    res = ej.simulate(ej.paper_gains(), scenarios_from_unit(DIST, u, ej.paper_gains()), SHORT)
    expected = np.asarray(getattr(res.metrics, metric))
    if objective == "settling":
        expected = np.minimum(expected, SHORT.horizon)
    np.testing.assert_allclose(-hard, expected, rtol=1e-12)
    gains, held = jax.tree.map(jnp.asarray, ej.paper_gains()), jnp.asarray(held_columns(2))
    soft = search_values(jnp.asarray(u), jnp.asarray(u), held, gains, DIST, config, Execution()).soft
    np.testing.assert_allclose(np.asarray(soft), hard, rtol=0.05, atol=0.05)


def test_a_stalled_start_restarts_from_the_screens_next_worst():
    """_restart_stalled: a start stalled for ``patience`` iterations takes the screen's next unused worst
    scenario (its held columns too), with zeroed Adam moments and a fresh life; the others are untouched, and
    once the screen is used up nothing restarts."""
    from tuning.falsify import _restart_stalled, initial_state, start_points

    config = FalsifyConfig(starts=2, screen=3, patience=2)
    screen_hard = np.array([0.5, 0.1, 0.4, 0.3, 0.2, 0.6])      # order: 1, 4, 3, 2, 0, 5
    state = initial_state(config, 2, [1, 4], screen_hard)
    moments = jax.tree.map(lambda leaf: jnp.ones_like(leaf) if np.shape(leaf) == state.u.shape else leaf,
                           state.opt_state)
    state = state._replace(stalled=np.array([2, 1]), life_best=np.array([0.05, 0.08]), opt_state=moments)
    restarted = _restart_stalled(state, config, 2)
    assert list(restarted.start_index) == [3, 4] and restarted.restarts == 1
    np.testing.assert_array_equal(restarted.u[0], start_points(config, 2, [3])[0])
    np.testing.assert_array_equal(restarted.u[1], state.u[1])
    assert list(restarted.stalled) == [0, 1] and restarted.life_best[0] == np.inf
    rows = [leaf for leaf in jax.tree.leaves(restarted.opt_state) if np.shape(leaf) == state.u.shape]
    assert rows and all(np.all(np.asarray(r)[0] == 0) and np.all(np.asarray(r)[1] == 1) for r in rows)
    used_up = restarted._replace(restarts=4, stalled=np.array([5, 5]))
    assert _restart_stalled(used_up, config, 2).restarts == 4


def test_the_onset_compass_step_keeps_only_what_is_worse_for_the_controller():
    """_onset_step: each start's onset +- its step; a start moves where one side is worse for the controller
    (lower value), and its best follows; elsewhere its step is halved and its point kept."""
    from tuning.falsify import _onset_step, initial_state
    from tuning.sampling import draw_columns

    weak = ej.paper_gains()._replace(K2=np.full(2, 5.0))
    config = FalsifyConfig(starts=3, screen=1, onset_step=0.2, sim=SHORT)
    state = initial_state(config, 2)
    hard = evaluate_points(weak, DIST, state.u, config)
    state = state._replace(best_hard=hard, life_best=hard)
    stepped = _onset_step(weak, DIST, config, state, hard, 2)
    column = draw_columns(2)["onset"]
    moved = stepped.u[:, column] != state.u[:, column]
    now = evaluate_points(weak, DIST, stepped.u, config)
    assert np.all(now[moved] < hard[moved]) and np.all(now[~moved] == hard[~moved])
    np.testing.assert_allclose(stepped.best_hard, np.minimum(now, hard), rtol=1e-12)
    np.testing.assert_array_equal(stepped.onset_steps, np.where(moved, 0.2, 0.1))
    other = np.arange(state.u.shape[1]) != column
    np.testing.assert_array_equal(stepped.u[:, other], state.u[:, other])
