"""The fast path's per-joint vector field (elppc_jax/per_joint.py) against the vector form it stands in for
(closed_loop.closed_loop_rates), on random states, for every controller and for the closed-form and autodiff
plants; and the vectorised sin/cos (elppc_jax/fast_trig.py) against jnp.sin/jnp.cos, values and derivatives."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from elppc_jax.closed_loop import closed_loop_rates, exogenous, initial_state
from elppc_jax.controllers import CONTROLLER_NAMES, controller_law
from elppc_jax.fast_trig import sincos
from elppc_jax.per_joint import closed_loop_rates_per_joint, join, law_per_joint, split


def random_state(rng, x0: ej.LoopState) -> ej.LoopState:
    """x0 perturbed on every leaf: angles inside the envelope, nonzero velocities, bristle and TD states."""
    return jax.tree.map(lambda a: a + 0.3 * rng.standard_normal(np.shape(a)), x0)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
@pytest.mark.parametrize("plant_name", ["closed-form", "autodiff"])
def test_per_joint_rates_equal_vector_rates(controller, plant_name):
    plant = ej.TWO_LINK if plant_name == "closed-form" else ej.planar_arm(2)
    law = controller_law(controller)
    rng = np.random.default_rng(3)
    gains = jax.tree.map(jnp.asarray, ej.paper_gains())
    scenario = jax.tree.map(jnp.asarray, ej.paper_case("paper-c"))
    x0 = initial_state(gains, scenario, jnp.float64, law)

    @jax.jit
    def both(x, t, faulted):
        ex = exogenous(t, gains, scenario, faulted)
        vector = closed_loop_rates(plant, x, ex, gains, scenario, law)
        rates_j, signals_j = closed_loop_rates_per_joint(plant, law_per_joint(controller), split(x), split(ex), gains,
                                                         split(scenario))
        return vector, (join(rates_j), join(signals_j))

    for k in range(8):
        x = random_state(rng, x0)
        (rates, signals), (rates_j, signals_j) = both(x, jnp.float64(1.7 * k), jnp.asarray(k % 2 == 1))
        for a, b in zip(jax.tree.leaves((rates, signals)), jax.tree.leaves((rates_j, signals_j))):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


def test_fast_path_simulation_equals_vector_path():
    """The same RK4 integration with the vector field in either form: the paper cases to rounding."""
    cases = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    config = ej.SimConfig(horizon=2.0)
    fast = ej.simulate(ej.paper_gains(), cases, config, record=True)
    slow = ej.simulate(ej.paper_gains(), cases, replace(config, vector_field="vector"), record=True)
    np.testing.assert_allclose(fast.trajectory.p, slow.trajectory.p, rtol=0, atol=1e-12)
    for name in ("ise", "fuel", "tv_total", "margin"):
        np.testing.assert_allclose(getattr(fast.metrics, name), getattr(slow.metrics, name), rtol=1e-10)


def test_sincos_matches_jnp_values_and_derivatives():
    x = jnp.asarray(np.concatenate([np.linspace(-100.0, 100.0, 200_001), [0.0, np.pi / 4, np.pi / 2, -np.pi, 1e5]]))
    s, c = jax.jit(sincos)(x)
    assert float(jnp.max(jnp.abs(s - jnp.sin(x)))) <= 4.5e-16
    assert float(jnp.max(jnp.abs(c - jnp.cos(x)))) <= 4.5e-16
    ds = jax.vmap(jax.grad(lambda y: sincos(y)[0]))(x[:1000])
    dc = jax.vmap(jax.grad(lambda y: sincos(y)[1]))(x[:1000])
    np.testing.assert_allclose(ds, jnp.cos(x[:1000]), atol=4.5e-16)
    np.testing.assert_allclose(dc, -jnp.sin(x[:1000]), atol=4.5e-16)
    assert np.all(np.isnan(np.asarray(sincos(jnp.asarray([np.nan, np.inf]))[0])))
    s32, c32 = sincos(jnp.asarray(x[:200_001], jnp.float32))
    x32 = np.asarray(jnp.asarray(x[:200_001], jnp.float32), np.float64)     # the float32 angles, exactly
    assert s32.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(s32, np.float64) - np.sin(x32))) <= 1.2e-7
    assert np.max(np.abs(np.asarray(c32, np.float64) - np.cos(x32))) <= 1.2e-7
