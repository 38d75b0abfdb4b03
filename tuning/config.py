"""TOML experiment configs -> (Gains, Scenario, SimConfig) of elppc_jax.

Layout (every key optional; ``elppc config --show simulate`` prints all of them with their defaults, units,
ranges and help, and ``configs/paper-c.toml`` spells out a case)::

    case = "paper-c"                 # built-in start: paper-a (default), paper-b, paper-c
    [simulation]                     # dt, horizon, sample_interval (s), dtype, integrator, time_model, ...
    [gains]                          # K1, K2, gamma, sigma0, alpha0, alpha_inf, c0, c1, c2, mu_hat0
    [scenario]                       # p0, pdot0
    [scenario.reference]             # offset, amplitude, frequency, phase
    [scenario.faults]                # onset, B_before, B_after, b_low_before, b_low_after
    [scenario.faults.additive_before]  # constant, amplitude, frequency, phase (and additive_after)
    [scenario.plant]                 # masses, lengths, g
    [scenario.friction]              # chi0, chi1, chi2, Fc, Fs, ps

The tables are those of ``tuning.schema`` (``SIMULATE``: [gains] and [scenario] mirror the ``Gains`` and
``Scenario`` pytrees field by field) and are read by its one reader. A given key overrides the built-in case; a
scalar given for a per-joint field broadcasts to every joint. Every error is a ValueError that names the file
and the field.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional

import numpy as np

from elppc_jax import TWO_LINK, Gains, Scenario, SimConfig, paper_case, paper_gains, \
    stack_scenarios, validate_inputs
from elppc_jax.integrators import integrator_for
from elppc_jax.validation import MAX_COUNT, validate_gains

from .schema import DEFAULT_CASE, check_keys, defaults, read
from .tables import GAINS, SIMULATE, SIMULATION

TOP_LEVEL_KEYS = SIMULATE.names
SIMULATION_KEYS = SIMULATION.names


class Experiment(NamedTuple):
    """What one config file describes: the gains, one scenario (no batch axis) and the simulation settings."""

    gains: Gains
    scenario: Scenario
    sim: SimConfig


def override(base: NamedTuple, values: Mapping[str, Any]) -> NamedTuple:
    """``base`` with the fields in ``values`` (a [gains] or [scenario] table as ``schema.read`` returns it)
    replaced; NamedTuple fields take sub-dicts, recursively. Numbers become float64 numpy values."""
    changes = {}
    for key, value in values.items():
        old = getattr(base, key)
        changes[key] = override(old, value) if hasattr(old, "_fields") else np.asarray(value, dtype=np.float64)[()]
    return base._replace(**changes)


def sample_steps(interval: float, dt: float, where: str = "simulation") -> int:
    """The output interval in seconds as a whole number of steps of dt (ValueError naming ``where``'s keys if it
    is not one)."""
    for name, value in (("dt", dt), ("sample_interval", interval)):
        if not 0 < value < np.inf:
            raise ValueError(f"{where}.{name} = {value:g}: allowed range is > 0 and finite")
    ratio = interval / dt
    if not ratio <= MAX_COUNT:
        raise ValueError(f"{where}.dt = {dt:g}: {ratio:.3g} steps per output interval of {interval:g} s; allowed "
                         f"range is dt >= sample_interval / {MAX_COUNT}")
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * steps:
        raise ValueError(f"{where}.sample_interval = {interval:g} s: must be a whole multiple of "
                         f"dt = {dt:g} s")
    return steps


SIMULATION_DEFAULTS: Mapping[str, Any] = defaults(SIMULATION)
"""The flat [simulation] keys of config files and flags, and their defaults (``tables.SIMULATION``, read from
SimConfig and the integrators' declared ``SETTINGS``, which each integrator turns into its value)."""


def simulation_config(settings: Mapping[str, Any], where: str = "simulation",
                      controller: Optional[str] = None) -> SimConfig:
    """SimConfig from flat settings (keys of ``SIMULATION_DEFAULTS``; missing ones take the defaults), checked by
    ``schema.read`` with errors named ``<where>.<key>``: the integrator that integrator and time_model select
    (``elppc_jax.integrators.integrator_for``), built from its own keys (``from_settings``: a key left out takes
    that integrator's default). ValueError if that integrator does not run the time model, or its step does not
    divide sample_interval (naming sample_interval if it is in ``settings``, else dt). ``controller`` (given)
    wins over the settings' controller."""
    s = {**SIMULATION_DEFAULTS, **read(SIMULATION, settings, where)}
    integrator = integrator_for(s["integrator"], s["time_model"], where).from_settings(s, settings.keys(), where)
    interval = s["sample_interval"]
    if not integrator.adaptive:
        try:
            sample_steps(interval, integrator.dt, where)
        except ValueError:
            if "sample_interval" in settings:
                raise
            raise ValueError(f"{where}.dt = {integrator.dt:g}: must divide the output interval sample_interval = "
                             f"{interval:g} s") from None
    return SimConfig(integrator, s["horizon"], interval, s["dtype"], controller or s["controller"])


def simulation_settings(sim: SimConfig) -> dict[str, Any]:
    """The flat [simulation] keys of ``sim`` (the inverse of ``simulation_config``): the integrator's own keys
    (``settings()``), the defaults for the keys of other integrators."""
    i = sim.integrator
    return {**SIMULATION_DEFAULTS, "horizon": sim.horizon, "sample_interval": sim.sample_interval,
            "dtype": sim.dtype, "integrator": i.option, "time_model": i.time_model, **i.settings(),
            "controller": sim.controller}


def simulation_over(default: SimConfig, given: Mapping[str, Any], where: str) -> SimConfig:
    """SimConfig from the [simulation] keys ``given`` over a command's own default simulation ``default`` (the
    tuner's and the search's implicit-kick at 2e-3 s): its horizon and controller where not given, and its
    integrator's settings unless another integrator or time model is asked for, which then takes its own
    defaults (``rk4`` alone means RK4 at its own default step, not at the default integrator's)."""
    i = default.integrator
    same = (given.get("integrator", i.option), given.get("time_model", i.time_model)) == (i.option, i.time_model)
    base = {"horizon": default.horizon, "controller": default.controller,
            **({"integrator": i.option, "time_model": i.time_model, **i.settings()} if same else {})}
    return simulation_config({**base, **given}, where)


def sim_config(table: Mapping[str, Any], overrides: Optional[Mapping[str, Any]] = None) -> SimConfig:
    """SimConfig from a [simulation] table; ``overrides`` (same keys, e.g. from command-line flags; None: not
    given) win."""
    return simulation_config({**table, **{k: v for k, v in (overrides or {}).items() if v is not None}})


def validate_experiment(exp: Experiment) -> Experiment:
    """Run the simulator's own input checks on the single scenario of ``exp`` (ValueError naming the field)."""
    validate_inputs(exp.gains, stack_scenarios([exp.scenario]), exp.sim, TWO_LINK)
    return exp


def experiment_from_dict(data: Mapping[str, Any], source: str = "config",
                         simulation: Optional[Mapping[str, Any]] = None) -> Experiment:
    """Experiment from a parsed TOML document (``tables.SIMULATE``); ``simulation`` overrides keys of its
    [simulation] table. Error messages start with ``source`` (the file name)."""
    try:
        values = read(SIMULATE, data, "")
        scenario = override(paper_case(values.get("case", DEFAULT_CASE)), values.get("scenario", {}))
        gains = override(paper_gains(TWO_LINK.n_joints), values.get("gains", {}))
        return validate_experiment(Experiment(gains, scenario, sim_config(values.get("simulation", {}), simulation)))
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


MAX_TOML_BYTES = 1 << 20
"""The largest config or gains file read (1 MiB; the built-in configs are under 10 kB)."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing file, one that is not a regular file (a FIFO, a device or a folder, which
    would be waited on or read without end), one over ``MAX_TOML_BYTES``, a syntax error or nesting too deep
    for the parser is a ValueError naming the file (and the line of a syntax error)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise ValueError(f"{path}: not a regular file; give a TOML file")
        with open(path, "rb") as f:
            data = f.read(MAX_TOML_BYTES + 1)
        if len(data) > MAX_TOML_BYTES:
            raise ValueError(f"{path}: larger than {MAX_TOML_BYTES >> 20} MiB; a config or gains file is a few kB")
        return tomllib.loads(data.decode("utf-8"))
    except OSError as err:
        raise ValueError(f"{path}: cannot read the file ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text file (byte {err.start} is not UTF-8); give a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None
    except RecursionError:
        raise ValueError(f"{path}: arrays or tables nested too deeply to read") from None


def load_config(path: str | Path, simulation: Optional[Mapping[str, Any]] = None) -> Experiment:
    """(gains, scenario, sim) from a TOML config file; ``simulation`` overrides its [simulation] keys."""
    return experiment_from_dict(read_toml(path), str(path), simulation)


def load_gains(path: str | Path, base: Optional[Gains] = None) -> Gains:
    """Gains from a file holding only a [gains] table, applied over ``base`` (default: the paper's gains)."""
    data = read_toml(path)
    try:
        check_keys(data, ("gains",), "")
        gains = override(base if base is not None else paper_gains(TWO_LINK.n_joints),
                         read(GAINS, data.get("gains", {}), "gains"))
        validate_gains(gains, TWO_LINK.n_joints)
        return gains
    except ValueError as err:
        raise ValueError(f"{path}: {err} (a gains file holds only a [gains] table)") from None
