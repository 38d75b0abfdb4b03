"""Seeded scenario distributions (tuning/sampling.py): scenario k depends only on (seed, k), every sample is a
valid simulator input, fixed ranges fix their field, and bad tables are ValueErrors naming the field."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import elppc_jax as ej
from tuning.sampling import (AdditiveFaultDistribution, ReferenceDistribution, ScenarioDistribution,
                             distribution_from_table, distribution_to_table, n_draws, overlapping_rows,
                             sample_scenarios, scenario_fingerprints, scenarios_from_unit, unit_draws)

GAINS = ej.paper_gains()
DEFAULT = ScenarioDistribution()


def sample(indices, seed: int = 7, dist: ScenarioDistribution = DEFAULT) -> ej.Scenario:
    return sample_scenarios(dist, seed, list(indices), GAINS)


def assert_rows_equal(a: ej.Scenario, rows_a, b: ej.Scenario, rows_b) -> None:
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x)[rows_a], np.asarray(y)[rows_b])


def test_same_seed_same_batch():
    assert_rows_equal(sample(range(10)), slice(None), sample(range(10)), slice(None))


def test_the_unit_map_traced_equals_the_sampler():
    """``scenarios_from_unit`` on jax draws (the worst-case search's space) gives the sampler's scenarios, and its
    derivative with respect to the draws is the map's slope: (high - low) for a uniform field."""
    import jax.numpy as jnp

    u = unit_draws(7, range(4), 2)
    assert u.shape == (4, n_draws(2))
    traced = jax.jit(lambda v: scenarios_from_unit(DEFAULT, v, GAINS))(jnp.asarray(u))
    for x, y in zip(jax.tree.leaves(traced), jax.tree.leaves(sample(range(4)))):   # XLA's sin: last bits
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-14, atol=1e-15)
    onset_column = 2 * 2 + 1 + 5 * 2           # p0, pdot0, family, reference (the layout of n_draws)
    slope = jax.grad(lambda v: jnp.sum(scenarios_from_unit(DEFAULT, v, GAINS).faults.onset))(jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(slope[:, onset_column]), DEFAULT.onset[1] - DEFAULT.onset[0])
    assert np.all(np.isfinite(np.asarray(slope)))


def test_scenario_k_independent_of_batch_and_order():
    first, shifted, backwards = sample(range(10)), sample(range(5, 15)), sample(reversed(range(10)))
    assert_rows_equal(first, slice(5, 10), shifted, slice(0, 5))
    assert_rows_equal(first, slice(None), backwards, slice(None, None, -1))
    assert_rows_equal(first, [3], sample([3]), [0])


def test_different_seeds_and_indices_differ():
    a, b = sample(range(10), seed=7), sample(range(10), seed=8)
    assert not set(scenario_fingerprints(a)) & set(scenario_fingerprints(b))
    assert len(set(scenario_fingerprints(a))) == 10
    assert not np.allclose(a.p0, b.p0)


def test_batch_is_float64_and_valid():
    batch = sample(range(64))
    assert all(np.asarray(x).dtype == np.float64 and np.shape(x)[0] == 64 for x in jax.tree.leaves(batch))
    assert jax.tree.structure(batch) == jax.tree.structure(ej.stack_scenarios([ej.paper_case("paper-b")]))
    ej.validate_inputs(GAINS, batch, ej.SimConfig(), ej.TWO_LINK)


def test_sampled_values_inside_their_ranges():
    batch = sample(range(256))
    r = batch.reference
    pd0 = r.offset + r.amplitude * np.sin(r.phase)
    assert np.all(np.abs(batch.p0 - pd0) < DEFAULT.p0_fraction * GAINS.alpha0)
    sinusoid = r.amplitude[:, 0] > 0
    assert 0.3 < sinusoid.mean() < 0.7                       # sinusoid_probability = 0.5
    assert np.all(r.frequency[~sinusoid] == 0) and np.all(np.abs(r.offset[~sinusoid]) <= 1)
    assert np.all((batch.faults.onset >= 5) & (batch.faults.onset <= 15))
    assert np.all((batch.faults.B_after >= 0.15) & (batch.faults.B_after <= 1))
    masses = ej.paper_case("paper-b").plant.masses
    assert np.all(np.abs(batch.plant.masses / masses - 1) <= 0.2)
    np.testing.assert_array_equal(batch.friction.chi0, 280.0)  # friction_spread = 0


@pytest.mark.parametrize("name", ["onset", "B_after", "pdot0"])
def test_low_equal_high_fixes_the_field(name):
    value = {"onset": (12.5, 12.5), "B_after": (0.4, 0.4), "pdot0": (0.3, 0.3)}[name]
    batch = sample(range(20), dist=dataclasses.replace(DEFAULT, **{name: value}))
    leaf = {"onset": batch.faults.onset, "B_after": batch.faults.B_after, "pdot0": batch.pdot0}[name]
    np.testing.assert_array_equal(leaf, value[0])


