"""The work behind ``elppc simulate`` and ``elppc reproduce``: plain functions that simulate, write the outputs of a
run directory and return what the command line prints. No argument parsing here."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Optional, Sequence

import jax
import numpy as np

from elppc_jax import CONTROLLER_NAMES, PAPER_CASES, Execution, Gains, Scenario, SimConfig, SimResult, paper_case, \
    paper_gains, simulate, stack_scenarios
from elppc_jax.integrators.monitor import MONITOR, SolveStatus

from .config import Experiment
from .diagnostics import scenario_warnings, trust_flags
from .figures import write_case_figures
from .memory import check_simulation
from .plots import compared_errors_figure, compared_torques_figure, save_figure
from .outputs import derived_metrics, failure_warning, metrics_row, trajectory_arrays, write_atomic, write_metrics, \
    write_trajectories
from .progress import KVAERNO5_TIME_LIMIT_S, TimeLimitReached, duration
from .report import claim_rows, describe, render_report
from .step_check import compare, describe as describe_check
from .summaries import SimulationSummary
from .toml_dump import dump_experiment

Progress = Callable[[str], None]
DAY_S = 86400.0


class RunResult(NamedTuple):
    """Where a run wrote its files, the metrics per scenario, its warnings (one line each), and the gates its
    result failed (``GATES`` of the command: name -> one line saying why; ``--fail-on`` turns them into an exit
    status)."""

    out_dir: Path
    rows: dict[str, dict]
    warnings: list[str]
    files: list[Path]
    failed_gates: dict[str, str] = {}


GATES = {"tune": ("not-validated", "requirement"), "sweep": ("violation",), "falsify": ("violation",),
         "front": ("not-validated",)}
"""The result checks a command's ``--fail-on`` can name: not-validated (the accurate integrator did not validate
the tuned gains), requirement (a requirement fails its sign-off on the held-out set), violation (a sweep scenario
that left the envelope and was not shown to be numerical; a worst point that Kvaerno5 confirms)."""


class Simulated(NamedTuple):
    """A batched run: its result, its wall time (s, compilation included), and for an adaptive solve where the
    host's monitor says it got to (None for the fixed-step integrators)."""

    result: SimResult
    elapsed: float
    solve: Optional[SolveStatus]


def _solve_line(status: SolveStatus) -> str:
    """``t = 0.41 of 2 s (21 %), 1234 steps in 10 s, ETA 38 s at the recent rate``."""
    total = status.estimated_total_s
    eta = "no progress lately" if total is None else f"ETA {duration(total - status.solve_s)} at the recent rate"
    return (f"t = {status.t_reached:.4g} of {status.horizon:g} s ({100 * status.t_reached / status.horizon:.0f} %), "
            f"{status.steps} steps in {status.solve_s:.1f} s, {eta}")


def simulate_named(names: Sequence[str], gains: Gains, scenarios: Sequence[Scenario], sim: SimConfig,
                   progress: Progress, time_limit: float = KVAERNO5_TIME_LIMIT_S) -> Simulated:
    """One batched ``simulate`` call over ``scenarios`` (recording trajectories). A Kvaerno5 solve is monitored
    (``elppc_jax.integrators.monitor``): a progress line with its ETA every 10 s, stopped after ``time_limit``
    wall seconds of solving (inf: never); the caller decides what a stop means (``Simulated.solve.stopped``)."""
    adaptive = sim.integrator.adaptive
    devices = 1 if adaptive else len(jax.devices())      # a monitored solve runs on one device (ej.simulate)
    progress(f"simulating {', '.join(names)} ({len(names)} scenario(s) on {devices} device(s); "
             f"{describe(sim)}) ...")
    if adaptive:
        MONITOR.start(sim.horizon, time_limit, lambda status: progress(f"  kvaerno5: {_solve_line(status)}"))
    start = time.perf_counter()
    result = jax.block_until_ready(simulate(gains, stack_scenarios(list(scenarios)), sim,
                                            execution=Execution(monitor=adaptive)))
    elapsed = time.perf_counter() - start
    solve = MONITOR.status() if adaptive else None
    steps = "" if solve is None else f"; kvaerno5: {solve.steps} steps in {solve.solve_s:.1f} s of solving"
    progress(f"  {'stopped' if solve is not None and solve.stopped else 'done'} in {elapsed:.1f} s "
             f"(compilation included{steps})")
    return Simulated(result, elapsed, solve)


