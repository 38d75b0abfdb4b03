"""The requirements a user signs off: per-scenario metrics, their smooth surrogates and statement levels.

A requirement is a per-scenario metric (lower is better) stated at one or more levels over the fault
distribution (the mean, a quantile qXX, or every scenario: max), each bounded relative to the initial gains
(``relative_limit``: statement(tuned) <= relative_limit * statement(initial); 1.0 is "no worse") and/or in
absolute terms (``absolute_limit``, in the metric's unit). The metrics:

    settling          s     last time max_i |p_e,i| > 0.05 rad (the settling band; never settled: T)
    recovery          s     last time after the fault onset that max_i |p_e,i| > 0.05 rad, minus the onset
                            (0 without a fault or an excursion; never settled: T)
    peak_torque       N m   max_{t,i} |u_i| (commanded torque, eq. 28)
    torque_variation  N m   total variation of u on [0, T], summed over the joints
    fuel              N^2 m^2 s   int ||u||^2 dt
    late_envelope     1     max over t >= window, i of |p_e,i| / ((1 - m) alpha_req,i): how much of the required
                            envelope the error uses after the initial window (the start's error, which no gain
                            changes, is left out); > 1 is a crossing

Two forms of each: ``exact_metrics`` (from the simulator's node metrics and the output grid) decides acceptance
and every report; ``surrogates`` is what the tuner differentiates: the times and the late envelope smoothed on the
output grid, the others the node metrics themselves (peak torque and TV are differentiable almost everywhere; the
grid's torque is not used, so that reverse and forward mode need not record its tangents).
The surrogate of a time "last t with e(t) > band" (e = max_i |p_e,i|) is the time before it, smoothed:

    sum_k dt_k sigmoid(max_{s >= t_k} (e(s) - band) / eps)

(the suffix maximum is exact, and differentiable almost everywhere), which tends to the exact time on the grid as
eps -> 0 and whose gradient lives where the error's suffix maximum is within a few eps of the band, i.e. around
the last exceedance; recovery sums only over t_k > onset. The
statement levels over a training set are smooth too (``smooth_statement``: a qXX by the CVaR at XX, the mean
of the worst (1 - XX) share, which bounds the quantile from above); over a held-out set they are exact
(``exact_statement``: the empirical quantile, no interpolation). Why these choices: docs/tuning.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from elppc_jax import Metrics, Trajectory
from elppc_jax.metrics import SETTLING_TOLERANCES

from .schema import NAMES, NON_NEGATIVE, NUMBER, POSITIVE, Check, check_options, option

METRICS = ("settling", "recovery", "peak_torque", "torque_variation", "fuel", "late_envelope")
UNITS = {"settling": "s", "recovery": "s", "peak_torque": "N m", "torque_variation": "N m", "fuel": "N^2 m^2 s",
         "late_envelope": ""}
STATEMENTS = ("mean", "q50", "q90", "q95", "q99", "max")
DEFAULT_STATEMENTS = ("mean", "q90", "q99")
SETTLING_BAND = SETTLING_TOLERANCES[0]   # rad, the band of the simulator's settling_time_005
LIMIT = Check(lambda x: x > 0, "> 0 (inf: none)")
"""The rule of a requirement's relative and absolute limits."""
FLOORS = {"settling": 0.01, "recovery": 0.01}
"""Smallest denominator of a relative statement (a time of 0 would make "relative to the initial" undefined):
one output sample interval, s."""


@dataclass(frozen=True)
class Requirement:
    """One metric at its ``statements`` (each of ``STATEMENTS``), with its limits (see the module docstring)."""

    metric: str
    statements: tuple[str, ...] = option(DEFAULT_STATEMENTS, NAMES, choices=STATEMENTS, help="levels over the "
                                         "scenarios: mean, quantiles qXX, max (every scenario); [] = not required")
    relative_limit: float = option(1.0, NUMBER, LIMIT,
                                   help="statement(tuned) <= this x statement(initial gains); 1 = no worse")
    absolute_limit: float = option(math.inf, NUMBER, LIMIT, help="statement(tuned) <= this")

    def __post_init__(self):
        if self.metric not in METRICS:
            raise ValueError(f"tune.requirements: unknown metric {self.metric!r}; allowed: {', '.join(METRICS)}")
        check_options(self, f"tune.requirements.{self.metric}")
        if len(set(self.statements)) != len(self.statements):
            raise ValueError(f"tune.requirements.{self.metric}.statements = {list(self.statements)}: each statement "
                             f"once")


DEFAULT_REQUIREMENTS = tuple(Requirement(m) for m in METRICS)


class Constraint(NamedTuple):
    """One row of the requirements: ``metric`` at ``statement`` <= ``bound``, relative to the initial gains'
    statement (``relative``) or absolute."""

    metric: str
    statement: str
    relative: bool
    bound: float

    @property
    def name(self) -> str:
        return f"{self.metric} {self.statement}"


