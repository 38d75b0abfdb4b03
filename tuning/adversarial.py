"""Robust tuning (``elppc tune --adversarial K``, ``[tune.adversarial]``): tuning rounds alternated with a
worst-case search against the current gains, each adding the K worst scenarios found as constraint scenarios.

Round r: the falsifier (``tuning.falsify``; margin against the tuner's requirement envelope, the tuner's
integrator and horizon) searches the training distribution against the gains of round r - 1 (round 0: the initial
gains), the ``add`` worst points are appended to ``adversarial.npz``, and the tuner runs from the initial gains on
the training set with every point found so far as a constraint scenario (``tune(constraints=...)``): their
requirement margin is constrained like the training set's, but they do not enter the cost or the fuel budget,
which stay the training set's (as cost scenarios, the found points, near the envelope and torque-heavy, dominated
the mean and its fuel). Not from round r - 1's gains, so that every round starts from the same feasible point. After the
last round the falsifier searches once more against the tuned gains and its worst points are confirmed by
Kvaerno5: the report gives the worst requirement margin found against the initial and the tuned gains. Every stage
is checkpointed in the run folder (``round_<r>/``), so a resumed run continues with the points it had found.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from elppc_jax import Gains, Scenario, paper_case

from .falsify import FalsifyConfig, FalsifyResult, confirm, falsify
from .outputs import atomic_open
from .sampling import ScenarioDistribution, n_draws, scenarios_from_unit
from .tune import TuneResult, tune
from .tune_settings import AdversarialConfig, TuneConfig

Progress = Callable[[str], None]


def search_config(adversarial: AdversarialConfig, tune_config: TuneConfig) -> FalsifyConfig:
    """The falsifier of every round: the requirement margin (or the requirement metric ``objective``), on the
    tuner's simulation."""
    return FalsifyConfig(objective=adversarial.objective, envelope="requirement", starts=adversarial.starts,
                         iterations=adversarial.iterations, learning_rate=adversarial.learning_rate,
                         seed=adversarial.seed, top=adversarial.add, sim=tune_config.sim,
                         requirement=tune_config.objective)


def _load_points(path: Path, width: int) -> tuple[np.ndarray, list[dict]]:
    """The points found so far and one record per round that found them (empty if the file is missing)."""
    if not path.exists():
        return np.zeros((0, width)), []
    try:
        with np.load(path, allow_pickle=False) as data:
            points, rounds = np.array(data["points"]), json.loads(str(data["rounds"]))
    except Exception as err:   # any failure to read the file means it is damaged
        raise ValueError(f"{path}: cannot read the scenarios found so far ({type(err).__name__}); start afresh "
                         f"with another --out") from None
    if points.ndim != 2 or points.shape[1] != width or not isinstance(rounds, list):
        raise ValueError(f"{path}: the scenarios found so far do not match this run; start afresh with another --out")
    return points, rounds


def _save_points(path: Path, points: np.ndarray, rounds: list[dict]) -> None:
    with atomic_open(path, "wb") as fh:
        np.savez(fh, points=points, rounds=json.dumps(rounds))


def _searched(config: FalsifyConfig) -> str:
    return "requirement margin" if config.objective == "margin" else config.objective


def _search(gains: Gains, dist: ScenarioDistribution, config: FalsifyConfig, checkpoint: Path,
            progress: Progress, what: str) -> FalsifyResult:
    progress(f"searching the worst {_searched(config)} against {what}: {config.starts} starts x "
             f"{config.iterations} iterations ...")
    return falsify(gains, dist, config, lambda row: progress(
        f"  search {row['iteration']}/{config.iterations}: worst {row['best']:.4f}  ETA {row['eta']:.0f} s"),
        checkpoint)


def round_config(adversarial: AdversarialConfig, tune_config: TuneConfig) -> TuneConfig:
    """The tuning of every round: ``tune_config``, and for a requirement-metric objective that metric held no
    worse than the initial gains on each found scenario (``RequirementSettings.on_constraints``)."""
    if adversarial.objective == "margin":
        return tune_config
    obj = tune_config.objective
    return replace(tune_config, objective=replace(obj, requirements=replace(
        obj.requirements, on_constraints=(adversarial.objective,))))


def robust_tune(adversarial: AdversarialConfig, tune_config: TuneConfig, train: Scenario, base: Gains,
                dist: ScenarioDistribution, out_dir: Path, progress: Progress,
                on_iteration: Callable[[dict], None], trust_probe: Optional[Scenario] = None,
                rtol: float = 1e-6, atol: float = 1e-8) -> tuple[TuneResult, dict]:
    """The rounds (module docstring), each tuning from ``base``. Returns the last round's result (its history is every
    round's, the iterations numbered on) and the summary: per round the worst margin found and the iterations,
    the points' count, and the final search against the tuned gains with its Kvaerno5 confirmation."""
    search = search_config(adversarial, tune_config)
    tune_config = round_config(adversarial, tune_config)
    points_path = out_dir / "adversarial.npz"
    points, rounds = _load_points(points_path, n_draws(len(paper_case(dist.base_case).p0)))
    gains, history, result = base, [], None
    for r in range(adversarial.rounds):
        folder = out_dir / f"round_{r}"
        folder.mkdir(exist_ok=True)
        if len(rounds) <= r:
            found = _search(gains, dist, search, folder / "falsify.npz", progress,
                            "the initial gains" if r == 0 else f"round {r}'s tuned gains")
            picked = found.order[:adversarial.add]
            points = np.concatenate([points, found.u[picked]])
            rounds.append(dict(round=r, worst=float(found.hard[picked[0]]), added=len(picked),
                               margins=[float(x) for x in found.hard[picked]]))
            _save_points(points_path, points, rounds)
        progress(f"round {r + 1}/{adversarial.rounds}: worst {_searched(search)} found {rounds[r]['worst']:.4f}; "
                 f"tuning on {int(np.shape(train.p0)[0])} scenarios with the {sum(x['added'] for x in rounds[:r + 1])} "
                 f"found as constraints ...")
        known = points[:sum(record["added"] for record in rounds[:r + 1])]    # found by rounds 0..r only
        offset = len(history)
        result = tune(tune_config, train, base,
                      lambda row: on_iteration(dict(row, iteration=row["iteration"] + offset)),
                      folder / "checkpoint.npz", trust_probe, constraints=scenarios_from_unit(dist, known, base))
        history += [dict(row, iteration=row["iteration"] + offset) for row in result.history]
        rounds[r]["iterations"] = len(result.history)
        gains = result.gains
    final = _search(gains, dist, search, out_dir / "falsify_tuned.npz", progress, "the tuned gains")
    worst = final.u[final.order[:adversarial.add]]
    progress(f"confirming the {len(worst)} worst against the tuned gains with Kvaerno5 ...")
    checked = confirm(gains, dist, worst, search, rtol, atol)
    summary = dict(rounds=rounds, points=len(points), tuned_worst=float(final.hard[final.order[0]]),
                   tuned_accurate=[float(x) for x in checked.accurate], tuned_fast=[float(x) for x in checked.fast],
                   initial_worst=rounds[0]["worst"] if rounds else None)
    return result._replace(history=history), summary
