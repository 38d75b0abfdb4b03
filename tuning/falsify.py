"""Worst-case fault search by gradient (falsification): the scenario of a distribution's support that brings the
tracking error closest to the envelope (or maximises ISE, peak torque or the post-fault error) for given gains.

Search space: the unit cube of the sampler's draws (``sampling.scenarios_from_unit``), so every point is a
scenario of the distribution's support (p0 within its fraction of alpha0, the reference, onset, B after onset,
additive faults, masses, lengths, LuGre parameters within their ranges). The search moves u itself by projected
steps (clipped to [0, 1] after each), so it reaches the box's faces and corners, where the worst cases often lie
(p0 at its +-fraction limit); a sigmoid parametrisation has a vanishing slope there. Two coordinates carry no
gradient: the reference family (a discrete choice, so each start keeps its own) and the fault onset (a switch in
time, whose derivative the simulation does not carry). The onset is searched beside the gradient by a compass
step per iteration (each start's onset +- its step, two forward runs per start, kept where worse for the
controller, the step halved where neither is), and afterwards by a 1-D grid on the batched simulator
(``refine_onset``) for the worst points. A start that has not improved for ``patience`` iterations is restarted
from the screen's next worst scenario (its best point so far is kept).

Search: ``starts`` starts chosen by a random screen of the distribution (the worst ``starts`` of the stream's
scenarios 0..screen x starts - 1 of ``seed``, by one forward simulation each; with ``screen = 1`` the stream's first
``starts`` scenarios themselves), all advanced at once by Adam on the soft objective (one reverse-mode pass over
checkpointed blocks gives every start's gradient, since the starts are independent), projected onto the box,
keeping the best hard value of every start.
The soft objective of the margin is a soft-min over joints and output samples of 1 - |p_e| / alpha, whose sharpness
is annealed geometrically from ``sharpness`` to the value at which the soft-min lies within ``gap_tolerance`` of
the samples' minimum (log N / k for N samples; ``final_sharpness``) at the last iteration: smooth at first, where
it sees the whole trajectory, then tracking the hard worst (history.csv's ``soft_gap``). The hard value
is the controller's own minimum over every integration node (``Metrics.margin``; <= 0: the envelope was crossed).
A barrier law's run ends at a crossing, where its margin is floored at -1 (``Metrics.margin``); a law defined
outside the envelope (PD) runs on, so its margin is the deepest excursion over the horizon and its soft-min stays
informative there.

Objectives are minimised: ``margin`` (the envelope margin), ``ise`` (-ISE), ``torque`` (-peak |u|), ``post_fault``
(-max |p_e| after the onset), and each requirement metric of the tuner (``settling``, ``recovery``,
``peak_torque``, ``torque_variation``, ``fuel``, ``late_envelope``: minus the metric, its surrogate for the gradient
and its exact value for the verdict, from ``tuning.requirements``; the late envelope against
``[falsify.requirement]``'s envelope after the tuner's initial window, where a fault, not the start, sets it).
``envelope = "requirement"`` measures the margin against the tuner's requirement envelope
(``tuning.objective.requirement_margins``) instead of the controller's alpha(t).
"""

from __future__ import annotations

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
from jax import Array

from elppc_jax import (Execution, Gains, ImplicitKick, Metrics, SimConfig, Trajectory, paper_case, simulate,
                       simulate_batch)
from elppc_jax.simulate import cast_tree

from .checkpoints import read_checkpoint, restore_opt_state, write_checkpoint
from .digests import OtherSettings, settings_digest
from .outputs import previous_generation, usable_generation
from .objective import ObjectiveConfig, requirement_bound, requirement_margins
from .requirements import METRICS, Requirement, exact_values, floor, surrogates
from .schema import AT_LEAST_ONE, COUNT, INTEGER, NUMBER, OPEN_UNIT, POSITIVE, STRING, Check, check_options, \
    option
from .sampling import ScenarioDistribution, draw_columns, n_draws, scenarios_from_unit, unit_draws

