"""Warnings a run owes its user: scenarios that left the envelope or diverged, and scenarios whose fixed-step
integration cannot be trusted (the trust metrics ``x2_sign_change_fraction`` and ``fuel_quadrature_gap``, see
``elppc_jax.metrics``). Where the step-halving check (``tuning.step_check``) has measured a flagged scenario at
dt / 2, the advice is what that measurement says; without it (``--no-step-check``), the generic cure."""

from __future__ import annotations

from typing import Any, Mapping, Optional

import numpy as np

from elppc_jax import SimConfig
from elppc_jax.integrators import CHATTER_THRESHOLD, integrator_for

from .progress import KVAERNO5_TIME_LIMIT_S
from .step_check import describe, outcome, tolerance_text

SMALLER_DT = 2e-4        # the step that held every start near the envelope (docs/numerics.md)
TRUST_FLAGS = ("finite", "violated", "x2_sign_change_fraction", "fuel_quadrature_gap")


def trust_flags(row: Mapping[str, Any], sim: SimConfig) -> list[str]:
    """The reasons, among ``TRUST_FLAGS``, that scenario metrics ``row`` (``metrics_row``) give to doubt its
    result under ``sim``: "finite" (a state turned non-finite) or else "violated" (it left the envelope), and
    the trust metrics of its integrator that flag it (``AbstractIntegrator.trust_flags``)."""
    flags = ["finite"] if not row["finite"] else ["violated"] if row["violated"] else []
    return flags + sim.integrator.trust_flags(row)


def _flag_text(flag: str, row: Mapping[str, Any], sim: SimConfig) -> str:
    """One flag with its measured value, e.g. ``fuel_quadrature_gap = 0.0031 > 0.0001``."""
    if flag in ("finite", "violated"):
        return outcome(row)
    if flag == "x2_sign_change_fraction":
        return f"x2_sign_change_fraction = {row[flag]:.3g} > {CHATTER_THRESHOLD:g}"
    return f"fuel_quadrature_gap = {row[flag]:.2g} > {sim.integrator.gap_threshold:g}"


def _alternative(sim: SimConfig) -> str:
    """The integrator to try where this one's trust metrics flag a run, as a flag with its summary."""
    option = sim.integrator.alternative
    return f"--integrator {option} ({integrator_for(option, sim.time_model).summary})"


def _reference_note(sim: SimConfig, form: str = "; {}") -> str:
    """What the accurate counterpart costs, where it is an option of the command line ('' where it is not:
    the sampled-data loop's reference is more substeps, not another integrator)."""
    reference = sim.integrator.reference(1e-8, 1e-10)
    if not reference.adaptive:
        return ""
    return form.format(f"--integrator {reference.option} is accurate but slow where the gains are stiff (it prints "
                       f"its progress with an ETA and stops at --time-limit, default {KVAERNO5_TIME_LIMIT_S:g} s)")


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
    if sim.integrator.alternative:
        tries.insert(0, _alternative(sim))
    tries = " or ".join(tries) + _reference_note(sim)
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
        cure = (measured if check is not None or sim.integrator.adaptive else
                f". If the gains should hold the envelope, rerun with a smaller step, e.g. --dt "
                f"{min(SMALLER_DT, sim.dt / 2):g} (now {sim.dt:g})")
        lines.append(f"warning: scenario {name} {what}{at} (violation_time); outputs after that are NaN{cure}")
    integrator = sim.integrator
    if "x2_sign_change_fraction" in flags:
        fraction = row["x2_sign_change_fraction"]
        cure = measured or (f"; rerun with {_alternative(sim)}; a smaller dt does not cure its chatter"
                            if integrator.alternative else f"; rerun with --dt {integrator.dt / 2:g} and compare")
        lines.append(f"warning: scenario {name}: x2 chattered across 0 at {100 * fraction:.2g} % of the steps "
                     f"(x2_sign_change_fraction = {fraction:.3g} > {CHATTER_THRESHOLD:g}); the fixed-step result may "
                     f"be inaccurate for these gains{cure}")
    if "fuel_quadrature_gap" in flags:
        gap = row["fuel_quadrature_gap"]
        cure = measured or (f"; rerun with --dt {integrator.dt / 2:g} and compare the fuel"
                            + (f", or with --integrator {integrator.alternative}" if integrator.alternative else "")
                            + _reference_note(sim, " ({})"))
        lines.append(f"warning: scenario {name}: {integrator.fuel_gap_meaning} by {gap:.2g} relative "
                     f"(fuel_quadrature_gap > "
                     f"{integrator.gap_threshold:g}): the torque may vary within a step more than the step "
                     f"resolves{cure}")
    if check is not None:
        lines.append(step_check_warning(name, row, sim, check))
    return lines


def friction_warnings(scenario) -> list[str]:
    """A warning per joint whose static friction level Fs is below its Coulomb level Fc (LuGre then has no
    Stribeck dip: friction rises with speed; the model stays well defined, so this is allowed if intended)."""
    f = scenario.friction
    return [f"warning: scenario.friction.Fs = {fs:g} (joint {j + 1}) is below Fc = {fc:g}: no Stribeck effect "
            f"(friction rises with speed); set Fs >= Fc unless that is intended"
            for j, (fs, fc) in enumerate(zip(np.atleast_1d(f.Fs), np.atleast_1d(f.Fc))) if fs < fc]
