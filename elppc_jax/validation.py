"""Input checks run on concrete values before anything is traced: each failure is a ValueError that names the
field, the offending value (with scenario and joint index) and the allowed range."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .gains import Gains
from .plant import Plant
from .scenario import Scenario
from .controllers import CONTROLLER_NAMES
from .execution import Execution
from .integrators import INTEGRATORS, AbstractIntegrator
from .sim_config import DTYPES, SimConfig


def _where(index: tuple[int, ...], batched: bool) -> str:
    parts = []
    if batched and index:
        parts.append(f"scenario {index[0]}")
        index = index[1:]
    if index:
        parts.append(f"joint {index[0] + 1}")
    return f" ({', '.join(parts)})" if parts else ""


def check_range(name: str, value, ok: Callable[[np.ndarray], np.ndarray], allowed: str, batched: bool = False):
    """Raise ValueError naming ``name`` if ``ok(value)`` fails anywhere (NaN fails every check)."""
    arr = np.asarray(value, dtype=np.float64)
    good = np.asarray(ok(arr)) & ~np.isnan(arr)
    if not np.all(good):
        index = tuple(int(i) for i in np.argwhere(~good)[0]) if arr.ndim else ()
        raise ValueError(f"{name} = {float(arr[index] if index else arr):g}{_where(index, batched)}: "
                         f"allowed range is {allowed}")


def check_shape(name: str, value, shape: tuple[int, ...], what: str):
    got = np.shape(value)
    if got != shape:
        raise ValueError(f"{name}: expected {what} (shape {shape}), got shape {got}")


MAX_COUNT = 2**31 - 1
"""Most integration steps and output samples of one run: the step and sample indices are int32."""


def _check_counts(config: SimConfig) -> None:
    """horizon / dt steps and horizon / sample_interval samples must be countable (<= MAX_COUNT)."""
    dt = getattr(config.integrator, "dt", None)
    counts = [("sample_interval", config.sample_interval, "samples")]
    if isinstance(dt, (int, float)) and 0 < dt < np.inf and not config.integrator.adaptive:
        counts.insert(0, ("dt", dt, "steps"))
    for name, step, what in counts:
        if config.horizon / step > MAX_COUNT:
            raise ValueError(f"horizon = {config.horizon:g}: {config.horizon / step:.3g} {what} of {name} = "
                             f"{step:g} s; allowed range is at most {MAX_COUNT} {what} (a shorter horizon or a "
                             f"larger {name})")


def validate_config(config: SimConfig, execution: Execution = Execution()) -> None:
    """The settings of ``config`` (its integrator's included) and ``execution``."""
    if not isinstance(config.integrator, AbstractIntegrator):
        raise ValueError(f"integrator = {config.integrator!r}: allowed are the integrators of elppc_jax.INTEGRATORS "
                         f"({', '.join(INTEGRATORS)}) or another subclass of elppc_jax.AbstractIntegrator")
    check_range("horizon", config.horizon, lambda x: (x > 0) & np.isfinite(x), "horizon > 0 seconds (finite)")
    check_range("sample_interval", config.sample_interval, lambda x: (x > 0) & np.isfinite(x),
                "sample_interval > 0 seconds (finite)")
    for name, value, allowed in (("dtype", config.dtype, DTYPES), ("controller", config.controller, CONTROLLER_NAMES)):
        if value not in allowed:
            raise ValueError(f"{name} = {value!r}: allowed values are {', '.join(allowed)}")
    _check_counts(config)
    config.integrator.validate(config)
    if not isinstance(execution.device_chunk, int) or execution.device_chunk < 1:
        raise ValueError(f"device_chunk = {execution.device_chunk!r}: allowed range is an integer >= 1 (scenarios)")
    for name in ("checkpoint", "monitor", "spread"):
        if not isinstance(getattr(execution, name), bool):
            raise ValueError(f"{name} = {getattr(execution, name)!r}: allowed values are True, False")


def validate_gains(gains: Gains, n: int) -> None:
    for name in ("K1", "K2", "gamma", "alpha0", "alpha_inf"):
        check_shape(f"gains.{name}", getattr(gains, name), (n,), f"one value per joint for {n} joints")
    check_shape("gains.mu_hat0", gains.mu_hat0, (2,), "(mu1_hat(0), mu2_hat(0))")
    for name in ("sigma0", "c0", "c1", "c2"):
        check_shape(f"gains.{name}", getattr(gains, name), (), "a scalar")
    for name in ("K1", "K2", "gamma", "sigma0", "alpha_inf", "c0", "c1", "c2"):
        check_range(f"gains.{name}", getattr(gains, name), lambda x: (x > 0) & np.isfinite(x), "> 0 and finite")
    alpha0, alpha_inf = np.asarray(gains.alpha0, dtype=np.float64), np.asarray(gains.alpha_inf, dtype=np.float64)
    check_range("gains.alpha0", alpha0, lambda x: (x > 0) & np.isfinite(x), "> 0 and finite")
    bad = np.argwhere(~(alpha0 > alpha_inf))
    if bad.size:
        j = int(bad[0][0])
        raise ValueError(f"gains.alpha_inf = {alpha_inf[j]:g} (joint {j + 1}): allowed range is < alpha0 = "
                         f"{alpha0[j]:g} (the envelope shrinks from alpha0 to alpha_inf)")
    check_range("gains.mu_hat0", gains.mu_hat0, lambda x: (x >= 0) & np.isfinite(x), ">= 0 and finite")


def _per_joint_fields(s: Scenario):
    yield "p0", s.p0
    yield "pdot0", s.pdot0
    for group, tree in (("reference", s.reference), ("faults.additive_before", s.faults.additive_before),
                        ("faults.additive_after", s.faults.additive_after), ("friction", s.friction)):
        for field, value in zip(tree._fields, tree):
            yield f"{group}.{field}", value
    yield "faults.B_before", s.faults.B_before
    yield "faults.B_after", s.faults.B_after
    yield "plant.masses", s.plant.masses
    yield "plant.lengths", s.plant.lengths


def validate_scenarios(s: Scenario, n: int, gains: Gains) -> None:
    """Scenario batch (leading axis) for an n-joint plant under ``gains``."""
    b = np.shape(s.p0)[0] if np.ndim(s.p0) == 2 else None
    if b is None:
        raise ValueError(f"scenario.p0: expected shape (batch, {n}), got {np.shape(s.p0)}")
    for name, value in _per_joint_fields(s):
        check_shape(f"scenario.{name}", value, (b, n), f"one value per joint for {n} joints")
        check_range(f"scenario.{name}", value, np.isfinite, "finite", batched=True)
    for name in ("onset", "b_low_before", "b_low_after"):
        check_shape(f"scenario.faults.{name}", getattr(s.faults, name), (b,), "a scalar per scenario")
    check_shape("scenario.plant.g", s.plant.g, (b,), "a scalar per scenario")
    f = s.faults
    check_range("scenario.faults.onset", f.onset, lambda x: ~np.isnan(x), "a time in seconds or inf", True)
    for side in ("before", "after"):
        b_low = np.asarray(getattr(f, f"b_low_{side}"))
        check_range(f"scenario.faults.b_low_{side}", b_low, lambda x: (x > 0) & (x <= 1), "(0, 1]", True)
        B = np.asarray(getattr(f, f"B_{side}"))
        check_range(f"scenario.faults.B_{side}", B, lambda x: (x >= b_low[:, None]) & (x <= 1),
                    f"[b_low_{side}, 1] (b_low_{side} = {b_low.min():g})", True)
    check_range("scenario.plant.masses", s.plant.masses, lambda x: x > 0, "> 0 kg", True)
    check_range("scenario.plant.lengths", s.plant.lengths, lambda x: x > 0, "> 0 m", True)
    check_range("scenario.plant.g", s.plant.g, lambda x: (x >= 0) & np.isfinite(x), ">= 0", True)
    fr = s.friction
    for name in ("chi0", "Fc", "Fs", "ps"):
        check_range(f"scenario.friction.{name}", getattr(fr, name), lambda x: x > 0, "> 0", True)
    for name in ("chi1", "chi2"):
        check_range(f"scenario.friction.{name}", getattr(fr, name), lambda x: x >= 0, ">= 0", True)
    # The envelope must contain the initial error: alpha0 > |p_e,i(0)| (section III-A, below eq. 5).
    r = s.reference
    pd0 = np.asarray(r.offset) + np.asarray(r.amplitude) * np.sin(np.asarray(r.phase))
    err = np.abs(np.asarray(s.p0) - pd0)
    alpha0 = np.asarray(gains.alpha0)[None, :]
    bad = np.argwhere(err >= alpha0)
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise ValueError(f"scenario.p0: initial error |p_e,{j + 1}(0)| = {err[i, j]:g} (scenario {i}, joint {j + 1}) "
                         f"must be < alpha0 = {alpha0[0, j]:g}; allowed range is |p0 - p_d(0)| < alpha0")


def validate_inputs(gains: Gains, scenarios: Scenario, config: SimConfig, plant: Plant,
                    execution: Execution = Execution()) -> None:
    """Everything a simulation is given, before anything is traced (a ValueError names the first bad field)."""
    validate_config(config, execution)
    validate_gains(gains, plant.n_joints)
    validate_scenarios(scenarios, plant.n_joints, gains)
