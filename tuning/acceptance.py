"""Step acceptance: pure predicates on a candidate's ``Evaluation``, its gradient and its trust-probe result.

Each returns '' if the candidate passes the rule, else why not (the history's ``reasons``). ``start`` is the
``Evaluation`` at the initial gains (its trust (B, 2) per scenario and its requirement ratios are the references);
``config`` is the run's ``TuneConfig``.
"""

from __future__ import annotations

from typing import Optional

import jax
import numpy as np
from numpy.typing import ArrayLike

from .objective import Evaluation
from .tune_settings import TuneConfig



def worse_trust(trust: ArrayLike, trust0: ArrayLike, tolerance) -> np.ndarray:
    """Indices of the scenarios on which RK4 is less trusted than at the initial gains by more than
    ``tolerance`` in either metric (rows of ``trust``: x2 chatter fraction, fuel quadrature gap)."""
    return np.flatnonzero(np.any(np.asarray(trust) > np.asarray(trust0) + tolerance, axis=-1))


def rejection_reason(ev: Evaluation, start: Evaluation, tolerance) -> str:
    """'' if the candidate is feasible (within the fuel budget), its loss finite, and on no training scenario is
    RK4 less trusted than at the initial gains by more than ``tolerance`` (``worse_trust``). The requirements are
    penalties only (``objective.combine``): a rejection rule on them stalls the tuner at the start, which sits on
    the bound of every relative requirement at once (docs/tuning.md, "Requirements")."""
    if not bool(ev.feasible):
        if float(ev.hard_margin) > 0:
            return f"over the fuel budget (fuel {float(ev.fuel_ratio):.4f} x the initial gains')"
        return f"infeasible (hard margin {float(ev.hard_margin):.3g})"
    if not np.isfinite(np.asarray(ev.loss)):
        return "loss not finite"
    worse = worse_trust(ev.trust, start.trust, tolerance)
    if worse.size:
        return f"integrator not trusted on training scenario(s) {worse[:5].tolist()}"
    return ""


def ascent_reason(candidate: float, best: float, tolerance: float) -> str:
    """'' unless the candidate's loss is above the best accepted one (``best``) by more than ``tolerance``
    (relative). Against the best loss, not the current one: Adam's momentum would otherwise drift uphill."""
    if candidate > best + tolerance * abs(best):
        return f"loss {100 * (candidate / best - 1):.1f} % above the best"
    return ""


def chaos_reason(grad: np.ndarray, median: float, factor: float) -> str:
    """'' unless the candidate's gradient is not finite or its norm exceeds ``factor`` x the running median of
    trusted gradient norms: there the loop is chaotic in its parameters and RK4 least reliable."""
    norm = float(np.linalg.norm(grad))
    if not np.isfinite(norm):
        return "gradient not finite"
    if norm > factor * max(median, 1e-300):
        return f"gradient {norm / max(median, 1e-300):.0f} x the median (chaotic region)"
    return ""


def probe_reason(trust: np.ndarray, trust0: np.ndarray, tolerance, met: Optional[np.ndarray] = None,
                 met0: Optional[np.ndarray] = None) -> str:
    """'' unless RK4 is less trusted on some trust-probe scenario than at the initial gains (+ ``tolerance``,
    see ``worse_trust``), or (given ``met``, ``met0``) the requirement is violated on a probe scenario on which
    the initial gains met it."""
    worse = worse_trust(trust, trust0, tolerance)
    if worse.size:
        return f"integrator not trusted on {worse.size} of {len(trust)} trust-probe scenario(s)"
    if met is not None:
        lost = np.flatnonzero(np.asarray(met0) & ~np.asarray(met))
        if lost.size:
            return f"requirement violated on {lost.size} of {len(trust)} trust-probe scenario(s)"
    return ""


def loss_reason(ev: Evaluation, start: Evaluation, config: TuneConfig, best_loss: float) -> str:
    """The rules that need only the candidate's Evaluation: ``rejection_reason``, then ``ascent_reason``."""
    return (rejection_reason(ev, start, config.trust_tolerances)
            or ascent_reason(float(ev.loss), best_loss, config.ascent_tolerance))


def gradient_reason(ev: Evaluation, grad, start: Evaluation, median: float, config: TuneConfig,
                    best_loss: float) -> str:
    """The rules on a candidate whose value and gradient are known: ``loss_reason``, then ``chaos_reason``."""
    return (loss_reason(ev, start, config, best_loss)
            or chaos_reason(np.asarray(grad), median, config.chaos_factor))


def line_search_order(evs: Evaluation, start: Evaluation, config: TuneConfig, best_loss: float) -> list[int]:
    """Indices of the candidates of a line search (leading axis of ``evs``) that pass ``loss_reason``, lowest
    loss first; ties keep the larger step (candidates are ordered by decreasing step)."""
    evs = jax.device_get(evs)
    ok = [j for j in range(len(evs.loss))
          if not loss_reason(jax.tree.map(lambda x: x[j], evs), start, config, best_loss)]
    return sorted(ok, key=lambda j: float(evs.loss[j]))


def line_search_reason(evs: Evaluation, start: Evaluation, config: TuneConfig, best_loss: float) -> str:
    """Why no candidate of a line search was acceptable: the reasons of its smallest step."""
    ev = jax.tree.map(lambda x: np.asarray(x)[-1], evs)
    return loss_reason(ev, start, config, best_loss) or "no acceptable step"
