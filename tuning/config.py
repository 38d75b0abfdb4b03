"""TOML experiment configs -> (Gains, Scenario, SimConfig) of elppc_jax.

Layout (every key optional; see ``configs/paper-c.toml`` for all of them spelled out)::

    case = "paper-c"                 # built-in start: paper-a (default), paper-b, paper-c
    [simulation]                     # dt, horizon, sample_interval (s), dtype, integrator, time_model, ...
    [gains]                          # K1, K2, gamma, sigma0, alpha0, alpha_inf, c0, c1, c2, mu_hat0
    [scenario]                       # p0, pdot0
    [scenario.reference]             # offset, amplitude, frequency, phase
    [scenario.faults]                # onset, B_before, B_after, b_low_before, b_low_after
    [scenario.faults.additive_before]  # constant, amplitude, frequency, phase (and additive_after)
    [scenario.plant]                 # masses, lengths, g
    [scenario.friction]              # chi0, chi1, chi2, Fc, Fs, ps

The tables mirror the ``Scenario`` and ``Gains`` pytrees field by field, so the schema is read from those
NamedTuples rather than written out again. A given key overrides the built-in case; a scalar given for a per-joint
field broadcasts to every joint. Every error is a ValueError that names the file and the field.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional, Sequence

import numpy as np

from elppc_jax import TWO_LINK, Gains, Scenario, SimConfig, paper_case, paper_gains, stack_scenarios, validate_inputs
from elppc_jax.validation import validate_gains

DEFAULT_CASE = "paper-a"
TOP_LEVEL_KEYS = ("case", "simulation", "gains", "scenario")
SIMULATION_KEYS = ("dt", "horizon", "sample_interval", "dtype", "integrator", "time_model", "controller_period",
                   "rtol", "atol", "max_adaptive_steps")
SIMULATION_CHOICES = ("dtype", "integrator", "time_model")
SIMULATION_NUMBERS = ("dt", "horizon", "controller_period", "rtol", "atol")


class Experiment(NamedTuple):
    """What one config file describes: the gains, one scenario (no batch axis) and the simulation settings."""

    gains: Gains
    scenario: Scenario
    sim: SimConfig


def check_keys(table: Mapping[str, Any], allowed: Sequence[str], path: str) -> None:
    """Raise ValueError for the first key of ``table`` not in ``allowed``, suggesting the closest valid key."""
    lowered = {key.lower(): key for key in allowed}
    for key in table:
        if key in allowed:
            continue
        close = difflib.get_close_matches(key.lower(), list(lowered), n=1, cutoff=0.5)
        hint = f"did you mean {lowered[close[0]]!r}?" if close else f"valid keys: {', '.join(allowed)}"
        where = f"table [{path}]" if path else "the top level"
        raise ValueError(f"unknown key {key!r} in {where}; {hint}")


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    return float(value)


def _leaf(value: Any, like: Any, name: str) -> np.ndarray:
    """``value`` shaped like the built-in leaf ``like``: a scalar (), or (n,) where one number broadcasts."""
    shape = np.shape(like)
    if isinstance(value, Mapping):
        raise ValueError(f"{name}: expected a value, got a table")
    if not shape:
        if isinstance(value, list):
            raise ValueError(f"{name}: expected a single number, got a list of {len(value)}")
        return np.float64(_number(value, name))
    if not isinstance(value, list):
        return np.full(shape, _number(value, name))
    if len(value) != shape[0]:
        raise ValueError(f"{name}: expected {shape[0]} values (one per joint) or a single number for all, "
                         f"got a list of {len(value)}")
    return np.array([_number(v, name) for v in value], dtype=np.float64)


def override(base: NamedTuple, table: Mapping[str, Any], path: str) -> NamedTuple:
    """``base`` with the fields given in ``table`` replaced; NamedTuple fields are sub-tables, recursively."""
    check_keys(table, base._fields, path)
    changes = {}
    for key, value in table.items():
        old, name = getattr(base, key), f"{path}.{key}"
        if hasattr(old, "_fields"):
            if not isinstance(value, Mapping):
                raise ValueError(f"{name}: expected a table [{name}], got {value!r}")
            changes[key] = override(old, value, name)
        else:
            changes[key] = _leaf(value, old, name)
    return base._replace(**changes)


def _positive(value: float, name: str) -> None:
    if not value > 0:
        raise ValueError(f"{name} = {value:g}: allowed range is > 0 seconds")


def sample_steps(interval: float, dt: float) -> int:
    """The output interval in seconds as a whole number of steps of dt (ValueError if it is not one)."""
    _positive(dt, "simulation.dt")
    _positive(interval, "simulation.sample_interval")
    ratio = interval / dt
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * steps:
        raise ValueError(f"simulation.sample_interval = {interval:g} s: must be a whole multiple of "
                         f"dt = {dt:g} s")
    return steps


def sim_config(table: Mapping[str, Any], overrides: Optional[Mapping[str, Any]] = None) -> SimConfig:
    """SimConfig from a [simulation] table; ``overrides`` (same keys, e.g. from command-line flags) win."""
    check_keys(table, SIMULATION_KEYS, "simulation")
    settings = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    check_keys(settings, SIMULATION_KEYS, "simulation")
    defaults = SimConfig()
    numbers = {key: _number(settings.get(key, getattr(defaults, key, None)), f"simulation.{key}")
               for key in SIMULATION_NUMBERS}
    interval = _number(settings.get("sample_interval", defaults.dt * defaults.sample_every),
                       "simulation.sample_interval")
    choices = {}
    for key in SIMULATION_CHOICES:
        value = settings.get(key, getattr(defaults, key))
        if not isinstance(value, str):
            raise ValueError(f"simulation.{key}: expected a string, got {value!r}")
        choices[key] = value
    max_steps = settings.get("max_adaptive_steps", defaults.max_adaptive_steps)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"simulation.max_adaptive_steps = {max_steps!r}: allowed range is an integer >= 1")
    return SimConfig(sample_every=sample_steps(interval, numbers["dt"]), max_adaptive_steps=max_steps,
                     **numbers, **choices)


def _table(data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ValueError(f"{key}: expected a table [{key}], got {value!r}")
    return value


def validate_experiment(exp: Experiment) -> Experiment:
    """Run the simulator's own input checks on the single scenario of ``exp`` (ValueError naming the field)."""
    validate_inputs(exp.gains, stack_scenarios([exp.scenario]), exp.sim, TWO_LINK)
    return exp


