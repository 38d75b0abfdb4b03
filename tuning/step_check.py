"""The step-halving check of ``elppc simulate`` and ``elppc reproduce``, measured instead of advised: a fixed-step
scenario that its trust metrics flag (x2 chatter, fuel quadrature gap above its integrator's threshold) or that
left the envelope or diverged is simulated once more at half the step with the same integrator (its ``finer()``; one
batched call over the flagged scenarios, ``tuning.runs.check_steps``), and the two results are compared on what
a user reads (``compare``): the relative change of fuel and ISE, the largest |p difference| on the output grid,
and whether the run left the envelope at one step and not at the other.

Verdict ``converged``: every change within its tolerance (``TOLERANCES``), the same envelope outcome (a
violation at both steps within one output interval of each other), and no trust metric flags the run at dt / 2:
the result at dt stands, and the flag was conservative. ``inconclusive``: the changes are within the tolerances
but the run at dt / 2 still chatters or still has a fuel gap above its threshold: RK4's chatter and an
unresolved torque need not shrink with the step (tests/test_numerics.py: a fuel gap that persists at dt / 5 with
the fuel 3.7 % off), so agreement of two such runs proves nothing. ``not converged``: the result at dt is not
reliable. The warning says what to try in each case (``tuning.diagnostics.step_check_warning``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Optional

import numpy as np

if TYPE_CHECKING:      # jax-free at import: the command line reads TOLERANCES before it sets XLA's flags
    from elppc_jax import SimConfig

TOLERANCES = {"fuel": 0.01, "ise": 0.01, "p": 1e-3}
"""Converged below: 1 % relative change of the fuel and of the ISE integral, and 1e-3 rad of max |p(dt) -
p(dt / 2)| on the output samples (1 % of the paper's final envelope alpha_inf = 0.1 rad)."""


def relative_change(before: Optional[float], after: Optional[float]) -> Optional[float]:
    """(after - before) / |before|; 0 when both are 0; None when either is missing (not finite) or only
    ``before`` is 0."""
    if before is None or after is None:
        return None
    if before == 0:
        return 0.0 if after == 0 else None
    return (after - before) / abs(before)


def _envelope(row: Mapping[str, Any]) -> str:
    return "diverged" if not row["finite"] else "left" if row["violated"] else "held"


def compare(row: Mapping[str, Any], half_row: Mapping[str, Any], t: np.ndarray, p: np.ndarray, p_half: np.ndarray,
            sim: "SimConfig", half_sim: "SimConfig", flags_at_half: list[str]) -> dict[str, Any]:
    """The check's record (``metrics.json``: ``scenarios.<name>.step_halving``) from the metrics rows at dt and
    dt / 2 (``tuning.runs.scenario_row``), their p on the same output samples ``t`` ((samples, joints), rad; NaN
    or inf after a run ended) and the trust flags of the run at dt / 2 (``tuning.diagnostics.trust_flags``).

    Keys: dt (s) and integrator of the rerun; its fuel, ise, violated, violation_time, finite, x2_sign_change_fraction,
    fuel_quadrature_gap; changes: fuel and ise (relative, signed, dt / 2 against dt; None where not comparable),
    p_max_abs (rad, over the samples after t = 0 finite in both; None if none), p_compared_until (s, the last
    of those samples), envelope ("held", "left", "diverged" at dt,
    then at dt / 2, e.g. "left / held"); tolerances (``TOLERANCES`` and violation_time: one output interval, s);
    flags_at_half; verdict: "converged" (within the tolerances, the same envelope outcome, and the run at dt / 2 not
    flagged by a trust metric), "inconclusive" (within the tolerances, but x2 still chatters or the fuel gap is
    still above its threshold at dt / 2: both runs may be off the same way) or "not converged"."""
    both = np.all(np.isfinite(p), axis=-1) & np.all(np.isfinite(p_half), axis=-1) & (t > 0)   # p(0) is given
    p_max = float(np.max(np.abs(p[both] - p_half[both]))) if np.any(both) else None
    changes: dict[str, Any] = {"fuel": relative_change(row["fuel"], half_row["fuel"]),
                               "ise": relative_change(row["ise"], half_row["ise"]), "p_max_abs": p_max,
                               "p_compared_until": float(t[both][-1]) if np.any(both) else None,
                               "envelope": f"{_envelope(row)} / {_envelope(half_row)}"}
    tolerances = {**TOLERANCES, "violation_time": sim.sample_interval}
    crossed, crossed_half = row["violation_time"], half_row["violation_time"]
    same_outcome = _envelope(row) == _envelope(half_row) and (
        not row["violated"] or (crossed is not None and crossed_half is not None and
                                abs(float(crossed) - float(crossed_half)) <= sim.sample_interval))
    within = all(changes[k] is not None and abs(changes[k]) <= TOLERANCES[k] for k in ("fuel", "ise")) and \
        p_max is not None and p_max <= TOLERANCES["p"]
    unresolved = [f for f in flags_at_half if f in ("x2_sign_change_fraction", "fuel_quadrature_gap")]
    verdict = ("not converged" if not (same_outcome and within) else "inconclusive" if unresolved else
               "converged")
    return {"dt": half_sim.dt, "integrator": half_sim.integrator.name,
            **{k: half_row[k] for k in ("fuel", "ise", "violated", "violation_time", "finite",
                                        "x2_sign_change_fraction", "fuel_quadrature_gap")},
            "changes": changes, "tolerances": tolerances, "flags_at_half": list(flags_at_half),
            "verdict": verdict}


def _percent(change: Optional[float]) -> str:
    return "not comparable" if change is None else f"{100 * change:+.2g} %"


def _value(x: Optional[float]) -> str:
    return "not finite" if x is None else f"{x:.5g}"


def describe(record: Mapping[str, Any], row: Mapping[str, Any]) -> str:
    """The measured changes in one clause: ``fuel 54715 -> 53261 (-2.7 %), ISE 1.2 -> 1.2 (+0.01 %), max |p
    difference| 0.039 rad`` and, where the envelope outcome differs or it was left, where it was left."""
    c = record["changes"]
    if c["p_max_abs"] is None:
        p = "not comparable (no output sample after t = 0 in both runs)"
    else:
        p = f"{c['p_max_abs']:.2g} rad" + (f" on [0, {c['p_compared_until']:.4g}] s"
                                           if row["violated"] or record["violated"] else "")
    text = (f"fuel {_value(row['fuel'])} -> {_value(record['fuel'])} ({_percent(c['fuel'])}), ISE "
            f"{_value(row['ise'])} -> {_value(record['ise'])} ({_percent(c['ise'])}), max |p difference| {p}")
    if _envelope(row) != "held" or _envelope(record) != "held":
        text += f"; at dt it {outcome(row)}, at dt / 2 it {outcome(record)}"
    return text


def outcome(row: Mapping[str, Any]) -> str:
    """``held the envelope``, ``left the envelope at t = 1.2 s`` or ``diverged at t = 1.2 s``."""
    when = "" if row["violation_time"] is None else f" at t = {row['violation_time']:.4g} s"
    return {"held": "held the envelope", "left": f"left the envelope{when}", "diverged": f"diverged{when}"}[
        _envelope(row)]


def tolerance_text() -> str:
    """``tolerances 1 % fuel, 1 % ISE, 0.001 rad``."""
    return (f"tolerances {100 * TOLERANCES['fuel']:g} % fuel, {100 * TOLERANCES['ise']:g} % ISE, "
            f"{TOLERANCES['p']:g} rad")