REQUIREMENT_OBJECTIVES = METRICS
"""The tuner's requirement metrics (``tuning.requirements``), searched for their largest value."""
OBJECTIVES = ("margin", "ise", "torque", "post_fault") + REQUIREMENT_OBJECTIVES
ENVELOPES = ("controller", "requirement")


@dataclass(frozen=True)
class FalsifyConfig:
    """Settings of a worst-case search: objective and envelope (module docstring), ``starts`` starts from the
    distribution's stream ``seed``, ``iterations`` projected Adam steps of ``learning_rate`` on the unit points
    (a fraction of each coordinate's range), the soft-min/soft-max's initial ``sharpness`` and its final
    ``gap_tolerance`` (module docstring; in the margin's units, relative to the row's maximum for the soft-max
    objectives), the simulation of the search
    (``sim``; default the tuner's implicit-kick at dt 2e-3 over 20 s); the starts are the worst of a random screen
    of ``screen`` x ``starts`` scenarios (1: no screen, the stream's first ``starts``); a start whose value has not
    improved for ``patience`` iterations is restarted from the screen's next worst scenario (0: never); the onset
    is moved by a compass step of ``onset_step`` (a fraction of its range, halved where neither side is worse;
    0: held) at every iteration; after the search the ``top`` worst points are refined by an onset grid of
    ``onset_points`` values and confirmed (``confirm``)."""

    objective: str = option("margin", STRING, choices=OBJECTIVES, help="margin: the smallest envelope margin; ise, "
                            "torque, post_fault: the largest ISE, peak torque, error after the onset; settling ... "
                            "late_envelope: the largest value of that requirement metric of the tuner")
    envelope: str = option("controller", STRING, choices=ENVELOPES, help="the margin against the controller's "
                           "alpha(t) or the requirement envelope ([falsify.requirement])")
    starts: int = option(256, INTEGER, AT_LEAST_ONE, help="starts of the search (the worst of the screen)")
    screen: int = option(8, INTEGER, AT_LEAST_ONE, help="the starts are the worst of a random screen of screen x "
                         "starts scenarios (the stream's first ones), counted in the budget; 1: the first starts "
                         "themselves")
    patience: int = option(5, INTEGER, COUNT, help="a start not improved for this many iterations restarts from the "
                           "screen's next worst scenario (0: never)")
    onset_step: float = option(0.05, NUMBER, Check(lambda x: 0 <= x <= 0.5, "[0, 0.5]"), help="the compass step on "
                               "the onset per iteration, a fraction of its range (0: the onset is held; the grid "
                               "still runs)")
    iterations: int = option(30, INTEGER, COUNT, help="projected Adam steps of every start")
    learning_rate: float = option(0.3, NUMBER, POSITIVE, help="Adam's step, as a fraction of each coordinate's range")
    sharpness: float = option(200.0, NUMBER, POSITIVE, help="initial k of the soft-min / soft-max the gradient "
                              "follows")
    gap_tolerance: float = option(0.01, NUMBER, OPEN_UNIT, help="the soft-min's gap to the hard value at the last "
                                  "iteration (k annealed to log(N) / this; relative for the soft-max objectives)")
    seed: int = option(0, INTEGER, COUNT, help="seed of the scenario stream (the starts and the random comparison)")
    top: int = option(3, INTEGER, COUNT, help="worst starts refined by the onset grid, confirmed and written out")
    onset_points: int = option(16, INTEGER, Check(lambda x: x >= 2, "an integer >= 2"),
                               help="values of the onset's 1-D grid")
    sim: SimConfig = field(default_factory=lambda: SimConfig(ImplicitKick(2e-3), horizon=20.0))
    requirement: ObjectiveConfig = field(default_factory=ObjectiveConfig)

    def __post_init__(self):
        check_options(self, "falsify")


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


def final_sharpness(config: FalsifyConfig, n_joints: int) -> float:
    """The soft-min's sharpness at the last iteration: log(N) / gap_tolerance for the N = samples x joints values
    it smooths (the log-sum-exp's gap to their extreme is at most log(N) / k), never below ``sharpness``."""
    return max(config.sharpness, math.log(config.sim.n_samples * n_joints) / config.gap_tolerance)


