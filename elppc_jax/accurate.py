"""Accurate path for the continuous-time loop: diffrax's implicit, adaptive Kvaerno5 (order 5, L-stable) with a
PID step-size controller, the fault onset declared as a jump and steps landing on every output time (no
interpolation error). It is the reference the fast RK4 scan is checked against where its trust metric flags it.
"""

from __future__ import annotations

from typing import Optional

import diffrax
import jax
import jax.numpy as jnp
from jax import lax

from .closed_loop import closed_loop_rates_at, initial_state
from .controllers import controller_law
from .gains import Gains
from .integrate import Trajectory, _all_finite, _snapshot
from .metrics import Metrics, finalize, init_carry, observe_control, observe_state
from .plant import Plant
from .scenario import Scenario
from .sim_config import SimConfig


def integrate_adaptive(plant: Plant, config: SimConfig, gains: Gains, scenario: Scenario,
                       record: bool) -> tuple[Optional[Trajectory], Metrics]:
    """Simulate one scenario with Kvaerno5; metrics are taken on the output grid (every sample_every * dt)."""
    dtype = jnp.dtype(config.dtype)
    onset = scenario.faults.onset
    T = jnp.asarray(config.horizon, dtype)
    law = controller_law(config.controller)
    x0 = initial_state(gains, scenario, jnp.float64 if jax.config.jax_enable_x64 else dtype, law)

    def field(t, x, args):
        return closed_loop_rates_at(plant, t, x, gains, scenario, t >= onset, law)[0]

    ts = jnp.arange(config.n_samples, dtype=dtype) * jnp.asarray(config.sample_every * config.dt, dtype)
    jump = jnp.where((onset > 0) & (onset < T), onset, 2 * T)
    controller = diffrax.ClipStepSizeController(
        diffrax.PIDController(rtol=config.rtol, atol=config.atol, pcoeff=0.3, icoeff=0.4),
        step_ts=ts, jump_ts=jump[None])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Kvaerno5(), 0.0, T, config.dt, x0, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller, max_steps=config.max_adaptive_steps, throw=False)
    ok = sol.result == diffrax.RESULTS.successful

    def signals(t, x):
        return closed_loop_rates_at(plant, t, x, gains, scenario, t >= onset, law)[1]

    sig = jax.vmap(signals)(ts, sol.ys)
    m0 = init_carry(ts[0], sig.p_e[0], sig.alpha[0], sig.u[0], sig.x2[0], onset)

    def observe(m, i):
        t = ts[i]
        x = jax.tree.map(lambda leaf: leaf[i], sol.ys)
        m = observe_control(m, t, sig.u[i], sig.x2[i], onset)
        m = observe_state(m, t, sig.p_e[i], sig.alpha[i], _all_finite(x) & ok, onset)
        return m, m.alive

    m, alive = lax.scan(observe, m0, jnp.arange(1, config.n_samples))
    metrics = finalize(m, jax.tree.map(lambda leaf: leaf[-1], sol.ys).costs,
                       jnp.max(jnp.abs(sig.p_e[-1])), onset, ts[-1], config.n_steps, node_quadrature=False)
    metrics = metrics._replace(x2_sign_change_fraction=jnp.zeros_like(metrics.x2_sign_change_fraction))
    trajectory = None
    if record:
        alive = jnp.concatenate([jnp.ones((1,), bool), alive])
        trajectory = jax.vmap(_snapshot)(ts, sol.ys, sig, alive)
    return trajectory, metrics
