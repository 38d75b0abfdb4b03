"""Warnings a run owes its user: scenarios that left the envelope or diverged, and scenarios whose fixed-step
integration cannot be trusted (the trust metric ``x2_sign_change_fraction``, see ``elppc_jax.metrics``)."""

from __future__ import annotations

from typing import Any, Mapping

from elppc_jax import SimConfig

TRUST_THRESHOLD = 0.0    # chatter fraction above which RK4 is suspect: exactly 0 at the paper's gains
SMALLER_DT = 2e-4        # the step that held every start near the envelope (NOTES.md, Numerics)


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
    if sim.integrator == "rk4" and sim.time_model == "continuous" and fraction is not None \
            and fraction > TRUST_THRESHOLD:
        lines.append(f"warning: scenario {name}: x2 chattered across 0 at {100 * fraction:.2g} % of the steps "
                     f"(x2_sign_change_fraction = {fraction:.3g} > {TRUST_THRESHOLD:g}); fixed-step RK4 may be "
                     f"inaccurate for these gains (a smaller dt does not cure it); check with --integrator kvaerno5")
    return lines
