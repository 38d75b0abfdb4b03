"""The closed-loop vector field (elppc_jax/closed_loop.py, per-joint form) against the independent NumPy model
(tests/reference_model.py) at random states, for every controller, both fault regimes and both plants (closed
form and autodiff); and the vectorised sin/cos (elppc_jax/fast_trig.py) against jnp.sin/jnp.cos, values and
derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import elppc_jax as ej
from elppc_jax.closed_loop import closed_loop_rates, exogenous, initial_state
from elppc_jax.controllers import CONTROLLER_NAMES, controller as controller_of
from elppc_jax.fast_trig import sincos
from elppc_jax.joints import join, split
from tests.reference_model import RefParams, rhs


def _flat(x: ej.LoopState) -> np.ndarray:
    """The reference model's state order: p, p', w, z1, z2, mu_hat, costs."""
    return np.concatenate([np.asarray(a) for a in (x.plant.p, x.plant.pdot, x.plant.w, x.ctrl.z1, x.ctrl.z2,
                                                   x.ctrl.mu_hat, x.costs)])


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
@pytest.mark.parametrize("plant_name", ["closed-form", "autodiff"])
def test_rates_match_the_independent_model(controller, plant_name):
    plant = ej.TWO_LINK if plant_name == "closed-form" else ej.planar_arm(2)
    law = controller_of(controller)
    rng = np.random.default_rng(3)
    gains = jax.tree.map(jnp.asarray, ej.paper_gains())
    scenario = jax.tree.map(jnp.asarray, ej.paper_case("paper-c"))
    x0 = initial_state(gains, scenario, jnp.float64, law)

    @jax.jit
    def rates(x, t, faulted):
        ex = exogenous(t, gains, scenario, faulted)
        r, s = closed_loop_rates(plant, law, split(x), split(ex), gains, split(scenario))
        return join(r), join(s)

    P = RefParams(tracking=True, controller=controller)
    for k in range(8):
        t, after = 1.7 * k, k % 2 == 1
        x = jax.tree.map(lambda a: a + 0.3 * rng.standard_normal(np.shape(a)), x0)
        ex = exogenous(jnp.float64(t), gains, scenario, jnp.asarray(after))    # p inside the envelope at t
        p = np.asarray(ex.pd) + 0.8 * np.asarray(ex.alpha) * rng.uniform(-1, 1, 2)
        x = x._replace(plant=x.plant._replace(p=jnp.asarray(p)))
        r, _ = rates(x, jnp.float64(t), jnp.asarray(after))
        np.testing.assert_allclose(_flat(r), rhs(t, _flat(x), P, after), rtol=1e-10, atol=1e-10)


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
