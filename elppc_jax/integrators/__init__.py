"""Integrators as values, in the spirit of diffrax's solvers: each is a small frozen dataclass that carries its
own settings (step or tolerances), the XLA compile options its programs need (``compiler_options``), whether it
can run under ``shard_map`` (``shardable``), and which trust metrics it reports (``trust_metrics``); one entry
point (``elppc_jax.simulate``) takes any of them. An integrator implements

    validate(config)                      -> None, or a ValueError naming the setting
    integrate(plant, law, config, execution, gains, scenario, record) -> (Trajectory or None, Metrics)

for one scenario (traceable: the entry point vmaps, chunks and shards it), plus ``dt`` (its step, or first step)
and ``time_model``. Adding one is one file and one line in ``INTEGRATORS``.
"""

from __future__ import annotations

from typing import Union

from .implicit_kick import ImplicitKick
from .kvaerno5 import Kvaerno5
from .rk4 import RK4, rk4_step, rk4_step_inputs
from .sampled import Sampled

INTEGRATORS = {cls.name: cls for cls in (RK4, ImplicitKick, Sampled, Kvaerno5)}
"""Every integrator by name (the names of config files and flags)."""

Integrator = Union[RK4, ImplicitKick, Sampled, Kvaerno5]

__all__ = ["INTEGRATORS", "ImplicitKick", "Integrator", "Kvaerno5", "RK4", "Sampled", "rk4_step", "rk4_step_inputs"]
