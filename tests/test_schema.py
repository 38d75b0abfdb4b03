"""The one config schema (tuning.schema): `elppc config --show` prints valid TOML that reads back to the defaults,
every dataclass field of a config table is declared (once, on the field: its table and its dataclass refuse a bad
value with the same message), configs/ holds a loadable example per command, and every bad value is one error
naming table.field, the value and the allowed range (pure numpy: nothing is compiled)."""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import fields, replace
from pathlib import Path

import jax
import numpy as np
import pytest

from elppc_jax import SimConfig, paper_case, paper_gains
from tuning import documents, schema, tables
from tuning.config import read_toml
from tuning.objective import ObjectiveConfig
from tuning.requirements import Requirement, RequirementSettings
from tuning.sampling import DISTRIBUTION_TABLE, AdditiveFaultDistribution, ReferenceDistribution, \
    ScenarioDistribution, distribution_from_table
from tuning.falsify import FalsifyConfig
from tuning.falsify_config import FALSIFY_TABLE, FalsifyRunConfig
from tuning.sweep import SWEEP_TABLE, SweepConfig
from tuning.tune_config import TUNE_TABLE, tune_run_from_table
from tuning.tune_settings import AdversarialConfig, TuneConfig, TuneRunConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)


def _same_experiment(a, b) -> bool:
    leaves = zip(jax.tree.leaves((a.gains, a.scenario)), jax.tree.leaves((b.gains, b.scenario)))
    return (all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in leaves) and a.sim == b.sim
            and jax.tree.structure((a.gains, a.scenario)) == jax.tree.structure((b.gains, b.scenario)))


def _is_default(command: str, loaded) -> bool:
    if command == "simulate":
        from tuning.config import Experiment

        return _same_experiment(loaded, Experiment(paper_gains(), paper_case("paper-a"), SimConfig()))
    return loaded == {"tune": TuneRunConfig(), "sweep": SweepConfig(), "falsify": FalsifyRunConfig()}[command]


@pytest.mark.parametrize("command", schema.COMMANDS)
def test_show_is_toml_that_reads_back_to_the_defaults(command):
    text = documents.show(command)
    assert _is_default(command, documents.load(command, tomllib.loads(text)))
    keys = [line for line in text.splitlines() if re.match(r"^\w+ = ", line)]
    assert keys and all(re.search(r"  # \S", line) for line in keys), [k for k in keys if "  # " not in k]
    assert re.search(r"^dt = 0\.00(05|2) +# s; > 0 and finite; ", text, re.M)   # RK4's; tune: implicit-kick's


@pytest.mark.parametrize("command", schema.COMMANDS)
def test_config_show_command(command, capsys):
    from tuning.cli import main

    assert main(["config", "--show", command]) == 0
    assert capsys.readouterr().out == documents.show(command)


def test_config_show_needs_a_command(capsys):
    from tuning.cli import main

    with pytest.raises(SystemExit) as info:
        main(["config", "--show", "reproduce"])
    assert info.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_annotated_toml_round_trips_other_values():
    values = schema.defaults(SWEEP_TABLE)
    values.update(n=17, onset=(float("inf"), float("inf")), controller="pd", dt=2.5e-4)
    values["reference"] = {**values["reference"], "phase": (0.5, 0.5)}
    text = schema.annotated_toml(documents.document("sweep"), {"sweep": values})
    config = documents.load("sweep", tomllib.loads(text))
    assert (config.n, config.distribution.onset, config.sim.controller, config.sim.dt) == \
        (17, (float("inf"),) * 2, "pd", 2.5e-4)
    assert config.distribution.reference.phase == (0.5, 0.5)


def _notes_cover(table: schema.Table, cls: type, skip=()) -> None:
    names = [f.name for f in fields(cls) if f.name not in skip]
    for name in names:
        f = table[name]
        assert f.help or f.kind == schema.TABLE or f.unit, f"{cls.__name__}.{name} has no help"
        if f.kind in (schema.NUMBER, schema.INTEGER, schema.RANGE, schema.NUMBERS):
            assert f.check is not None, f"{cls.__name__}.{name} has no allowed range"


