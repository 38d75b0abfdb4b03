"""A worst-case search in a run folder, behind ``elppc falsify``: the search (``tuning.falsify.falsify``,
checkpointed after every iteration), the onset refinement and confirmation of its worst points, the random
sample with the same budget, and the outputs.

Stages and the files they leave (each written atomically; a resumed run redoes only what is missing):

- search: ``checkpoint.npz`` after every iteration, ``history.csv`` at its end;
- worst points: ``worst.json`` (the ``top`` worst starts after the onset grid, their values with the search's
  integrator, at dt/5 and with Kvaerno5, the verdict, the time and joint of the closest approach);
- random comparison: ``random.json`` after every chunk (the measured gradient cost, the budget in scenarios, how
  many are done and the worst found);
- outputs: ``worst_<k>.toml`` (a config that ``elppc simulate --config`` reruns exactly), ``worst_<k>.png``
  (errors against the envelope and torques), ``summary.json`` and ``report.md``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from elppc_jax import Gains, SimConfig, paper_case, simulate

from .falsify import FalsifyConfig, FalsifyResult, confirm, evaluate_points, falsify, \
    refine_onset, screen_size, start_state
from .falsify_config import FalsifyRunConfig
from .objective import requirement_bound
from .outputs import write_atomic
from .progress import duration, progress_bar
from .report import accurate_text, describe, falsify_report, screen_words
from .sampling import ScenarioDistribution, scenarios_from_unit, unit_draws
from .summaries import FalsifySummary
from .worst_cases import write_worst

Progress = Callable[[str], None]
HISTORY_COLUMNS = ("iteration", "best", "mean_soft", "soft_gap", "sharpness", "improved", "restarts", "seconds")


def _read_json(path: Path) -> Optional[dict]:
    """A stage file's contents, or None if it is missing or damaged (the stage is then done again)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _history_csv(history: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, HISTORY_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    return buf.getvalue()


def _closest_approach(gains: Gains, dist: ScenarioDistribution, u: np.ndarray, sim: SimConfig) -> list[dict]:
    """Per point: the time and joint where 1 - |p_e| / alpha is smallest, on every integration node."""
    every_node = replace(sim, sample_interval=sim.dt)
    tr = simulate(gains, scenarios_from_unit(dist, u, gains), every_node, record=True).trajectory
    g = 1 - np.abs(np.asarray(tr.pe)) / np.asarray(tr.alpha)
    g = np.where(np.isfinite(g), g, np.inf)
    out = []
    for k in range(len(u)):
        node, joint = np.unravel_index(np.argmin(g[k]), g[k].shape)
        out.append({"time": float(np.asarray(tr.t)[k, node]), "joint": int(joint) + 1})
    return out


def _worst_points(run: FalsifyRunConfig, gains: Gains, result: FalsifyResult, progress: Progress) -> dict:
    """The ``top`` worst starts after the onset grid, confirmed at dt/5 and by Kvaerno5 (``worst.json``)."""
    search, dist = run.search, run.distribution
    picked = result.order[:search.top]
    if not len(picked):
        return {"points": []}
    progress(f"refining the onset of the {len(picked)} worst point(s) ({search.onset_points}-value grid) ...")
    u, refined = refine_onset(gains, dist, result.u[picked], search, points=search.onset_points)
    progress(f"confirming them at dt/5 and with Kvaerno5 (rtol {run.accurate_rtol:g}) ...")
    t0 = time.perf_counter()
    checked = confirm(gains, dist, u, search, run.accurate_rtol, run.accurate_atol)
    progress(f"  confirmed in {duration(time.perf_counter() - t0)}")
    approach = _closest_approach(gains, dist, u, search.sim)
    points = [dict(start=int(s), u=u[i].tolist(), search=float(result.hard[s]), refined=float(refined[i]),
                   fast=float(checked.fast[i]), fine=float(checked.fine[i]),
                   accurate=float(checked.accurate[i]) if np.isfinite(checked.accurate[i]) else None,
                   verdict=checked.verdict[i], **approach[i]) for i, s in enumerate(picked)]
    return {"points": sorted(points, key=lambda p: p["fast"])}      # worst first, after the onset grid


def gradient_cost(history: list[dict], forward_seconds: float) -> float:
    """The measured cost of one search iteration in forward runs: the median seconds of the iterations after the
    first (which compiles) over ``forward_seconds``, the seconds of a forward run of as many scenarios; at
    least 1."""
    seconds = [row["seconds"] for row in history[1:]] or [row["seconds"] for row in history]
    return max(1.0, float(np.median(seconds)) / forward_seconds)


def _count(state: dict, values: np.ndarray) -> None:
    """Add the values of the next ``len(values)`` scenarios of the random sample to its record."""
    if len(values) and np.min(values) < state["best"]:
        state.update(best=float(np.min(values)), best_index=state["done"] + int(np.argmin(values)))
    state["done"] += len(values)


def search_budget(config: FalsifyConfig, cost: float) -> int:
    """The search's budget in forward runs of a scenario: its screen, (1 + iterations) x starts gradient
    evaluations at ``cost`` forward runs each, and the onset grid of its ``top`` worst points (``onset_points``
    + 1 forward runs each, ``falsify.refine_onset``)."""
    grid = min(config.top, config.starts) * (config.onset_points + 1)
    return int(math.floor(screen_size(config) + config.starts * (1 + config.iterations) * cost)) + grid


