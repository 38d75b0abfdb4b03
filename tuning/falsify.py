"""Worst-case fault search by gradient (falsification): the scenario of a distribution's support that brings the
tracking error closest to the envelope (or maximises ISE, peak torque or the post-fault error) for given gains.

Search space: the unit cube of the sampler's draws (``sampling.scenarios_from_unit``), so every point is a
scenario of the distribution's support (p0 within its fraction of alpha0, the reference, onset, B after onset,
additive faults, masses, lengths, LuGre parameters within their ranges). The search moves u itself by projected
steps (clipped to [0, 1] after each), so it reaches the box's faces and corners, where the worst cases often lie
(p0 at its +-fraction limit); a sigmoid parametrisation has a vanishing slope there. Two coordinates carry no
gradient and are held at their start: the reference family (a discrete choice, so each start keeps its own) and
the fault onset (a switch in time). The onset is searched afterwards by a 1-D grid on the batched simulator
(``refine_onset``) for the best starts.

Search: ``starts`` starts drawn from the distribution (the sweep's scenarios 0..starts-1 of ``seed``), all
advanced at once by Adam on the soft objective (one reverse-mode pass over checkpointed blocks gives every start's
gradient, since the starts are independent), projected onto the box, keeping the best hard value of every start.
The soft objective of the margin is a soft-min over joints and output samples of 1 - |p_e| / alpha; the hard value
is the controller's own minimum over every integration node (``Metrics.margin``; <= 0: the envelope was crossed).

Objectives are minimised: ``margin`` (the envelope margin), ``ise`` (-ISE), ``torque`` (-peak |u|), ``post_fault``
(-max |p_e| after the onset). ``envelope = "requirement"`` measures the margin against the tuner's requirement
envelope (``tuning.objective.requirement_margins``) instead of the controller's alpha(t).
"""

from __future__ import annotations

import json
import time
from functools import partial
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from elppc_jax import (Execution, Gains, ImplicitKick, Metrics, SimConfig, Trajectory, paper_case, simulate,
                       simulate_batch)
from elppc_jax.simulate import cast_tree

from .checks import is_count, require
from .digests import OtherSettings, settings_digest
from .outputs import atomic_open, previous_generation, usable_generation
from .objective import ObjectiveConfig, requirement_margins
from .sampling import ScenarioDistribution, draw_columns, n_draws, scenarios_from_unit, unit_draws

OBJECTIVES = ("margin", "ise", "torque", "post_fault")
ENVELOPES = ("controller", "requirement")


@dataclass(frozen=True)
class FalsifyConfig:
    """Settings of a worst-case search: objective and envelope (module docstring), ``starts`` starts from the
    distribution's stream ``seed``, ``iterations`` projected Adam steps of ``learning_rate`` on the unit points
    (a fraction of each coordinate's range), the soft-min/soft-max ``sharpness``, the simulation of the search
    (``sim``; default the tuner's implicit-kick at dt 2e-3 over 20 s); after the search the ``top`` worst starts
    are refined by an onset grid of ``onset_points`` values and confirmed (``confirm``)."""

    objective: str = "margin"
    envelope: str = "controller"
    starts: int = 256
    iterations: int = 30
    learning_rate: float = 0.05
    sharpness: float = 200.0
    seed: int = 0
    top: int = 3
    onset_points: int = 16
    sim: SimConfig = field(default_factory=lambda: SimConfig(ImplicitKick(2e-3), horizon=20.0))
    requirement: ObjectiveConfig = field(default_factory=ObjectiveConfig)

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"falsify.objective = {self.objective!r}: allowed values are {', '.join(OBJECTIVES)}")
        if self.envelope not in ENVELOPES:
            raise ValueError(f"falsify.envelope = {self.envelope!r}: allowed values are {', '.join(ENVELOPES)}")
        require(self, "falsify", ("starts",), lambda v: is_count(v) and v >= 1, "an integer >= 1")
        require(self, "falsify", ("iterations", "seed", "top"), is_count, "an integer >= 0")
        require(self, "falsify", ("onset_points",), lambda v: is_count(v) and v >= 2, "an integer >= 2")
        require(self, "falsify", ("learning_rate", "sharpness"), lambda v: v > 0, "> 0")


