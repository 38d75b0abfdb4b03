"""The static settings of a simulation, in two kinds (both hashable: jit static arguments; changing them
recompiles, changing gains or scenario values does not):

- ``SimConfig``: what changes results (the integrator and its step or tolerances, horizon, output interval,
  dtype, controller);
- ``Execution``: what changes only speed and memory (scenarios per device chunk, gradient checkpointing).
  Changing it changes results by rounding at most (tests/test_simulate.py runs the paper cases under two).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .execution import Execution
from .integrators import RK4, AbstractIntegrator

DTYPES = ("float64", "float32")

__all__ = ["DTYPES", "Execution", "SimConfig"]


@dataclass(frozen=True)
class SimConfig:
    """integrator: ``RK4(dt)`` (fixed step, fast; default dt 5e-4 s), ``Sampled(period, substeps)`` (the
    sampled-data controller with zero-order hold) or ``Kvaerno5(rtol, atol)`` (diffrax, implicit adaptive,
    accurate). horizon: T (s). sample_interval: output interval (s), a whole number of the integrator's steps.
    dtype: "float64" or "float32". controller: the control law by name (``elppc_jax.CONTROLLERS``): "paper"
    (default), "log-ppc" (Bechlioulis-Rovithakis log-transformation PPC) or "pd" (PD + gravity compensation)."""

    integrator: AbstractIntegrator = field(default_factory=RK4)
    horizon: float = 20.0
    sample_interval: float = 0.01
    dtype: str = "float64"
    controller: str = "paper"

    @property
    def dt(self) -> float:
        """The integrator's step (its first step for Kvaerno5), s."""
        return self.integrator.dt

    @property
    def n_steps(self) -> int:
        return self.integrator.n_steps(self.horizon)

    @property
    def n_samples(self) -> int:
        """Output samples, including t = 0 and t = T."""
        return int(round(self.horizon / self.sample_interval)) + 1

    @property
    def time_model(self) -> str:
        return self.integrator.time_model