def test_every_dataclass_field_is_declared():
    _notes_cover(TUNE_TABLE, TuneConfig, skip=("sim", "spec", "objective"))
    _notes_cover(TUNE_TABLE, TuneRunConfig, skip=("tune", "distribution"))
    _notes_cover(TUNE_TABLE["objective"].table, ObjectiveConfig, skip=("requirements",))
    _notes_cover(TUNE_TABLE["requirements"].table, RequirementSettings, skip=("requirements", "on_constraints"))
    _notes_cover(SWEEP_TABLE, SweepConfig, skip=("sim", "distribution"))
    _notes_cover(FALSIFY_TABLE, FalsifyConfig, skip=("sim", "requirement"))
    _notes_cover(FALSIFY_TABLE, FalsifyRunConfig, skip=("search", "distribution"))
    _notes_cover(DISTRIBUTION_TABLE, ScenarioDistribution)
    _notes_cover(DISTRIBUTION_TABLE["reference"].table, ReferenceDistribution)
    _notes_cover(DISTRIBUTION_TABLE["additive_after"].table, AdditiveFaultDistribution)
    from tuning.config import SIMULATION_DEFAULTS, simulation_settings

    assert simulation_settings(SimConfig()) == SIMULATION_DEFAULTS


DECLARED = {       # every settings dataclass whose fields are declared with schema.option, and its TOML table
    TuneConfig: TUNE_TABLE, TuneRunConfig: TUNE_TABLE, AdversarialConfig: TUNE_TABLE["adversarial"].table,
    ObjectiveConfig: TUNE_TABLE["objective"].table, RequirementSettings: TUNE_TABLE["requirements"].table,
    FalsifyConfig: FALSIFY_TABLE, FalsifyRunConfig: FALSIFY_TABLE, SweepConfig: SWEEP_TABLE,
    ScenarioDistribution: DISTRIBUTION_TABLE, ReferenceDistribution: DISTRIBUTION_TABLE["reference"].table,
    AdditiveFaultDistribution: DISTRIBUTION_TABLE["additive_after"].table,
    Requirement: TUNE_TABLE["requirements"].table["settling"].table,
}
_GIVEN = {Requirement: {"metric": "settling"}}     # the fields a dataclass has no default for
_NUMBERS = (-1e7, -1.0, -0.5, 0.0, 0.3, 0.5, 0.85, 1.0, 1.5, 2.0, 4.5, 1e7, math.inf, -math.inf, math.nan)


def _refused_values(note: schema.Field) -> list:
    """Values of the field's kind that its rule refuses (each number the check fails, an unknown choice)."""
    if note.kind == schema.STRING:
        return ["no-such-choice"] if note.choices else []
    if note.kind == schema.BOOLEAN:
        return [1]                                      # not a boolean
    numbers = [int(x) for x in _NUMBERS[:-3] if x == int(x)] if note.kind == schema.INTEGER else list(_NUMBERS)
    bad = [x for x in numbers if note.check is not None and not note.check.ok(x)]
    return {schema.RANGE: [(x, x) for x in bad], schema.NUMBERS: [(x,) for x in bad]}.get(note.kind, bad)


@pytest.mark.parametrize("cls", list(DECLARED), ids=lambda c: c.__name__)
def test_each_option_is_declared_once_and_applied_by_its_table_and_its_dataclass(cls):
    """The table's field is the dataclass field's declaration; every value its rule refuses is refused by the
    reader and by the dataclass from Python with the same message (up to the table's path)."""
    table, tried = DECLARED[cls], 0
    for f in fields(cls):
        note = f.metadata.get(schema.OPTION)
        if note is None:
            assert f.name in ("sim", "spec", "objective", "requirements", "on_constraints", "tune", "distribution",
                              "adversarial", "search", "requirement", "reference", "additive_before",
                              "additive_after", "metric"), f"{cls.__name__}.{f.name} is not declared with schema.option"
            continue
        assert table[f.name].check is note.check and table[f.name].choices == note.choices
        for bad in _refused_values(replace(note, name=f.name)):
            with pytest.raises(ValueError) as by_table:
                schema.read(table, {f.name: list(bad) if isinstance(bad, tuple) else bad}, "table")
            with pytest.raises(ValueError) as by_class:
                cls(**_GIVEN.get(cls, {}), **{f.name: bad})
            tail = str(by_table.value).split(f"{f.name} = ", 1)[1]
            assert str(by_class.value).split(f"{f.name} = ", 1)[1] == tail, (cls.__name__, f.name, bad)
            tried += 1
    assert tried > 0