def solve_record(status: SolveStatus, sim: SimConfig) -> dict:
    """metrics.json's ``adaptive_solve``: how far the Kvaerno5 solve got (t_reached, metrics_until (the last
    output sample reached: the metrics cover [0, metrics_until]) and horizon in s, steps, solve_s and
    estimated_total_s in wall seconds, time_limit_s (None: none), stopped_by_time_limit)."""
    total = status.estimated_total_s
    return {"t_reached": status.t_reached, "metrics_until": last_sample(status, sim) if status.stopped else
            sim.horizon, "horizon": status.horizon, "steps": status.steps,
            "solve_s": status.solve_s, "estimated_total_s": total,
            "time_limit_s": status.limit_s if math.isfinite(status.limit_s) else None,
            "stopped_by_time_limit": status.stopped}


def last_sample(status: SolveStatus, sim: SimConfig) -> float:
    """The last output time (s) a stopped solve reached: its metrics cover [0, this]."""
    return sim.sample_interval * math.floor(status.t_reached / sim.sample_interval * (1 + 1e-12))


def stopped_message(status: SolveStatus, sim: SimConfig, metrics_path: Path) -> str:
    """The one-line message of a solve stopped at its time limit: how far it got, the estimated total, what was
    written and what to change."""
    total = status.estimated_total_s
    if total is None:
        estimate, rerun = "it made no progress lately, so the total cannot be estimated", "--time-limit inf"
    else:
        estimate = f"at the recent rate the whole horizon takes about {duration(total)}"
        rerun = f"--time-limit {math.ceil(1.2 * total)} (or inf)" if total < DAY_S else "--time-limit inf"
    return (f"kvaerno5 stopped at --time-limit {status.limit_s:g} s: it reached t = {status.t_reached:.4g} s of the "
            f"{status.horizon:g} s horizon in {status.steps} steps and {status.solve_s:.1f} s of solving "
            f"(compilation not counted); {estimate}; {metrics_path} holds the metrics of the output samples it "
            f"reached, [0, {last_sample(status, sim):g}] s (adaptive_solve says how far it got); rerun with "
            f"{rerun}, a shorter --horizon, or a fixed-step integrator (--integrator implicit-kick)")


def scenario_row(result: SimResult, index: int, scenario: Scenario) -> dict:
    """Metrics of scenario ``index`` plus the derived fault-window numbers (see ``tuning.outputs``)."""
    arrays = trajectory_arrays(result.trajectory, index)
    return {**metrics_row(result.metrics, index), **derived_metrics(arrays, float(scenario.faults.onset))}