def constraints(requirements: Sequence[Requirement]) -> tuple[Constraint, ...]:
    """Every (metric, statement, limit) row of ``requirements``; an infinite limit is no row."""
    rows = []
    for r in requirements:
        for s in r.statements:
            if math.isfinite(r.relative_limit):
                rows.append(Constraint(r.metric, s, True, r.relative_limit))
            if math.isfinite(r.absolute_limit):
                rows.append(Constraint(r.metric, s, False, r.absolute_limit))
    return tuple(rows)


@dataclass(frozen=True)
class RequirementSettings:
    """The requirements and the settings of their metrics and surrogates."""

    requirements: tuple[Requirement, ...] = field(default_factory=lambda: DEFAULT_REQUIREMENTS)
    window: float = option(1.0, NUMBER, NON_NEGATIVE, "s", help="initial window the late envelope leaves out")
    soft_band: float = option(0.005, NUMBER, POSITIVE, "rad", help="eps of the sigmoid of the smooth settling and "
                              "recovery times (the gradient's)")
    sharpness: float = option(200.0, NUMBER, POSITIVE, help="k of the late envelope's smooth max")
    penalty: float = option(1000.0, NUMBER, NON_NEGATIVE,
                            help="weight of each requirement's quadratic penalty near its bound")
    slack: float = option(0.0, NUMBER, Check(lambda x: 0 <= x < 1, "[0, 1)"),
                          help="how far inside its bound (relative) each requirement's penalty starts")
    on_constraints: tuple[str, ...] = ()   # metrics held no worse than the initial gains on every constraint
                                           # scenario (robust tuning's found worst cases)

    def __post_init__(self):
        object.__setattr__(self, "requirements", tuple(self.requirements))
        object.__setattr__(self, "on_constraints", tuple(self.on_constraints))
        for metric in self.on_constraints:
            if metric not in METRICS:
                raise ValueError(f"tune.requirements: unknown metric {metric!r}; allowed: {', '.join(METRICS)}")
        names = [r.metric for r in self.requirements]
        if len(set(names)) != len(names):
            raise ValueError(f"tune.requirements: each metric once (got {names})")
        check_options(self, "tune.requirements")

    @property
    def constraints(self) -> tuple[Constraint, ...]:
        return constraints(self.requirements)

    @property
    def metrics(self) -> tuple[str, ...]:
        """The metrics some constraint needs, in ``METRICS`` order (the columns of the per-scenario arrays)."""
        used = {c.metric for c in self.constraints} | set(self.on_constraints)
        return tuple(m for m in METRICS if m in used)


def _envelope_use(trajectory: Trajectory, bound: Array, window: float) -> Array:
    """(B, T, n): |p_e| / bound after ``window`` (0 before it); inf where the run had ended."""
    r = jnp.abs(trajectory.pe) / bound
    r = jnp.where(jnp.isfinite(r), r, jnp.inf)
    return jnp.where((trajectory.t >= window)[..., None], r, 0.0)


def _smooth_time_before_last_exceedance(t: Array, excess: Array, after: Array, eps: float) -> Array:
    """(B,): sum over t_k > after of dt_k sigmoid(max_{s >= t_k} excess(s) / eps) (module docstring); t (B, T),
    excess (B, T) in rad, after (B,) s."""
    dt = jnp.diff(t, axis=1, prepend=t[:, :1])
    suffix = jax.lax.cummax(excess, axis=1, reverse=True)
    return jnp.sum(jnp.where(t > after[:, None], dt, 0.0) * jax.nn.sigmoid(suffix / eps), axis=1)


def surrogates(trajectory: Trajectory, metrics: Metrics, onset: Array, bound: Array,
               settings: RequirementSettings, smoothing: Array | float = 1.0) -> Array:
    """(B, len(settings.metrics)): each metric's smooth surrogate per scenario. ``onset`` (B,) s (inf: no fault);
    ``bound`` (B, T, n): the required envelope (1 - m) alpha_req on the output grid; ``smoothing`` scales the
    sigmoid's band and divides the soft max's sharpness (below 1: closer to the exact metric; the worst-case
    search anneals it)."""
    t = trajectory.t
    error = jnp.max(jnp.abs(trajectory.pe), axis=-1)
    excess = jnp.where(jnp.isfinite(error), error - SETTLING_BAND, 1.0)
    t_end = t[:, -1]
    after = jnp.where(onset < t_end, onset, t_end)
    eps = settings.soft_band * smoothing
    k = settings.sharpness / smoothing
    columns = {
        "settling": lambda: _smooth_time_before_last_exceedance(t, excess, t[:, 0] - 1.0, eps),
        "recovery": lambda: _smooth_time_before_last_exceedance(t, excess, after, eps),
        "peak_torque": lambda: metrics.peak_u,
        "torque_variation": lambda: metrics.tv_total,
        "fuel": lambda: metrics.fuel,
        "late_envelope": lambda: jax.nn.logsumexp(
            k * jnp.minimum(_envelope_use(trajectory, bound, settings.window), 10.0)
            .reshape(t.shape[0], -1), axis=1) / k,
    }
    if not settings.metrics:
        return jnp.zeros((t.shape[0], 0), t.dtype)
    return jnp.stack([columns[m]() for m in settings.metrics], axis=1)


