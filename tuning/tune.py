"""Gradient-based gain tuning through the batched simulation: ``tune(config, progress=...) -> TuneResult``.

Adam (optax) on theta = log(gains), gradients clipped by global norm and the iterate projected onto the log-bounds;
gradients in forward mode (jacfwd) for few tunable numbers on small training sets, else in reverse mode over
checkpointed blocks of steps (``resolve_mode``; either on request). Each iteration line-searches along Adam's step:
several step lengths are simulated in one vmapped forward program and the acceptable one with the lowest loss is
taken (``_line_search``; without a line search the step is halved on each rejection). A candidate is acceptable
only if its loss is finite and within ``ascent_tolerance`` of the best, it is feasible (hard margin > 0, the
controller's barrier never crossed, fuel within the budget), RK4 is no less trusted than at the start on every
training and trust-probe scenario, the requirement still holds on every probe scenario where it held at the start,
and its own gradient is not chaotic; so the tuner cannot exploit discretisation artefacts. A current gradient that
is not finite, or whose norm jumps by more than ``explode_factor`` over the running median, is reported as not
trusted and only its clipped direction used.
"""

from __future__ import annotations

import json
import math
import time
from functools import partial
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax

from elppc_jax import TWO_LINK, Gains, Scenario, SimConfig, paper_gains, simulate_batch
from elppc_jax.simulate import cast_tree

from .checks import is_count, require
from .objective import CostScale, Evaluation, ObjectiveConfig, evaluate, requirement_margins, trust_metrics
from .outputs import atomic_open
from .parameters import ParameterSpec

GRADIENT_MODES = ("auto", "forward", "reverse")
HISTORY_FIELDS = ("iteration", "loss", "cost", "ise", "fuel", "tv", "hard_margin", "soft_margin", "feasible",
                  "trust", "gap", "grad_norm", "grad_trusted", "step_scale", "rejected", "reasons", "gradients", "losses", "seconds")


@dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run needs besides the scenario sets."""

    sim: SimConfig = field(default_factory=lambda: SimConfig(horizon=20.0))
    spec: ParameterSpec = field(default_factory=ParameterSpec)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    iterations: int = 30
    learning_rate: float = 0.3
    clip_norm: float = 1.0
    tolerance: float = 1e-4
    patience: int = 3
    max_rejections: int = 5
    gradient_mode: str = "auto"
    explode_factor: float = 1e3
    trust_tolerance: float = 1e-4
    gap_tolerance: float = 1e-3
    ascent_tolerance: float = 0.01
    chaos_factor: float = 100.0
    line_search: tuple = (2.0, 1.0, 0.5, 0.25, 0.125, 0.0625)

    def __post_init__(self):
        if self.gradient_mode not in GRADIENT_MODES:
            raise ValueError(f"tune.gradient_mode = {self.gradient_mode!r}: allowed: {', '.join(GRADIENT_MODES)}")
        require(self, "tune", ("iterations", "max_rejections", "patience"), is_count, "an integer >= 0")
        require(self, "tune", ("learning_rate", "clip_norm", "explode_factor", "chaos_factor"), lambda v: v > 0,
                "> 0")
        require(self, "tune", ("trust_tolerance", "gap_tolerance", "ascent_tolerance"), lambda v: v >= 0, ">= 0")
        object.__setattr__(self, "line_search", tuple(float(f) for f in self.line_search))
        if any(not (0 < f <= 4) for f in self.line_search) or len(set(self.line_search)) != len(self.line_search):
            raise ValueError(f"tune.line_search = {list(self.line_search)}: distinct step factors in (0, 4] "
                             "(or empty: one candidate per value-and-gradient, halved on rejection)")

    @property
    def trust_tolerances(self) -> np.ndarray:
        """Tolerances of the two trust metrics (x2 chatter fraction, fuel quadrature gap), see ``worse_trust``."""
        return np.array([self.trust_tolerance, self.gap_tolerance])


class TuneResult(NamedTuple):
    gains: Gains
    initial_gains: Gains
    history: list[dict]
    status: str             # "converged", "max_iterations", "stalled", "interrupted"
    final: dict


Progress = Callable[[dict], None]


FORWARD_MODE_MAX_PARAMS = 8
FORWARD_MODE_MAX_SCENARIOS = 64


def resolve_mode(config: TuneConfig, n_params: int, n_scenarios: int) -> str:
    """"auto": forward mode (jacfwd, one tangent per tunable number) for at most ``FORWARD_MODE_MAX_PARAMS``
    tunable numbers on at most ``FORWARD_MODE_MAX_SCENARIOS`` training scenarios, else reverse mode over
    checkpointed blocks (and checkpointed RK4 stages inside them). Measured with XLA:CPU's multi-output fusion
    (``tuning.cli.MULTI_OUTPUT_FUSION``; bench/gradient.py, 20 s, 2 devices, 7 tunable numbers),
    value-and-gradient / forward simulation: jacfwd 3.4 / 3.2 / 3.7 / 5.1 at batch 12 / 24 / 64 / 512, reverse
    5.1 / 4.7 / 4.7 / 4.4: each tangent adds ~0.35x at small batches (~0.6x at 512), reverse mode costs the same
    whatever the count. (With XLA's default single-output fusion jacfwd was 34x at batch 64: every kernel
    recomputed the primal.)"""
    if config.gradient_mode != "auto":
        return config.gradient_mode
    if n_params <= FORWARD_MODE_MAX_PARAMS and n_scenarios <= FORWARD_MODE_MAX_SCENARIOS:
        return "forward"
    return "reverse"


def cost_scale(gains: Gains, scenarios: Scenario, sim: SimConfig) -> CostScale:
    """ISE, fuel and TV per scenario at ``gains`` (the normalisation of the objective)."""
    _, m = simulate_batch(cast_tree(gains, jnp.float64), cast_tree(scenarios, jnp.float64), plant=TWO_LINK,
                          config=replace(sim, checkpoint=False), record=False)
    tiny = 1e-12
    return CostScale(jnp.maximum(m.ise, tiny), jnp.maximum(m.fuel, tiny), jnp.maximum(m.tv_total, tiny))


def make_value_and_grad(config: TuneConfig, base: Gains, scenarios: Scenario, scale: CostScale, mode: str):
    """jit(theta -> (grad, Evaluation)) for the chosen gradient mode."""
    sim = replace(config.sim, checkpoint=(mode == "reverse"))
    scen = cast_tree(scenarios, jnp.float64)
    base = cast_tree(base, jnp.float64)

    def loss(theta):
        tr, m = simulate_batch(config.spec.unflatten(theta, base), scen, plant=TWO_LINK, config=sim, record=True)
        ev = evaluate(tr, m, scale, config.objective)
        return ev.loss, ev

    differentiate = jax.jacfwd if mode == "forward" else jax.grad
    return jax.jit(differentiate(loss, has_aux=True))


def make_candidate_losses(config: TuneConfig, base: Gains, scenarios: Scenario, scale: CostScale):
    """jit(thetas (K, n) -> Evaluation with a leading axis K): the loss and acceptance data of K candidate
    iterates in one vmapped forward simulation (no gradient), for the line search along the optimiser's step."""
    sim = replace(config.sim, checkpoint=False)
    scen, base = cast_tree(scenarios, jnp.float64), cast_tree(base, jnp.float64)

    def one(theta):
        tr, m = simulate_batch(config.spec.unflatten(theta, base), scen, plant=TWO_LINK, config=sim, record=True)
        return evaluate(tr, m, scale, config.objective)

    return jax.jit(jax.vmap(one))


def loss_reason(ev: Evaluation, trust0: np.ndarray, config: TuneConfig, best_loss: float) -> str:
    """The checks that need only the candidate's Evaluation: ``rejection_reason``, then ``ascent_reason``."""
    return (rejection_reason(ev, trust0, config.trust_tolerances)
            or ascent_reason(float(ev.loss), best_loss, config.ascent_tolerance))


