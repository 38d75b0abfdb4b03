"""``Kvaerno5(rtol, atol)``: the accurate path for the continuous-time loop: diffrax's implicit, adaptive
Kvaerno5 (order 5, L-stable) with a PID step-size controller, the fault onset declared as a jump and steps
landing on every output time (no interpolation error). It is the reference the fast ``RK4`` is checked against
where its trust metrics flag a scenario; the metrics are taken on the output grid.

Its programs are compiled with XLA's legacy CPU emitters (``compiler_options``): the fusion emitters abort the
process while compiling diffrax's solve under the host's multi-output fusion (docs/numerics.md). It runs as one
vmap, not under ``shard_map`` (lineax's linear solves do not trace there): ``shardable = False``.

Under ``Execution(monitor=True)`` every step reports to the host's ``integrators.monitor.MONITOR`` (progress,
ETA), which can stop the solve at its time limit; the metrics of a stopped solve are those of the run over
[0, t reached] (the output samples it reached), its trajectory is NaN after that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar, Optional

import diffrax
import jax
import jax.numpy as jnp
from jax import lax

from ..closed_loop import closed_loop_rates, exogenous, initial_state
from ..joints import join, split
from ..metrics import Metrics, finalize, init_carry, observe_control, observe_state
from ..trajectory import Trajectory, all_finite, snapshot
from .base import POSITIVE_SECONDS, STEP, AbstractIntegrator, Setting
from .monitor import stop_requested


RTOL = Setting("rtol", "rtol", "", lambda x: 0 < x < 1, "(0, 1)", "relative tolerance of kvaerno5")
ATOL = Setting("atol", "atol", "", *POSITIVE_SECONDS, "absolute tolerance of kvaerno5")
MAX_STEPS = Setting("max_adaptive_steps", "max_steps", "", lambda x: x >= 1, "an integer >= 1",
                    "step budget of kvaerno5", integer=True)
FIRST_STEP = STEP._replace(attribute="dt0")


@dataclass(frozen=True)
class Kvaerno5(AbstractIntegrator):
    """Adaptive implicit Kvaerno5 at relative / absolute tolerances ``rtol`` / ``atol``; ``dt0`` the first
    step (s), ``max_steps`` the most steps before the scenario is reported as not finished (non-finite)."""

    rtol: float = 1e-8
    atol: float = 1e-10
    dt0: float = 5e-4
    max_steps: int = 2_000_000
    name: ClassVar[str] = "kvaerno5"
    option: ClassVar[str] = "kvaerno5"
    time_model: ClassVar[str] = "continuous"
    label: ClassVar[str] = "diffrax Kvaerno5"
    summary: ClassVar[str] = "diffrax Kvaerno5: implicit, adaptive, accurate"
    adaptive: ClassVar[bool] = True
    compiler_options: ClassVar[Optional[dict]] = {"xla_cpu_use_fusion_emitters": False}
    shardable: ClassVar[bool] = False
    SETTINGS: ClassVar[tuple[Setting, ...]] = (FIRST_STEP, RTOL, ATOL, MAX_STEPS)

    @property
    def dt(self) -> float:
        return self.dt0

    def finer(self, factor: int = 2) -> None:
        """None: an adaptive solve has no step to divide."""
        return None

    def reference(self, rtol: float, atol: float) -> "Kvaerno5":
        return replace(self, rtol=rtol, atol=atol)

    def describe(self) -> str:
        return f"{self.label} (rtol {self.rtol:g}, atol {self.atol:g})"

    @property
    def step_text(self) -> str:
        return f"rtol = {self.rtol:g}"

    def validate(self, config) -> None:
        if getattr(config, "dtype", "float64") != "float64":
            raise ValueError(f"dtype = {config.dtype!r} with integrator = 'kvaerno5': not supported (the accurate "
                             f"path is float64 only: its time grid and tolerances are float64); use float64 (no "
                             f"--float32) or a fixed-step integrator")
        if not 0 < self.rtol < 1:
            raise ValueError(f"rtol = {self.rtol!r}: allowed range is 0 < rtol < 1")
        if not (self.atol > 0 and math.isfinite(self.atol)):
            raise ValueError(f"atol = {self.atol!r}: allowed range is atol > 0")
        if not (self.dt0 > 0 and math.isfinite(self.dt0)):
            raise ValueError(f"dt = {self.dt0!r}: allowed range is dt > 0 seconds (the first step)")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_adaptive_steps = {self.max_steps!r}: allowed range is an integer >= 1")
        samples = config.horizon / config.sample_interval
        if round(samples) < 1 or abs(samples - round(samples)) > 1e-6 * max(samples, 1):
            raise ValueError(f"sample_interval = {config.sample_interval:g} s: must divide the horizon "
                             f"{config.horizon:g} s")

    def integrate(self, plant, controller, config, execution, gains, scenario,
                  record: bool) -> tuple[Optional[Trajectory], Metrics]:
        dtype = jnp.dtype(config.dtype)
        onset = scenario.faults.onset
        T = jnp.asarray(config.horizon, dtype)
        x0 = initial_state(gains, scenario, jnp.float64 if jax.config.jax_enable_x64 else dtype, controller)
        scenario_j = split(scenario)

        def rates_and_signals(t, x):
            ex = split(exogenous(t, gains, scenario, t >= onset))
            rates, signals = closed_loop_rates(plant, controller, split(x), ex, gains, scenario_j)
            return join(rates), join(signals)

        n_samples = config.n_samples
        ts = jnp.arange(n_samples, dtype=dtype) * jnp.asarray(config.sample_interval, dtype)
        # An output time a few ulps from the onset (70 x 0.01 is nextafter(0.7)) is moved onto it: a step_ts that
        # close to a jump_ts stalled the solve (every step rejected until max_steps; docs/numerics.md).
        # The tolerance is the horizon's (finite where the onset is inf: no fault).
        ts = jnp.where(jnp.abs(ts - onset) <= 8 * jnp.finfo(dtype).eps * jnp.maximum(1.0, T), onset.astype(dtype), ts)
        jump = jnp.where((onset > 0) & (onset < T), onset, 2 * T)
        step_size = diffrax.ClipStepSizeController(
            diffrax.PIDController(rtol=self.rtol, atol=self.atol, pcoeff=0.3, icoeff=0.4),
            step_ts=ts, jump_ts=jump[None])
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, x, args: rates_and_signals(t, x)[0]), diffrax.Kvaerno5(), 0.0, T, self.dt0,
            x0, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=step_size, max_steps=self.max_steps,
            throw=False, event=diffrax.Event(stop_requested) if execution.monitor else None)
        # stopped by the monitor's time limit: the samples it reached count, as a run over [0, t reached]
        stopped = sol.result == diffrax.RESULTS.event_occurred
        ok = (sol.result == diffrax.RESULTS.successful) | stopped
        reached = jnp.where(stopped, jnp.sum(jnp.isfinite(sol.ts)), n_samples)
        last = jnp.maximum(reached - 1, 0)
        sig = jax.vmap(lambda t, x: rates_and_signals(t, x)[1])(ts, sol.ys)
        m0 = init_carry(ts[0], sig.p_e[0], sig.alpha[0], sig.u[0], sig.x2[0], onset,
                        ends_at_crossing=controller.ends_at_crossing)

        def observe(m, i):
            t = ts[i]
            x = jax.tree.map(lambda leaf: leaf[i], sol.ys)
            new = observe_control(m, t, sig.u[i], sig.x2[i], onset)
            new = observe_state(new, t, sig.p_e[i], sig.alpha[i], all_finite(x) & ok, onset)
            m = jax.tree.map(lambda a, b: jnp.where(i < reached, a, b), new, m)
            return m, m.alive & (i < reached)

        m, alive = lax.scan(observe, m0, jnp.arange(1, n_samples))
        metrics = finalize(m, jax.tree.map(lambda leaf: leaf[last], sol.ys).costs, jnp.max(jnp.abs(sig.p_e[last])),
                           onset, ts[last], self.n_steps(config.horizon), fuel_gap=False)
        metrics = metrics._replace(x2_sign_change_fraction=jnp.zeros_like(metrics.x2_sign_change_fraction))
        trajectory = None
        if record:
            alive = jnp.concatenate([jnp.ones((1,), bool), alive])
            trajectory = jax.vmap(snapshot)(ts, sol.ys, sig, alive)
        return trajectory, metrics