class Values(NamedTuple):
    """Per start: the soft objective (what the gradient follows) and the hard value (the verdict), both to be
    minimised; for the margin objective the hard value is the envelope margin (<= 0: crossed)."""

    soft: Array
    hard: Array


def margins(trajectory: Trajectory, config: FalsifyConfig) -> Array:
    """(B, T, n) margins 1 - |p_e| / envelope on the output grid; -1 where a run had ended (NaN)."""
    if config.envelope == "requirement":
        return requirement_margins(trajectory, config.requirement)
    g = 1 - jnp.abs(trajectory.pe) / trajectory.alpha
    return jnp.where(jnp.isfinite(g), g, -1.0)


def values(trajectory: Trajectory, metrics: Metrics, onset: Array, config: FalsifyConfig) -> Values:
    """Soft and hard objective of every scenario of a batch (``Values``)."""
    k = config.sharpness
    crossed = metrics.violated | ~metrics.finite
    if config.objective == "margin":
        g = margins(trajectory, config)
        flat = g.reshape(g.shape[0], -1)
        soft = -jax.nn.logsumexp(-k * flat, axis=1) / k
        hard = jnp.min(flat, axis=1) if config.envelope == "requirement" else metrics.margin
        return Values(soft, jnp.where(crossed, jnp.minimum(hard, 0.0), hard))
    if config.objective == "ise":
        return Values(-metrics.ise, -metrics.ise)
    if config.objective == "torque":
        u = jnp.abs(trajectory.u).reshape(trajectory.u.shape[0], -1)
        return Values(-_soft_max(u, k), -metrics.peak_u)
    after = trajectory.t[..., None] >= onset[:, None, None]          # t: (B, T), each scenario's own grid
    e = jnp.where(after & jnp.isfinite(trajectory.pe), jnp.abs(trajectory.pe), 0.0).reshape(onset.shape[0], -1)
    return Values(-_soft_max(e, k), -jnp.max(e, axis=1))


def _soft_max(x: Array, sharpness: float) -> Array:
    """Row-wise smooth maximum of x >= 0 (B, N), in x's units: s log sum exp(k x / s) / k with s the row's
    maximum (held constant for the derivative), so the sharpness is relative to the row's scale."""
    scale = jax.lax.stop_gradient(jnp.maximum(jnp.max(x, axis=1, keepdims=True), 1e-12))
    return scale[:, 0] * jax.nn.logsumexp(sharpness * x / scale, axis=1) / sharpness


def search_values(u: Array, fixed_u: Array, held: Array, gains: Gains, dist: ScenarioDistribution,
                  config: FalsifyConfig, execution: Execution) -> Values:
    """``values`` of the scenarios at the unit points ``u`` (B, n_draws) in [0, 1], the ``held`` columns taken
    from ``fixed_u``; traceable (the search differentiates it with respect to u)."""
    u = jnp.where(held, fixed_u, u)
    scenarios = scenarios_from_unit(dist, u, gains)
    tr, m = simulate_batch(gains, cast_tree(scenarios, jnp.dtype(config.sim.dtype)), config=config.sim,
                           execution=execution, record=True)
    return values(tr, m, scenarios.faults.onset, config)