def line_search_order(evs: Evaluation, trust0: np.ndarray, config: TuneConfig, best_loss: float) -> list[int]:
    """Indices of the acceptable candidates of a line search (``loss_reason`` passes), lowest loss first; ties
    keep the larger step (candidates are ordered by decreasing step)."""
    evs = jax.device_get(evs)
    ok = [j for j in range(len(evs.loss))
          if not loss_reason(jax.tree.map(lambda x: x[j], evs), trust0, config, best_loss)]
    return sorted(ok, key=lambda j: float(evs.loss[j]))


def line_search_reason(evs: Evaluation, trust0: np.ndarray, config: TuneConfig, best_loss: float) -> str:
    """Why no candidate of a line search was acceptable: the reasons of its smallest step."""
    ev = jax.tree.map(lambda x: np.asarray(x)[-1], evs)
    return loss_reason(ev, trust0, config, best_loss) or "no acceptable step"


def _row(iteration: int, ev: Evaluation, grad_norm: float, trusted: bool, scale: float, rejected: int,
         seconds: float) -> dict:
    f = lambda x: float(np.asarray(x))  # noqa: E731
    return dict(iteration=iteration, loss=f(ev.loss), cost=f(ev.cost), ise=f(ev.ise), fuel=f(ev.fuel), tv=f(ev.tv),
                hard_margin=f(ev.hard_margin), soft_margin=f(ev.soft_margin), feasible=bool(ev.feasible),
                trust=float(np.max(np.asarray(ev.trust)[:, 0])), gap=float(np.max(np.asarray(ev.trust)[:, 1])),
                grad_norm=grad_norm, grad_trusted=trusted,
                step_scale=scale, rejected=rejected, reasons="", gradients=0, losses=0, seconds=seconds)


def worse_trust(trust: np.ndarray, trust0: np.ndarray, tolerance) -> np.ndarray:
    """Indices of the scenarios on which RK4 is less trusted than at the initial gains by more than
    ``tolerance`` in either metric (rows of ``trust``: x2 chatter fraction, fuel quadrature gap)."""
    return np.flatnonzero(np.any(np.asarray(trust) > np.asarray(trust0) + tolerance, axis=-1))


def rejection_reason(ev: Evaluation, trust0: np.ndarray, tolerance) -> str:
    """'' if the candidate is acceptable: finite, feasible, and on no scenario less trusted than at the initial
    gains by more than ``tolerance`` (chatter fraction: 1e-4 = 4 of 40,000 steps; fuel quadrature gap: 1e-3,
    about 2-5 % of that scenario's fuel in the pairs measured against Kvaerno5 - at 1e-4 the default run stalled
    at its first step, held-out ISE -2.6 %, because one probe scenario's gap rose from 1.6e-5 to 1.2e-4; the
    set-level Kvaerno5 validation at 1 % decides). Else why not."""
    if not bool(ev.feasible):
        if float(ev.hard_margin) > 0:
            return f"over the fuel budget (fuel {float(ev.fuel_ratio):.4f} x the initial gains')"
        return f"infeasible (hard margin {float(ev.hard_margin):.3g})"
    if not np.isfinite(np.asarray(ev.loss)):
        return "loss not finite"
    worse = worse_trust(ev.trust, trust0, tolerance)
    if worse.size:
        return f"RK4 not trusted on training scenario(s) {worse[:5].tolist()}"
    return ""


def ascent_reason(candidate: float, best: float, tolerance: float) -> str:
    """'' unless the candidate's loss is above the best accepted one (``best``) by more than ``tolerance``
    (relative): Adam's momentum carries the iterate over ridges of this rough loss surface otherwise (measured: a
    run at learning rate 0.2 reached 1.605 at iteration 17 and climbed back to 2.02 by iteration 40 with every
    step feasible; against the current loss instead of the best one, steps of < 1 % each still drifted up)."""
    if candidate > best + tolerance * abs(best):
        return f"loss {100 * (candidate / best - 1):.1f} % above the best"
    return ""


