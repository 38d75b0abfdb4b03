"""``elppc front``: what less tracking error costs in fuel. The tuning of ``elppc tune`` (its [tune] settings)
repeated for a series of fuel budgets b_1 < b_2 < ... (the training set's mean fuel at most b_k times the initial
gains'), each tuned from the previous budget's gains (the first from the initial gains, the paper's) and each
signed off on the same held-out set, paired against the initial gains, with 95 % intervals and the Kvaerno5
check, as ``elppc tune`` does.

A point is an epsilon-constraint problem: the budget replaces fuel's weight in the cost (``w_fuel`` = 0) and the
fuel requirement; the other requirements and the cost's other terms are the [tune] settings'. The budgets are at
least 1 and increasing: the tuner rejects a step over the budget, so each start must lie within its budget (the
initial gains' fuel ratio is 1, each point's is at most its own budget, which is below the next one).

Run folder: ``point_<k>/`` a complete tuning run per budget (report.md, summary.json, gains.toml, history,
checkpoint; an interrupted point resumes from its checkpoint, a finished one is read back), and at the top
``gains_<k>.toml``, ``front.csv`` (``FRONT_COLUMNS``), ``front.json`` and ``front.png``."""

from __future__ import annotations

import csv
import io
import json
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from elppc_jax import Gains

from .config import load_gains
from .outputs import failure_warning, write_atomic
from .plots import front_figure, save_figure
from .summaries import FrontSummary, TuneSummary
from .tune_run import run_tune
from .tune_settings import TuneRunConfig

Progress = Callable[[str], None]

DEFAULT_BUDGETS = (1.0, 1.02, 1.05, 1.1, 1.2, 1.35, 1.5)
"""The default fuel budgets, relative to the initial gains' mean fuel on the training set."""
DEFAULT_ITERATIONS = 10
"""Tuning iterations of every budget after the first (which runs tune.iterations): it starts from its neighbour's
gains, already near its own optimum."""

FRONT_COLUMNS = ("point", "budget", "status", "iterations", "ise_change", "ise_low", "ise_high", "fuel_change",
                 "fuel_low", "fuel_high", "peak_torque_mean_change", "violations", "violation_bound", "validated",
                 "requirements_passed", "requirements_failed", "gains")
"""front.csv: per point its budget, the tuning's status and iterations, the held-out changes of mean ISE and mean
fuel (relative: -0.3 is -30 %) with their 95 % intervals, that of the mean peak torque (None without that
requirement row), violations and the rate's bound, validated, the requirements passed and failed, its gains
file."""


def check_budgets(budgets: Sequence[float]) -> tuple[float, ...]:
    """The budgets as a tuple, or a ValueError naming the value and the allowed range."""
    budgets = tuple(float(b) for b in budgets)
    if len(budgets) < 2:
        raise ValueError(f"front.budgets = {list(budgets)}: allowed are at least two budgets")
    for previous, b in zip((0.0,) + budgets, budgets):
        if not (1.0 <= b < float("inf")) or b <= previous:
            raise ValueError(f"front.budgets = {list(budgets)}: allowed are finite budgets >= 1, increasing (each "
                             f"start must lie within its budget: the initial gains' fuel ratio is 1); got {b:g}")
    return budgets


def point_settings(run: TuneRunConfig, budget: float, iterations: int) -> TuneRunConfig:
    """The tuning of one point: ``run`` with the fuel budget ``budget``, no fuel weight and no fuel requirement
    (the budget replaces them), ``iterations`` iterations."""
    objective = run.tune.objective
    requirements = objective.requirements
    kept = tuple(r for r in requirements.requirements if r.metric != "fuel")
    objective = replace(objective, fuel_cap=budget, w_fuel=0.0,
                        requirements=replace(requirements, requirements=kept))
    return replace(run, tune=replace(run.tune, objective=objective, iterations=iterations))


