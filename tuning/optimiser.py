"""The tuner's optimiser as optax gradient transformations: pure ``init`` / ``update`` functions whose whole state
is the ``opt_state`` pytree, so that a checkpoint is that one tree (``tuning.checkpoints``).

- ``trusted_gradient(inner, explode_factor, window)``: the trusted-gradient rule around ``inner``. A gradient
  that is not finite is replaced by zeros, one whose norm exceeds ``explode_factor`` x the median of the last
  ``window`` trusted norms by its direction (``gradient_trust``); ``inner`` receives the result, with the raw
  gradient and the verdict as extra arguments (``raw_grad``, ``trusted``).
- ``two_phase(first, second)``: ``first``'s updates until ``enter_second_phase`` switches to ``second``'s
  (the tuner's loop switches when Adam has converged); ``second`` is updated in both phases (it collects
  curvature from the first phase's steps too), ``first`` only in its own.
- ``projected_bfgs(lo, hi, memory)``: the projected BFGS direction of ``tuning.quasi_newton`` from the curvature
  pairs of the steps between consecutive updates (a pair only from a trusted gradient, kept only with positive
  curvature).
- ``tuner_optimiser(config, lo, hi)``: what ``tuning.tune`` uses, ``trusted_gradient(two_phase(clip + Adam with a
  cosine-decayed step, projected_bfgs))``.

They run eagerly on the host (the BFGS algebra is numpy on tens of numbers; Adam is optax's own), one update per
tuning iteration, with the iterate as ``params``. The updates are directions: the loop's line search
(``tuning.line_search``) chooses the step length along them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
import optax

from .quasi_newton import MEMORY, direction, held_coordinates, inverse_hessian, keep_pair
from .tune_settings import TuneConfig

GRAD_NORM_WINDOW = 20     # trusted gradient norms kept for the running median
PHASES = ("adam", "bfgs")


class TrustedGradientState(NamedTuple):
    norms: Any              # (window,) the last trusted gradient norms, oldest first; NaN where none yet
    inner: Any


class TwoPhaseState(NamedTuple):
    phase: Any              # () int: 0 the first transformation's updates, 1 the second's
    first: Any
    second: Any


class ProjectedBFGSState(NamedTuple):
    s: Any                  # (memory, n) steps of the kept curvature pairs, oldest first (the first ``count``)
    y: Any                  # (memory, n) their changes of gradient
    count: Any              # () int: pairs kept
    last_params: Any        # (n,) the iterate of the previous update (NaN before the first)
    last_grad: Any          # (n,) its gradient (after the trusted-gradient rule)
    last_trusted: Any       # () bool: whether that gradient was trusted


def gradient_trust(grad: Any, norms: Any, explode_factor: float) -> tuple[float, float, bool]:
    """(the gradient's norm, the median of the trusted ``norms`` (its norm where there are none), whether it is
    trusted: finite, with a norm at most ``explode_factor`` x that median)."""
    g = np.asarray(grad, dtype=np.float64)
    norm = float(np.linalg.norm(g))
    kept = np.asarray(norms, dtype=np.float64)
    kept = kept[~np.isnan(kept)]
    median = float(np.median(kept)) if kept.size else norm
    return norm, median, bool(np.all(np.isfinite(g))) and norm <= explode_factor * max(median, 1e-300)


def trusted_gradient(inner: optax.GradientTransformation, explode_factor: float,
                     window: int = GRAD_NORM_WINDOW) -> optax.GradientTransformationExtraArgs:
    """``inner`` fed by the trusted-gradient rule (module docstring); the state keeps the last ``window``
    trusted norms."""
    def init(params):
        return TrustedGradientState(np.full(window, np.nan), inner.init(params))

    def update(grad, state, params=None, **extra):
        g = np.asarray(grad, dtype=np.float64)
        norm, _, trusted = gradient_trust(g, state.norms, explode_factor)
        used = np.zeros_like(g) if not np.all(np.isfinite(g)) else g if trusted else g / norm
        updates, inner_state = inner.update(used, state.inner, params, raw_grad=g, trusted=trusted, **extra)
        norms = np.asarray(state.norms, dtype=np.float64)
        norms = np.append(norms[1:], norm) if trusted else norms
        return updates, TrustedGradientState(norms, inner_state)

    return optax.GradientTransformationExtraArgs(init, update)


def two_phase(first: optax.GradientTransformation,
              second: optax.GradientTransformationExtraArgs) -> optax.GradientTransformationExtraArgs:
    """``first``'s updates, then (after ``enter_second_phase``) ``second``'s; ``second`` sees every update."""
    def init(params):
        return TwoPhaseState(np.zeros((), np.int64), first.init(jnp.asarray(params)), second.init(params))

    def update(grad, state, params=None, **extra):
        second_updates, second_state = second.update(grad, state.second, params, **extra)
        if int(state.phase) == 1:
            return second_updates, state._replace(second=second_state)
        updates, first_state = first.update(jnp.asarray(grad), state.first, jnp.asarray(params))
        return updates, TwoPhaseState(state.phase, first_state, second_state)

    return optax.GradientTransformationExtraArgs(init, update)


def projected_bfgs(lo: np.ndarray, hi: np.ndarray, memory: int = MEMORY) -> optax.GradientTransformationExtraArgs:
    """The projected BFGS direction in a box [lo, hi] of the parameters (``tuning.quasi_newton.direction``),
    from the last ``memory`` curvature pairs; the pair of the step between two updates is formed at the second
    (from the parameters and the raw gradient it receives), if the first's gradient was trusted."""
    def init(params):
        n = np.size(params)
        return ProjectedBFGSState(np.zeros((memory, n)), np.zeros((memory, n)), np.zeros((), np.int64),
                                  np.full(n, np.nan), np.zeros(n), np.zeros((), bool))

    def update(grad, state, params=None, raw_grad=None, trusted=True, **extra):
        theta, g = np.asarray(params, dtype=np.float64), np.asarray(grad, dtype=np.float64)
        last = np.asarray(state.last_params, dtype=np.float64)
        s_all, y_all = np.asarray(state.s, dtype=np.float64), np.asarray(state.y, dtype=np.float64)
        pairs = tuple((s_all[i], y_all[i]) for i in range(int(state.count)))
        if np.all(np.isfinite(last)) and bool(state.last_trusted):
            raw = g if raw_grad is None else np.asarray(raw_grad, dtype=np.float64)
            pairs = keep_pair(pairs, theta - last, raw - np.asarray(state.last_grad, dtype=np.float64), memory)
        d = direction(inverse_hessian(pairs), g, held_coordinates(theta, g, lo, hi))
        s_new, y_new = np.zeros_like(s_all), np.zeros_like(y_all)
        for i, (s, y) in enumerate(pairs):
            s_new[i], y_new[i] = s, y
        return d, ProjectedBFGSState(s_new, y_new, np.asarray(len(pairs), np.int64), theta, g,
                                     np.asarray(bool(trusted)))

    return optax.GradientTransformationExtraArgs(init, update)


