"""An objective term cannot lose its gradient: the tuner differentiates the loss with respect to the summary
fields in ``tuning.programs.DIFFERENTIATED`` only, so every other float field of ``objective.Summary`` must enter
the loss through no smooth path (the hard margin, the flags and the trust metrics decide acceptance, not the
loss's slope). A term added to the Summary and left out of DIFFERENTIATED fails here (no simulation: combine
alone, on random per-scenario summaries with every penalty active)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tuning.objective import CostScale, ObjectiveConfig, Summary, combine
from tuning.programs import DIFFERENTIATED


def test_the_loss_has_no_slope_in_a_summary_field_left_out_of_the_gradient():
    obj = ObjectiveConfig(fuel_cap=0.9, barrier_weight=0.1)        # the fuel penalty and the barrier active
    metrics = obj.requirements.metrics
    rng = np.random.default_rng(0)
    B, M = 8, len(metrics)
    positive = lambda *shape: jnp.asarray(rng.uniform(0.5, 1.5, shape))  # noqa: E731
    summary = Summary(ise=positive(B), fuel=positive(B), tv=positive(B), softmin_terms=-200 * positive(B),
                      min_margin=positive(B) / 4, crossed=jnp.zeros(B, bool), trust=positive(B, 2) / 100,
                      requirements=1.05 * positive(B, M))
    scale = CostScale(positive(B), positive(B) / 2, positive(B), positive(B, M))
    floats = [name for name in Summary._fields if jnp.issubdtype(getattr(summary, name).dtype, jnp.floating)]
    assert set(DIFFERENTIATED) <= set(floats)

    def loss(values: dict) -> jax.Array:
        return combine(summary._replace(**values), scale, obj).loss

    assert np.isfinite(float(loss({})))
    grads = jax.grad(loss)({name: getattr(summary, name) for name in floats})
    for name in floats:
        slope = float(jnp.max(jnp.abs(grads[name])))
        if name in DIFFERENTIATED:
            assert slope > 0, f"{name} is differentiated but the loss does not depend on it"
        else:
            assert slope == 0, f"the loss depends smoothly on Summary.{name}, which DIFFERENTIATED leaves out"


def test_the_summary_ignores_the_fields_only_the_loss_reads():
    """The simulation programs are compiled for ``programs.simulated_objective`` (the ``COMBINE_ONLY`` fields at
    their defaults), so ``summarise`` must not read those fields: every one of them changed, the Summary of the
    same runs is the same, bit for bit."""
    from dataclasses import replace

    import elppc_jax as ej
    from tuning.objective import summarise
    from tuning.programs import COMBINE_ONLY, simulated_objective

    scenarios = ej.stack_scenarios([ej.paper_case(c) for c in ej.PAPER_CASES])
    run = ej.simulate(ej.paper_gains(), scenarios, ej.SimConfig(ej.RK4(1e-3), horizon=1.0))
    changed = {"w_ise": 2.0, "w_fuel": 0.7, "w_tv": 0.9, "aggregate": "cvar", "cvar_level": 0.6,
               "smoothmax_temperature": 5.0, "barrier_weight": 0.3, "fuel_cap": 1.2, "fuel_penalty": 10.0,
               "fuel_slack": 0.1}
    assert set(changed) == set(COMBINE_ONLY)
    default, other = ObjectiveConfig(), replace(ObjectiveConfig(), **changed)
    assert simulated_objective(other) == default
    a, b = (summarise(run.trajectory, run.metrics, obj, scenarios.faults.onset) for obj in (default, other))
    for name in Summary._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name)
