"""Actuator faults, eq. (2) and the schedule of eq. (50).

u_actual = B(t) u + u_b(t) with B = diag(B_i), b_underline <= B_i <= 1. The schedule switches once, at the onset
time t_f: before it (B_before, b_underline_before, u_b = additive_before(t)), from it on the "after" values. Each
additive fault is a constant plus a sinusoid per joint; a step at the onset is the case amplitude = 0 with
different constants before and after. No fault at all is onset = inf (or B = 1, u_b = 0 on both sides).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from .fast_trig import sin


class AdditiveFault(NamedTuple):
    """u_{b,i}(t) = constant_i + amplitude_i sin(frequency_i t + phase_i); all fields (n,)."""

    constant: Array
    amplitude: Array
    frequency: Array
    phase: Array


class FaultSchedule(NamedTuple):
    """One switch at ``onset`` between two fault regimes (eq. 50 for the paper's cases)."""

    onset: Array               # () seconds; inf = never
    B_before: Array            # (n,)
    B_after: Array             # (n,)
    b_low_before: Array        # () the known lower bound b_underline used by the controller
    b_low_after: Array         # ()
    additive_before: AdditiveFault
    additive_after: AdditiveFault


def additive_fault(t: Array, fault: AdditiveFault) -> Array:
    """u_b(t), eq. (2)."""
    return fault.constant + fault.amplitude * sin(fault.frequency * t + fault.phase)


def fault_regime(t: Array, schedule: FaultSchedule, faulted: Array) -> tuple[Array, Array, Array]:
    """(B, u_b(t), b_underline) of the regime selected by the boolean ``faulted`` (eq. 50).

    The regime is passed explicitly rather than computed from t >= onset, so that an integrator that steps
    exactly onto the onset decides which side a whole step belongs to (see ``time_grid``).
    """
    B = jnp.where(faulted, schedule.B_after, schedule.B_before)
    b_low = jnp.where(faulted, schedule.b_low_after, schedule.b_low_before)
    # Select the parameters, then evaluate one sinusoid (not both and select: sin is the costliest op here).
    active = AdditiveFault(*(jnp.where(faulted, a, b) for a, b in zip(schedule.additive_after,
                                                                      schedule.additive_before)))
    return B, additive_fault(t, active), b_low


def actual_torque(u: Array, B: Array, u_b: Array) -> Array:
    """u_actual = B u + u_b, eq. (2)."""
    return B * u + u_b