def sharpness_at(config: FalsifyConfig, n_joints: int, iteration: int) -> float:
    """The annealed sharpness of iteration ``iteration`` (0..iterations): geometric from ``sharpness`` to
    ``final_sharpness``."""
    share = iteration / config.iterations if config.iterations else 1.0
    return config.sharpness * (final_sharpness(config, n_joints) / config.sharpness) ** share


def soft_gap(v: Values, config: FalsifyConfig) -> float:
    """The gap between the soft and the hard value (``Values``) of the worst start: absolute for the margin,
    relative to the hard value's size for the others (the soft-max's sharpness is relative to the row's
    maximum; a requirement's size is floored like the tuner's, ``requirements.floor``)."""
    soft, hard = np.asarray(v.soft), np.asarray(v.hard)
    worst = int(np.argmin(hard))
    size = floor(config.objective) if config.objective in REQUIREMENT_OBJECTIVES else 1e-12
    scale = 1.0 if config.objective == "margin" else max(abs(float(hard[worst])), size)
    return float(abs(soft[worst] - hard[worst]) / scale)


def values(trajectory: Trajectory, metrics: Metrics, onset: Array, config: FalsifyConfig,
           sharpness: Optional[Array] = None) -> Values:
    """Soft and hard objective of every scenario of a batch (``Values``); ``sharpness`` (traced: the search
    anneals it) defaults to the config's."""
    k = config.sharpness if sharpness is None else sharpness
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
    if config.objective in REQUIREMENT_OBJECTIVES:
        settings = replace(config.requirement.requirements, requirements=(Requirement(config.objective),))
        bound = requirement_bound(trajectory, config.requirement)
        smoothing = config.sharpness / k        # 1 at the start, annealed with the soft-min
        soft = surrogates(trajectory, metrics, onset, bound, settings, smoothing)[:, 0]
        hard = exact_values(trajectory, metrics, bound, settings, (config.objective,))[config.objective]
        return Values(-soft, -hard)
    after = trajectory.t[..., None] >= onset[:, None, None]          # t: (B, T), each scenario's own grid
    e = jnp.where(after & jnp.isfinite(trajectory.pe), jnp.abs(trajectory.pe), 0.0).reshape(onset.shape[0], -1)
    return Values(-_soft_max(e, k), -jnp.max(e, axis=1))


def _soft_max(x: Array, sharpness: float) -> Array:
    """Row-wise smooth maximum of x >= 0 (B, N), in x's units: s log sum exp(k x / s) / k with s the row's
    maximum (held constant for the derivative), so the sharpness is relative to the row's scale."""
    scale = jax.lax.stop_gradient(jnp.maximum(jnp.max(x, axis=1, keepdims=True), 1e-12))
    return scale[:, 0] * jax.nn.logsumexp(sharpness * x / scale, axis=1) / sharpness


def search_values(u: Array, fixed_u: Array, held: Array, gains: Gains, dist: ScenarioDistribution,
                  config: FalsifyConfig, execution: Execution, sharpness: Optional[Array] = None) -> Values:
    """``values`` of the scenarios at the unit points ``u`` (B, n_draws) in [0, 1], the ``held`` columns taken
    from ``fixed_u``, at ``sharpness`` (default the config's); traceable (the search differentiates it with
    respect to u)."""
    u = jnp.where(held, fixed_u, u)
    scenarios = scenarios_from_unit(dist, u, gains)
    tr, m = simulate_batch(gains, cast_tree(scenarios, jnp.dtype(config.sim.dtype)), config=config.sim,
                           execution=execution, record=True)
    return values(tr, m, scenarios.faults.onset, config, sharpness)