def write_scenario(result: SimResult, index: int, exp: Experiment, out_dir: Path, label: str,
                   row: dict) -> list[Path]:
    """trajectories.npz, config.toml (the resolved inputs) and the figures of scenario ``index`` into out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    arrays = trajectory_arrays(result.trajectory, index)
    config_path = out_dir / "config.toml"
    write_atomic(config_path, dump_experiment(exp, f"Resolved inputs of {label} (rerun with "
                                                 f"`elppc simulate --config {config_path.name}`)."))
    files = [write_trajectories(out_dir / "trajectories.npz", arrays), config_path]
    return files + write_case_figures(arrays, out_dir, label, float(exp.scenario.faults.onset), row)


def _timed_figures(progress: Progress, write: Callable[[], list[Path]], warnings: list[str]) -> list[Path]:
    """Run ``write`` (trajectories, configs, figures; the metrics are already on disk): a failure there is a
    warning appended to ``warnings``, never the loss of the run."""
    progress("writing trajectories and figures ...")
    start = time.perf_counter()
    try:
        files = write()
    except Exception as err:   # matplotlib or numpy on extreme values: the metrics are written already
        warnings.append(failure_warning("writing trajectories and figures", err, "metrics.json"))
        return []
    progress(f"  done in {time.perf_counter() - start:.1f} s")
    return files


def check_steps(names: Sequence[str], gains: Gains, scenarios: Sequence[Scenario], sim: SimConfig,
                rows: dict[str, dict], result: SimResult, progress: Progress,
                max_memory: Optional[float] = None) -> tuple[dict[str, dict], list[str]]:
    """The step-halving check (``tuning.step_check``) of the scenarios whose rows ``rows`` (of the run ``result``
    under ``sim``) are flagged (``trust_flags``): one batched rerun at dt / 2 with the same integrator, its memory
    estimate checked as the main run's. Returns (the check's record per flagged scenario, warnings for a check
    that could not run); nothing for an adaptive integrator or when nothing is flagged."""
    flagged = [i for i, name in enumerate(names) if trust_flags(rows[name], sim)]
    integrator = sim.integrator.finer(2)
    if not flagged or integrator is None:
        return {}, []
    half = replace(sim, integrator=integrator)
    try:
        check_simulation(half, len(flagged), max_memory, "the step-halving check was skipped (--no-step-check "
                         "skips it)")
        run = simulate_named([f"{names[i]} (step-halving check)" for i in flagged], gains,
                             [scenarios[i] for i in flagged], half, progress)
    except ValueError as err:     # memory or validation (e.g. too many steps at dt / 2): the run at dt stands
        return {}, [f"warning: step-halving check at dt = {half.dt:g} s not run: {' '.join(str(err).split())}"]
    checks = {}
    for j, i in enumerate(flagged):
        name = names[i]
        half_row = scenario_row(run.result, j, scenarios[i])
        checks[name] = compare(rows[name], half_row, np.asarray(result.trajectory.t[i]),
                               np.asarray(result.trajectory.p[i]),
                               np.asarray(run.result.trajectory.p[j]), sim, half, trust_flags(half_row, half))
        progress(f"  step-halving check of {name}: {describe_check(checks[name], rows[name])}: "
                 f"{checks[name]['verdict']}")
    return checks, []


def checked_rows(names: Sequence[str], gains: Gains, scenarios: Sequence[Scenario], sim: SimConfig,
                 rows: dict[str, dict], result: SimResult, progress: Progress, metrics_path: Path, extra: dict,
                 max_memory: Optional[float] = None) -> tuple[dict[str, dict], list[str]]:
    """``check_steps``, with each record added to its row as ``step_halving`` and metrics.json (already written
    at ``metrics_path`` before the check, with ``extra``) rewritten with them."""
    checks, notes = check_steps(names, gains, scenarios, sim, rows, result, progress, max_memory)
    for name, check in checks.items():
        rows[name]["step_halving"] = check
    if checks:
        write_metrics(metrics_path, rows, sim, extra)
    return checks, notes


def run_simulate(exp: Experiment, name: str, out_dir: Path, progress: Progress = print, step_check: bool = True,
                 max_memory: Optional[float] = None, time_limit: float = KVAERNO5_TIME_LIMIT_S) -> RunResult:
    """Simulate one experiment; write trajectories.npz, metrics.json, config.toml and figures into out_dir. A
    flagged fixed-step run is checked at dt / 2 (``check_steps``, unless ``step_check`` is False; its record in
    metrics.json under ``scenarios.<name>.step_halving``). A Kvaerno5 solve stopped at ``time_limit`` seconds
    writes metrics.json (the metrics of [0, t reached], ``adaptive_solve``) and raises ``TimeLimitReached``."""
    run = simulate_named([name], exp.gains, [exp.scenario], exp.sim, progress, time_limit)
    rows = {name: scenario_row(run.result, 0, exp.scenario)}
    out_dir.mkdir(parents=True, exist_ok=True)
    extra = {"elapsed_s": run.elapsed}
    if run.solve is not None:
        extra["adaptive_solve"] = solve_record(run.solve, exp.sim)
    metrics_path = out_dir / "metrics.json"
    files = [write_metrics(metrics_path, rows, exp.sim, extra)]
    if run.solve is not None and run.solve.stopped:
        raise TimeLimitReached(stopped_message(run.solve, exp.sim, metrics_path))
    checks, warnings = checked_rows([name], exp.gains, [exp.scenario], exp.sim, rows, run.result, progress,
                                    metrics_path, extra, max_memory) if step_check else ({}, [])
    warnings = scenario_warnings(name, rows[name], exp.sim, checks.get(name)) + warnings
    files += _timed_figures(progress, lambda: write_scenario(run.result, 0, exp, out_dir, name, rows[name]),
                            warnings)
    files.append(write_summary(out_dir, simulation_summary(rows, exp.sim, checks, warnings)))
    return RunResult(out_dir, rows, warnings, files)


VERDICT_METRICS = ("finite", "violated", "margin", "violation_time", "settling_time_005")


def simulation_summary(rows: Mapping[str, Mapping[str, Any]], sim: SimConfig, checks: Mapping[str, Mapping],
                       warnings: Sequence[str], claims: Optional[list[dict]] = None) -> SimulationSummary:
    """The verdicts of simulated scenarios (``SimulationSummary``) from their metrics ``rows`` under ``sim`` and
    their step-halving records ``checks``."""
    return SimulationSummary(
        {name: {**{k: row[k] for k in VERDICT_METRICS}, "trust_flags": trust_flags(row, sim),
                "step_halving": checks[name]["verdict"] if name in checks else None} for name, row in rows.items()},
        list(warnings), claims)


def write_summary(out_dir: Path, summary: SimulationSummary) -> Path:
    return write_atomic(out_dir / "summary.json", json.dumps(summary.to_json(), indent=2, allow_nan=False) + "\n")


def _run_label(name: str, row: dict) -> str:
    """The controller's name, with the time it left the envelope if it did."""
    return name if row["violation_time"] is None else f"{name} (left the envelope at t = {row['violation_time']:.2f} s)"


