"""The host's view of a running adaptive solve (``Kvaerno5`` under ``Execution(monitor=True)``): on every step of
the solver the traced code calls ``MONITOR`` on the host with the time each scenario has reached; the monitor
passes its status (time reached, steps, seconds, the estimated total) to a reporter every ``every_s``
seconds (the command line prints a progress line with an ETA) and, past its time limit, answers "stop", which ends
the solve at the end of that step (a terminating ``diffrax.Event``; the metrics then cover [0, t reached]).

Why an event and not a ``diffrax.AbstractProgressMeter``: a progress meter can print but cannot end the solve;
the event's condition can, and one host call per step serves both. The call is a ``jax.pure_callback`` with
``vmap_method="broadcast_all"``: under ``vmap`` (the simulator vmaps its scenarios, and a vmapped while loop
advances all of them in lock step) the host sees the times of the whole batch at once, reports the slowest, and
stops all of them. It works under ``jit``; it has no derivative (the tuner does not monitor its solves). JAX
does not write a program that calls the host into its persistent compilation cache, so monitored runs compile
afresh.

One solve is monitored at a time (the command line runs one): ``MONITOR.start`` before it, ``MONITOR.status()``
after it.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array


class SolveStatus(NamedTuple):
    """Where a monitored solve got to: ``t_reached`` (s, the slowest scenario's last step) of ``horizon`` (s),
    ``steps`` (solver steps, accepted and rejected, of the batch), ``solve_s`` (wall seconds from its first step to
    its last), ``stopped`` (the time limit ended it), ``limit_s`` (inf: none), and ``rate`` (simulated seconds per
    wall second since the report before the last one, or since the start: over the last one to two reporting
    intervals; 0 before any simulated time passed)."""

    t_reached: float
    horizon: float
    steps: int
    solve_s: float
    stopped: bool
    limit_s: float
    rate: float

    @property
    def estimated_total_s(self) -> Optional[float]:
        """Wall seconds the whole horizon would take: those spent, plus the rest of the horizon at ``rate`` (the
        recent rate: a stiff stretch slows it, and the estimate follows); None while ``rate`` is 0."""
        if self.rate <= 0:
            return None
        return self.solve_s + (self.horizon - self.t_reached) / self.rate


class SolveMonitor:
    """Host-side state of the monitored solve (see the module docstring). Thread-safe: the host callback runs on
    XLA's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.start(math.inf)

    def start(self, horizon: float, limit_s: float = math.inf,
              report: Optional[Callable[[SolveStatus], None]] = None, every_s: float = 10.0) -> None:
        """Arm the monitor for the next solve over ``horizon`` seconds: stop it after ``limit_s`` wall seconds
        of solving (from its first step; inf: never); every ``every_s`` seconds pass the status to ``report``
        (None: silent)."""
        if not limit_s > 0:
            raise ValueError(f"--time-limit = {limit_s!r}: allowed range is > 0 seconds (inf: no limit)")
        with self._lock:
            self._horizon, self._limit, self._every = float(horizon), float(limit_s), float(every_s)
            self._report = report
            self._first: Optional[float] = None
            self._last = 0.0
            self._marks = [(0.0, 0.0), (0.0, 0.0)]   # (wall, t) at the last two reports (the start before)
            self._steps, self._t, self._stopped = 0, 0.0, False

    def observe(self, t: np.ndarray) -> np.ndarray:
        """One solver step has ended at times ``t`` (any shape: one per scenario of the batch); returns "stop"
        (a bool array of t's shape, all equal) once the time limit has passed."""
        now = time.perf_counter()
        with self._lock:
            if self._first is None:
                self._first = now
                self._marks = [(now, 0.0), (now, 0.0)]
            self._last = now
            self._steps += 1
            times = np.asarray(t, dtype=np.float64)
            self._t = float(np.min(times)) if times.size else 0.0
            self._stopped = self._stopped or now - self._first >= self._limit
            report = now - self._marks[-1][0] >= self._every
            if report:
                self._marks = [self._marks[-1], (now, self._t)]
        if report and self._report is not None:
            self._report(self.status())
        return np.full(np.shape(t), self._stopped, dtype=bool)

    def status(self) -> SolveStatus:
        """Where the last (or current) solve got to."""
        with self._lock:
            elapsed = 0.0 if self._first is None else self._last - self._first
            wall0, t0 = self._marks[0]           # the report before the last one (or the start)
            rate = (self._t - t0) / (self._last - wall0) if self._last > wall0 else 0.0
            return SolveStatus(self._t, self._horizon, self._steps, elapsed, self._stopped, self._limit,
                               max(rate, 0.0))


MONITOR = SolveMonitor()
"""The one monitor the traced callback reports to."""


def _observe(t: np.ndarray) -> np.ndarray:
    return MONITOR.observe(t)


def stop_requested(t: Array, y=None, args=None, **_) -> Array:
    """The terminating event's condition (``diffrax.Event(stop_requested)``): reports the step's end time ``t``
    to ``MONITOR`` and is True once its time limit has passed. Traceable under jit and vmap; no derivative."""
    t = jnp.asarray(t)
    return jax.pure_callback(_observe, jax.ShapeDtypeStruct(t.shape, jnp.bool_), t, vmap_method="broadcast_all")
