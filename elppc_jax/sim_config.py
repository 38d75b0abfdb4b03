"""Static simulation settings (hashable: a jit static argument; changing them recompiles, changing gains or
scenario values does not)."""

from __future__ import annotations

from dataclasses import dataclass

INTEGRATORS = ("rk4", "kvaerno5")
TIME_MODELS = ("continuous", "sampled")
VECTOR_FIELDS = ("per-joint", "vector")

DEFAULT_DT = 5e-4


@dataclass(frozen=True)
class SimConfig:
    """dt: RK4 step (s). horizon: T (s). sample_every: output decimation in steps (default 20 = 0.01 s at the
    default dt). dtype: "float64" or "float32". integrator: "rk4" (fixed-step, fast) or "kvaerno5" (diffrax,
    implicit adaptive, accurate; continuous time model only). time_model: "continuous" (the paper's loop) or
    "sampled" (controller, TD and adaptive laws updated every controller_period with zero-order hold, plant
    integrated by RK4 substeps of dt). rtol/atol: tolerances of the adaptive integrator. checkpoint: wrap each
    block of steps in jax.checkpoint, so reverse-mode gradients store one carry per block, not every step.
    controller: the control law (elppc_jax.CONTROLLERS by name): "paper" (the paper's, default), "log-ppc" (Bechlioulis-
    Rovithakis log-transformation PPC) or "pd" (PD + gravity compensation). vector_field: the form of the
    closed loop the continuous RK4 scan evaluates: "per-joint" (default, fast: elppc_jax.per_joint) or "vector"
    (closed_loop.closed_loop_rates, the reference form; same results to rounding, about half the speed).
    device_chunk: most scenarios one device advances together in the fixed-step scan; a larger share of the batch
    runs as a sequence of chunks of at most this many (``simulate.DEVICE_CHUNK`` says why; same results)."""

    dt: float = DEFAULT_DT
    horizon: float = 20.0
    sample_every: int = 20
    dtype: str = "float64"
    integrator: str = "rk4"
    time_model: str = "continuous"
    controller_period: float = 1e-3
    rtol: float = 1e-8
    atol: float = 1e-10
    max_adaptive_steps: int = 2_000_000
    checkpoint: bool = False
    controller: str = "paper"
    vector_field: str = "per-joint"
    device_chunk: int = 256

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))

    @property
    def substeps(self) -> int:
        """RK4 substeps per controller period in the sampled time model."""
        return int(round(self.controller_period / self.dt))

    @property
    def n_samples(self) -> int:
        """Output samples, including t = 0 and t = T."""
        return self.n_steps // self.sample_every + 1