def chaos_reason(grad: np.ndarray, median: float, factor: float) -> str:
    """'' unless the candidate's gradient is not finite or its norm exceeds ``factor`` x the running median of
    trusted gradient norms. There the loop is chaotic in its parameters (the near-sign terms of eq. 28): the
    cost depends on rounding, RK4 is least reliable, and the exact gradient says nothing about the loss a step
    away. Measured on the default run at learning rate 0.2: from iteration 8 the norm went 0.4 -> 33 -> 8e3 ->
    4e5, every later step was rejected or useless, and the held-out scenarios chattering under RK4 went from 5 to
    41 (Kvaerno5 disagreed by 3.8 %, not validated)."""
    norm = float(np.linalg.norm(grad))
    if not np.isfinite(norm):
        return "gradient not finite"
    if norm > factor * max(median, 1e-300):
        return f"gradient {norm / max(median, 1e-300):.0f} x the median (chaotic region)"
    return ""


def save_checkpoint(path: Path, state: dict) -> None:
    """Write atomically (``atomic_open``): a kill loses at most the iteration in progress."""
    arrays = {f"opt_{i}": np.asarray(leaf) for i, leaf in enumerate(state["opt_leaves"])}
    with atomic_open(path, "wb") as fh:
        np.savez(fh, theta=state["theta"], meta=json.dumps({k: state[k] for k in ("iteration", "step_scale",
                 "history", "status", "stable", "grad_norms", "best_theta", "best_loss")}), **arrays)