def tuner_optimiser(config: TuneConfig, lo: np.ndarray, hi: np.ndarray) -> optax.GradientTransformationExtraArgs:
    """The tuner's optimiser on theta = log(gains) in the box [lo, hi]: the trusted-gradient rule, then Adam on
    the clipped gradient with a cosine decay to 10 % (the loss surface is rough at small scales, so late
    iterations must take small steps) until ``enter_second_phase``, the projected BFGS direction after."""
    schedule = optax.cosine_decay_schedule(config.learning_rate, max(1, config.iterations), alpha=0.1)
    adam = optax.chain(optax.clip_by_global_norm(config.clip_norm), optax.adam(schedule))
    return trusted_gradient(two_phase(adam, projected_bfgs(lo, hi)), config.explode_factor)


def phase(opt_state: TrustedGradientState) -> str:
    """The phase of ``tuner_optimiser``'s state: "adam" or "bfgs"."""
    return PHASES[int(opt_state.inner.phase)]


def enter_second_phase(opt_state: TrustedGradientState) -> TrustedGradientState:
    """``tuner_optimiser``'s state switched to its second phase (the projected BFGS direction)."""
    return opt_state._replace(inner=opt_state.inner._replace(phase=np.ones((), np.int64)))


def trusted_norms(opt_state: TrustedGradientState) -> Any:
    """The trusted gradient norms ``tuner_optimiser``'s state holds (``gradient_trust``'s ``norms``)."""
    return opt_state.norms