def test_fixing_a_field_leaves_the_others_unchanged():
    fixed = ScenarioDistribution(onset=(8.0, 8.0), mass_spread=0.0, reference=ReferenceDistribution(
        sinusoid_probability=1.0, amplitude=(0.5, 0.5)), additive_after=AdditiveFaultDistribution(phase=(1.0, 1.0)))
    a, b = sample(range(12)), sample(range(12), dist=fixed)
    np.testing.assert_array_equal(b.faults.onset, 8.0)
    np.testing.assert_array_equal(b.plant.masses, np.broadcast_to(ej.paper_case("paper-b").plant.masses, (12, 2)))
    np.testing.assert_array_equal(b.reference.amplitude, 0.5)
    np.testing.assert_array_equal(b.faults.additive_after.phase, 1.0)
    for get in (lambda s: s.faults.B_after, lambda s: s.plant.lengths, lambda s: s.faults.additive_before.constant,
                lambda s: s.reference.frequency):
        np.testing.assert_array_equal(get(a)[a.reference.amplitude[:, 0] > 0], get(b)[a.reference.amplitude[:, 0] > 0])


def test_no_fault_distribution():
    batch = sample(range(4), dist=ScenarioDistribution(onset=(float("inf"), float("inf"))))
    assert np.all(np.isinf(batch.faults.onset))


def test_table_round_trip_and_partial_table():
    assert distribution_from_table({}) == DEFAULT
    assert distribution_from_table(distribution_to_table(DEFAULT)) == DEFAULT
    dist = distribution_from_table({"onset": [6, 7], "mass_spread": 0.1, "reference": {"phase": [0, 0]}})
    assert dist.onset == (6.0, 7.0) and dist.mass_spread == 0.1 and dist.reference.phase == (0.0, 0.0)
    assert dist.reference.amplitude == DEFAULT.reference.amplitude


@pytest.mark.parametrize("table, words", [
    ({"onsett": [5, 15]}, ["'onsett'", "[sweep]", "did you mean 'onset'"]),
    ({"reference": {"amplitud": [0, 1]}}, ["'amplitud'", "[sweep.reference]", "'amplitude'"]),
    ({"onset": [15, 5]}, ["sweep.onset", "[15, 5]", "low must be <= high"]),
    ({"onset": [5, 10, 15]}, ["sweep.onset", "[low, high]"]),
    ({"onset": 5}, ["sweep.onset", "[low, high]"]),
    ({"mass_spread": -0.2}, ["sweep.mass_spread", "-0.2", "0 <= spread < 1"]),
    ({"friction_spread": 1.5}, ["sweep.friction_spread", "1.5", "0 <= spread < 1"]),
    ({"p0_fraction": 1.0}, ["sweep.p0_fraction", "= 1:", "0 <= p0_fraction < 0.85"]),
    ({"p0_fraction": 0.9}, ["sweep.p0_fraction", "0.9", "< 0.85"]),
    ({"B_after": [0, 1]}, ["sweep.B_after", "[0, 1]", "(0, 1]"]),
    ({"b_low_after": 0.2}, ["sweep.b_low_after", "0.2", "B_after"]),
    ({"additive_after": {"amplitude": [-1, 1]}}, ["sweep.additive_after.amplitude", "[-1, 1]", ">= 0"]),
    ({"reference": {"sinusoid_probability": 2}}, ["sweep.reference.sinusoid_probability", "[0, 1]"]),
    ({"reference": 3}, ["sweep.reference", "expected a table"]),
    ({"base_case": "paper-z"}, ["sweep.base_case", "paper-z", "paper-a"]),
    ({"pdot0": ["a", 1]}, ["sweep.pdot0", "expected a number"]),
])
def test_bad_tables_name_the_field(table, words):
    with pytest.raises(ValueError) as err:
        distribution_from_table(table)
    assert all(word in str(err.value) for word in words), str(err.value)


def test_bad_seed_or_indices():
    with pytest.raises(ValueError, match="seed = -1"):
        sample_scenarios(DEFAULT, -1, [0], GAINS)
    with pytest.raises(ValueError, match=r"indices\[1\] = 1.5"):
        sample_scenarios(DEFAULT, 0, [0, 1.5], GAINS)
    with pytest.raises(ValueError, match="at least one"):
        sample_scenarios(DEFAULT, 0, [], GAINS)


def test_overlap_detection():
    train, held_out = sample(range(10)), sample(range(8, 20))
    assert overlapping_rows(train, held_out) == [0, 1]
    assert overlapping_rows(train, sample(range(10), seed=99)) == []
    negative_zero = train._replace(pdot0=-np.asarray(train.pdot0))      # -0.0 is the same scenario
    assert scenario_fingerprints(negative_zero) == scenario_fingerprints(train)


def test_short_simulation_of_sampled_scenarios_stays_inside_the_envelope():
    result = ej.simulate(GAINS, sample(range(8)), ej.SimConfig(horizon=1.0), record=False)
    metrics = result.metrics
    assert np.all(metrics.finite) and not np.any(metrics.violated)
    assert np.all(np.isfinite(metrics.ise)) and np.all(np.asarray(metrics.margin) > 0)