@partial(jax.jit, static_argnames=("dist", "config"))
def _soft_and_gradient(u: Array, fixed_u: Array, held: Array, gains: Gains, sharpness: Array,
                       dist: ScenarioDistribution, config: FalsifyConfig) -> tuple[tuple[Array, Values], Array]:
    """The summed soft objective of every start at ``sharpness``, their ``Values`` and the gradient with respect
    to ``u``, by one reverse pass over checkpointed blocks. One compiled program per (distribution, search
    settings, shapes): a later search with other gains (robust tuning's rounds) reuses it."""
    def total_soft(u):
        v = search_values(u, fixed_u, held, gains, dist, config, Execution(checkpoint=True), sharpness)
        return jnp.sum(v.soft), v

    return jax.value_and_grad(total_soft, has_aux=True)(u)


class FalsifyResult(NamedTuple):
    """``u`` (starts, n_draws): every start's best point; ``hard`` its hard value (minimised; the margin for
    the margin objective); ``start_hard`` the starts' own values (what a random sample of the same scenarios
    gives); ``history`` one dict per iteration (best hard value so far, mean soft value, seconds);
    ``order`` the starts by their best hard value, worst first; ``start_index`` each start's current scenario in
    the stream (a restarted start's is its new one); ``screen_hard`` the values of the screen's scenarios
    0..len - 1 (empty without a screen)."""

    u: np.ndarray
    hard: np.ndarray
    start_hard: np.ndarray
    history: list[dict]
    order: np.ndarray
    start_index: np.ndarray
    screen_hard: np.ndarray


def held_columns(n_joints: int) -> np.ndarray:
    """(n_draws,) True at the columns the gradient cannot move: the reference family and the fault onset."""
    held = np.zeros(n_draws(n_joints), bool)
    columns = draw_columns(n_joints)
    held[[columns["family"], columns["onset"]]] = True
    return held


def start_points(config: FalsifyConfig, n_joints: int, start_index=None) -> np.ndarray:
    """(starts, n_draws) the search's starts: the scenarios ``start_index`` of the stream ``config.seed``
    (default 0..starts-1, the starts without a screen)."""
    return unit_draws(config.seed, range(config.starts) if start_index is None else start_index, n_joints)


def screen_size(config: FalsifyConfig) -> int:
    """Scenarios of the random screen that chooses the starts (0: no screen)."""
    return config.screen * config.starts if config.screen > 1 else 0


def screen(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig) -> tuple[np.ndarray, np.ndarray]:
    """(start_index, screen_hard): the hard values of the stream's scenarios 0..screen_size - 1, simulated
    ``starts`` at a time (forward runs, the search's integrator), and the indices of the ``starts`` worst of them,
    worst first."""
    n, size = len(paper_case(dist.base_case).p0), screen_size(config)
    hard = np.concatenate([evaluate_points(gains, dist, unit_draws(config.seed, range(i, min(i + config.starts,
                                                                                              size)), n), config)
                           for i in range(0, size, config.starts)])
    return np.argsort(hard, kind="stable")[:config.starts], hard


class SearchState(NamedTuple):
    """Where a search stands after ``iteration`` gradient steps: the current points ``u``, Adam's state, every
    start's best point and hard value so far, the starts' own values, the history rows, the starts' indices in
    the stream and the screen's values (``screen``; ``screened`` False until it ran, when the config has one)."""

    iteration: int
    u: np.ndarray
    opt_state: optax.OptState
    best_u: np.ndarray
    best_hard: np.ndarray
    start_hard: np.ndarray
    history: list[dict]
    start_index: np.ndarray
    screen_hard: np.ndarray
    screened: bool
    life_best: np.ndarray       # each start's best value since its last restart
    stalled: np.ndarray         # iterations since that improved
    onset_steps: np.ndarray     # each start's compass step on the onset (a fraction of its range)
    restarts: int               # restarts so far (the screen's scenarios order[starts + restarts] are next)


