"""What a tuning run holds fixed (``Tuner``: its settings, the programs bound to its data, the start) and what
changes from one iteration to the next (``TunerState``); ``tuning.tune`` builds and steps them, and
``tuning.line_search`` searches along a step with them."""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import numpy as np
import optax

from elppc_jax import Gains

from .objective import Evaluation
from .programs import Bound
from .tune_settings import TuneConfig


class Tuner(NamedTuple):
    """What a run holds fixed: its settings, the programs bound to its data, and the reference at the start."""

    config: TuneConfig
    base: Gains
    optimiser: optax.GradientTransformation
    value_and_grad: Bound               # theta -> (gradient, Evaluation)
    candidate_losses: Optional[Bound]   # thetas (K, n) -> Evaluation (K, ...); None without a line search
    probe: Optional[Bound]              # theta -> (trust (P, 2), requirement met (P,)); None without a probe set
    theta0: np.ndarray                  # the initial gains' theta
    start: tuple                        # (gradient, Evaluation) at theta0
    probe0: Optional[tuple]             # the probe's result at theta0


class TunerState(NamedTuple):
    """Everything that changes from one iteration to the next; ``step`` returns a new one."""

    theta: np.ndarray                   # the current (last accepted) iterate
    opt_state: optax.OptState           # the optimiser's state at theta (``tuning.optimiser``: Adam's moments, the
                                        # trusted gradient norms, the phase, the curvature pairs)
    grad: jax.Array                     # the loss's gradient at theta
    evaluation: Evaluation              # the loss and its parts at theta
    best_theta: np.ndarray              # the accepted iterate with the lowest loss
    best_loss: float
    iteration: int                      # iterations done
    step_scale: float                   # the next search's step length relative to the optimiser's step
    stable: int                         # consecutive iterations that improved the loss by < the phase's tolerance
    status: str                         # "running", "converged" or "stalled"
