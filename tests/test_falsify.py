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
    config = FalsifyConfig(starts=8, iterations=6, learning_rate=0.1, sim=SHORT)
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
