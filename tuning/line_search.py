"""The search along the optimiser's step in one tuning iteration: which candidate iterate is accepted.

``line_search`` (several step lengths in one forward program) or, without one, ``halving_search``; both are
functions of the run's fixed ``Tuner`` and the current ``TunerState`` (``tuning.tune``) and return a ``Search``.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .acceptance import gradient_reason, line_search_order, line_search_reason, probe_reason
from .objective import Evaluation
from .tuner import Tuner, TunerState



class Search(NamedTuple):
    """The outcome of one iteration's search: the accepted candidate with its gradient and Evaluation (unused if
    ``stalled``), the next step scale, and what the search cost."""

    candidate: np.ndarray
    grad: Optional[jax.Array]
    evaluation: Optional[Evaluation]
    step_scale: float
    rejected: int
    reasons: tuple[str, ...]
    gradients: int                      # value-and-gradients spent
    losses: int                         # forward losses spent (line search)
    stalled: bool                       # more than ``max_rejections`` tries (searches) failed


def _probe_reason(tuner: Tuner, candidate: np.ndarray) -> str:
    """``probe_reason`` of a candidate on the trust-probe set ('' without one)."""
    if tuner.probe is None:
        return ""
    trust, met = jax.device_get(tuner.probe(jnp.asarray(candidate)))
    return probe_reason(trust, tuner.probe0[0], tuner.config.trust_tolerances, met, tuner.probe0[1])


def halving_search(tuner: Tuner, state: TunerState, updates: np.ndarray, median: float) -> Search:
    """Without a line search: the step at ``step_scale``, halved on each rejection (one value-and-gradient per
    try; ``gradient_reason``, then the trust probe); grown 1.5x (at most 1) if the first try is accepted."""
    config, scale, rejected, reasons = tuner.config, state.step_scale, 0, []
    while True:
        candidate = config.spec.project(state.theta + scale * updates, tuner.base)
        grad, ev = tuner.value_and_grad(jnp.asarray(candidate))
        reason = (gradient_reason(ev, grad, tuner.start[1], median, config, state.best_loss)
                  or _probe_reason(tuner, candidate))
        if not reason:
            break
        reasons.append(reason)
        rejected += 1
        scale *= 0.5
        if rejected > config.max_rejections:
            break
    if not rejected:
        scale = min(1.0, scale * 1.5)
    stalled = rejected > config.max_rejections
    return Search(candidate, grad, ev, scale, rejected, tuple(reasons), rejected + (not stalled), 0, stalled)


def line_search(tuner: Tuner, state: TunerState, updates: np.ndarray, median: float) -> Search:
    """The steps ``step_scale * f`` for f in ``config.line_search``, simulated together (``candidate_losses``);
    those passing ``loss_reason`` are tried lowest loss first: the trust probe, then the value-and-gradient and
    ``gradient_reason``. A candidate the probe rejects passes the turn to the next one; the search fails when
    none is left or one fails after its value-and-gradient, and the next search starts at half its smallest step.
    Accepted: the next search is centred (geometrically) on the accepted step, at most the optimiser's own.
    Stalled after more than ``max_rejections`` failed searches. ``rejected`` counts candidates (a search with
    no candidate passing ``loss_reason`` counts one)."""
    config, start, best = tuner.config, tuner.start[1], state.best_loss
    scale, rejected, failed, reasons, gradients, losses = state.step_scale, 0, 0, [], 0, 0
    middle = math.sqrt(max(config.line_search) * min(config.line_search))
    while failed <= config.max_rejections:
        scales = [scale * f for f in config.line_search]
        candidates = np.stack([config.spec.project(state.theta + sc * updates, tuner.base) for sc in scales])
        evs = tuner.candidate_losses(jnp.asarray(candidates))
        losses += len(scales)
        order = line_search_order(evs, start, config, best)
        if not order:
            reasons.append(line_search_reason(evs, start, config, best))
            rejected += 1
        for j in order:
            reason, grad, ev = _probe_reason(tuner, candidates[j]), None, None
            if not reason:
                grad, ev = tuner.value_and_grad(jnp.asarray(candidates[j]))
                gradients += 1
                reason = gradient_reason(ev, grad, start, median, config, best)
            if not reason:
                return Search(candidates[j], grad, ev, min(1.0, scales[j] / middle), rejected, tuple(reasons),
                              gradients, losses, False)
            reasons.append(reason)
            rejected += 1
            if grad is not None:
                break
        failed += 1
        scale = min(scales) / 2
    return Search(candidates[-1], None, None, scale, rejected, tuple(reasons), gradients, losses, True)