def initial_state(config: FalsifyConfig, n_joints: int, start_index=None,
                  screen_hard: Optional[np.ndarray] = None) -> SearchState:
    """The state before the first iteration: the starts ``start_index`` (default 0..starts-1, ``start_points``),
    Adam's initial state, no values yet; ``screened`` once ``screen_hard`` is given or the config has no screen."""
    index = np.arange(config.starts) if start_index is None else np.asarray(start_index, np.int64)
    u0 = start_points(config, n_joints, index)
    screened = screen_hard is not None or not screen_size(config)
    screen_hard = np.full(screen_size(config), np.inf) if screen_hard is None else np.asarray(screen_hard)
    return SearchState(0, u0, optax.adam(config.learning_rate).init(jnp.asarray(u0)), u0.copy(),
                       np.full(len(u0), np.inf), np.full(len(u0), np.inf), [], index, screen_hard, screened,
                       np.full(len(u0), np.inf), np.zeros(len(u0), np.int64), np.full(len(u0), config.onset_step), 0)


STATE_ARRAYS = ("u", "best_u", "best_hard", "start_hard", "start_index", "screen_hard", "life_best", "stalled",
                "onset_steps")
"""The ``SearchState`` fields a checkpoint holds as arrays (Adam's leaves and the metadata beside them)."""


def save_state(path: Path, state: SearchState, settings: str = "") -> None:
    """The search state, written atomically (``tuning.checkpoints``: a kill loses at most the iteration in
    progress), with ``settings`` (the digest of the gains, distribution and search it was computed under)."""
    meta = dict(iteration=state.iteration, history=state.history, settings=settings, screened=state.screened,
                restarts=state.restarts)
    write_checkpoint(path, state.opt_state, {k: getattr(state, k) for k in STATE_ARRAYS}, meta)


def load_state(path: Path, like: SearchState, settings: str = "") -> SearchState:
    """``save_state``'s state; ``like`` (a fresh state of the same search) gives Adam's tree and the shapes.
    ValueError naming the file if it is damaged or belongs to another search (its shapes, or its ``settings``
    digest, differ); ``tuning.checkpoints.OtherVersions`` if another jax or optax version wrote it."""
    try:
        leaves, arrays, meta = read_checkpoint(path)
        arrays = {k: arrays[k] for k in STATE_ARRAYS}
        iteration, history, screened = int(meta["iteration"]), list(meta["history"]), bool(meta["screened"])
        restarts = int(meta["restarts"])
    except OtherSettings:
        raise
    except Exception as err:   # any other failure to read the file means it is damaged
        raise ValueError(f"{path}: cannot read the search's checkpoint ({type(err).__name__}); start afresh with "
                         f"another --out") from None
    if meta.get("settings") != settings:
        raise OtherSettings(f"{path}: the checkpoint was computed under other settings than this search's (gains, "
                            f"distribution or search settings differ); a resume never continues a search under new "
                            f"settings: start afresh with another --out")
    if (any(arrays[k].shape != np.shape(getattr(like, k)) for k in arrays)
            or len(history) != (iteration + 1 if history else 0)):
        raise ValueError(f"{path}: the checkpoint belongs to another search (shapes or history differ); start "
                         f"afresh with another --out")
    return like._replace(iteration=iteration, opt_state=restore_opt_state(path, like.opt_state, leaves, meta),
                         history=history, screened=screened, restarts=restarts, **arrays)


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
    its settings). The fresh state has not run its screen yet (``screened`` False where the config has one;
    ``falsify`` runs it). ValueError naming the file if the checkpoint is damaged beyond its previous generation, or
    ``OtherSettings`` if it belongs to other settings: call it before a run's first output to refuse early."""
    fresh = initial_state(config, len(paper_case(dist.base_case).p0))
    settings = settings_digest(gains, dist, config)
    return fresh, fresh if checkpoint is None else resume_state(checkpoint, fresh, settings), settings


def _observe(state: SearchState, u: np.ndarray, hard: np.ndarray, first: bool = False,
             tick: bool = True) -> SearchState:
    """Fold the values ``hard`` of the points ``u`` into every start's best (and, on the first iteration, the
    starts' own values); a start whose value improved on its life's best is no longer stalled, the others have
    stalled one more iteration if ``tick``."""
    better = hard < state.best_hard
    improved = hard < state.life_best
    return state._replace(
        best_hard=np.where(better, hard, state.best_hard), best_u=np.where(better[:, None], u, state.best_u),
        start_hard=hard.copy() if first else state.start_hard, life_best=np.minimum(hard, state.life_best),
        stalled=np.where(improved, 0, state.stalled + (1 if tick and not first else 0)))


