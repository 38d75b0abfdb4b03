"""TOML configs: a full config equals the built-in case, scalars broadcast, and every bad input is a ValueError
that names its field (pure numpy: nothing here is traced or compiled)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from elppc_jax import PAPER_CASES, SimConfig, paper_case, paper_gains
from tuning.config import Experiment, experiment_from_dict, load_config, load_gains, read_toml, sample_steps
from tuning.toml_dump import dump_experiment

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def assert_same(a: Experiment, b: Experiment) -> None:
    for x, y in zip(jax.tree.leaves((a.gains, a.scenario)), jax.tree.leaves((b.gains, b.scenario))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert jax.tree.structure((a.gains, a.scenario)) == jax.tree.structure((b.gains, b.scenario))
    assert a.sim == b.sim


def test_full_config_equals_builtin_case():
    assert_same(load_config(CONFIGS / "paper-c.toml"), Experiment(paper_gains(), paper_case("paper-c"), SimConfig()))


@pytest.mark.parametrize("case", PAPER_CASES)
def test_dumped_config_reads_back_identical(case, tmp_path):
    exp = experiment_from_dict({"case": case, "simulation": {"dt": 2.5e-4, "horizon": 3.0}})
    path = tmp_path / "resolved.toml"
    path.write_text(dump_experiment(exp, "header\nline two"))
    assert_same(load_config(path), exp)


def test_example_configs_load():
    """The simulate configs of configs/ (the [tune], [sweep] and [falsify] examples: tests/test_schema.py)."""
    paths = [p for p in sorted(CONFIGS.glob("*.toml")) if not {"tune", "sweep", "falsify"} & set(read_toml(p))]
    assert len(paths) >= 2
    for path in paths:
        load_config(path)


def test_scalar_broadcasts_to_every_joint():
    exp = experiment_from_dict({"gains": {"K1": 0.5}, "scenario": {"pdot0": 0.25, "friction": {"chi0": 300}}})
    np.testing.assert_array_equal(exp.gains.K1, [0.5, 0.5])
    np.testing.assert_array_equal(exp.scenario.pdot0, [0.25, 0.25])
    np.testing.assert_array_equal(exp.scenario.friction.chi0, [300.0, 300.0])


def test_override_keeps_the_rest_of_the_case():
    exp = experiment_from_dict({"case": "paper-c", "scenario": {"faults": {"onset": 7.5, "B_after": [0.5, 0.4]}}})
    base = paper_case("paper-c")
    assert float(exp.scenario.faults.onset) == 7.5
    np.testing.assert_array_equal(exp.scenario.faults.B_after, [0.5, 0.4])
    np.testing.assert_array_equal(exp.scenario.reference.phase, base.reference.phase)
    np.testing.assert_array_equal(exp.scenario.faults.additive_after.constant, base.faults.additive_after.constant)


def test_no_case_starts_from_paper_a_and_inf_onset_parses(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[scenario.faults]\nonset = inf\n")
    assert_same(load_config(path), Experiment(paper_gains(), paper_case("paper-a"), SimConfig()))


def test_simulation_settings_and_overrides():
    exp = experiment_from_dict({"simulation": {"dt": 2e-4, "horizon": 2.0, "sample_interval": 0.02,
                                               "dtype": "float32"}}, simulation={"horizon": 1.0, "dt": None})
    assert (exp.sim.dt, exp.sim.horizon, exp.sim.sample_interval, exp.sim.dtype) == (2e-4, 1.0, 0.02, "float32")
    assert sample_steps(0.01, 5e-4) == 20


def test_gains_file_with_only_a_gains_table(tmp_path):
    path = tmp_path / "gains.toml"
    path.write_text("[gains]\nK1 = 0.2\nK2 = [80.0, 90.0]\n")
    gains = load_gains(path)
    np.testing.assert_array_equal(gains.K1, [0.2, 0.2])
    np.testing.assert_array_equal(gains.K2, [80.0, 90.0])
    np.testing.assert_array_equal(gains.gamma, paper_gains().gamma)
    np.testing.assert_array_equal(load_config(path).gains.K2, [80.0, 90.0])


def test_gains_file_rejects_other_tables(tmp_path):
    path = tmp_path / "gains.toml"
    path.write_text("[gains]\nK1 = 0.2\n[scenario]\np0 = 1.0\n")
    with pytest.raises(ValueError, match="'scenario'.*only a \\[gains\\] table"):
        load_gains(path)
    path.write_text("[gains]\nK1 = -0.2\n")
    with pytest.raises(ValueError, match="gains.K1"):
        load_gains(path)


BAD = [
    # (config, substrings the message must contain)
    ({"gains": {"k1": 1.0}}, ["'k1'", "[gains]", "did you mean 'K1'"]),
    ({"scenario": {"faults": {"B_afer": 0.5}}}, ["'B_afer'", "[scenario.faults]", "did you mean 'B_after'"]),
    ({"scenario": {"faults": {"additive_after": {"amplitud": 1.0}}}},
     ["[scenario.faults.additive_after]", "'amplitude'"]),
    ({"simulaton": {"dt": 1e-3}}, ["'simulaton'", "top level", "did you mean 'simulation'"]),
    ({"simulation": {"horizn": 1.0}}, ["[simulation]", "'horizon'"]),
    ({"case": "paper-d"}, ["case", "paper-a"]),
    ({"scenario": {"p0": [1.0, 2.0, 3.0]}}, ["scenario.p0", "2 values", "3"]),
    ({"gains": {"alpha0": [4.0]}}, ["gains.alpha0", "2 values"]),
    ({"gains": {"sigma0": [0.1, 0.1]}}, ["gains.sigma0", "single number"]),
    ({"gains": {"K1": "big"}}, ["gains.K1", "number"]),
    ({"scenario": {"reference": 1.0}}, ["scenario.reference", "table"]),
    ({"gains": {"K2": -1.0}}, ["gains.K2", "> 0"]),
    ({"gains": {"K1": [0.1, 0.0]}}, ["gains.K1", "joint 2"]),
    ({"gains": {"gamma": 0.0}}, ["gains.gamma"]),
    ({"gains": {"sigma0": 0.0}}, ["gains.sigma0"]),
    ({"gains": {"c0": -50.0}}, ["gains.c0"]),
    ({"case": "paper-b", "scenario": {"faults": {"b_low_after": 0.0}}}, ["b_low_after", "(0, 1]"]),
    ({"case": "paper-b", "scenario": {"faults": {"b_low_before": 1.5}}}, ["b_low_before", "(0, 1]"]),
    ({"case": "paper-b", "scenario": {"faults": {"B_after": [0.3, 0.05]}}}, ["B_after", "joint 2", "b_low_after"]),
    ({"case": "paper-b", "scenario": {"faults": {"B_before": 1.2}}}, ["B_before", "1]"]),
    ({"simulation": {"dt": 0.0}}, ["simulation.dt", "> 0"]),
    ({"simulation": {"dt": -1e-3}}, ["simulation.dt", "> 0"]),
    ({"simulation": {"horizon": 0.0}}, ["horizon", "> 0"]),
    ({"simulation": {"horizon": -5.0}}, ["horizon", "> 0"]),
    ({"simulation": {"sample_interval": 0.0003}}, ["sample_interval", "multiple of dt"]),
    ({"simulation": {"sample_interval": 0.0}}, ["sample_interval", "> 0"]),
    ({"simulation": {"dtype": "float16"}}, ["dtype", "float32"]),
    ({"simulation": {"integrator": "euler"}}, ["integrator", "rk4"]),
    ({"scenario": {"p0": [2.0, -4.5]}}, ["scenario.p0", "joint 2", "alpha0"]),
    ({"gains": {"alpha0": 2.0}}, ["scenario.p0", "joint 1", "alpha0 = 2"]),
    ({"case": "paper-c", "scenario": {"p0": [0.0, 5.5]}}, ["joint 2", "alpha0"]),
]


@pytest.mark.parametrize("data, needles", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_input_names_the_field(data, needles):
    with pytest.raises(ValueError) as info:
        experiment_from_dict(data, "bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml: ")
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"


def test_parse_error_gives_the_line_number(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[gains]\nK1 = 0.1\nK2 = \n")
    with pytest.raises(ValueError, match=r"broken.toml: not valid TOML: .*line 3"):
        load_config(path)


def test_missing_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


def test_paper_gains_file_is_the_paper():
    """configs/paper-gains.toml (the README's comparison example) loads to exactly the paper's gains."""
    loaded = load_gains(Path(__file__).resolve().parents[1] / "configs" / "paper-gains.toml")
    for a, b in zip(loaded, paper_gains()):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
