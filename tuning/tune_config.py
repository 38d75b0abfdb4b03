"""The ``[tune]`` table of a TOML config -> ``TuneRunConfig``. Unknown keys are errors naming the table.

    [tune]
    iterations = 30            learning_rate = 0.3      gradient_mode = "auto"    # or "forward", "reverse"
    free = ["K1", "K2", "gamma", "sigma0"]
    n_train_random = 9         train_seed = 0           n_heldout = 200           heldout_seed = 1
    n_accurate = 64   n_accurate_sample = 8   validation_tolerance = 0.01   accurate_rtol = 1e-6   accurate_atol = 1e-8
    n_trust_probe = 64         trust_tolerance = 1e-4   gap_tolerance = 1e-3   ascent_tolerance = 0.01   chaos_factor = 100
    line_search = [2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]       # step factors tried at once; [] = halving
    horizon = 20.0             dt = 5e-4
    time_model = "sampled"     controller_period = 1e-3  # tune for a controller running every Ts (ZOH)
    [tune.bounds]              K2 = [1.0, 1000.0]   gamma = [0.3, 3.0]   ...
    [tune.objective]           w_ise = 1.0  w_fuel = 0.3  w_tv = 0.2  aggregate = "mean"  margin = 0.05 ...
    [tune.train]               the scenario distribution (tuning.sampling), for training and held-out sets
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any, Mapping

from elppc_jax import SimConfig
from elppc_jax.validation import validate_config

from .config import check_keys
from .objective import ObjectiveConfig
from .parameters import ParameterSpec
from .sampling import distribution_from_table
from .tune import TuneConfig
from .tune_run import TuneRunConfig

_TUNE_KEYS = ("iterations", "learning_rate", "clip_norm", "tolerance", "patience", "max_rejections",
              "gradient_mode", "explode_factor", "trust_tolerance", "gap_tolerance", "ascent_tolerance",
              "chaos_factor", "line_search")
_RUN_KEYS = ("n_train_random", "train_seed", "n_heldout", "heldout_seed", "n_trust_probe", "n_accurate",
             "n_accurate_sample",
             "validation_tolerance",
             "accurate_rtol", "accurate_atol")
_SIM_KEYS = ("horizon", "dt", "controller_period")
_SIM_CHOICES = ("time_model",)
_TABLES = ("bounds", "objective", "train")


def tune_run_from_table(table: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> TuneRunConfig:
    """Build the run configuration; ``overrides`` (e.g. from flags) win over the table."""
    table = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    check_keys(table, _TUNE_KEYS + _RUN_KEYS + _SIM_KEYS + _SIM_CHOICES + _TABLES + ("free",), "tune")
    for name in _TABLES:
        if name in table and not isinstance(table[name], Mapping):
            raise ValueError(f"tune.{name}: expected a table [tune.{name}]")
    objective_table = table.get("objective", {})
    check_keys(objective_table, [f.name for f in fields(ObjectiveConfig)], "tune.objective")
    bounds = {}
    for name, pair in table.get("bounds", {}).items():
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ValueError(f"tune.bounds.{name} = {pair!r}: expected [low, high]")
        bounds[name] = (float(pair[0]), float(pair[1]))
    spec = ParameterSpec(**({"free": tuple(table["free"])} if "free" in table else {}), bounds=bounds)
    sim = SimConfig(**{k: float(table[k]) for k in _SIM_KEYS if k in table},
                    **{k: str(table[k]) for k in _SIM_CHOICES if k in table})
    sim = replace(sim, sample_every=max(1, int(round(0.01 / sim.dt))))
    validate_config(sim)
    tune = TuneConfig(sim=sim, spec=spec, objective=ObjectiveConfig(**objective_table),
                      **{k: table[k] for k in _TUNE_KEYS if k in table})
    extra = {"distribution": distribution_from_table(table["train"], path="tune.train")} if "train" in table else {}
    return TuneRunConfig(tune=tune, **{k: table[k] for k in _RUN_KEYS if k in table}, **extra)