def _row(k: int, budget: float, summary: TuneSummary) -> dict[str, Any]:
    h = summary.heldout
    peak = next((r for r in summary.requirements if r["name"] == "peak_torque mean"), None)
    change = (peak["tuned"] / peak["initial"] - 1) if peak and peak.get("initial") else None
    return dict(point=k, budget=budget, status=summary.status, iterations=summary.iterations,
                ise_change=h["ise_change"], ise_low=h["ise_change_ci"][0], ise_high=h["ise_change_ci"][1],
                fuel_change=h["fuel_change"], fuel_low=h["fuel_change_ci"][0], fuel_high=h["fuel_change_ci"][1],
                peak_torque_mean_change=change, violations=h["violations"], violation_bound=h["violation_bound"],
                validated=summary.validated, requirements_passed=len(summary.requirements)
                - len(summary.failed_requirements), requirements_failed=" ".join(
                    name.replace(" ", "_") for name in summary.failed_requirements), gains=f"gains_{k}.toml")


def _prefixed(progress: Progress, prefix: str) -> Progress:
    return lambda line: progress(prefix + line)


def _finished(folder: Path) -> Optional[TuneSummary]:
    """The summary of a point whose run wrote all of it (summary.json and report.md; None otherwise)."""
    if not ((folder / "summary.json").exists() and (folder / "report.md").exists()
            and (folder / "gains.toml").exists()):
        return None
    return TuneSummary(**json.loads((folder / "summary.json").read_text()))


def run_front(run: TuneRunConfig, budgets: Sequence[float], out_dir: Path, progress: Progress = print,
              iterations: int = DEFAULT_ITERATIONS) -> FrontSummary:
    """Tune every budget in turn (module docstring), each from the previous point's gains; write the front's
    files into ``out_dir`` and return its rows. A point already finished in ``out_dir`` is read back, an
    interrupted one resumed from its checkpoint."""
    budgets = check_budgets(budgets)
    if run.adversarial.rounds:
        raise ValueError("front: robust tuning (tune.adversarial.rounds) is not supported per point; set it to 0")
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    start_gains: Optional[Gains] = None
    for k, budget in enumerate(budgets, start=1):
        folder = out_dir / f"point_{k}"
        summary = _finished(folder)
        if summary is None:
            progress(f"point {k} of {len(budgets)}: fuel budget {budget:g} x the initial gains'"
                     + ("" if start_gains is None else f", from point {k - 1}'s gains"))
            settings = point_settings(run, budget, run.tune.iterations if k == 1 else iterations)
            summary = run_tune(settings, folder, _prefixed(progress, f"  [{k}] "), start_gains)
        else:
            progress(f"point {k} of {len(budgets)}: finished before, read from {folder}")
        shutil.copyfile(folder / "gains.toml", out_dir / f"gains_{k}.toml")
        start_gains = load_gains(folder / "gains.toml")
        rows.append(_row(k, budget, summary))
        progress(f"point {k}: held-out ISE {100 * rows[-1]['ise_change']:+.1f} %, fuel "
                 f"{100 * rows[-1]['fuel_change']:+.1f} %, {'validated' if summary.validated else 'NOT validated'}")
    front = FrontSummary(rows)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=FRONT_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(out_dir / "front.csv", text.getvalue())
    write_atomic(out_dir / "front.json", json.dumps(front.to_json(), indent=2))
    try:
        def columns(*names: str) -> np.ndarray:
            return np.array([[r[n] for n in names] for r in rows], float)

        save_figure(front_figure(columns("fuel_change")[:, 0], columns("fuel_low", "fuel_high"),
                                 columns("ise_change")[:, 0], columns("ise_low", "ise_high"),
                                 [f"b = {r['budget']:g}" for r in rows],
                                 [r["validated"] for r in rows],
                                 f"ISE against fuel, {rows[0]['budget']:g} to {rows[-1]['budget']:g} x the initial "
                                 "gains' fuel (held-out set)"), out_dir / "front.png")
    except Exception as err:   # noqa: BLE001 - the front's rows are written already
        progress(failure_warning("front.png", err, "front.csv"))
    progress(f"wrote {out_dir}/front.csv, front.json, front.png, gains_<k>.toml ({front.validated} of {len(rows)} "
             "points validated)")
    return front