def compare_controllers(cases: Sequence[str], scenarios: Sequence[Scenario], gains: Gains, sim: SimConfig,
                        paper: SimResult, out_dir: Path, progress: Progress) -> dict[str, dict[str, dict]]:
    """The comparison controllers (log-PPC, PD + gravity) on the same cases and gains as the paper's run
    ``paper``: rows[controller][case] of metrics, and per case figures of the errors and torques of all three in
    out_dir/comparison/. Returns the rows."""
    results = {"paper": paper}
    for name in CONTROLLER_NAMES[1:]:
        results[name] = simulate_named([f"{c} ({name})" for c in cases], gains, scenarios,
                                       replace(sim, controller=name), progress).result
    rows = {name: {c: scenario_row(res, i, scenarios[i]) for i, c in enumerate(cases)}
            for name, res in results.items()}
    folder = out_dir / "comparison"
    folder.mkdir(parents=True, exist_ok=True)
    for i, case in enumerate(cases):
        tr = {_run_label(name, rows[name][case]): trajectory_arrays(res.trajectory, i)
              for name, res in results.items()}
        first = next(iter(tr.values()))
        t, alpha, onset = first["t"], first["alpha"], float(scenarios[i].faults.onset)
        save_figure(compared_errors_figure(t, {n: a["pe"] for n, a in tr.items()}, alpha,
                                           f"{case}: tracking errors of the three controllers"),
                    folder / f"{case}_errors.png")
        save_figure(compared_torques_figure(t, {n: a["u"] for n, a in tr.items()}, onset,
                                            f"{case}: commanded torques of the three controllers"),
                    folder / f"{case}_torques.png")
    return rows


def run_reproduce(out_dir: Path, horizon: float = 20.0, progress: Progress = print,
                  cases: Sequence[str] = PAPER_CASES) -> RunResult:
    """The paper's cases with the paper's gains in one batch: per case a folder with trajectories, config and
    figures; metrics.json and report.md (metrics beside the paper's claims) at the top; the same cases under
    the log-PPC and PD controllers, compared in comparison/ and in the report. A flagged case is checked at
    dt / 2 (``check_steps``) like a simulate run."""
    sim = SimConfig(horizon=horizon)
    gains = paper_gains()
    scenarios = [paper_case(case) for case in cases]
    result, elapsed, _ = simulate_named(cases, gains, scenarios, sim, progress)
    rows = {case: scenario_row(result, i, scenarios[i]) for i, case in enumerate(cases)}
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [write_metrics(out_dir / "metrics.json", rows, sim, {"elapsed_s": elapsed})]
    checks, notes = checked_rows(cases, gains, scenarios, sim, rows, result, progress, files[0],
                                 {"elapsed_s": elapsed})
    warnings = [line for case in cases for line in scenario_warnings(case, rows[case], sim, checks.get(case))] + notes

    def write_all() -> list[Path]:
        return [path for i, case in enumerate(cases)
                for path in write_scenario(result, i, Experiment(gains, scenarios[i], sim), out_dir / case, case,
                                            rows[case])]

    files += _timed_figures(progress, write_all, warnings)
    comparison = compare_controllers(cases, scenarios, gains, sim, result, out_dir, progress)
    files.append(write_metrics(out_dir / "comparison" / "metrics.json",
                               {f"{case}/{name}": comparison[name][case] for name in comparison for case in cases},
                               sim, {}))
    figures = {case: [str(p.relative_to(out_dir)) for p in files if p.suffix == ".png" and p.parent.name == case]
               for case in cases}
    report = out_dir / "report.md"
    write_atomic(report, render_report(rows, sim, gains, elapsed, figures, warnings, comparison))
    summary = write_summary(out_dir, simulation_summary(rows, sim, checks, warnings, claim_rows(rows)))
    progress(f"wrote {report}, {summary.name}")
    return RunResult(out_dir, rows, warnings, files + [report, summary])