def test_defaults_come_from_the_dataclasses():
    assert TUNE_TABLE["iterations"].default == TuneConfig().iterations
    assert TUNE_TABLE["n_heldout"].default == TuneRunConfig().n_heldout
    assert TUNE_TABLE["objective"].table["w_fuel"].default == ObjectiveConfig().w_fuel
    assert TUNE_TABLE["requirements"].table["slack"].default == RequirementSettings().slack
    settling = TUNE_TABLE["requirements"].table["settling"].table
    assert settling["statements"].default == Requirement("settling").statements
    assert SWEEP_TABLE["chunk"].default == SweepConfig().chunk
    assert SWEEP_TABLE["onset"].default == ScenarioDistribution().onset
    np.testing.assert_array_equal(tables.GAINS["K2"].default, paper_gains().K2)


def _command_of(data: dict) -> str:
    return next((command for command in ("tune", "sweep", "falsify") if command in data), "simulate")


def test_configs_hold_a_loadable_example_per_command():
    commands = {}
    for path in sorted(CONFIGS.glob("*.toml")):
        data = read_toml(path)
        commands.setdefault(_command_of(data), []).append(path.name)
        documents.load(_command_of(data), data, str(path))
    assert set(commands) == set(schema.COMMANDS), commands
    assert documents.load("tune", read_toml(CONFIGS / "tune.toml")) == TuneRunConfig()   # as its header says


def test_read_converts_given_keys_only():
    values = schema.read(tables.SIMULATION, {"dt": 1, "max_adaptive_steps": 10}, "simulation")
    assert values == {"dt": 1.0, "max_adaptive_steps": 10} and isinstance(values["dt"], float)
    gains = schema.read(tables.GAINS, {"K1": 0.5, "mu_hat0": [1, 2]}, "gains")
    np.testing.assert_array_equal(gains["K1"], [0.5, 0.5])
    np.testing.assert_array_equal(gains["mu_hat0"], [1.0, 2.0])


