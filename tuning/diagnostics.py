"""Warnings a run owes its user: scenarios that left the envelope or diverged, and scenarios whose fixed-step
integration cannot be trusted (the trust metrics ``x2_sign_change_fraction`` and ``fuel_quadrature_gap``, see
``elppc_jax.metrics``)."""

from __future__ import annotations

from typing import Any, Mapping

from elppc_jax import RK4, SimConfig

TRUST_THRESHOLD = 0.0    # chatter fraction above which RK4 is suspect: exactly 0 at the paper's gains
GAP_THRESHOLD = 1e-4     # fuel quadrature gap above which RK4 is suspect: <= 4e-5 at the paper's gains (200 cases)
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
    fraction = row["x2_sign_change_fraction"]
    if isinstance(sim.integrator, RK4) and fraction is not None \
            and fraction > TRUST_THRESHOLD:
        lines.append(f"warning: scenario {name}: x2 chattered across 0 at {100 * fraction:.2g} % of the steps "
                     f"(x2_sign_change_fraction = {fraction:.3g} > {TRUST_THRESHOLD:g}); fixed-step RK4 may be "
                     f"inaccurate for these gains (a smaller dt does not cure it); check with --integrator kvaerno5")
    gap = row.get("fuel_quadrature_gap")
    if isinstance(sim.integrator, RK4) and gap is not None and gap > GAP_THRESHOLD:
        lines.append(f"warning: scenario {name}: RK4's fuel integral and Simpson's rule on the step nodes differ "
                     f"by {gap:.2g} relative (fuel_quadrature_gap > {GAP_THRESHOLD:g}): the torque varies within a "
                     f"step more than RK4 resolves; check with --integrator kvaerno5 (a smaller --dt helped little where "
                     f"this was measured)")
    return lines


def friction_warnings(scenario) -> list[str]:
    """A warning per joint whose static friction level Fs is below its Coulomb level Fc (LuGre then has no
    Stribeck dip: friction rises with speed; the model stays well defined, so this is allowed if intended)."""
    import numpy as np

    f = scenario.friction
    return [f"warning: scenario.friction.Fs = {fs:g} (joint {j + 1}) is below Fc = {fc:g}: no Stribeck effect "
            f"(friction rises with speed); set Fs >= Fc unless that is intended"
            for j, (fs, fc) in enumerate(zip(np.atleast_1d(f.Fs), np.atleast_1d(f.Fc))) if fs < fc]
