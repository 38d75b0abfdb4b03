"""The ``[falsify]`` table of a TOML config -> ``FalsifyRunConfig``, through ``FALSIFY_TABLE``. ``elppc config
--show falsify`` prints every key with its default, unit, allowed range and help; in short:

    [falsify]
    objective = "margin"     envelope = "controller"   starts = 256   screen = 8   iterations = 30
    patience = 5             onset_step = 0.05         learning_rate = 0.3
    sharpness = 200          gap_tolerance = 0.01      seed = 0       top = 3        onset_points = 16
    compare_random = true    chunk = 256               accurate_rtol = 1e-6   accurate_atol = 1e-8
    integrator = "implicit-kick"   dt = 2e-3   horizon = 20.0   controller = "paper"
    p0_fraction = 0.6 ...    # the scenario distribution: the same keys as [sweep]
    [falsify.requirement]    requirement_alpha0 = ...  (the tuner's requirement envelope, envelope = "requirement")

The defaults are those of the dataclasses the table builds (FalsifyConfig, FalsifyRunConfig, ObjectiveConfig,
ScenarioDistribution).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from elppc_jax import INTEGRATORS
from elppc_jax.validation import validate_config

from .config import simulation_over, simulation_settings
from .falsify import FalsifyConfig
from .objective import ObjectiveConfig
from .sampling import DISTRIBUTION_TABLE, ScenarioDistribution, distribution_from_values
from .schema import AT_LEAST_ONE, BOOLEAN, INTEGER, NUMBER, OPEN_UNIT, POSITIVE, TABLE, Field, Table, built, \
    check_options, from_dataclass, option, read
from .tables import SIMULATION
from .tune_config import OBJECTIVE_TABLE


@dataclass(frozen=True)
class FalsifyRunConfig:
    """A falsification run: the search (``FalsifyConfig``) over ``distribution``'s support; then its ``top`` worst
    points refined and confirmed with Kvaerno5 at ``accurate_rtol``/``accurate_atol``; with ``compare_random``, a
    random sample of the distribution with the same budget of scenario-steps (the gradient charged at its measured
    cost in forward runs), simulated ``chunk`` scenarios at a time."""

    search: FalsifyConfig = field(default_factory=FalsifyConfig)
    distribution: ScenarioDistribution = field(default_factory=ScenarioDistribution)
    compare_random: bool = option(True, BOOLEAN, help="also simulate a random sample with the search's budget")
    chunk: int = option(256, INTEGER, AT_LEAST_ONE, help="scenarios per chunk of the random comparison")
    accurate_rtol: float = option(1e-6, NUMBER, OPEN_UNIT, help="relative tolerance of the Kvaerno5 confirmation")
    accurate_atol: float = option(1e-8, NUMBER, POSITIVE, help="absolute tolerance of the Kvaerno5 confirmation")

    def __post_init__(self):
        check_options(self, "falsify")


_SIM_KEYS = ("integrator", "horizon", "dt", "controller")
SEARCH_INTEGRATORS = tuple(dict.fromkeys(cls.option for cls in INTEGRATORS.values()
                                         if not cls.adaptive and cls.time_model == "continuous"))
"""The integrators a search may take (fixed-step ones of the continuous loop: the search's keys have no
time_model); the accurate one confirms what it finds."""
_REQUIREMENT_KEYS = ("requirement_alpha0", "requirement_alpha_inf", "requirement_gamma", "margin")
_REQUIREMENT = Table(OBJECTIVE_TABLE.select(_REQUIREMENT_KEYS),
                     help="the requirement envelope of envelope = 'requirement' (as in [tune.objective])")

_SEARCH_FIELDS = from_dataclass(FalsifyConfig(), skip=("sim", "requirement"))
_RUN_FIELDS = from_dataclass(FalsifyRunConfig(), skip=("search", "distribution"))
FALSIFY_TABLE = Table(
    _SEARCH_FIELDS
    + _RUN_FIELDS
    + tuple(replace(f, choices=SEARCH_INTEGRATORS) if f.name == "integrator" else f
            for f in SIMULATION.select(_SIM_KEYS, simulation_settings(FalsifyConfig().sim)))
    + (Field("requirement", TABLE, help=_REQUIREMENT.help, table=_REQUIREMENT),)
    + DISTRIBUTION_TABLE.fields,
    help="worst-case search: the search, the confirmation, the simulation and the scenario distribution")
"""The [falsify] table: FalsifyConfig's and FalsifyRunConfig's own keys, integrator, horizon, dt and controller of
the search's simulation, [falsify.requirement], and the keys of the scenario distribution (as in [sweep])."""


def falsify_run_from_table(table: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> FalsifyRunConfig:
    """FalsifyRunConfig from a [falsify] table (``FALSIFY_TABLE``); ``overrides`` (e.g. from flags; None: not
    given) win. Missing keys keep the dataclasses' defaults; every error is a ValueError naming
    ``falsify.<key>``, the value and the allowed range."""
    table = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    values = read(FALSIFY_TABLE, table, "falsify")
    default_sim = simulation_settings(FalsifyConfig().sim)
    if values.get("integrator", default_sim["integrator"]) not in SEARCH_INTEGRATORS:
        raise ValueError(f"falsify.integrator = {values['integrator']!r}: the search needs a fixed-step integrator; "
                         f"allowed values are {', '.join(SEARCH_INTEGRATORS)} "
                         f"(the accurate integrator confirms what it finds)")
    sim = simulation_over(FalsifyConfig().sim, {k: values[k] for k in _SIM_KEYS if k in values}, "falsify")
    validate_config(sim)
    requirement = built(ObjectiveConfig, values.get("requirement", {}), "falsify.requirement", "objective")
    search = FalsifyConfig(sim=sim, requirement=requirement,
                           **{f.name: values[f.name] for f in _SEARCH_FIELDS if f.name in values})
    dist = distribution_from_values({k: v for k, v in values.items() if k in DISTRIBUTION_TABLE.names}, "falsify")
    if search.objective == "post_fault" and not dist.onset[0] < sim.horizon:
        raise ValueError(f"falsify.onset = [{dist.onset[0]:g}, {dist.onset[1]:g}]: no fault begins inside the "
                         f"horizon ({sim.horizon:g} s), so objective = 'post_fault' has nothing to measure; allowed: "
                         f"an onset range starting below the horizon (or another objective)")
    return FalsifyRunConfig(search, dist, **{f.name: values[f.name] for f in _RUN_FIELDS if f.name in values})