def load_checkpoint(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        leaves = [data[f"opt_{i}"] for i in range(len([k for k in data.files if k.startswith("opt_")]))]
        return dict(theta=data["theta"], opt_leaves=leaves, **meta)


def make_trust_probe(config: TuneConfig, base: Gains, probe: Optional[Scenario]):
    """jit(theta -> (RK4's trust metrics (B, 2), requirement met (B,))) per probe scenario; None without a probe
    set. "Requirement met": the hard requirement margin on the output grid is > 0 and the controller's barrier
    was never crossed (the same test as the training set's feasibility, per scenario)."""
    if probe is None:
        return None
    sim, scen, base = config.sim, cast_tree(probe, jnp.float64), cast_tree(base, jnp.float64)

    def trust(theta):
        tr, m = simulate_batch(config.spec.unflatten(theta, base), scen, plant=TWO_LINK, config=sim, record=True)
        margin = jnp.min(requirement_margins(tr, config.objective), axis=(1, 2))
        return trust_metrics(m), (margin > 0) & ~m.violated & m.finite

    return jax.jit(trust)


def probe_reason(trust: np.ndarray, trust0: np.ndarray, tolerance, met: Optional[np.ndarray] = None,
                 met0: Optional[np.ndarray] = None) -> str:
    """'' unless RK4 is less trusted on some trust-probe scenario than at the initial gains (+ ``tolerance``,
    see ``worse_trust``), or (given ``met``, ``met0``) the requirement envelope is violated on a probe scenario
    on which the initial gains met it. Why the second rule: the training set is 12 scenarios; feasible on all of
    them, default runs still left the requirement on 3 and 6 of the 200 held-out scenarios (learning rate 0.3,
    and weight 0.3 on fuel) - the probe's 64 further scenarios of the same distribution guard the constraint
    as they guard RK4's trust."""
    worse = worse_trust(trust, trust0, tolerance)
    if worse.size:
        return f"RK4 not trusted on {worse.size} of {len(trust)} trust-probe scenario(s)"
    if met is not None:
        lost = np.flatnonzero(np.asarray(met0) & ~np.asarray(met))
        if lost.size:
            return f"requirement violated on {lost.size} of {len(trust)} trust-probe scenario(s)"
    return ""


def _accept_reason(config: TuneConfig, new_grad, new_ev: Evaluation, candidate: np.ndarray, state: dict,
                   trust0: np.ndarray, median: float, probe_trust, probe_trust0) -> str:
    """'' if a candidate whose value and gradient are known is accepted; else why not (cheapest check first)."""
    reason = (loss_reason(new_ev, trust0, config, state["best_loss"])
              or chaos_reason(np.asarray(new_grad), median, config.chaos_factor))
    if not reason and probe_trust is not None:
        reason = _probe(probe_trust, candidate, probe_trust0, config)
    return reason


def _probe(probe_trust, candidate: np.ndarray, probe0: tuple, config: TuneConfig) -> str:
    """``probe_reason`` of a candidate on the trust-probe set (``probe0``: the initial gains' result)."""
    trust, met = jax.device_get(probe_trust(jnp.asarray(candidate)))
    return probe_reason(trust, probe0[0], config.trust_tolerances, met, probe0[1])


def _halving_search(config: TuneConfig, base: Gains, theta: np.ndarray, updates: np.ndarray, state: dict,
                    value_and_grad, trust0, median, probe_trust, probe_trust0):
    """Without a line search: the step at ``step_scale``, halved on each rejection (one value-and-gradient per
    try). Returns (candidate, its gradient, its Evaluation, rejections, reasons, (value-and-gradients, forward
    losses) spent, stalled: more than ``max_rejections`` tries failed)."""
    rejected, reasons = 0, []
    while True:
        candidate = config.spec.project(theta + state["step_scale"] * updates, base)
        new_grad, new_ev = value_and_grad(jnp.asarray(candidate))
        reason = _accept_reason(config, new_grad, new_ev, candidate, state, trust0, median, probe_trust,
                                probe_trust0)
        if not reason:
            break
        reasons.append(reason)
        rejected += 1
        state["step_scale"] *= 0.5
        if rejected > config.max_rejections:
            break
    if not rejected:
        state["step_scale"] = min(1.0, state["step_scale"] * 1.5)
    stalled = rejected > config.max_rejections
    return candidate, new_grad, new_ev, rejected, reasons, (rejected + (not stalled), 0), stalled


def _line_search(candidate_losses, config: TuneConfig, base: Gains, theta: np.ndarray, updates: np.ndarray,
                 state: dict, value_and_grad, trust0, median, probe_trust, probe_trust0):
    """Line search along the optimiser's step: the steps ``step_scale * f`` for f in ``config.line_search`` are
    simulated together in one vmapped forward program (a loss each, no gradient), and the acceptable one with
    the lowest loss goes on to the trust probe, then to the value-and-gradient and the chaos rule (the next
    acceptable one if it fails). Why: the loss is rough on scales far below the steps (the exact gradient is
    the local slope, not the trend a step away), so the step length is chosen on the loss itself, at a fraction
    of a gradient's cost (six losses in one program; see the README for the measured cost).
    The next search is centred on the accepted step (capped at the optimiser's own step): centred on the
    largest-but-one factor instead, the searches shrank the step 16x whenever the smallest won and "converged"
    on steps of 1e-3 (bench/tuning's setting, loss 1.603). Candidates the trust probe rejects (cheap) pass the
    turn to the next one of the same search; a search fails when none is left or one fails after its
    value-and-gradient (expensive), and the next search starts below its smallest step. The run stalls after
    more than ``max_rejections`` failed searches: counted per candidate instead, one search whose six steps all
    chattered on a probe scenario ended the default run at its fourth iteration (held-out ISE -32.5 %).
    Returns as ``_halving_search`` (rejections: candidates)."""
    rejected, failed_searches, reasons, gradients, losses = 0, 0, [], 0, 0
    middle = math.sqrt(max(config.line_search) * min(config.line_search))
    while failed_searches <= config.max_rejections:
        scales = [state["step_scale"] * f for f in config.line_search]
        candidates = np.stack([config.spec.project(theta + sc * updates, base) for sc in scales])
        evs = candidate_losses(jnp.asarray(candidates))
        losses += len(scales)
        order = line_search_order(evs, trust0, config, state["best_loss"])
        if not order:        # no candidate passed the loss checks: the search counts as one rejected trial
            reasons.append(line_search_reason(evs, trust0, config, state["best_loss"]))
            rejected += 1
        for j in order:
            # the trust probe (a forward run, ~0.3 s) before the value-and-gradient (~3 s at the default size)
            reason = "" if probe_trust is None else _probe(probe_trust, candidates[j], probe_trust0, config)
            new_grad, new_ev = None, None
            if not reason:
                new_grad, new_ev = value_and_grad(jnp.asarray(candidates[j]))
                gradients += 1
                reason = _accept_reason(config, new_grad, new_ev, candidates[j], state, trust0, median, None, None)
            if not reason:     # the next search centred (geometrically) on this step, at most the optimiser's step
                state["step_scale"] = min(1.0, scales[j] / middle)
                return candidates[j], new_grad, new_ev, rejected, reasons, (gradients, losses), False
            reasons.append(reason)
            rejected += 1
            if new_grad is not None:
                break
        failed_searches += 1
        state["step_scale"] = min(scales) / 2
    return candidates[-1], None, None, rejected, reasons, (gradients, losses), True


def tune(config: TuneConfig, scenarios: Scenario, base: Optional[Gains] = None,
         progress: Optional[Progress] = None, checkpoint: Optional[Path] = None,
         trust_probe: Optional[Scenario] = None) -> TuneResult:
    """Minimise the objective over ``scenarios`` (a batch) from ``base`` (default: the paper's gains).

    ``progress`` receives one dict per iteration (the history row plus ``eta``). With ``checkpoint``, the state
    is saved atomically after every iteration and, if the file exists, the run resumes from it. With
    ``trust_probe`` (a batch not in the objective), a candidate is also rejected if RK4 is less trusted on one of
    those scenarios than at ``base`` (see ``probe_reason``).
    """
    base = base if base is not None else paper_gains()
    scale = cost_scale(base, scenarios, config.sim)
    theta0 = config.spec.flatten(base)
    mode = resolve_mode(config, theta0.size, int(np.shape(scenarios.p0)[0]))
    value_and_grad = make_value_and_grad(config, base, scenarios, scale, mode)
    candidate_losses = make_candidate_losses(config, base, scenarios, scale) if config.line_search else None
    probe_trust = make_trust_probe(config, base, trust_probe)
    probe_trust0 = None if probe_trust is None else jax.device_get(probe_trust(jnp.asarray(theta0)))
    # Cosine decay to 10 %: the near-sign terms of eq. (28) make the loss surface rough at small scales, so late
    # iterations must take small steps or Adam keeps bouncing. Peak rate 0.3 (log space), with the line search:
    # on bench/tuning's setting (6 scenarios x 10 s, 30 iterations) 0.2 reached loss 1.563, 0.3 1.543 and 0.4
    # 1.593 (chaotic-gradient rejections); without the line search 0.08 ended at 1.943 after 15 iterations,
    # 0.2 at 1.626 after 30, 0.3 stalled at 1.700 and 0.4 climbed back after iteration 5.
    schedule = optax.cosine_decay_schedule(config.learning_rate, max(1, config.iterations), alpha=0.1)
    optimiser = optax.chain(optax.clip_by_global_norm(config.clip_norm), optax.adam(schedule))

    if checkpoint is not None and checkpoint.exists():
        state = load_checkpoint(checkpoint)
        template = optimiser.init(jnp.asarray(state["theta"]))
        opt_state = jax.tree.unflatten(jax.tree.structure(template), [jnp.asarray(x) for x in state["opt_leaves"]])
    else:
        state = dict(theta=theta0, iteration=0, step_scale=1.0, history=[], status="running", stable=0,
                     grad_norms=[], best_theta=theta0.tolist(), best_loss=None)
        opt_state = optimiser.init(jnp.asarray(theta0))

    theta = np.asarray(state["theta"], dtype=np.float64)
    start = time.perf_counter()
    grad, ev = value_and_grad(jnp.asarray(theta))
    trust0 = np.asarray(ev.trust if np.array_equal(theta, theta0) else value_and_grad(jnp.asarray(theta0))[1].trust)
    if rejection_reason(ev, trust0, np.inf):
        raise ValueError(f"tune: the initial gains are not a valid start (loss {float(ev.loss):.4g}, hard margin "
                         f"{float(ev.hard_margin):.4g}); start from feasible gains")
    if state["best_loss"] is None:
        state["best_loss"] = float(ev.loss)
    status = state["status"] if state["status"] != "running" else "max_iterations"
    try:
        while state["iteration"] < config.iterations and state["status"] == "running":
            t0 = time.perf_counter()
            g = np.asarray(grad, dtype=np.float64)
            norm = float(np.linalg.norm(g))
            median = float(np.median(state["grad_norms"])) if state["grad_norms"] else norm
            trusted = bool(np.all(np.isfinite(g))) and norm <= config.explode_factor * max(median, 1e-300)
            if not np.all(np.isfinite(g)):
                g = np.zeros_like(g)
            elif not trusted:
                g = g / norm            # direction only; clip_by_global_norm bounds the step anyway
            updates, new_opt_state = optimiser.update(jnp.asarray(g), opt_state, jnp.asarray(theta))
            search = _halving_search if not config.line_search else partial(_line_search, candidate_losses)
            found = search(config, base, theta, np.asarray(updates), state, value_and_grad, trust0, median,
                           probe_trust, probe_trust0)
            candidate, new_grad, new_ev, rejected, reasons, (n_gradients, n_losses), stalled = found
            if stalled:
                state["status"] = "stalled"
            else:
                improvement = abs(float(ev.loss) - float(new_ev.loss)) / max(abs(float(ev.loss)), 1e-12)
                state["stable"] = state["stable"] + 1 if improvement < config.tolerance else 0
                theta, grad, ev, opt_state = candidate, new_grad, new_ev, new_opt_state
                if state["stable"] >= config.patience:
                    state["status"] = "converged"
            row = _row(state["iteration"] + 1, ev, norm, trusted, state["step_scale"], rejected,
                       time.perf_counter() - t0)
            row.update(reasons="; ".join(dict.fromkeys(reasons)), gradients=n_gradients, losses=n_losses)
            if trusted:
                state["grad_norms"] = (state["grad_norms"] + [norm])[-20:]
            state["iteration"] += 1
            state["history"].append(row)
            if float(ev.loss) < state["best_loss"]:
                state["best_loss"], state["best_theta"] = float(ev.loss), np.asarray(theta).tolist()
            state["theta"] = theta
            if checkpoint is not None:
                save_checkpoint(checkpoint, dict(state, opt_leaves=jax.tree.leaves(opt_state)))
            if progress is not None:
                per_it = (time.perf_counter() - start) / max(1, len(state["history"]))
                progress(dict(row, eta=per_it * (config.iterations - state["iteration"])))
        status = state["status"] if state["status"] != "running" else "max_iterations"
    except KeyboardInterrupt:
        status = "interrupted"
        if checkpoint is not None:
            save_checkpoint(checkpoint, dict(state, opt_leaves=jax.tree.leaves(opt_state)))
    final = _row(state["iteration"], ev, math.nan, True, state["step_scale"], 0, 0.0)
    best = jnp.asarray(state["best_theta"])    # the accepted iterate with the lowest loss (all are feasible)
    gains = jax.tree.map(np.asarray, config.spec.unflatten(best, cast_tree(base, jnp.float64)))
    return TuneResult(gains, base, list(state["history"]), status, final)
