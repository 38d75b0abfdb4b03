"""The ``[tune]`` table of a TOML config -> ``TuneRunConfig``, through ``TUNE_TABLE`` (the schema of [tune] and
its sub-tables, read by ``tuning.schema.read``). ``elppc config --show tune`` prints every key with its default,
unit, allowed range and help; in short:

    [tune]
    iterations = 30            learning_rate = 0.3      gradient_mode = "auto"    # or "forward", "reverse"
    free = ["K1", "K2", "gamma", "sigma0"]
    n_train_random = 61        train_seed = 0           n_heldout = 1000          heldout_seed = 1
    n_accurate = 64   n_accurate_sample = 8   validation_tolerance = 0.01   accurate_rtol = 1e-6   accurate_atol = 1e-8
    n_trust_probe = 64         trust_tolerance = 1e-4   gap_tolerance = 0.05   ascent_tolerance = 0.01
    chaos_factor = 100
    line_search = [2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]       # step factors tried at once; [] = halving
    quasi_newton = true        # after Adam converges: projected L-BFGS until it converges too
    tolerance = 1e-4   quasi_newton_tolerance = 1e-6   patience = 3   # the phases' convergence rules
    horizon = 20.0             integrator = "implicit-kick"   dt = 2e-3     # or "rk4" (dt 5e-4, gap_tolerance 1e-3)
    time_model = "sampled"     controller_period = 1e-3  # tune for a controller running every Ts (ZOH)
    [tune.bounds]              K2 = [1.0, 1000.0]   gamma = [0.3, 3.0]   ...
    [tune.objective]           w_ise = 1.0  w_fuel = 0.3  w_tv = 0.2  aggregate = "mean"  margin = 0.05 ...
    [tune.requirements]        window = 1.0  penalty = 1000  slack = 0.02 ...   # constraints, signed off held-out
    [tune.requirements.settling]   statements = ["mean", "q90", "q99"]  relative_limit = 1.0  absolute_limit = inf
                               (also recovery, peak_torque, torque_variation, fuel, late_envelope)
    [tune.train]               the scenario distribution (tuning.sampling), for training and held-out sets
    [tune.adversarial]         rounds = 0  add = 4  starts = 32  iterations = 10  objective = "margin"
                                                                       # robust tuning (--adversarial K)

The defaults are those of the dataclasses the table builds (TuneConfig, TuneRunConfig, ObjectiveConfig,
ParameterSpec, ScenarioDistribution); the kinds, units, ranges and help are declared here, next to the reader.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Mapping

from elppc_jax import TUNABLE_FIELDS
from elppc_jax.validation import validate_config

from .config import simulation_over, simulation_settings
from .objective import ObjectiveConfig
from .parameters import ParameterSpec
from .requirements import METRICS, UNITS, Requirement, RequirementSettings
from .sampling import DISTRIBUTION_TABLE, distribution_from_values
from .schema import NAMES, RANGE, TABLE, Check, Field, Table, built, from_dataclass, read
from .tables import SIMULATION
from .tune_settings import AdversarialConfig, TuneConfig, TuneRunConfig

_REQUIREMENT_HELP = {
    "settling": "last time max_i |p_e,i| > 0.05 rad",
    "recovery": "last time after the fault onset that max_i |p_e,i| > 0.05 rad, minus the onset",
    "peak_torque": "max over t and joints of |u|",
    "torque_variation": "total variation of u on [0, T]",
    "fuel": "int ||u||^2 dt",
    "late_envelope": "max after the window of |p_e| / ((1 - margin) alpha_req)",
}


def _requirement_table(metric: str) -> Table:
    """The table of one requirement: ``Requirement``'s fields as declared, the absolute limit in the metric's
    unit."""
    own = from_dataclass(Requirement(metric), skip=("metric",))
    return Table(tuple(replace(f, unit=UNITS[metric]) if f.name == "absolute_limit" else f for f in own),
                 help=_REQUIREMENT_HELP[metric])


REQUIREMENTS_TABLE = Table(
    from_dataclass(RequirementSettings(), skip=("requirements", "on_constraints"))
    + tuple(Field(m, TABLE, help=_REQUIREMENT_HELP[m], table=_requirement_table(m)) for m in METRICS),
    help="requirements over the scenario distribution, each relative to the initial gains and/or absolute "
         "(tuning.requirements); signed off on the held-out set")


def requirements_from_values(values: Mapping[str, Any]) -> RequirementSettings:
    """RequirementSettings from the read [tune.requirements] values (a metric's missing table keeps its
    default)."""
    rules = tuple(Requirement(m, **values.get(m, {})) for m in METRICS)
    rest = {k: v for k, v in values.items() if k not in METRICS}
    return RequirementSettings(requirements=rules, **rest)  # its messages name tune.requirements


_ADVERSARIAL = Table(from_dataclass(AdversarialConfig()),
                     help="robust tuning: rounds alternated with a worst-case search (tuning.adversarial)")

_GAIN_UNITS = {"gamma": "1/s", "c0": "1/s"}
_BOUNDS = Table(tuple(
    Field(name, RANGE, bounds, _GAIN_UNITS.get(name, ""), Check(lambda x: 0 < x < math.inf, "0 < low < high < inf"),
          f"box of the tuned {name}")
    for name, bounds in ParameterSpec().bounds.items()), help="bounds of the tuned gains, [low, high]")

_SIM_KEYS = ("integrator", "horizon", "dt", "time_model", "controller_period")
_TUNE_FIELDS = from_dataclass(TuneConfig(), skip=("sim", "spec", "objective"))
_RUN_FIELDS = from_dataclass(TuneRunConfig(), skip=("tune", "distribution", "adversarial"))
OBJECTIVE_TABLE = Table(from_dataclass(ObjectiveConfig(), skip=("requirements",)),
                   help="the objective and the requirement envelope")

TUNE_TABLE = Table(
    _TUNE_FIELDS + _RUN_FIELDS
    + SIMULATION.select(_SIM_KEYS, simulation_settings(TuneConfig().sim))
    + (Field("free", NAMES, ParameterSpec().free, choices=TUNABLE_FIELDS, help="the tuned gains"),
       Field("bounds", TABLE, help=_BOUNDS.help, table=_BOUNDS),
       Field("objective", TABLE, help=OBJECTIVE_TABLE.help, table=OBJECTIVE_TABLE),
       Field("requirements", TABLE, help=REQUIREMENTS_TABLE.help, table=REQUIREMENTS_TABLE),
       Field("train", TABLE, help="the scenario distribution of the training, trust-probe and held-out sets",
             table=DISTRIBUTION_TABLE),
       Field("adversarial", TABLE, help=_ADVERSARIAL.help, table=_ADVERSARIAL)),
    help="gain tuning: optimiser, scenario sets, validation, simulation")
"""The [tune] table: TuneConfig's and TuneRunConfig's own keys, horizon, dt, time_model and controller_period of
the simulation, free, and the sub-tables [tune.bounds], [tune.objective] and [tune.train]."""


def tune_run_from_table(table: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> TuneRunConfig:
    """TuneRunConfig from a [tune] table (``TUNE_TABLE``); ``overrides`` (e.g. from flags; None: not given) win
    over the table. Missing keys keep the dataclasses' defaults; every error is a ValueError naming
    ``tune.<key>`` (or ``tune.<table>.<key>``), the value and the allowed range."""
    table = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    values = read(TUNE_TABLE, table, "tune")
    spec = ParameterSpec(**({"free": values["free"]} if "free" in values else {}), bounds=values.get("bounds", {}))
    sim = simulation_over(TuneConfig().sim, {k: values[k] for k in _SIM_KEYS if k in values}, "tune")
    validate_config(sim)
    objective = built(ObjectiveConfig, dict(values.get("objective", {}),
                                            requirements=requirements_from_values(values.get("requirements", {}))),
                      "tune.objective", prefix="objective")
    # TuneConfig, AdversarialConfig and TuneRunConfig name their fields as the [tune] table does
    tune = TuneConfig(sim=sim, spec=spec, objective=objective,
                      **{f.name: values[f.name] for f in _TUNE_FIELDS if f.name in values})
    extra: dict[str, Any] = ({"distribution": distribution_from_values(values["train"], "tune.train")}
                             if "train" in values else {})
    if "adversarial" in values:
        extra["adversarial"] = AdversarialConfig(**values["adversarial"])
    return TuneRunConfig(tune=tune, **{f.name: values[f.name] for f in _RUN_FIELDS if f.name in values}, **extra)
