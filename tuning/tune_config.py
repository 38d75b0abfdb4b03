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
from typing import Any, Mapping

from elppc_jax import TUNABLE_FIELDS
from elppc_jax.validation import validate_config

from .config import simulation_over, simulation_settings
from .objective import AGGREGATES, ObjectiveConfig
from .parameters import ParameterSpec
from .requirements import METRICS, STATEMENTS, UNITS, Requirement, RequirementSettings
from .sampling import DISTRIBUTION_TABLE, distribution_from_values
from .schema import BOOLEAN, COUNT, INTEGER, NAMES, NON_NEGATIVE, NUMBER, NUMBERS, OPEN_UNIT, POSITIVE, RANGE, \
    STRING, TABLE, Check, Field, Table, declare, defaults, from_dataclass, read
from .tables import SIMULATION
from .tune_settings import GRADIENT_MODES, AdversarialConfig, TuneConfig, TuneRunConfig

_TUNE_NOTES = {   # TuneConfig: the optimiser
    "iterations": declare(INTEGER, COUNT, help="maximum optimiser iterations"),
    "learning_rate": declare(NUMBER, POSITIVE, help="Adam's initial step on log(gains), cosine-decayed to 0.1x"),
    "clip_norm": declare(NUMBER, POSITIVE, help="global norm the gradient is clipped to"),
    "tolerance": declare(NUMBER, NON_NEGATIVE, help="relative loss change below which an Adam iteration is stable"),
    "quasi_newton_tolerance": declare(NUMBER, NON_NEGATIVE, help="the same for an L-BFGS iteration (finer: its "
                                      "steps are not Adam's normalised ones)"),
    "patience": declare(INTEGER, COUNT, help="stable iterations in a row that end the run (converged)"),
    "max_rejections": declare(INTEGER, COUNT, help="rejected steps in a row before the run stalls"),
    "gradient_mode": declare(STRING, choices=GRADIENT_MODES,
                             help="auto: forward (jacfwd) for few parameters and scenarios, else reverse"),
    "explode_factor": declare(NUMBER, POSITIVE, help="a gradient norm above this x the running median is not "
                              "trusted (its direction only is used)"),
    "trust_tolerance": declare(NUMBER, NON_NEGATIVE, help="rise of RK4's x2 chatter fraction over the start that "
                               "rejects a step"),
    "gap_tolerance": declare(NUMBER, NON_NEGATIVE, help="rise of the fuel quadrature gap over the start that "
                             "rejects a step (default: the integrator's, 0.05 for implicit-kick, 1e-3 for rk4)"),
    "ascent_tolerance": declare(NUMBER, NON_NEGATIVE, help="relative loss rise over the best accepted that "
                                "rejects a step"),
    "chaos_factor": declare(NUMBER, POSITIVE, help="a candidate whose gradient norm exceeds this x the running "
                            "median is rejected"),
    "line_search": declare(NUMBERS, Check(lambda x: 0 < x <= 4, "(0, 4], distinct"),
                           help="step factors tried at once; [] = one candidate, halved on rejection"),
    "quasi_newton": declare(BOOLEAN, help="once Adam has converged, go on along projected L-BFGS directions "
                            "until that converges too"),
}

_RUN_NOTES = {   # TuneRunConfig: the scenario sets and the validation
    "n_train_random": declare(INTEGER, COUNT, help="random training scenarios besides the paper's three cases"),
    "train_seed": declare(INTEGER, COUNT, help="seed of the training and trust-probe scenarios"),
    "n_heldout": declare(INTEGER, Check(lambda x: x >= 1, "an integer >= 1"), help="held-out scenarios"),
    "heldout_seed": declare(INTEGER, COUNT, help="seed of the held-out scenarios, != train_seed"),
    "n_trust_probe": declare(INTEGER, COUNT, help="further training-seed scenarios on which every step must keep "
                             "RK4's trust"),
    "n_accurate": declare(INTEGER, COUNT, help="most held-out scenarios RK4 does not trust re-checked by Kvaerno5"),
    "n_accurate_sample": declare(INTEGER, COUNT, help="seeded sample of the other held-out scenarios re-checked"),
    "validation_tolerance": declare(NUMBER, POSITIVE, help="relative change of mean ISE, fuel or margin under "
                                    "Kvaerno5 above which the result is not validated"),
    "accurate_rtol": declare(NUMBER, OPEN_UNIT, help="relative tolerance of the Kvaerno5 check"),
    "accurate_atol": declare(NUMBER, POSITIVE, help="absolute tolerance of the Kvaerno5 check"),
}