def exact_values(trajectory: Trajectory, metrics: Metrics, bound: Array, settings: RequirementSettings,
                 names: Sequence[str] = METRICS) -> dict[str, Array]:
    """Each of ``names``: its exact per-scenario value (B,), traceable (the worst-case search's hard values).
    Recovery is measured by the simulator from each scenario's own onset. Times are censored at the horizon T
    (never settled: T), so that every statement is finite unless a run crossed the envelope (late_envelope:
    inf)."""
    t_end = trajectory.t[:, -1]
    values = {
        "settling": lambda: jnp.minimum(metrics.settling_time_005, t_end),
        "recovery": lambda: jnp.minimum(metrics.recovery_time_005, t_end),
        "peak_torque": lambda: metrics.peak_u,
        "torque_variation": lambda: metrics.tv_total,
        "fuel": lambda: metrics.fuel,
        "late_envelope": lambda: jnp.where(metrics.violated, jnp.inf, jnp.max(
            _envelope_use(trajectory, bound, settings.window).reshape(t_end.shape[0], -1), axis=1)),
    }
    return {name: values[name]() for name in names}


def exact_metrics(trajectory: Trajectory, metrics: Metrics, bound: np.ndarray, settings: RequirementSettings,
                  names: Sequence[str] = METRICS) -> dict[str, np.ndarray]:
    """``exact_values`` as host arrays: what decides acceptance and every report."""
    exact = exact_values(trajectory, metrics, jnp.asarray(bound), settings, names)
    return {name: np.asarray(value) for name, value in exact.items()}


def floor(metric: str) -> float:
    """The smallest denominator of a relative statement of ``metric`` (``FLOORS``; 1e-12 for the others)."""
    return FLOORS.get(metric, 1e-12)


def cvar(values: Array, level: float) -> Array:
    """The mean of the worst max(1, round((1 - level) B)) of ``values`` (B,)."""
    k = max(1, int(round((1 - level) * values.shape[0])))
    return jnp.mean(jax.lax.top_k(values, k)[0])


def _level(statement: str) -> float:
    return float(statement[1:]) / 100


def smooth_statement(values: Array, statement: str) -> Array:
    """A statement over a training set (values (B,)): mean; qXX: CVaR at XX (mean of the worst
    max(1, round((1 - XX) B)) values); max."""
    if statement == "mean":
        return jnp.mean(values)
    if statement == "max":
        return jnp.max(values)
    return cvar(values, _level(statement))


def exact_statement(values: np.ndarray, statement: str, axis: int = -1) -> np.ndarray:
    """A statement over a held-out set: mean; qXX: the empirical quantile (inverted CDF: an observed value, so
    that an inf stays inf); max."""
    if statement == "mean":
        return np.mean(values, axis=axis)
    if statement == "max":
        return np.max(values, axis=axis)
    return np.quantile(values, _level(statement), axis=axis, method="inverted_cdf")


def constraint_values(surrogate: Array, initial: Array, settings: RequirementSettings) -> Array:
    """(C,): each constraint's value over a training set, to be <= its bound: the smooth statement of the
    surrogates (B, M), relative to the initial gains' statement (``initial`` (B, M)) or absolute."""
    columns = settings.metrics
    out = []
    for c in settings.constraints:
        j = columns.index(c.metric)
        value = smooth_statement(surrogate[:, j], c.statement)
        if c.relative:
            value = value / jnp.maximum(smooth_statement(initial[:, j], c.statement), floor(c.metric))
        out.append(value)
    return jnp.stack(out) if out else jnp.zeros((0,))


def constraint_scenario_values(surrogate: Array, initial: Array, settings: RequirementSettings) -> Array:
    """(len(on_constraints),): for each metric of ``settings.on_constraints``, the largest ratio over the
    constraint scenarios (rows of ``surrogate`` and ``initial``, (K, M)) of its surrogate to the initial gains'
    (floored, ``floor``): <= 1 when the tuned gains are no worse on every one of them."""
    columns = settings.metrics
    out = [jnp.max(surrogate[:, columns.index(m)] / jnp.maximum(initial[:, columns.index(m)], floor(m)))
           for m in settings.on_constraints]
    return jnp.stack(out) if out else jnp.zeros((0,))


def constraint_bounds(settings: RequirementSettings) -> np.ndarray:
    return np.array([c.bound for c in settings.constraints], dtype=np.float64)
