"""Gradient-based gain tuning through the batched simulation: ``tune(config, scenarios, ...) -> TuneResult``.

Adam (optax) on theta = log(gains), gradients clipped by global norm and the iterate projected onto the log-bounds;
gradients in forward mode (jacfwd) for few tunable numbers, else in reverse mode over checkpointed blocks of
steps (``resolve_mode``; either on request). Each iteration searches along Adam's step
(``tuning.line_search``): several step lengths are simulated in one vmapped forward program and the acceptable one with
the lowest loss is taken (without a line search the step is halved on each rejection). A candidate is acceptable
(``tuning.acceptance``) only if its loss is finite and within ``ascent_tolerance`` of the best, it is feasible
(hard margin > 0, the controller's barrier never crossed, fuel within the budget when one is set), the
integrator is no less trusted than at the start on every training and trust-probe scenario, the requirement
envelope still holds on every probe scenario where it held at the start, and its own gradient is not chaotic.
The requirements (``tuning.requirements``) enter as penalties in the loss, not as a rejection rule. A current
gradient that is not finite, or whose norm jumps by more than ``explode_factor`` over the running median, is
reported as not trusted and only its clipped direction used.

The loop is ``init(tuner, saved) -> TunerState`` and ``step(tuner, state) -> (TunerState, row)``: the state is
immutable, and the jitted programs (``tuning.programs``) take the scenarios and base gains as arguments.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from elppc_jax import Gains, Scenario, paper_gains
from elppc_jax.scenario import batch_size, concatenate_batches
from elppc_jax.simulate import cast_tree

from .acceptance import rejection_reason
from .checkpoints import read_checkpoint, restore_opt_state, write_checkpoint
from .digests import OtherSettings, settings_digest
from .line_search import halving_search, line_search
from .objective import Evaluation
from .programs import cost_scale, make_candidate_losses, make_trust_probe, make_value_and_grad
from .optimiser import enter_second_phase, gradient_trust, phase, trusted_norms, tuner_optimiser
from .tune_settings import TuneConfig
from .tuner import Tuner, TunerState

HISTORY_FIELDS = ("iteration", "phase", "loss", "cost", "ise", "fuel", "tv", "hard_margin", "soft_margin",
                  "worst_requirement", "feasible", "trust", "gap", "grad_norm", "grad_trusted", "step_scale",
                  "rejected", "reasons", "gradients", "losses", "seconds")


class TuneResult(NamedTuple):
    gains: Gains
    initial_gains: Gains
    history: list[dict]
    status: str             # "converged", "max_iterations", "stalled"
    final: dict


Progress = Callable[[dict], None]


FORWARD_MODE_MAX_PARAMS = 12


def resolve_mode(config: TuneConfig, n_params: int) -> str:
    """"auto": forward mode (jacfwd, one tangent per tunable number) for at most ``FORWARD_MODE_MAX_PARAMS``
    tunable numbers, else reverse mode over checkpointed blocks: each tangent adds to forward mode's cost,
    reverse mode's does not depend on the count. Measured (bench/gradient.py, docs/benchmarks.md): with
    implicit-kick forward mode is the cheaper one for 7 numbers at every batch size from 12 to 256 and for 12
    numbers up to 64, equal at 256 (10.4 s against 10.0 s), and it compiles in about half the time; so the batch
    size does not enter. An explicit mode is kept."""
    if config.gradient_mode != "auto":
        return config.gradient_mode
    return "forward" if n_params <= FORWARD_MODE_MAX_PARAMS else "reverse"


def with_constraints(scenarios: Scenario, constraints: Optional[Scenario]) -> tuple[Scenario, Optional[int]]:
    """(the batch the tuner simulates, its cost count): ``constraints`` appended after ``scenarios``, which alone
    count in the cost and fuel budget (``objective.evaluate``); without constraints, (scenarios, None)."""
    if constraints is None:
        return scenarios, None
    return concatenate_batches(scenarios, constraints), batch_size(scenarios)


def make_tuner(config: TuneConfig, scenarios: Scenario, base: Gains, trust_probe: Optional[Scenario] = None,
               constraints: Optional[Scenario] = None, start_gains: Optional[Gains] = None) -> Tuner:
    """Bind the programs to the scenario sets and evaluate the start (value-and-gradient, trust probe).
    ``constraints``: scenarios whose requirement margin is constrained like the training set's but which do not
    count in the cost or the fuel budget. ``start_gains``: the gains the optimiser starts from (default ``base``, the
    initial gains against which the costs are normalised and the relative requirements and budget stated); only
    their tuned fields are read."""
    scenarios, cost_count = with_constraints(scenarios, constraints)
    scale = cost_scale(base, scenarios, config.sim, config.objective)
    theta0 = config.spec.flatten(base if start_gains is None else start_gains)
    mode = resolve_mode(config, theta0.size)
    value_and_grad = make_value_and_grad(config, base, scenarios, scale, mode, cost_count)
    candidate_losses = (make_candidate_losses(config, base, scenarios, scale, cost_count) if config.line_search
                        else None)
    probe = make_trust_probe(config, base, trust_probe)
    probe0 = None if probe is None else jax.device_get(probe(jnp.asarray(theta0)))
    optimiser = tuner_optimiser(config, *config.spec.log_bounds(base))
    start = value_and_grad(jnp.asarray(theta0))
    return Tuner(config, base, optimiser, value_and_grad, candidate_losses, probe, theta0, start, probe0)


def init(tuner: Tuner, saved: Optional[dict] = None) -> TunerState:
    """The state at the initial gains, or (``saved``: ``load_checkpoint``'s dict) where a saved run left off.
    ValueError if the current iterate is not a valid start (infeasible or its loss not finite)."""
    theta0 = tuner.theta0
    if saved is None:
        grad, ev = tuner.start
        state = TunerState(theta0, tuner.optimiser.init(theta0), grad, ev, theta0, float(ev.loss), 0, 1.0, 0,
                           "running")
    else:
        theta = np.asarray(saved["theta"], dtype=np.float64)
        opt_state = restore_opt_state(saved["path"], tuner.optimiser.init(theta), saved["opt_leaves"], saved)
        grad, ev = tuner.start if np.array_equal(theta, theta0) else tuner.value_and_grad(jnp.asarray(theta))
        best_loss = float(ev.loss) if saved["best_loss"] is None else saved["best_loss"]
        state = TunerState(theta, opt_state, grad, ev, np.asarray(saved["best_theta"], dtype=np.float64), best_loss,
                           saved["iteration"], saved["step_scale"], saved["stable"], saved["status"])
    ev = state.evaluation
    if rejection_reason(ev, tuner.start[1], np.inf):
        raise ValueError(f"tune: the initial gains are not a valid start (loss {float(ev.loss):.4g}, hard margin "
                         f"{float(ev.hard_margin):.4g}); start from feasible gains")
    return state


def _row(iteration: int, phase: str, ev: Evaluation, grad_norm: float, trusted: bool, scale: float, rejected: int,
         seconds: float) -> dict:
    f = lambda x: float(np.asarray(x))  # noqa: E731
    return dict(iteration=iteration, phase=phase, loss=f(ev.loss), cost=f(ev.cost), ise=f(ev.ise), fuel=f(ev.fuel),
                tv=f(ev.tv), hard_margin=f(ev.hard_margin), soft_margin=f(ev.soft_margin),
                worst_requirement=float(np.max(np.asarray(ev.requirements), initial=0.0)), feasible=bool(ev.feasible),
                trust=float(np.max(np.asarray(ev.trust)[:, 0])), gap=float(np.max(np.asarray(ev.trust)[:, 1])),
                grad_norm=grad_norm, grad_trusted=trusted,
                step_scale=scale, rejected=rejected, reasons="", gradients=0, losses=0, seconds=seconds)


def step(tuner: Tuner, state: TunerState) -> tuple[TunerState, dict]:
    """One iteration: the optimiser's direction from the current gradient (``tuning.optimiser``: the trusted-
    gradient rule, then Adam's step in the "adam" phase or the projected BFGS direction in the "bfgs" phase,
    which follows when Adam has converged, ``quasi_newton``), searched along (``line_search`` or
    ``halving_search``). Returns the next state and its history row (``seconds`` = 0: the caller times it)."""
    config = tuner.config
    norm, median, trusted = gradient_trust(state.grad, trusted_norms(state.opt_state), config.explode_factor)
    current = phase(state.opt_state)
    updates, opt_state = tuner.optimiser.update(state.grad, state.opt_state, state.theta)
    if current == "bfgs":
        state = state._replace(step_scale=1.0)      # BFGS's own step length is 1
    found = (line_search if config.line_search else halving_search)(tuner, state, np.asarray(updates), median)
    new = state._replace(iteration=state.iteration + 1, step_scale=found.step_scale)
    if found.stalled:
        new = new._replace(status="stalled")
    else:
        loss = float(state.evaluation.loss)
        improvement = abs(loss - float(found.evaluation.loss)) / max(abs(loss), 1e-12)
        tolerance = config.quasi_newton_tolerance if current == "bfgs" else config.tolerance
        stable = state.stable + 1 if improvement < tolerance else 0
        new = new._replace(theta=found.candidate, opt_state=opt_state, grad=found.grad, evaluation=found.evaluation,
                           stable=stable, status="converged" if stable >= config.patience else "running")
        if current == "adam" and config.quasi_newton and new.status == "converged":
            new = new._replace(opt_state=enter_second_phase(new.opt_state), status="running", stable=0)
    if float(new.evaluation.loss) < new.best_loss:
        new = new._replace(best_theta=np.asarray(new.theta), best_loss=float(new.evaluation.loss))
    row = _row(new.iteration, current, new.evaluation, norm, trusted, new.step_scale, found.rejected, 0.0)
    row.update(reasons="; ".join(dict.fromkeys(found.reasons)), gradients=found.gradients, losses=found.losses)
    return new, row


def save_checkpoint(path: Path, state: TunerState, history: list[dict], settings: str = "") -> None:
    """Write atomically (``tuning.checkpoints``: a kill loses at most the iteration in progress): theta, the
    optimiser's state (one pytree: Adam's moments, the trusted norms, the phase and the curvature pairs) and the
    loop's bookkeeping. ``settings``: the digest of what the state was computed under
    (``tuning.digests.settings_digest``), checked on resume."""
    meta = dict(iteration=state.iteration, step_scale=state.step_scale, history=history, status=state.status,
                stable=state.stable, best_theta=np.asarray(state.best_theta).tolist(), best_loss=state.best_loss,
                settings=settings)
    write_checkpoint(path, state.opt_state, {"theta": np.asarray(state.theta)}, meta)


def load_checkpoint(path: Path) -> dict:
    """``save_checkpoint``'s contents: theta, opt_leaves, path and the meta fields (history included).
    ``tuning.checkpoints.OtherVersions`` if another jax or optax version wrote it."""
    leaves, arrays, meta = read_checkpoint(path)
    return dict(meta, theta=arrays["theta"], opt_leaves=leaves, path=path)


def tune(config: TuneConfig, scenarios: Scenario, base: Optional[Gains] = None,
         progress: Optional[Progress] = None, checkpoint: Optional[Path] = None,
         trust_probe: Optional[Scenario] = None, constraints: Optional[Scenario] = None,
         start_gains: Optional[Gains] = None) -> TuneResult:
    """Minimise the objective over ``scenarios`` (a batch) from ``base`` (default: the paper's gains).

    ``progress`` receives one dict per iteration (the history row plus ``eta``). With ``checkpoint``, the state
    is saved atomically after every iteration and, if the file exists, the run resumes from it. With
    ``trust_probe`` (a batch not in the objective), a candidate is also rejected if RK4 is less trusted on one of
    those scenarios than at ``base``, or the requirement is lost on one (see ``probe_reason``). ``constraints``
    (a batch): their requirement margin is part of the barrier and of feasibility, as the training set's, but
    they do not count in the cost or the fuel budget. ``start_gains``: where the optimiser starts (default ``base``;
    e.g. a neighbouring budget's tuned gains); the costs, budget and relative requirements stay relative to
    ``base``, the result's ``initial_gains``. The result's gains are the accepted iterate with the lowest loss.
    """
    base = base if base is not None else paper_gains()
    start = time.perf_counter()
    settings = settings_digest(replace(config, iterations=0), scenarios, base, trust_probe, constraints,
                               *(() if start_gains is None else (start_gains,)))
    saved = load_checkpoint(checkpoint) if checkpoint is not None and checkpoint.exists() else None
    if saved is not None and saved.get("settings") != settings:      # refused before anything is compiled
        raise OtherSettings(f"{checkpoint}: computed under other settings than this run's (optimiser, objective, "
                            f"simulation, scenarios or gains differ); a resume never continues a run under new "
                            f"settings: start afresh with another --out")
    tuner = make_tuner(config, scenarios, base, trust_probe, constraints, start_gains)
    state = init(tuner, saved)
    history = list(saved["history"]) if saved is not None else []
    while state.iteration < config.iterations and state.status == "running":   # a signal: the checkpoint
        t0 = time.perf_counter()                                             # holds the last iteration
        new, row = step(tuner, state)
        row["seconds"] = time.perf_counter() - t0
        state, history = new, [*history, row]
        if checkpoint is not None:
            save_checkpoint(checkpoint, state, history, settings)
        if progress is not None:
            per_it = (time.perf_counter() - start) / max(1, len(history))
            progress(dict(row, eta=per_it * (config.iterations - state.iteration)))
    status = state.status if state.status != "running" else "max_iterations"
    final = _row(state.iteration, phase(state.opt_state), state.evaluation, math.nan, True, state.step_scale, 0, 0.0)
    best = jnp.asarray(state.best_theta)
    gains = jax.tree.map(np.asarray, config.spec.unflatten(best, cast_tree(base, jnp.float64)))
    return TuneResult(gains, base, history, status, final)