_OBJECTIVE_NOTES = {   # ObjectiveConfig
    "w_ise": declare(NUMBER, NON_NEGATIVE, help="weight of ISE (relative to the paper gains')"),
    "w_fuel": declare(NUMBER, NON_NEGATIVE, help="weight of fuel (relative to the paper gains')"),
    "w_tv": declare(NUMBER, NON_NEGATIVE, help="weight of the torque total variation (relative to the paper gains')"),
    "aggregate": declare(STRING, choices=AGGREGATES, help="over the batch: mean, CVaR or smooth max"),
    "cvar_level": declare(NUMBER, OPEN_UNIT, help="beta of CVaR: the mean of the worst (1 - beta) share"),
    "smoothmax_temperature": declare(NUMBER, POSITIVE, help="temperature of the smooth max"),
    "requirement_alpha0": declare(NUMBER, POSITIVE, "rad", help="required envelope at t = 0"),
    "requirement_alpha_inf": declare(NUMBER, POSITIVE, "rad", help="required envelope as t -> infinity, "
                                     "< requirement_alpha0"),
    "requirement_gamma": declare(NUMBER, POSITIVE, "1/s", help="rate of the required envelope"),
    "margin": declare(NUMBER, Check(lambda x: 0 <= x < 1, "[0, 1)"), help="m: |p_e| <= (1 - m) alpha_req"),
    "barrier_weight": declare(NUMBER, NON_NEGATIVE, help="mu of the log barrier on the soft-min margin"),
    "softmin_sharpness": declare(NUMBER, POSITIVE, help="k of the soft-min of the margin"),
    "fuel_cap": declare(NUMBER, Check(lambda x: x > 0, "> 0 (inf: no budget)"),
                        help="hard fuel budget, relative to the initial gains' mean fuel (default none: the "
                             "requirements carry fuel)"),
    "fuel_penalty": declare(NUMBER, NON_NEGATIVE, help="weight of the quadratic penalty near the fuel budget"),
    "fuel_slack": declare(NUMBER, NON_NEGATIVE, help="how far inside the budget the penalty starts"),
}

_LIMIT = Check(lambda x: x > 0, "> 0 (inf: none)")
_REQUIREMENT_HELP = {
    "settling": "last time max_i |p_e,i| > 0.05 rad",
    "recovery": "last time after the fault onset that max_i |p_e,i| > 0.05 rad, minus the onset",
    "peak_torque": "max over t and joints of |u|",
    "torque_variation": "total variation of u on [0, T]",
    "fuel": "int ||u||^2 dt",
    "late_envelope": "max after the window of |p_e| / ((1 - margin) alpha_req)",
}


def _requirement_table(metric: str) -> Table:
    default = Requirement(metric)
    return Table((
        Field("statements", NAMES, default.statements, choices=STATEMENTS,
              help="levels over the scenarios: mean, quantiles qXX, max (every scenario); [] = not required"),
        Field("relative_limit", NUMBER, default.relative_limit, check=_LIMIT,
              help="statement(tuned) <= this x statement(initial gains); 1 = no worse"),
        Field("absolute_limit", NUMBER, default.absolute_limit, UNITS[metric], _LIMIT,
              help="statement(tuned) <= this")), help=_REQUIREMENT_HELP[metric])


_REQUIREMENT_NOTES = {   # RequirementSettings
    "window": declare(NUMBER, NON_NEGATIVE, "s", help="initial window the late envelope leaves out"),
    "soft_band": declare(NUMBER, POSITIVE, "rad", help="eps of the sigmoid of the smooth settling and recovery "
                         "times (the gradient's)"),
    "sharpness": declare(NUMBER, POSITIVE, help="k of the late envelope's smooth max"),
    "penalty": declare(NUMBER, NON_NEGATIVE, help="weight of each requirement's quadratic penalty near its bound"),
    "slack": declare(NUMBER, Check(lambda x: 0 <= x < 1, "[0, 1)"),
                     help="how far inside its bound (relative) each requirement's penalty starts"),
}
REQUIREMENTS_TABLE = Table(
    from_dataclass(RequirementSettings(), _REQUIREMENT_NOTES, skip=("requirements", "on_constraints"))
    + tuple(Field(m, TABLE, help=_REQUIREMENT_HELP[m], table=_requirement_table(m)) for m in METRICS),
    help="requirements over the scenario distribution, each relative to the initial gains and/or absolute "
         "(tuning.requirements); signed off on the held-out set")


def requirements_from_values(values: Mapping[str, Any]) -> RequirementSettings:
    """RequirementSettings from the read [tune.requirements] values (a metric's missing table keeps its
    default)."""
    rules = tuple(Requirement(m, **values.get(m, {})) for m in METRICS)
    rest = {k: v for k, v in values.items() if k not in METRICS}
    return _build(RequirementSettings, dict(requirements=rules, **rest), "tune.requirements")