def _onset_step(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig, state: SearchState,
                hard: np.ndarray, n: int) -> SearchState:
    """The compass step on the onset (``FalsifyConfig``): each start's onset +- its step (2 x starts forward
    runs), the worse for the controller kept where it beats the current value, the step halved where neither
    does."""
    column = draw_columns(n)["onset"]
    steps = state.onset_steps
    candidates = np.concatenate([state.u, state.u])
    candidates[:, column] = np.clip(np.concatenate([state.u[:, column] + steps, state.u[:, column] - steps]), 0, 1)
    values = np.stack([evaluate_points(gains, dist, half, config)      # two batches of starts: the screen's
                       for half in np.split(candidates, 2)])               # program, compiled once
    side = np.argmin(values, axis=0)
    value = values[side, np.arange(len(hard))]
    moved = value < hard
    u = state.u.copy()
    u[moved, column] = candidates.reshape(2, len(hard), -1)[side, np.arange(len(hard))][moved, column]
    state = _observe(state, u, np.where(moved, value, np.inf), tick=False)
    return state._replace(u=u, onset_steps=np.where(moved, steps, np.maximum(steps / 2, 1e-3)))


def _restart_stalled(state: SearchState, config: FalsifyConfig, n: int) -> SearchState:
    """Restart each start stalled for ``patience`` iterations from the screen's next worst scenario not used yet
    (none left, or no screen: it goes on), with fresh Adam moments; its best point so far stays in the result."""
    order = np.argsort(state.screen_hard, kind="stable") if len(state.screen_hard) else np.zeros(0, np.int64)
    stalled = np.flatnonzero(state.stalled >= config.patience)
    stalled = stalled[:max(0, len(order) - config.starts - state.restarts)]
    if not len(stalled):
        return state
    picked = order[config.starts + state.restarts:config.starts + state.restarts + len(stalled)]
    u, index = state.u.copy(), state.start_index.copy()
    u[stalled], index[stalled] = start_points(config, n, picked), picked
    zero_rows = lambda leaf: (jnp.asarray(leaf).at[stalled].set(0.0)                       # noqa: E731
                              if np.shape(leaf) == np.shape(u) else leaf)
    fresh = np.isin(np.arange(len(u)), stalled)
    return state._replace(
        u=u, start_index=index, opt_state=jax.tree.map(zero_rows, state.opt_state),
        life_best=np.where(fresh, np.inf, state.life_best), stalled=np.where(fresh, 0, state.stalled),
        onset_steps=np.where(fresh, config.onset_step, state.onset_steps), restarts=state.restarts + len(stalled))


