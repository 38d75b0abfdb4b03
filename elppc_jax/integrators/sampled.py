"""``Sampled(period, substeps)``: the sampled-data loop, as the controller runs on a real arm: every ``period``
seconds p, p' are sampled, u (28) is computed and held (zero-order hold), the TD (30) and the adaptive laws (29)
are advanced by their exact zero-order-hold discretisation, and the plant and LuGre friction are integrated by
``substeps`` RK4 steps. Chattering here is physics (a sampled sign-like law), not numerics."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Any, ClassVar, Collection, Mapping

import jax
import jax.numpy as jnp
from jax import lax

from ..closed_loop import LoopState, PlantState, controller_signals, cost_rates, plant_rates
from ..controllers import ControllerState
from ..differentiator import td_zoh_matrices
from ..faults import actual_torque
from ..metrics import observe_control
from ._fixed_step import FixedStep, StepInputs, accept, stage
from .base import POSITIVE_SECONDS, STEP, Setting
from .rk4 import rk4_step_inputs


def _plant_rates_held(plant, xp: tuple[PlantState, tuple], ex, u, scenario):
    """Plant + LuGre + cost integrands with the commanded torque u held (zero-order hold), per joint."""
    plant_state, costs = xp
    n = plant.n_joints
    u_actual = tuple(actual_torque(u[i], ex.B[i], ex.u_b[i]) for i in range(n))
    p_e = tuple(plant_state.p[i] - ex.pd[i] for i in range(n))
    return (plant_rates(plant, plant_state, u_actual, scenario), cost_rates(p_e, u, costs[0].dtype)), None


def _period(plant, controller, period: float, checkpoint: bool, gains, scenario, zoh, carry, inputs: StepInputs):
    """One controller period: sample, compute u (28), update TD (30) and adaptive laws (29) by their exact ZOH
    discretisation, integrate the plant with u held over the period's RK4 substeps."""
    x, m = carry
    first = jax.tree.map(lambda leaf: leaf[0], inputs.start)
    out, _, s = controller_signals(plant, controller, x.plant, x.ctrl, first, gains, scenario)
    m = observe_control(m, first.t, s.u, s.x2, scenario.faults.onset)
    Phi, Gamma = zoh
    n = plant.n_joints
    z1 = tuple(Phi[0, 0] * x.ctrl.z1[i] + Phi[0, 1] * x.ctrl.z2[i] + Gamma[0] * out.v[i] for i in range(n))
    z2 = tuple(Phi[1, 0] * x.ctrl.z1[i] + Phi[1, 1] * x.ctrl.z2[i] + Gamma[1] * out.v[i] for i in range(n))
    decay = jnp.exp(-jnp.asarray(period, x.plant.p[0].dtype))
    mu_hat = tuple(decay * x.ctrl.mu_hat[k] + (1 - decay) * out.adaptive_input[k] for k in range(2))
    ctrl = jax.tree.map(lambda a, b: jnp.where(m.alive, a, b), ControllerState(z1, z2, mu_hat), x.ctrl)
    held = stage(partial(_plant_rates_held, plant), checkpoint)

    def substep(c, step: StepInputs):
        (plant_state, costs), m = c
        xp_new, _ = rk4_step_inputs(held, (plant_state, costs), step.end.t - step.start.t, step.start, step.mid,
                                    step.end, out.u, scenario)
        x_new, m = accept(m, LoopState(plant_state, ctrl, costs), LoopState(xp_new[0], ctrl, xp_new[1]), step.end,
                          scenario.faults.onset)
        return ((x_new.plant, x_new.costs), m), None

    ((plant_state, costs), m), _ = lax.scan(substep, ((x.plant, x.costs), m), inputs)
    return (LoopState(plant_state, ctrl, costs), m), None


REFERENCE_SUBSTEPS = 25
"""The reference of a sampled-data run (``Sampled.reference``): the same controller period with this many times
the plant substeps (the period is part of the physics, so no adaptive solver of the continuous loop applies)."""

CONTROLLER_PERIOD = Setting("controller_period", "period", "s", *POSITIVE_SECONDS,
                            "Ts of the sampled time model, a whole multiple of dt")


@dataclass(frozen=True)
class Sampled(FixedStep):
    """Sampled-data controller every ``period`` seconds (ZOH), plant by ``substeps`` RK4 steps per period. In the
    [simulation] table: integrator = "rk4" with time_model = "sampled"; dt = period / substeps."""

    period: float = 1e-3
    substeps: int = 2
    name: ClassVar[str] = "sampled"
    option: ClassVar[str] = "rk4"
    time_model: ClassVar[str] = "sampled"
    label: ClassVar[str] = "sampled-data controller"
    summary: ClassVar[str] = "the controller every controller_period with zero-order hold, the plant by RK4 substeps"
    node_quadrature: ClassVar[bool] = False       # u is held between samples: the quadrature gap is undefined
    fuel_gap: ClassVar[bool] = False
    grouped: ClassVar[bool] = True
    SETTINGS: ClassVar[tuple[Setting, ...]] = (STEP, CONTROLLER_PERIOD)

    @property
    def dt(self) -> float:
        return self.period / self.substeps

    @property
    def steps_per_update(self) -> int:
        return self.substeps

    def validate(self, config) -> None:
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps = {self.substeps!r}: allowed range is an integer >= 1")
        if not self.period > 0:
            raise ValueError(f"controller_period = {self.period!r}: allowed range is controller_period > 0 s")
        super().validate(config)
        steps, every = self.n_steps(config.horizon), self.steps_per_sample(config.sample_interval)
        if every % self.substeps or steps % self.substeps:
            raise ValueError(f"sample_interval = {config.sample_interval:g} s and horizon = {config.horizon:g} s: "
                             f"must be whole multiples of the controller period {self.period:g} s")

    def finer(self, factor: int = 2) -> "Sampled":
        """``factor`` x the plant substeps per controller period (the period is part of the physics)."""
        return replace(self, substeps=factor * self.substeps)

    def reference(self, rtol: float, atol: float) -> "Sampled":
        """``REFERENCE_SUBSTEPS`` x the plant substeps (the tolerances do not apply to a fixed step)."""
        return self.finer(REFERENCE_SUBSTEPS)

    @property
    def step_text(self) -> str:
        return f"dt = {self.dt:g} s, Ts = {self.period:g} s"

    def describe(self) -> str:
        return (f"{self.label} every Ts = {self.period:g} s (zero-order hold), plant by {self.substeps} RK4 substeps "
                f"(dt = {self.dt:g} s)")

    @classmethod
    def from_settings(cls, values: Mapping[str, Any], given: Collection[str] = (),
                      where: str = "simulation") -> "Sampled":
        """The period ``controller_period`` in substeps of ``dt``; ValueError unless it is a whole multiple."""
        period, dt = values["controller_period"], values["dt"]
        substeps = round(period / dt)
        if substeps < 1 or abs(period / dt - substeps) > 1e-6:
            raise ValueError(f"{where}.controller_period = {period:g}: must be a whole multiple of dt = {dt:g}")
        return cls(period, substeps)

    def make_step(self, plant, controller, execution, gains, scenario, field):
        zoh = td_zoh_matrices(gains.c0, gains.c1, gains.c2, self.period)
        return partial(_period, plant, controller, self.period, execution.checkpoint, gains, scenario, zoh)
