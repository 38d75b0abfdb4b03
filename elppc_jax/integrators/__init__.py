"""Integrators as values, in the spirit of diffrax's solvers: each is a small frozen dataclass on one base,
``AbstractIntegrator`` (``base``), whose fields are its settings (step or tolerances) and whose class variables
and methods carry every capability a caller asks of it (compile options, sharding, trust flags, the finer and
the accurate counterpart, its TOML settings); one entry point (``elppc_jax.simulate``) takes any of them.

Adding one is one file with a subclass of ``AbstractIntegrator`` (or of ``FixedStep`` for a fixed-step scheme on
the shared time grid) and one line in ``INTEGRATORS``: the configuration files, the command line, the step
check, the tuner, sweeps and falsify take their choices from here.
"""

from __future__ import annotations

from ._fixed_step import FixedStep
from .base import CHATTER_THRESHOLD, AbstractIntegrator, RunLength, Setting
from .implicit_kick import ImplicitKick
from .kvaerno5 import Kvaerno5
from .rk4 import RK4, rk4_step, rk4_step_inputs
from .sampled import Sampled

INTEGRATORS: dict[str, type[AbstractIntegrator]] = {cls.name: cls for cls in (RK4, ImplicitKick, Sampled, Kvaerno5)}
"""Every integrator by name; the first one of each (option, time model) pair is what the [simulation] table's
``integrator`` and ``time_model`` keys select (``integrator_for``)."""

Integrator = AbstractIntegrator
"""The type of an integrator value (any subclass of ``AbstractIntegrator``)."""


def options() -> tuple[str, ...]:
    """The values of the [simulation] ``integrator`` key and of ``--integrator``, in registry order."""
    return tuple(dict.fromkeys(cls.option for cls in INTEGRATORS.values()))


def time_models() -> tuple[str, ...]:
    """The values of the [simulation] ``time_model`` key, in registry order."""
    return tuple(dict.fromkeys(cls.time_model for cls in INTEGRATORS.values()))


def integrator_for(option: str, time_model: str, where: str = "simulation") -> type[AbstractIntegrator]:
    """The integrator class that the [simulation] keys ``integrator = option`` and ``time_model`` select;
    ValueError naming ``<where>.integrator`` when that integrator does not run that time model."""
    for cls in INTEGRATORS.values():
        if cls.option == option and cls.time_model == time_model:
            return cls
    runs = [cls.option for cls in INTEGRATORS.values() if cls.time_model == time_model]
    if option not in options():
        raise ValueError(f"{where}.integrator = {option!r}: allowed values are {', '.join(options())}")
    raise ValueError(f"{where}.integrator = {option!r}: it does not integrate the {time_model} time model; "
                     f"that one uses integrator = {' or '.join(repr(r) for r in runs)}")


__all__ = ["CHATTER_THRESHOLD", "INTEGRATORS", "AbstractIntegrator", "FixedStep", "ImplicitKick", "Integrator",
           "Kvaerno5", "RK4", "RunLength", "Sampled", "Setting", "integrator_for", "options", "rk4_step",
           "rk4_step_inputs", "time_models"]