NAN, INF = float("nan"), float("inf")
BAD = [
    # (command, [table] contents, substrings the message must contain)
    ("tune", {"iteratons": 3}, ["unknown key 'iteratons' in table [tune]; did you mean 'iterations'?"]),
    ("tune", {"objective": {"w_ise": "x"}}, ["tune.objective.w_ise = 'x': expected a number"]),
    ("tune", {"objective": {"w_ise": INF}}, ["tune.objective.w_ise = inf: allowed range is >= 0 and finite"]),
    ("tune", {"objective": {"requirement_alpha_inf": 5.0}},
     ["tune.objective.requirement_alpha_inf = 5: allowed range is < requirement_alpha0 = 4"]),
    ("tune", {"iterations": 2.5}, ["tune.iterations = 2.5: expected an integer"]),
    ("tune", {"iterations": True}, ["tune.iterations = true: expected an integer"]),
    ("tune", {"learning_rate": NAN}, ["tune.learning_rate = nan: allowed range is > 0 and finite"]),
    ("tune", {"dt": INF}, ["tune.dt = inf: allowed range is > 0 and finite"]),
    ("tune", {"dt": 7e-4}, ["tune.dt = 0.0007: must divide the output interval sample_interval = 0.01 s"]),
    ("tune", {"bounds": {"K2": [1.0, INF]}}, ["tune.bounds.K2 = [1, inf]", "allowed range is 0 < low < high"]),
    ("tune", {"bounds": {"k2": [1.0, 2.0]}}, ["[tune.bounds]", "did you mean 'K2'"]),
    ("tune", {"free": "K1"}, ["tune.free = 'K1': expected a list of names"]),
    ("tune", {"train": {"B_after": [0.0, 1.0]}}, ["tune.train.B_after = [0, 1]: allowed range is (0, 1]"]),
    ("tune", {"train": {"reference": {"frequency": [0.1, NAN]}}},
     ["tune.train.reference.frequency = [0.1, nan]: allowed range is >= 0 and finite"]),
    ("tune", {"gradient_mode": "backward"},
     ["tune.gradient_mode = 'backward': unknown gradient_mode; allowed values are auto"]),
    ("sweep", {"n": 0}, ["sweep.n = 0: allowed range is an integer >= 1"]),
    ("sweep", {"chunk": NAN}, ["sweep.chunk = nan: expected an integer"]),
    ("sweep", {"horizon": INF}, ["sweep.horizon = inf: allowed range is > 0 and finite"]),
    ("sweep", {"confidence": 1.0}, ["sweep.confidence = 1: allowed range is (0, 1)"]),
    ("sweep", {"controller": "lqr"},
     ["sweep.controller = 'lqr': unknown controller; allowed values are paper, log-ppc, pd"]),
    ("sweep", {"onset": [NAN, NAN]}, ["sweep.onset = [nan, nan]: allowed range is a time in seconds, or [inf, inf]"]),
    ("sweep", {"onset": [INF, 5.0]}, ["sweep.onset = [inf, 5]: low must be <= high"]),
    ("simulate", {"simulation": {"sample_interval": INF}},
     ["simulation.sample_interval = inf: allowed range is > 0 and finite"]),
    ("simulate", {"simulation": {"dt": NAN}}, ["simulation.dt = nan: allowed range is > 0 and finite"]),
    ("simulate", {"simulation": {"rtol": 1.0}}, ["simulation.rtol = 1: allowed range is (0, 1)"]),
    ("simulate", {"simulation": {"max_adaptive_steps": 0}},
     ["simulation.max_adaptive_steps = 0: allowed range is an integer >= 1"]),
    ("simulate", {"gains": {"K1": [0.1, NAN]}}, ["gains.K1 = nan (joint 2): allowed range is > 0 and <= 1e6"]),
    ("simulate", {"gains": {"sigma0": INF}}, ["gains.sigma0 = inf: allowed range is > 0 and <= 1e6"]),
    ("simulate", {"scenario": {"p0": [INF, 0.0]}}, ["scenario.p0 = inf (joint 1): allowed range is in [-1e6, 1e6]"]),
    ("simulate", {"scenario": {"faults": {"onset": NAN}}},
     ["scenario.faults.onset = nan: allowed range is a time, or inf for never"]),
    ("simulate", {"scenario": {"plant": {"g": -9.8}}}, ["scenario.plant.g = -9.8: allowed range is >= 0 and <= 1e6"]),
]


@pytest.mark.parametrize("command, table, needles", BAD, ids=[str(i) for i in range(len(BAD))])
def test_bad_values_name_the_field_value_and_range(command, table, needles):
    data = table if command == "simulate" else {command: table}
    with pytest.raises(ValueError) as info:
        documents.load(command, data, "bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml: ")
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"


def test_infinity_where_it_means_something():
    assert tune_run_from_table({"objective": {"fuel_cap": INF}}).tune.objective.fuel_cap == INF
    assert distribution_from_table({"onset": [INF, INF]}).onset == (INF, INF)
    from tuning.config import experiment_from_dict

    assert float(experiment_from_dict({"scenario": {"faults": {"onset": INF}}}).scenario.faults.onset) == INF


def test_unknown_table_of_a_command_file():
    with pytest.raises(ValueError, match=r"unknown key 'tuen' in the top level; did you mean 'tune'\?"):
        documents.load("tune", {"tuen": {}})
    with pytest.raises(ValueError, match=r"sweep = 3: expected a table \[sweep\]"):
        documents.load("sweep", {"sweep": 3})
