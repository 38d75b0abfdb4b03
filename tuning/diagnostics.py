"""Warnings a run owes its user: scenarios that left the envelope or diverged, and scenarios whose fixed-step
integration cannot be trusted (the trust metrics ``x2_sign_change_fraction`` and ``fuel_quadrature_gap``, see
``elppc_jax.metrics``)."""

from __future__ import annotations

from typing import Any, Mapping

from elppc_jax import RK4, ImplicitKick, SimConfig

TRUST_THRESHOLD = 0.0    # chatter fraction above which a fixed-step run is suspect: exactly 0 at the paper's gains
SMALLER_DT = 2e-4        # the step that held every start near the envelope (docs/numerics.md)


def scenario_warnings(name: str, row: Mapping[str, Any], sim: SimConfig) -> list[str]:
    """Zero, one or two one-line warnings for the scenario ``name`` with metrics ``row`` (see ``metrics_row``)."""
    lines = []
    if row["violated"] or not row["finite"]:
        what = "diverged (a state turned non-finite)" if not row["finite"] else "left the envelope"
        when = row["violation_time"]
        at = f" at t = {when:.4g} s" if when is not None else ""
        lines.append(f"warning: scenario {name} {what}{at} (violation_time); outputs after that are NaN. "
                     f"If the gains should hold the envelope, rerun with a smaller step, e.g. "
                     f"--dt {min(SMALLER_DT, sim.dt / 2):g} (now {sim.dt:g})")
    integrator = sim.integrator
    if not isinstance(integrator, (RK4, ImplicitKick)):
        return lines
    fraction = row["x2_sign_change_fraction"]
    if fraction is not None and fraction > TRUST_THRESHOLD:
        cure = ("rerun with --integrator implicit-kick (implicit in the torque: it does not chatter; a smaller dt "
                "does not cure RK4's chatter)" if isinstance(integrator, RK4) else
                f"rerun with --dt {integrator.dt / 2:g} and compare")
        lines.append(f"warning: scenario {name}: x2 chattered across 0 at {100 * fraction:.2g} % of the steps "
                     f"(x2_sign_change_fraction = {fraction:.3g} > {TRUST_THRESHOLD:g}); the fixed-step result may "
                     f"be inaccurate for these gains; {cure}")
    gap = row.get("fuel_quadrature_gap")
    if gap is not None and gap > integrator.gap_threshold:
        what = ("RK4's fuel integral and Simpson's rule on the step nodes differ" if isinstance(integrator, RK4)
                else "the extrapolation corrected the fuel integral")
        lines.append(f"warning: scenario {name}: {what} by {gap:.2g} relative (fuel_quadrature_gap > "
                     f"{integrator.gap_threshold:g}): the torque varies within a step more than the step resolves; "
                     f"rerun with --dt {integrator.dt / 2:g} and compare the fuel"
                     + (", or with --integrator implicit-kick" if isinstance(integrator, RK4) else "")
                     + " (--integrator kvaerno5 is exact but slow where the gains are stiff)")
    return lines


def friction_warnings(scenario) -> list[str]:
    """A warning per joint whose static friction level Fs is below its Coulomb level Fc (LuGre then has no
    Stribeck dip: friction rises with speed; the model stays well defined, so this is allowed if intended)."""
    import numpy as np

    f = scenario.friction
    return [f"warning: scenario.friction.Fs = {fs:g} (joint {j + 1}) is below Fc = {fc:g}: no Stribeck effect "
            f"(friction rises with speed); set Fs >= Fc unless that is intended"
            for j, (fs, fc) in enumerate(zip(np.atleast_1d(f.Fs), np.atleast_1d(f.Fc))) if fs < fc]
