"""Reference trajectories p_d(t): a per-joint sinusoid about an offset.

A set-point is the special case amplitude = 0 (section IV-B, p_d = 0); the tracking case of eq. (51) is
amplitude 1, frequency 0.5 rad/s and phases (0, pi/2), i.e. p_d = [sin(0.5 t), cos(0.5 t)].
"""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from .fast_trig import sincos


class Reference(NamedTuple):
    """p_{d,i}(t) = offset_i + amplitude_i sin(frequency_i t + phase_i); all fields (n,)."""

    offset: Array
    amplitude: Array
    frequency: Array
    phase: Array


def reference(t: Array, ref: Reference) -> tuple[Array, Array]:
    """Desired position p_d(t) and velocity p_d'(t) (Assumption 2: p_d' is known)."""
    s, c = sincos(ref.frequency * t + ref.phase)
    return ref.offset + ref.amplitude * s, ref.amplitude * ref.frequency * c
