"""The tuner's optimiser as optax transformations (tuning/optimiser.py): the trusted-gradient rule, the two-phase
switch and the projected BFGS direction, each a pure init/update whose state is all in opt_state; the whole
optimiser's state survives a checkpoint bit for bit (pure numpy and optax: nothing is simulated)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tuning.checkpoints import read_checkpoint, restore_opt_state, write_checkpoint
from tuning.optimiser import (ProjectedBFGSState, enter_second_phase, gradient_trust, phase, projected_bfgs,
                              trusted_gradient, tuner_optimiser, two_phase)
from tuning.quasi_newton import inverse_hessian
from tuning.tune_settings import TuneConfig


def _recording():
    """An inner transformation that returns what it receives (the gradient and the extra arguments)."""
    def update(grad, state, params=None, **extra):
        return (np.asarray(grad), extra), state

    return optax.GradientTransformationExtraArgs(lambda params: optax.EmptyState(), update)


def test_the_trusted_gradient_rule():
    """Non-finite: zeros; a norm above explode_factor x the median of the trusted norms: its direction; trusted
    norms enter the window (oldest out), untrusted ones do not."""
    rule = trusted_gradient(_recording(), explode_factor=10.0, window=3)
    state = rule.init(np.zeros(2))
    (used, extra), state = rule.update(np.array([3.0, 4.0]), state)        # no norms yet: its own norm
    assert extra["trusted"] and np.array_equal(used, [3.0, 4.0])
    (used, extra), state = rule.update(np.array([300.0, 400.0]), state)    # 500 > 10 x 5
    assert not extra["trusted"] and np.allclose(used, [0.6, 0.8]) and np.array_equal(extra["raw_grad"], [300, 400])
    (used, extra), state = rule.update(np.array([np.nan, 1.0]), state)
    assert not extra["trusted"] and np.array_equal(used, [0.0, 0.0])
    for g in ([0.0, 6.0], [0.0, 7.0], [0.0, 8.0]):
        _, state = rule.update(np.array(g), state)
    assert np.array_equal(state.norms, [6.0, 7.0, 8.0])                      # 5 left the window of 3
    assert gradient_trust(np.array([0.0, 70.0]), state.norms, 10.0) == (70.0, 7.0, True)
    assert gradient_trust(np.array([0.0, 71.0]), state.norms, 10.0)[2] is False


def test_two_phases_switch_and_keep_each_others_state():
    """Before the switch: the first's updates, the second still updated (it collects curvature); after: the
    second's updates and the first's state frozen."""
    first, second = optax.sgd(0.5, momentum=0.9), projected_bfgs(np.full(2, -10.0), np.full(2, 10.0))
    both = two_phase(first, second)
    params = np.array([1.0, 2.0])
    state = both.init(params)
    updates, state = both.update(np.array([1.0, 0.0]), state, params, raw_grad=np.array([1.0, 0.0]), trusted=True)
    np.testing.assert_array_equal(np.asarray(updates), [-0.5, 0.0])                  # sgd's step
    assert int(state.second.count) == 0 and np.array_equal(state.second.last_params, params)
    state = state._replace(phase=np.ones((), np.int64))
    frozen = state.first
    updates, state = both.update(np.array([0.5, 0.5]), state, params + updates, raw_grad=np.array([0.5, 0.5]),
                                 trusted=True)
    assert int(state.second.count) == 1                                                # the pair of the sgd step
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), state.first, frozen))
    assert float(np.asarray(updates) @ np.array([0.5, 0.5])) < 0                       # a descent direction


def test_projected_bfgs_pairs_only_from_trusted_gradients_and_obeys_the_secant_condition():
    """On a quadratic (gradient A x): after steps along its directions the kept pairs satisfy y = A s, H y = s
    for the newest; a step from an untrusted gradient adds no pair."""
    A = np.array([[3.0, 0.5], [0.5, 1.0]])
    bfgs = projected_bfgs(np.full(2, -10.0), np.full(2, 10.0))
    x = np.array([1.0, -1.0])
    state = bfgs.init(x)
    for _ in range(3):
        d, state = bfgs.update(A @ x, state, x, raw_grad=A @ x, trusted=True)
        x = x + 0.5 * d
    assert int(state.count) == 2
    s, y = np.asarray(state.s[1]), np.asarray(state.y[1])
    np.testing.assert_allclose(y, A @ s, rtol=1e-12)
    pairs = tuple((np.asarray(state.s[i]), np.asarray(state.y[i])) for i in range(2))
    np.testing.assert_allclose(inverse_hessian(pairs) @ y, s, rtol=1e-10)
    _, untrusted = bfgs.update(A @ x, state._replace(last_trusted=np.asarray(False)), x, raw_grad=A @ x,
                               trusted=True)
    assert int(untrusted.count) == int(state.count)


def test_a_bfgs_state_at_a_bound_holds_the_outward_coordinate():
    bfgs = projected_bfgs(np.array([0.0, -1.0]), np.array([1.0, 1.0]))
    x = np.array([0.0, 0.5])                                    # at the lower bound of the first coordinate
    d, _ = bfgs.update(np.array([2.0, 1.0]), bfgs.init(x), x)   # descent would leave the box: held
    assert d[0] == 0.0 and d[1] < 0


def test_the_tuners_optimiser_state_round_trips_a_checkpoint(tmp_path):
    """Through both phases with curvature pairs: written, read and restored into a fresh state's tree, the
    next update is bitwise the same as from the state in memory."""
    opt = tuner_optimiser(TuneConfig(), np.full(3, -5.0), np.full(3, 5.0))
    x, state = np.array([0.1, -0.2, 0.3]), None
    state = opt.init(x)
    rng = np.random.default_rng(0)
    for k in range(6):
        if k == 3:
            state = enter_second_phase(state)
        g = rng.normal(size=3)
        d, state = opt.update(g, state, x)
        x = x + 0.1 * np.asarray(d)
    assert phase(state) == "bfgs" and int(state.inner.second.count) > 0
    write_checkpoint(tmp_path / "c.npz", state, {}, {})
    leaves, _, meta = read_checkpoint(tmp_path / "c.npz")
    restored = restore_opt_state(tmp_path / "c.npz", opt.init(x), leaves, meta)
    g = rng.normal(size=3)
    a, state_a = opt.update(g, state, x)
    b, state_b = opt.update(g, restored, x)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert isinstance(state_b.inner.second, ProjectedBFGSState)
    for u, v in zip(jax.tree.leaves(state_a), jax.tree.leaves(state_b)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


@pytest.mark.parametrize("phase_name", ["adam", "bfgs"])
def test_phase_names(phase_name):
    state = tuner_optimiser(TuneConfig(), np.zeros(2), np.ones(2)).init(np.full(2, 0.5))
    state = enter_second_phase(state) if phase_name == "bfgs" else state
    assert phase(state) == phase_name