def _random_comparison(run: FalsifyRunConfig, gains: Gains, result: FalsifyResult, out_dir: Path,
                       progress: Progress) -> dict:
    """A random sample of the distribution with the search's budget (``search_budget``): the stream's scenarios
    0..budget - 1, of which the screen's (or, without a screen, the starts') are the search's own. Written to
    ``random.json`` after every chunk; a resumed run continues from it."""
    search, dist = run.search, run.distribution
    n = len(paper_case(dist.base_case).p0)
    path = out_dir / "random.json"
    state = _read_json(path) or {}
    chunk = run.chunk

    def evaluate(first: int) -> np.ndarray:
        return evaluate_points(gains, dist, unit_draws(search.seed, range(first, first + chunk), n), search)

    own = result.screen_hard if len(result.screen_hard) else result.start_hard
    first = len(own)
    if "budget" not in state:          # measure the forward cost: one chunk compiles, the next is timed
        evaluate(first)
        t0 = time.perf_counter()
        values = evaluate(first)
        per_scenario = (time.perf_counter() - t0) / chunk
        cost = gradient_cost(result.history, per_scenario * search.starts)
        budget = search_budget(search, cost)
        state = dict(cost=cost, budget=budget, done=first, best=float(np.min(own)), best_index=int(np.argmin(own)))
        _count(state, values[:max(0, budget - first)])            # the timed chunk counts
        write_atomic(path, json.dumps(state))
    begun, counted, shown = time.perf_counter(), 0, -math.inf
    while state["done"] < state["budget"]:
        values = evaluate(state["done"])[:state["budget"] - state["done"]]
        _count(state, values)
        counted += len(values)
        write_atomic(path, json.dumps(state))
        if time.perf_counter() - shown > 10 or state["done"] >= state["budget"]:     # a line every 10 s
            shown = time.perf_counter()
            progress("random comparison " + progress_bar(state["done"], state["budget"], shown - begun,
                                                         counted=counted))
    return state


def _write_worst(run: FalsifyRunConfig, gains: Gains, points: list[dict], out_dir: Path, label: str) -> None:
    """``worst_<k>.toml`` and ``worst_<k>.png`` of every confirmed point (k = 1 the worst; ``tuning.worst_cases``);
    with ``envelope = "requirement"`` the figure draws the requirement bound the margin was measured against."""
    search, dist = run.search, run.distribution
    if not points:
        return
    u = np.asarray([p["u"] for p in points])
    scenarios = scenarios_from_unit(dist, u, gains)
    res = simulate(gains, scenarios, search.sim, record=True)
    requirement = search.envelope == "requirement"
    bounds = np.asarray(requirement_bound(res.trajectory, search.requirement)) if requirement else None
    for k, point in enumerate(points, start=1):
        header = (f"Worst scenario {k} found by elppc falsify against {label} ({search.objective}, "
                  f"{search.envelope} envelope): value {point['fast']:.6g} with the search's integrator, "
                  f"{accurate_text(point, '.6g')} with Kvaerno5 ({point['verdict']}).")
        title = (f"worst {k}: {search.objective} {point['fast']:.4g} (Kvaerno5 {accurate_text(point, '.4g')}, "
                 f"{point['verdict']}); closest at t = {point['time']:.3g} s, joint {point['joint']}")
        write_worst(out_dir, k, gains, scenarios, search.sim, res, k - 1, header, title,
                    band=None if bounds is None else bounds[k - 1],
                    band_label=r"requirement $\pm(1 - m)\,\alpha_{req}$" if requirement else r"envelope $\pm\alpha$")


def run_falsify(run: FalsifyRunConfig, gains: Gains, label: str, out_dir: Path,
                progress: Progress = print) -> FalsifySummary:
    """The whole run in ``out_dir`` (module docstring); a run whose files are there continues from them. Returns
    the results (``summary.json``): the search's and the random sample's worst values and the confirmed worst
    points."""
    search = run.search
    begun = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    steps = search.sim.n_steps

    def report_iteration(row: dict) -> None:
        progress(f"iteration {row['iteration']:3d}/{search.iterations}  worst {row['best']:.6g}  improved "
                 f"{row['improved']:4d}  {row['seconds']:.1f} s  ETA {duration(row['eta'])}")

    start_state(gains, run.distribution, search, out_dir / "checkpoint.npz")    # a damaged one: refused here
    progress(f"search: {search.starts} starts{screen_words(search)} x {search.iterations} iterations, "
             f"{describe(search.sim)} "
             f"({search.starts * steps:,} scenario-steps per iteration)")
    result = falsify(gains, run.distribution, search, report_iteration, out_dir / "checkpoint.npz")
    write_atomic(out_dir / "history.csv", _history_csv(result.history))
    worst = _read_json(out_dir / "worst.json")
    if worst is None or len(worst.get("points", ())) != min(search.top, search.starts):
        worst = _worst_points(run, gains, result, progress)
        write_atomic(out_dir / "worst.json", json.dumps(worst))
    random = _random_comparison(run, gains, result, out_dir, progress) if run.compare_random else None
    _write_worst(run, gains, worst["points"], out_dir, label)
    seconds = time.perf_counter() - begun
    results = FalsifySummary(objective=search.objective, envelope=search.envelope, label=label,
                             start_worst=float(np.min(result.start_hard)), search_worst=float(np.min(result.hard)),
                             worst=min([float(np.min(result.hard))] + [p["fast"] for p in worst["points"]]),
                             random=random, points=worst["points"],
                             violations=sum(p["verdict"] == "violation" for p in worst["points"]))
    write_atomic(out_dir / "summary.json", json.dumps(results.to_json(), indent=2))
    write_atomic(out_dir / "report.md", falsify_report(run, label, gains, result, worst, random, seconds))
    return results