@partial(jax.jit, static_argnames=("dist", "config"))
def _soft_and_gradient(u: Array, fixed_u: Array, held: Array, gains: Gains, dist: ScenarioDistribution,
                       config: FalsifyConfig) -> tuple[tuple[Array, Values], Array]:
    """The summed soft objective of every start, their ``Values`` and the gradient with respect to ``u``, by one
    reverse pass over checkpointed blocks. One compiled program per (distribution, search settings, shapes):
    a later search with other gains (robust tuning's rounds) reuses it."""
    def total_soft(u):
        v = search_values(u, fixed_u, held, gains, dist, config, Execution(checkpoint=True))
        return jnp.sum(v.soft), v

    return jax.value_and_grad(total_soft, has_aux=True)(u)


class FalsifyResult(NamedTuple):
    """``u`` (starts, n_draws): every start's best point; ``hard`` its hard value (minimised; the margin for
    the margin objective); ``start_hard`` the starts' own values (what a random sample of the same scenarios
    gives); ``history`` one dict per iteration (best hard value so far, mean soft value, seconds);
    ``order`` the starts by their best hard value, worst first."""

    u: np.ndarray
    hard: np.ndarray
    start_hard: np.ndarray
    history: list[dict]
    order: np.ndarray


def held_columns(n_joints: int) -> np.ndarray:
    """(n_draws,) True at the columns the gradient cannot move: the reference family and the fault onset."""
    held = np.zeros(n_draws(n_joints), bool)
    columns = draw_columns(n_joints)
    held[[columns["family"], columns["onset"]]] = True
    return held


def start_points(config: FalsifyConfig, n_joints: int) -> np.ndarray:
    """(starts, n_draws) the search's starts: the sweep's scenarios 0..starts-1 of ``config.seed``."""
    return unit_draws(config.seed, range(config.starts), n_joints)


class SearchState(NamedTuple):
    """Where a search stands after ``iteration`` gradient steps: the current points ``u``, Adam's state, every
    start's best point and hard value so far, the starts' own values, and the history rows."""

    iteration: int
    u: np.ndarray
    opt_state: optax.OptState
    best_u: np.ndarray
    best_hard: np.ndarray
    start_hard: np.ndarray
    history: list[dict]


def initial_state(config: FalsifyConfig, n_joints: int) -> SearchState:
    """The state before the first iteration: the starts (``start_points``), Adam's initial state, no values yet."""
    u0 = start_points(config, n_joints)
    return SearchState(0, u0, optax.adam(config.learning_rate).init(jnp.asarray(u0)), u0.copy(),
                       np.full(len(u0), np.inf), np.full(len(u0), np.inf), [])