_ADVERSARIAL_NOTES = {   # AdversarialConfig
    "rounds": declare(INTEGER, COUNT, help="tuning rounds, each after a worst-case search (0: plain tuning; "
                      "--adversarial K sets 2 when 0)"),
    "add": declare(INTEGER, Check(lambda x: x >= 1, "an integer >= 1"),
                   help="worst scenarios each search adds as constraint scenarios (--adversarial K)"),
    "starts": declare(INTEGER, Check(lambda x: x >= 1, "an integer >= 1"), help="starts of each search"),
    "iterations": declare(INTEGER, COUNT, help="projected Adam steps of each search"),
    "learning_rate": declare(NUMBER, POSITIVE, help="the search's step, a fraction of each coordinate's range"),
    "seed": declare(INTEGER, COUNT, help="seed of the searches' starts, != heldout_seed"),
    "objective": declare(STRING, choices=("margin",) + METRICS, help="what the searches look for: the worst "
                         "requirement margin, or the worst value of a requirement metric (then held no worse on each "
                         "found scenario)"),
}
_ADVERSARIAL = Table(from_dataclass(AdversarialConfig(), _ADVERSARIAL_NOTES),
                     help="robust tuning: rounds alternated with a worst-case search (tuning.adversarial)")

_GAIN_UNITS = {"gamma": "1/s", "c0": "1/s"}
_BOUNDS = Table(tuple(
    Field(name, RANGE, bounds, _GAIN_UNITS.get(name, ""), Check(lambda x: 0 < x < math.inf, "0 < low < high < inf"),
          f"box of the tuned {name}")
    for name, bounds in ParameterSpec().bounds.items()), help="bounds of the tuned gains, [low, high]")

_SIM_KEYS = ("integrator", "horizon", "dt", "time_model", "controller_period")
_TUNE_FIELDS = from_dataclass(TuneConfig(), _TUNE_NOTES, skip=("sim", "spec", "objective"))
_RUN_FIELDS = from_dataclass(TuneRunConfig(), _RUN_NOTES, skip=("tune", "distribution", "adversarial"))
OBJECTIVE_TABLE = Table(from_dataclass(ObjectiveConfig(), _OBJECTIVE_NOTES, skip=("requirements",)),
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


def _build(cls: type, values: Mapping[str, Any], path: str) -> Any:
    """``cls(**values)``; a cross-field error that does not name its table yet gets ``path.`` in front."""
    try:
        return cls(**values)
    except ValueError as err:
        message = str(err)
        raise ValueError(message if message.startswith("tune") else f"tune.{message}") from None


def objective_values(values: Mapping[str, Any], path: str = "tune.objective") -> Mapping[str, Any]:
    """The read [tune.objective] values (or a table of some of its keys at ``path``), with the requirement
    envelope's order checked (the error names ``path.<key>``, the value and the range; ObjectiveConfig checks it
    again)."""
    full = {**defaults(OBJECTIVE_TABLE), **values}
    a0, a_inf = full["requirement_alpha0"], full["requirement_alpha_inf"]
    if not a_inf < a0:
        name = "requirement_alpha_inf" if "requirement_alpha_inf" in values else "requirement_alpha0"
        allowed = f"< requirement_alpha0 = {a0:g}" if name == "requirement_alpha_inf" else \
            f"> requirement_alpha_inf = {a_inf:g}"
        raise ValueError(f"{path}.{name} = {full[name]:g}: allowed range is {allowed}")
    return values


def tune_run_from_table(table: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> TuneRunConfig:
    """TuneRunConfig from a [tune] table (``TUNE_TABLE``); ``overrides`` (e.g. from flags; None: not given) win
    over the table. Missing keys keep the dataclasses' defaults; every error is a ValueError naming
    ``tune.<key>`` (or ``tune.<table>.<key>``), the value and the allowed range."""
    table = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    values = read(TUNE_TABLE, table, "tune")
    spec = ParameterSpec(**({"free": values["free"]} if "free" in values else {}), bounds=values.get("bounds", {}))
    sim = simulation_over(TuneConfig().sim, {k: values[k] for k in _SIM_KEYS if k in values}, "tune")
    validate_config(sim)
    objective = _build(ObjectiveConfig, dict(objective_values(values.get("objective", {})),
                                             requirements=requirements_from_values(values.get("requirements", {}))),
                       "tune.objective")
    tune = _build(TuneConfig, dict(sim=sim, spec=spec, objective=objective,
                                   **{f.name: values[f.name] for f in _TUNE_FIELDS if f.name in values}), "tune")
    extra = {"distribution": distribution_from_values(values["train"], "tune.train")} if "train" in values else {}
    if "adversarial" in values:
        extra["adversarial"] = _build(AdversarialConfig, values["adversarial"], "tune.adversarial")
    return _build(TuneRunConfig, dict(tune=tune, **{f.name: values[f.name] for f in _RUN_FIELDS if f.name in values},
                                      **extra), "tune")
