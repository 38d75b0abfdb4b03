"""The static settings of a simulation, in two kinds (both hashable: jit static arguments; changing them
recompiles, changing gains or scenario values does not):

- ``SimConfig``: what changes results (the integrator and its step or tolerances, horizon, output interval,
  dtype, controller);
- ``Execution``: what changes only speed and memory (scenarios per device chunk, gradient checkpointing).
  Changing it changes results by rounding at most (tests/test_simulate.py runs the paper cases under two).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .integrators import RK4, Integrator
from .integrators.rk4 import DEFAULT_DT

DTYPES = ("float64", "float32")

__all__ = ["DEFAULT_DT", "DTYPES", "Execution", "SimConfig"]


@dataclass(frozen=True)
class SimConfig:
    """integrator: ``RK4(dt)`` (fixed step, fast; default dt 5e-4 s), ``Sampled(period, substeps)`` (the
    sampled-data controller with zero-order hold) or ``Kvaerno5(rtol, atol)`` (diffrax, implicit adaptive,
    accurate). horizon: T (s). sample_interval: output interval (s), a whole number of the integrator's steps.
    dtype: "float64" or "float32". controller: the control law by name (``elppc_jax.CONTROLLERS``): "paper"
    (default), "log-ppc" (Bechlioulis-Rovithakis log-transformation PPC) or "pd" (PD + gravity compensation)."""

    integrator: Integrator = field(default_factory=RK4)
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


@dataclass(frozen=True)
class Execution:
    """device_chunk: most scenarios one device advances together; a larger share of the batch runs as a
    sequence of chunks of at most this many (``lax.map``; docs/numerics.md says why 256). checkpoint: wrap each
    block of steps, and each RK4 stage, in ``jax.checkpoint``, so that reverse-mode gradients store one carry per
    block instead of every step (the tuner sets it for reverse mode). monitor: adaptive solves (``Kvaerno5``) call
    the host's ``integrators.monitor.MONITOR`` on every step, which reports their progress and may stop them at
    its time limit (results are unchanged unless it stops them; then they cover [0, t reached]; no derivative).
    spread: split the batch over every device (``batching.over_devices``); False: run it where its inputs are, for
    callers that dispatch the program on each device's share themselves (``batching.DeviceShares``)."""

    device_chunk: int = 256
    checkpoint: bool = False
    monitor: bool = False
    spread: bool = True
