"""Warnings a run owes its user: scenarios that left the envelope or diverged, and scenarios whose fixed-step
integration cannot be trusted (the trust metrics ``x2_sign_change_fraction`` and ``fuel_quadrature_gap``, see
``elppc_jax.metrics``). Where the step-halving check (``tuning.step_check``) has measured a flagged scenario at
dt / 2, the advice is what that measurement says; without it (``--no-step-check``), the generic cure."""

from __future__ import annotations

from typing import Any, Mapping, Optional

from elppc_jax import RK4, ImplicitKick, Kvaerno5, Sampled, SimConfig

from .progress import KVAERNO5_TIME_LIMIT_S
from .step_check import describe, outcome, tolerance_text

TRUST_THRESHOLD = 0.0    # chatter fraction above which a fixed-step run is suspect: exactly 0 at the paper's gains
SMALLER_DT = 2e-4        # the step that held every start near the envelope (docs/numerics.md)
TRUST_FLAGS = ("finite", "violated", "x2_sign_change_fraction", "fuel_quadrature_gap")


def trust_flags(row: Mapping[str, Any], sim: SimConfig) -> list[str]:
    """The reasons, among ``TRUST_FLAGS``, that scenario metrics ``row`` (``metrics_row``) give to doubt its
    result under ``sim``: "finite" (a state turned non-finite) or else "violated" (it left the envelope), and
    for RK4 and implicit-kick "x2_sign_change_fraction" (above ``TRUST_THRESHOLD``) and "fuel_quadrature_gap"
    (above the integrator's ``gap_threshold``)."""
    flags = ["finite"] if not row["finite"] else ["violated"] if row["violated"] else []
    integrator = sim.integrator
    if isinstance(integrator, (RK4, ImplicitKick)):
        fraction, gap = row["x2_sign_change_fraction"], row.get("fuel_quadrature_gap")
        if fraction is not None and fraction > TRUST_THRESHOLD:
            flags.append("x2_sign_change_fraction")
        if gap is not None and gap > integrator.gap_threshold:
            flags.append("fuel_quadrature_gap")
    return flags


def _flag_text(flag: str, row: Mapping[str, Any], sim: SimConfig) -> str:
    """One flag with its measured value, e.g. ``fuel_quadrature_gap = 0.0031 > 0.0001``."""
    if flag in ("finite", "violated"):
        return outcome(row)
    if flag == "x2_sign_change_fraction":
        return f"x2_sign_change_fraction = {row[flag]:.3g} > {TRUST_THRESHOLD:g}"
    return f"fuel_quadrature_gap = {row[flag]:.2g} > {sim.integrator.gap_threshold:g}"


def _kvaerno5_note() -> str:
    return (f"--integrator kvaerno5 is accurate but slow where the gains are stiff (it prints its progress with an "
            f"ETA and stops at --time-limit, default {KVAERNO5_TIME_LIMIT_S:g} s)")


def step_check_warning(name: str, row: Mapping[str, Any], sim: SimConfig, check: Mapping[str, Any]) -> str:
    """The one line that reports the step-halving check ``check`` (``tuning.step_check.compare``) of scenario
    ``name`` (metrics ``row`` at ``sim``): the measured changes, the verdict, and for "not converged" what to try
    next, with its numbers."""
    half = check["dt"]
    head = (f"scenario {name}: step-halving check ({check['integrator']} at dt = {sim.dt:g} s and {half:g} s): "
            f"{describe(check, row)} ({tolerance_text()}): ")
    if check["verdict"] == "converged":
        outcome = ("the violation is not an artefact of the step" if row["violated"] else
                   "the flag was conservative")
        return f"note: {head}converged: the result at dt = {sim.dt:g} s stands ({outcome})"
    flags = check["flags_at_half"]
    tries = [f"--dt {half / 2:g} and compare again"]
    if isinstance(sim.integrator, RK4):
        tries.insert(0, "--integrator implicit-kick (implicit in the torque: it does not chatter)")
    tries = " or ".join(tries) + ("" if isinstance(sim.integrator, Sampled) else f"; {_kvaerno5_note()}")
    still = ", ".join(_flag_text(f, check, sim) for f in flags)     # the thresholds do not depend on dt
    if check["verdict"] == "inconclusive":
        return (f"warning: {head}inconclusive: within the tolerances, but still flagged at dt = {half:g} s "
                f"({still}): both steps may be off the same way (chatter and an unresolved torque need not shrink "
                f"with the step); check with {tries}")
    if not flags:
        advice = f"at dt = {half:g} s the trust metrics no longer flag it: rerun with --dt {half:g}"
    else:
        advice = f"still flagged at dt = {half:g} s ({still}); try {tries}"
    return f"warning: {head}not converged: the result at dt = {sim.dt:g} s is not reliable; {advice}"