def experiment_from_dict(data: Mapping[str, Any], source: str = "config",
                         simulation: Optional[Mapping[str, Any]] = None) -> Experiment:
    """Experiment from a parsed TOML document; ``simulation`` overrides keys of its [simulation] table.
    Error messages start with ``source`` (the file name)."""
    try:
        check_keys(data, TOP_LEVEL_KEYS, "")
        case = data.get("case", DEFAULT_CASE)
        if not isinstance(case, str):
            raise ValueError(f"case: expected the name of a built-in case, got {case!r}")
        scenario = override(paper_case(case), _table(data, "scenario"), "scenario")
        gains = override(paper_gains(TWO_LINK.n_joints), _table(data, "gains"), "gains")
        return validate_experiment(Experiment(gains, scenario, sim_config(_table(data, "simulation"), simulation)))
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing file or a syntax error is a ValueError (with the line number)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as err:
        raise ValueError(f"{path}: cannot read the file ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None


def load_config(path: str | Path, simulation: Optional[Mapping[str, Any]] = None) -> Experiment:
    """(gains, scenario, sim) from a TOML config file; ``simulation`` overrides its [simulation] keys."""
    return experiment_from_dict(read_toml(path), str(path), simulation)


def load_gains(path: str | Path, base: Optional[Gains] = None) -> Gains:
    """Gains from a file holding only a [gains] table, applied over ``base`` (default: the paper's gains)."""
    data = read_toml(path)
    try:
        check_keys(data, ("gains",), "")
        gains = override(base if base is not None else paper_gains(TWO_LINK.n_joints), _table(data, "gains"), "gains")
        validate_gains(gains, TWO_LINK.n_joints)
        return gains
    except ValueError as err:
        raise ValueError(f"{path}: {err} (a gains file holds only a [gains] table)") from None
