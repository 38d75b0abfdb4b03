"""The work behind ``elppc simulate`` and ``elppc reproduce``: plain functions that simulate, write the outputs of a
run directory and return what the command line prints. No argument parsing here."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import jax

from elppc_jax import PAPER_CASES, Gains, Kvaerno5, Sampled, Scenario, SimConfig, SimResult, paper_case, paper_gains, simulate, \
    stack_scenarios

from .config import Experiment
from .diagnostics import scenario_warnings
from .figures import write_case_figures
from .outputs import derived_metrics, failure_warning, metrics_row, trajectory_arrays, write_atomic, write_metrics, \
    write_trajectories
from .report import render_report
from .toml_dump import dump_experiment

Progress = Callable[[str], None]


class RunResult(NamedTuple):
    """Where a run wrote its files, the metrics per scenario, and its warnings (one line each)."""

    out_dir: Path
    rows: dict[str, dict]
    warnings: list[str]
    files: list[Path]


def describe(sim: SimConfig) -> str:
    """One line of settings for the progress output."""
    i = sim.integrator
    step = f"rtol = {i.rtol:g}" if isinstance(i, Kvaerno5) else f"dt = {sim.dt:g} s"
    model = f"sampled time model, Ts = {i.period:g} s" if isinstance(i, Sampled) else f"{sim.time_model} time model"
    return f"{'kvaerno5' if isinstance(i, Kvaerno5) else 'rk4'}, {step}, horizon {sim.horizon:g} s, {sim.dtype}, {model}"


def simulate_named(names: Sequence[str], gains: Gains, scenarios: Sequence[Scenario], sim: SimConfig,
                   progress: Progress) -> tuple[SimResult, float]:
    """One batched ``simulate`` call over ``scenarios`` (recording trajectories); returns it and its wall time."""
    progress(f"simulating {', '.join(names)} ({len(names)} scenario(s) on {len(jax.devices())} device(s); "
             f"{describe(sim)}) ...")
    start = time.perf_counter()
    result = jax.block_until_ready(simulate(gains, stack_scenarios(list(scenarios)), sim))
    elapsed = time.perf_counter() - start
    progress(f"  done in {elapsed:.1f} s (compilation included)")
    return result, elapsed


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


def run_simulate(exp: Experiment, name: str, out_dir: Path, progress: Progress = print) -> RunResult:
    """Simulate one experiment; write trajectories.npz, metrics.json, config.toml and figures into out_dir."""
    result, elapsed = simulate_named([name], exp.gains, [exp.scenario], exp.sim, progress)
    rows = {name: scenario_row(result, 0, exp.scenario)}
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [write_metrics(out_dir / "metrics.json", rows, exp.sim, {"elapsed_s": elapsed})]
    warnings = scenario_warnings(name, rows[name], exp.sim)
    files += _timed_figures(progress, lambda: write_scenario(result, 0, exp, out_dir, name, rows[name]), warnings)
    return RunResult(out_dir, rows, warnings, files)


def _run_label(name: str, row: dict) -> str:
    """The controller's name, with the time it left the envelope if it did."""
    return name if row["violation_time"] is None else f"{name} (left the envelope at t = {row['violation_time']:.2f} s)"


def compare_controllers(cases: Sequence[str], scenarios: Sequence[Scenario], gains: Gains, sim: SimConfig,
                        paper: SimResult, out_dir: Path, progress: Progress) -> dict[str, dict[str, dict]]:
    """The comparison controllers (log-PPC, PD + gravity) on the same cases and gains as the paper's run
    ``paper``: rows[controller][case] of metrics, and per case figures of the errors and torques of all three in
    out_dir/comparison/. Returns the rows."""
    from dataclasses import replace

    from elppc_jax import CONTROLLER_NAMES
    from elppc_jax.plots import compared_errors_figure, compared_torques_figure, save_figure

    results = {"paper": paper}
    for name in CONTROLLER_NAMES[1:]:
        results[name], _ = simulate_named([f"{c} ({name})" for c in cases], gains, scenarios,
                                          replace(sim, controller=name), progress)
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
    the log-PPC and PD controllers, compared in comparison/ and in the report."""
    sim = SimConfig(horizon=horizon)
    gains = paper_gains()
    scenarios = [paper_case(case) for case in cases]
    result, elapsed = simulate_named(cases, gains, scenarios, sim, progress)
    rows = {case: scenario_row(result, i, scenarios[i]) for i, case in enumerate(cases)}
    warnings = [line for case in cases for line in scenario_warnings(case, rows[case], sim)]

    def write_all() -> list[Path]:
        return [path for i, case in enumerate(cases)
                for path in write_scenario(result, i, Experiment(gains, scenarios[i], sim), out_dir / case, case,
                                            rows[case])]

    out_dir.mkdir(parents=True, exist_ok=True)
    files = [write_metrics(out_dir / "metrics.json", rows, sim, {"elapsed_s": elapsed})]
    files += _timed_figures(progress, write_all, warnings)
    comparison = compare_controllers(cases, scenarios, gains, sim, result, out_dir, progress)
    files.append(write_metrics(out_dir / "comparison" / "metrics.json",
                               {f"{case}/{name}": comparison[name][case] for name in comparison for case in cases},
                               sim, {}))
    figures = {case: [str(p.relative_to(out_dir)) for p in files if p.suffix == ".png" and p.parent.name == case]
               for case in cases}
    report = out_dir / "report.md"
    write_atomic(report, render_report(rows, sim, gains, elapsed, figures, warnings, comparison))
    progress(f"wrote {report}")
    return RunResult(out_dir, rows, warnings, files + [report])