def scenario_warnings(name: str, row: Mapping[str, Any], sim: SimConfig,
                      check: Optional[Mapping[str, Any]] = None) -> list[str]:
    """One-line warnings for the scenario ``name`` with metrics ``row`` (``metrics_row``) under ``sim``: one per
    trust flag (``trust_flags``), then, if the step-halving check ``check`` measured it at dt / 2
    (``tuning.step_check.compare``), its verdict and the advice it supports (``step_check_warning``) instead of
    each flag's generic cure. A pure function of the measured rows."""
    lines = []
    flags = trust_flags(row, sim)
    measured = "; measured at dt / 2 below" if check is not None else ""
    if "finite" in flags or "violated" in flags:
        what = "diverged (a state turned non-finite)" if not row["finite"] else "left the envelope"
        when = row["violation_time"]
        at = f" at t = {when:.4g} s" if when is not None else ""
        cure = (measured if check is not None or isinstance(sim.integrator, Kvaerno5) else
                f". If the gains should hold the envelope, rerun with a smaller step, e.g. --dt "
                f"{min(SMALLER_DT, sim.dt / 2):g} (now {sim.dt:g})")
        lines.append(f"warning: scenario {name} {what}{at} (violation_time); outputs after that are NaN{cure}")
    integrator = sim.integrator
    if "x2_sign_change_fraction" in flags:
        fraction = row["x2_sign_change_fraction"]
        cure = measured or ("; rerun with --integrator implicit-kick (implicit in the torque: it does not chatter; "
                            "a smaller dt does not cure RK4's chatter)" if isinstance(integrator, RK4) else
                            f"; rerun with --dt {integrator.dt / 2:g} and compare")
        lines.append(f"warning: scenario {name}: x2 chattered across 0 at {100 * fraction:.2g} % of the steps "
                     f"(x2_sign_change_fraction = {fraction:.3g} > {TRUST_THRESHOLD:g}); the fixed-step result may "
                     f"be inaccurate for these gains{cure}")
    if "fuel_quadrature_gap" in flags:
        gap = row["fuel_quadrature_gap"]
        what = ("RK4's fuel integral and Simpson's rule on the step nodes differ" if isinstance(integrator, RK4)
                else "the extrapolation corrected the fuel integral")
        cure = measured or (f"; rerun with --dt {integrator.dt / 2:g} and compare the fuel"
                            + (", or with --integrator implicit-kick" if isinstance(integrator, RK4) else "")
                            + f" ({_kvaerno5_note()})")
        lines.append(f"warning: scenario {name}: {what} by {gap:.2g} relative (fuel_quadrature_gap > "
                     f"{integrator.gap_threshold:g}): the torque may vary within a step more than the step "
                     f"resolves{cure}")
    if check is not None:
        lines.append(step_check_warning(name, row, sim, check))
    return lines


def friction_warnings(scenario) -> list[str]:
    """A warning per joint whose static friction level Fs is below its Coulomb level Fc (LuGre then has no
    Stribeck dip: friction rises with speed; the model stays well defined, so this is allowed if intended)."""
    import numpy as np

    f = scenario.friction
    return [f"warning: scenario.friction.Fs = {fs:g} (joint {j + 1}) is below Fc = {fc:g}: no Stribeck effect "
            f"(friction rises with speed); set Fs >= Fc unless that is intended"
            for j, (fs, fc) in enumerate(zip(np.atleast_1d(f.Fs), np.atleast_1d(f.Fc))) if fs < fc]