def falsify(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig = FalsifyConfig(),
            progress: Optional[Callable[[dict], None]] = None, checkpoint: Optional[Path] = None) -> FalsifyResult:
    """Worst-case search (module docstring) against ``gains`` over ``dist``'s support: projected Adam steps on
    the unit points (clipped to the box after every step, the held columns kept). ``progress`` receives each
    iteration's history row (with ``eta`` in seconds). With ``checkpoint``, the state is saved atomically after
    every iteration and a search whose checkpoint exists continues from it (to the same result)."""
    n = len(paper_case(dist.base_case).p0)
    _, state, settings = start_state(gains, dist, config, checkpoint)
    if not state.screened:
        state = initial_state(config, n, *screen(gains, dist, config))
        if checkpoint is not None:
            save_state(checkpoint, state, settings)
    held = np.asarray(held_columns(n))
    program_key = replace(config, iterations=0, seed=0, top=0, onset_points=2, learning_rate=1.0, screen=1,
                          sharpness=1.0, gap_tolerance=0.5, patience=0, onset_step=0.0)
    fixed = (jnp.asarray(held), cast_tree(gains, jnp.float64))
    optimiser = optax.adam(config.learning_rate)
    begun, done_before = time.perf_counter(), len(state.history)
    while len(state.history) <= config.iterations:
        t0 = time.perf_counter()
        k = jnp.asarray(sharpness_at(config, n, len(state.history)), jnp.float64)
        u = jnp.asarray(state.u)         # its held columns are the current family and onset
        (_, v), grad = _soft_and_gradient(u, u, *fixed, k, dist, program_key)
        hard = np.asarray(v.hard)
        first, before = not state.history, state.best_hard
        state = _observe(state, state.u, hard, first)
        last = len(state.history) == config.iterations
        if config.onset_step > 0 and not last:
            state = _onset_step(gains, dist, config, state, hard, n)
        soft = np.asarray(v.soft)
        row = dict(iteration=len(state.history), best=float(state.best_hard.min()), mean_soft=float(np.mean(soft)),
                   soft_gap=soft_gap(v, config), sharpness=float(k),
                   improved=int(np.sum(state.best_hard < before)) if not first else 0, restarts=state.restarts,
                   seconds=time.perf_counter() - t0)
        opt_state = state.opt_state
        new_u = state.u
        if not last:
            grad = jnp.where(jnp.isfinite(grad) & ~jnp.asarray(held), grad, 0.0)
            updates, opt_state = optimiser.update(grad, opt_state, jnp.asarray(state.u))
            new_u = np.where(held, state.u, np.clip(np.asarray(optax.apply_updates(jnp.asarray(state.u), updates)),
                                                    0.0, 1.0))
        state = state._replace(iteration=len(state.history), u=new_u, opt_state=opt_state,
                               history=[*state.history, row])
        if not last and config.patience:
            state = _restart_stalled(state, config, n)
        if checkpoint is not None:
            save_state(checkpoint, state, settings)
        if progress is not None:
            per_iteration = (time.perf_counter() - begun) / (len(state.history) - done_before)
            progress(dict(row, eta=per_iteration * (config.iterations + 1 - len(state.history))))
    return FalsifyResult(state.best_u, state.best_hard, state.start_hard, state.history,
                         np.argsort(state.best_hard, kind="stable"), state.start_index, state.screen_hard)


def evaluate_points(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, config: FalsifyConfig,
                    sim: Optional[SimConfig] = None) -> np.ndarray:
    """The hard values of the scenarios at unit points ``u`` (K, n_draws) under ``sim`` (default the search's),
    e.g. Kvaerno5 or a finer fixed step to confirm what the search found."""
    return _evaluate(gains, dist, u, config, sim)[0]


def _evaluate(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, config: FalsifyConfig,
              sim: Optional[SimConfig] = None) -> tuple[np.ndarray, np.ndarray]:
    """``evaluate_points``'s hard values and whether every state stayed finite (``Metrics.finite``: False also
    where an adaptive solve did not finish within its step budget)."""
    sim = sim or config.sim
    scenarios = scenarios_from_unit(dist, np.asarray(u, np.float64), gains)
    res = simulate(gains, scenarios, sim, record=True)
    v = values(res.trajectory, res.metrics, jnp.asarray(scenarios.faults.onset), replace(config, sim=sim))
    return np.asarray(v.hard), np.asarray(res.metrics.finite)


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
    never to be reported as a real violation), "unconfirmed" (Kvaerno5 did not finish within its step budget
    where the fast path stayed finite: its value is NaN, and it is no violation), or "holds"."""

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
    fast, fast_finite = _evaluate(gains, dist, u, config)
    fine = evaluate_points(gains, dist, u, config, fine_sim)
    accurate, finished = _evaluate(gains, dist, u, config, accurate_sim)
    unconfirmed = fast_finite & ~finished
    accurate = np.where(unconfirmed, np.nan, accurate)
    margin = config.objective == "margin"
    verdict = ["unconfirmed" if x else "violation" if margin and a <= 0 else
               "numerical" if margin and min(f, g) <= 0 else "holds"
               for f, g, a, x in zip(fast, fine, accurate, unconfirmed)]
    return Confirmation(fast, fine, accurate, verdict)
