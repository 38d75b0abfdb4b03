"""``Execution``: the static settings that change only speed and memory, never results beyond rounding
(tests/test_simulate.py runs the paper cases under two); ``SimConfig`` (``sim_config``) holds those that change
results."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Execution:
    """device_chunk: most scenarios one device advances together; a larger share of the batch runs as a
    sequence of chunks of at most this many (``lax.map``; docs/numerics.md says why 256). checkpoint: wrap each
    block of steps in ``jax.checkpoint``, and inside it each RK4 stage or each implicit-kick step (storing its
    kick roots), so that reverse-mode gradients store one carry per block instead of every step's intermediates
    (the tuner sets it for reverse mode; docs/numerics.md, "Gradients", gives the measured choice).
    monitor: adaptive solves (``Kvaerno5``) call the host's ``integrators.monitor.MONITOR`` on every step, which
    reports their progress and may stop them at its time limit (results are unchanged unless it stops them; then
    they cover [0, t reached]; no derivative).
    spread: split the batch over every device (``batching.over_devices``); False: run it where its inputs are, for
    callers that dispatch the program on each device's share themselves (``batching.DeviceShares``)."""

    device_chunk: int = 256
    checkpoint: bool = False
    monitor: bool = False
    spread: bool = True