def save_state(path: Path, state: SearchState, settings: str = "") -> None:
    """The search state, written atomically (a kill loses at most the iteration in progress), with ``settings``
    (the digest of the gains, distribution and search it was computed under)."""
    arrays = {f"opt_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(state.opt_state))}
    meta = json.dumps(dict(iteration=state.iteration, history=state.history, settings=settings))
    with atomic_open(path, "wb") as fh:
        np.savez(fh, u=state.u, best_u=state.best_u, best_hard=state.best_hard, start_hard=state.start_hard,
                 meta=meta, **arrays)


def load_state(path: Path, like: SearchState, settings: str = "") -> SearchState:
    """``save_state``'s state; ``like`` (a fresh state of the same search) gives Adam's tree and the shapes.
    ValueError naming the file if it is damaged or belongs to another search (its shapes, or its ``settings``
    digest, differ)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: np.array(data[k]) for k in ("u", "best_u", "best_hard", "start_hard")}
            treedef = jax.tree.structure(like.opt_state)
            leaves = [jnp.asarray(data[f"opt_{i}"]) for i in range(treedef.num_leaves)]
        iteration, history = int(meta["iteration"]), list(meta["history"])
    except Exception as err:   # any failure to read the file means it is damaged
        raise ValueError(f"{path}: cannot read the search's checkpoint ({type(err).__name__}); start afresh with "
                         f"another --out") from None
    if meta.get("settings") != settings:
        raise OtherSettings(f"{path}: the checkpoint was computed under other settings than this search's (gains, "
                            f"distribution or search settings differ); a resume never continues a search under new "
                            f"settings: start afresh with another --out")
    if any(arrays[k].shape != np.shape(getattr(like, k)) for k in arrays) or len(history) != iteration + 1:
        raise ValueError(f"{path}: the checkpoint belongs to another search (shapes or history differ); start "
                         f"afresh with another --out")
    return SearchState(iteration, arrays["u"], jax.tree.unflatten(treedef, leaves), arrays["best_u"],
                       arrays["best_hard"], arrays["start_hard"], history)


def resume_state(path: Path, fresh: SearchState, settings: str = "") -> SearchState:
    """The state saved in ``path`` (``fresh`` if there is none yet); a damaged file falls back to the previous
    generation that ``atomic_open`` keeps beside it (the last iteration is then computed again). ValueError naming
    the files if neither loads."""
    previous = previous_generation(path)
    if not path.exists() and not (previous and previous.exists()):
        return fresh
    usable, _ = usable_generation(path, lambda p: load_state(p, fresh, settings))
    return load_state(usable, fresh, settings)


def start_state(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig,
                checkpoint: Optional[Path]) -> tuple[SearchState, SearchState, str]:
    """(the fresh state, the state a search starts from: the one in ``checkpoint`` if there is one, the digest of
    its settings). ValueError naming the file if the checkpoint is damaged beyond its previous generation, or
    ``OtherSettings`` if it belongs to other settings: call it before a run's first output to refuse early."""
    fresh = initial_state(config, len(paper_case(dist.base_case).p0))
    settings = settings_digest(gains, dist, config)
    return fresh, fresh if checkpoint is None else resume_state(checkpoint, fresh, settings), settings


def falsify(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig = FalsifyConfig(),
            progress: Optional[Callable[[dict], None]] = None, checkpoint: Optional[Path] = None) -> FalsifyResult:
    """Worst-case search (module docstring) against ``gains`` over ``dist``'s support: projected Adam steps on
    the unit points (clipped to the box after every step, the held columns kept). ``progress`` receives each
    iteration's history row (with ``eta`` in seconds). With ``checkpoint``, the state is saved atomically after
    every iteration and a search whose checkpoint exists continues from it (to the same result)."""
    n = len(paper_case(dist.base_case).p0)
    fresh, state, settings = start_state(gains, dist, config, checkpoint)
    u0 = fresh.u
    held = np.asarray(held_columns(n))
    program_key = replace(config, iterations=0, seed=0, top=0, onset_points=2, learning_rate=1.0)
    arguments = (jnp.asarray(u0), jnp.asarray(held), cast_tree(gains, jnp.float64))
    optimiser = optax.adam(config.learning_rate)
    begun, done_before = time.perf_counter(), len(state.history)
    while len(state.history) <= config.iterations:
        t0 = time.perf_counter()
        (_, v), grad = _soft_and_gradient(jnp.asarray(state.u), *arguments, dist, program_key)
        hard = np.asarray(v.hard)
        first = not state.history
        start_hard = hard.copy() if first else state.start_hard
        better = hard < state.best_hard
        best_hard = np.where(better, hard, state.best_hard)
        best_u = np.where(better[:, None], state.u, state.best_u)
        row = dict(iteration=len(state.history), best=float(best_hard.min()),
                   mean_soft=float(np.mean(np.asarray(v.soft))), improved=int(better.sum()) if not first else 0,
                   seconds=time.perf_counter() - t0)
        u, opt_state = state.u, state.opt_state
        if len(state.history) < config.iterations:
            grad = jnp.where(jnp.isfinite(grad) & ~jnp.asarray(held), grad, 0.0)
            updates, opt_state = optimiser.update(grad, opt_state, jnp.asarray(u))
            u = np.where(held, u0, np.clip(np.asarray(optax.apply_updates(jnp.asarray(u), updates)), 0.0, 1.0))
        state = SearchState(len(state.history), u, opt_state, best_u, best_hard, start_hard, [*state.history, row])
        if checkpoint is not None:
            save_state(checkpoint, state, settings)
        if progress is not None:
            per_iteration = (time.perf_counter() - begun) / (len(state.history) - done_before)
            progress(dict(row, eta=per_iteration * (config.iterations + 1 - len(state.history))))
    return FalsifyResult(state.best_u, state.best_hard, state.start_hard, state.history,
                         np.argsort(state.best_hard, kind="stable"))


def evaluate_points(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, config: FalsifyConfig,
                    sim: Optional[SimConfig] = None) -> np.ndarray:
    """The hard values of the scenarios at unit points ``u`` (K, n_draws) under ``sim`` (default the search's),
    e.g. Kvaerno5 or a finer fixed step to confirm what the search found."""
    sim = sim or config.sim
    scenarios = scenarios_from_unit(dist, np.asarray(u, np.float64), gains)
    res = simulate(gains, scenarios, sim, record=True)
    v = values(res.trajectory, res.metrics, jnp.asarray(scenarios.faults.onset), replace(config, sim=sim))
    return np.asarray(v.hard)


def refine_onset(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, config: FalsifyConfig,
                 points: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """The onset of each of the points ``u`` (K, n_draws) searched on a grid of ``points`` values across its
    range plus its own, the other coordinates held (one batched simulation of K x (points + 1) scenarios):
    returns the points with their best onset and their hard values there (never worse than at their own)."""
    n = len(paper_case(dist.base_case).p0)
    column = draw_columns(n)["onset"]
    u = np.asarray(u, np.float64)
    grid = np.concatenate([u[:, column:column + 1], np.tile(np.linspace(0.0, 1.0, points), (len(u), 1))],
                          axis=1)                                  # (K, points + 1), own onset first
    candidates = np.repeat(u, points + 1, axis=0)
    candidates[:, column] = grid.ravel()
    hard = evaluate_points(gains, dist, candidates, config).reshape(len(u), points + 1)
    pick = np.argmin(hard, axis=1)
    best = candidates.reshape(len(u), points + 1, -1)[np.arange(len(u)), pick]
    return best, hard[np.arange(len(u)), pick]


class Confirmation(NamedTuple):
    """Per point: the hard value by the search's integrator, at a fifth of its step, and by Kvaerno5, and the
    verdict: "violation" (Kvaerno5's margin <= 0), "numerical" (the fast path crossed and Kvaerno5 does not:
    never to be reported as a real violation), or "holds"."""

    fast: np.ndarray
    fine: np.ndarray
    accurate: np.ndarray
    verdict: list[str]


def confirm(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, config: FalsifyConfig,
            rtol: float = 1e-6, atol: float = 1e-8) -> Confirmation:
    """Re-simulate the points ``u`` at dt/5 with the search's integrator (``finer(5)``) and with its accurate
    counterpart at ``rtol``/``atol`` (``reference``: Kvaerno5 for the continuous loop) (``Confirmation``). The
    verdict applies to the margin objective; for the others it is "holds"."""
    integrator = config.sim.integrator
    fine_integrator = integrator.finer(5)
    if fine_integrator is None:
        raise ValueError(f"falsify: the search's integrator must be a fixed-step one, not {integrator.name}")
    fine_sim = replace(config.sim, integrator=fine_integrator)
    accurate_sim = replace(config.sim, integrator=integrator.reference(rtol, atol))
    fast = evaluate_points(gains, dist, u, config)
    fine = evaluate_points(gains, dist, u, config, fine_sim)
    accurate = evaluate_points(gains, dist, u, config, accurate_sim)
    margin = config.objective == "margin"
    verdict = ["violation" if margin and a <= 0 else "numerical" if margin and min(f, g) <= 0 else "holds"
               for f, g, a in zip(fast, fine, accurate)]
    return Confirmation(fast, fine, accurate, verdict)
