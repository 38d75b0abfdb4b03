"""What each ``elppc`` command does with its inputs and its run folder, behind the thin CLI: load the configs,
start a run or resume the one in the folder (refusing a folder that holds another run), call the run function,
and return a ``RunResult`` (the folder and the warnings to print)."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

from elppc_jax import PAPER_CASES, SimConfig, paper_gains
from elppc_jax.validation import validate_config

from .compare import Candidate, candidate_gains_toml, check_candidates, sweep_candidates
from .config import experiment_from_dict, load_config, load_gains, read_toml, validate_experiment
from .diagnostics import friction_warnings
from .falsify_config import falsify_run_from_table
from .falsify_run import run_falsify
from .front import DEFAULT_BUDGETS, DEFAULT_ITERATIONS, check_budgets, run_front
from .hosts import is_writer
from .memory import check_simulation, check_sweep, check_tune
from .outputs import previous_generation, usable_generation, write_atomic
from .progress import KVAERNO5_TIME_LIMIT_S
from .rundir import RunFolder, run_folder
from .runs import RunResult, run_reproduce, run_simulate
from .schema import shown
from .summaries import SweepSummary
from .sweep import sweep, sweep_config_from_table
from .toml_dump import gains_toml
from .tune import load_checkpoint
from .tune_config import tune_run_from_table
from .tune_run import check_start, run_tune

Progress = Callable[[str], None]
DEFAULT_FOLDERS = {"tune": Path("runs/tune"), "sweep": Path("runs/sweep"), "falsify": Path("runs/falsify"),
                   "front": Path("runs/front")}
"""The run folder of a resumable command without --out."""
RESUME_MAY_CHANGE = ("iterations",)
"""The flags a resumed tuning run may change: more iterations continue the same run."""


def simulate_command(case: Optional[str], config: Optional[Path], gains: Optional[Path],
                     overrides: Mapping[str, object], out: Optional[Path], progress: Progress,
                     max_memory: Optional[float] = None, step_check: bool = True,
                     time_limit: float = KVAERNO5_TIME_LIMIT_S) -> RunResult:
    """``elppc simulate``: a built-in case or a config file, optionally with a gains file on top; the inputs,
    ``time_limit`` (wall seconds of a Kvaerno5 solve, > 0; inf: none) and the memory estimate are checked before
    the run folder is taken (``tuning.rundir``). ``step_check``: check a flagged fixed-step run at dt / 2
    (``tuning.runs.check_steps``)."""

    if not time_limit > 0:
        raise ValueError(f"--time-limit = {time_limit:g}: allowed range is > 0 seconds (inf: no limit)")

    if case:
        name, exp = case, experiment_from_dict({"case": case}, f"case {case}", overrides)
    else:
        name, exp = config.stem, load_config(config, overrides)
    if gains:
        exp = validate_experiment(exp._replace(gains=load_gains(gains, exp.gains)))
    check_simulation(exp.sim, 1, max_memory)
    out_dir = out or Path("runs") / f"simulate-{name}"
    with run_folder(out_dir, "--out", "elppc simulate") as folder:
        folder.begin(replace_previous=True)
        result = run_simulate(exp, name, out_dir, progress, step_check, max_memory, time_limit)
    return result._replace(warnings=friction_warnings(exp.scenario) + result.warnings)


def reproduce_command(out: Path, horizon: float, progress: Progress) -> RunResult:
    """``elppc reproduce`` into the locked run folder ``out``."""
    check_simulation(SimConfig(horizon=horizon), 3 * len(PAPER_CASES), None)
    with run_folder(out, "--out", "elppc reproduce") as folder:
        folder.begin(replace_previous=True)
        return run_reproduce(out, horizon, progress)


def _command_table(path: Optional[Path], command: str) -> dict:
    """The [command] table of a config file (empty without a file); other top-level keys are errors."""

    data = read_toml(path) if path else {}
    unknown = [k for k in data if k != command]
    if unknown:
        raise ValueError(f"{path}: unknown top-level key {unknown[0]!r} for elppc {command} (expected [{command}])")
    table = data.get(command, {})
    if not isinstance(table, Mapping):
        raise ValueError(f"{path}: {command} = {shown(table)}: expected a table [{command}]")
    return dict(table)


def _saved_table(path: Path, keys: Sequence[str] = ()) -> dict:
    """A run folder's saved settings (a JSON object with ``keys``); a damaged file is an error naming it."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read the run's saved settings ({err}); start afresh with another "
                         f"--out") from None
    missing = [k for k in keys if k not in saved] if isinstance(saved, dict) else ["(a JSON object)"]
    if missing:
        raise ValueError(f"{path}: the run's saved settings lack {missing[0]}; start afresh with another --out")
    return saved


def _refuse_changed_flags(flags: Mapping[str, object], saved: Mapping[str, object], what: str,
                          may_change: Sequence[str] = ()) -> None:
    """ValueError naming the first flag given (not None) with a resume whose value differs from the run's saved
    setting (``may_change``: flags that may): a resumed ``what`` keeps its settings."""
    changed = [k for k, v in flags.items() if v is not None and k not in may_change and saved.get(k) != v]
    if changed:
        name = changed[0]
        value = repr(saved[name]) if name in saved else "its default"
        allowed = f" (only {', '.join('--' + k.replace('_', '-') for k in may_change)} may change)" if may_change \
            else ""
        raise ValueError(f"--resume: --{name.replace('_', '-')} differs from the run's {name} = {value}; a resumed "
                         f"{what} keeps its settings{allowed}")


def _resume_folder(resume: Path, out: Optional[Path]) -> None:
    """ValueError unless ``resume`` is a folder and ``out`` (given) names the same folder: a run is resumed where
    it is, never copied into another one (``tuning.rundir`` checks that it holds a run of the command)."""
    if out is not None and out.resolve() != resume.resolve():
        raise ValueError(f"--resume = {resume} and --out = {out} name different folders; a run resumes in its own "
                         f"folder: give --resume alone")
    if not resume.is_dir():
        raise ValueError(f"--resume = {resume}: not a folder; name the run folder to resume")


def _run_folder_of(resume: Optional[Path], out: Optional[Path], command: str) -> tuple[Path, str]:
    """(the run folder, the flag that named it): ``resume`` (checked by ``_resume_folder``) or ``out``, default
    the command's ``DEFAULT_FOLDERS`` entry."""
    if resume is not None:
        _resume_folder(resume, out)
        return resume, "--resume"
    return out or DEFAULT_FOLDERS[command], "--out"


def _verified_checkpoint(folder: Path, progress: Progress) -> None:
    """Make ``folder/checkpoint.npz`` loadable for the resume: if it is damaged (or missing) and the previous
    generation (``checkpoint.prev.npz``, see ``tuning.outputs.PREVIOUS_GENERATION``) loads, that one is copied
    over it and a line says so; if neither loads, a ValueError names the files and how to start afresh."""


    def load(path: Path) -> None:
        saved = load_checkpoint(path)
        if not isinstance(saved.get("iteration"), int) or not isinstance(saved.get("history"), list):
            raise ValueError("no iteration count or history in it")

    ckpt = folder / "checkpoint.npz"
    if not ckpt.exists() and not previous_generation(ckpt).exists():
        progress(f"{folder}: no checkpoint yet (the run ended before its first iteration); starting afresh")
        return
    try:
        usable, damage = usable_generation(ckpt, load)
    except ValueError as err:
        raise ValueError(f"{err} (or delete {folder})") from None
    if damage is not None:
        tmp = ckpt.with_name(ckpt.name + ".tmp")
        shutil.copyfile(usable, tmp)
        os.replace(tmp, ckpt)
        progress(f"{ckpt}: damaged ({damage}); resuming from the previous checkpoint {usable.name} (the last "
                 f"iteration is computed again)")


def tune_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path],
                 flags: Mapping[str, object], progress: Progress, max_memory: Optional[float] = None) -> RunResult:
    """``elppc tune``: a new run in ``out`` (default runs/tune) from the [tune] table of ``config``, or the run in
    ``resume`` continued from its checkpoint (verified; a damaged one falls back to the previous generation)
    with its saved settings. The run folder is locked for the run."""

    if resume is not None:
        _resume_folder(resume, out)
        out_dir, flag = resume, "--resume"
    else:
        table, out_dir, flag = _command_table(config, "tune"), out or DEFAULT_FOLDERS["tune"], "--out"
    with run_folder(out_dir, flag, "elppc tune", resume=resume is not None) as folder:
        if resume is not None:
            folder.verify_settings()
            table = _saved_table(resume / "tune_table.json")
            _refuse_changed_flags(flags, table, "tuning run", RESUME_MAY_CHANGE)
        elif folder.begun:
            raise ValueError(f"--out = {out_dir}: holds a run already; use --resume {out_dir} or another --out")
        flags = dict(flags)
        add = flags.pop("adversarial", None)
        if add is not None:
            given = table.get("adversarial", {})
            given = given if isinstance(given, dict) else {}
            table = {**table, "adversarial": {**given, "add": add, "rounds": given.get("rounds") or 2}}
        run = tune_run_from_table(table, flags)
        check_tune(run, max_memory)
        check_start(run)
        given = {k: v for k, v in flags.items() if v is not None}
        if resume is None or any(table.get(k) != v for k, v in given.items()):    # new, or more iterations
            table = {**table, **given}
            write_atomic(out_dir / "tune_table.json", json.dumps(table))
            folder.begin(["tune_table.json"])
        if resume is not None and not run.adversarial.rounds:    # robust runs keep a checkpoint per round/
            _verified_checkpoint(resume, progress)
        summary = run_tune(run, out_dir, progress)
    warnings = [] if summary.validated else [f"warning: tuned gains not validated by the accurate integrator "
                                             f"(accurate check: {summary.accurate_check})"]
    failed = summary.failed_requirements
    if failed:
        warnings.append(f"warning: {len(failed)} requirements not met on the held-out set ({', '.join(failed)}); "
                        "see the sign-off table in report.md")
    gates = {"not-validated": f"accurate check: {summary.accurate_check}"} if not summary.validated else {}
    if failed:
        gates["requirement"] = f"{len(failed)} of {len(summary.requirements)} requirements fail"
    return RunResult(out_dir, {}, warnings, [], gates)


def front_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path],
                  flags: Mapping[str, object], progress: Progress, max_memory: Optional[float] = None) -> RunResult:
    """``elppc front``: a new front in ``out`` (default runs/front) from the [tune] table of ``config`` with the
    flags' ``budgets`` and ``iterations`` (defaults ``front.DEFAULT_BUDGETS`` and ``DEFAULT_ITERATIONS``) and the
    [tune] flags, or the front in ``resume`` continued with its saved settings (flags that differ are refused).
    The run folder is locked for the run."""
    flags = {k: v for k, v in flags.items() if v is not None}
    out_dir, flag = _run_folder_of(resume, out, "front")
    with run_folder(out_dir, flag, "elppc front", resume=resume is not None) as folder:
        if resume is not None:
            folder.verify_settings()
            saved = _saved_table(out_dir / "front_table.json", ("table", "budgets", "iterations"))
            settings = {**saved["table"], "budgets": saved["budgets"], "iterations_per_point": saved["iterations"]}
            _refuse_changed_flags(flags, settings, "front")
            table, budgets, iterations = saved["table"], saved["budgets"], saved["iterations"]
        else:
            if folder.begun:
                raise ValueError(f"--out = {out_dir}: holds a front already; use --resume {out_dir} or another "
                                 "--out")
            budgets = list(check_budgets(flags.pop("budgets", DEFAULT_BUDGETS)))
            iterations = int(flags.pop("iterations_per_point", DEFAULT_ITERATIONS))
            if iterations < 1:
                raise ValueError(f"--iterations-per-point = {iterations}: allowed range is an integer >= 1")
            table = {**_command_table(config, "tune"), **flags}
        run = tune_run_from_table(table)
        check_tune(run, max_memory)
        check_start(run)
        if resume is None:
            write_atomic(out_dir / "front_table.json", json.dumps(dict(table=table, budgets=budgets,
                                                                       iterations=iterations)))
            folder.begin(["front_table.json"])
        front = run_front(run, budgets, out_dir, progress, iterations)
    not_validated = [str(p["point"]) for p in front.points if not p["validated"]]
    warnings = [f"warning: points {', '.join(not_validated)} not validated by the accurate integrator (see "
                "point_<k>/report.md)"] if not_validated else []
    gates = {"not-validated": f"{len(not_validated)} of {len(front.points)} points"} if not_validated else {}
    return RunResult(out_dir, {}, warnings, [], gates)


def _candidate_label(path: Optional[Path]) -> str:
    """``paper-gains`` for the default, else the file's stem (its folder's name for a ``gains.toml``)."""
    if path is None:
        return "paper-gains"
    return path.parent.name if path.stem == "gains" and path.parent.name else path.stem


def sweep_candidates_of(gains: Optional[Sequence[Path]], controllers: Optional[Sequence[str]],
                        table: Mapping[str, object]) -> list[dict]:
    """The (label, gains file, controller) triples of the flags: every gains file under every controller."""
    files = list(gains or [None])
    names = list(controllers or [table.get("controller", "paper")])
    out = []
    for path, controller in ((f, c) for f in files for c in names):
        parts = ([_candidate_label(path)] if len(files) > 1 else []) + ([controller] if len(names) > 1 else [])
        out.append({"label": "+".join(parts) or "sweep", "gains": None if path is None else str(path),
                    "controller": controller})
    labels = [c["label"] for c in out]
    for i, c in enumerate(out):
        if labels.count(c["label"]) > 1:
            c["label"] = f"{c['label']}-{i + 1}"
    return out


def _numerical_note(summary: SweepSummary) -> str:
    """How many of a sweep's violations the finer re-simulation did not reproduce."""
    c = summary.confirmation
    if not c or not c["numerical_indices"]:
        return ""
    return (f"; {len(c['numerical_indices'])} of them keep the envelope at dt = {c['dt']:g} s (numerical: RK4 "
            f"instability; indices {c['numerical_indices'][:10]}), see summary.md")


def sweep_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path],
                  gains: Optional[Sequence[Path]], controllers: Optional[Sequence[str]],
                  flags: Mapping[str, object], progress: Progress, max_memory: Optional[float] = None) -> RunResult:
    """``elppc sweep``: a new sweep in ``out`` (default runs/sweep) of every gains file under every controller,
    or the sweep in ``resume`` continued with its saved settings (flags that differ from them are refused). The
    run folder is locked for the run (by the writing process)."""

    if resume is not None:
        _resume_folder(resume, out)
    path = resume if resume is not None else out or DEFAULT_FOLDERS["sweep"]
    flag = "--resume" if resume is not None else "--out"
    with run_folder(path, flag, "elppc sweep", resume=resume is not None, writer=is_writer()) as folder:
        return _sweep_in(folder, config, resume, gains, controllers, flags, progress, max_memory)


def _sweep_in(folder: RunFolder, config: Optional[Path], resume: Optional[Path], gains: Optional[Sequence[Path]],
              controllers: Optional[Sequence[str]], flags: Mapping[str, object], progress: Progress,
              max_memory: Optional[float]) -> RunResult:
    """The body of ``sweep_command`` in its locked folder."""
    if resume is not None:
        if gains or controllers:
            raise ValueError("--resume: the gains and controllers are those of the run; do not give --gains or "
                             "--controller")
        if is_writer():
            folder.verify_settings()
        out_dir = resume
        saved = _saved_table(out_dir / "sweep_table.json", ("table", "candidates"))
        table, candidates = saved["table"], saved["candidates"]
        if not isinstance(table, dict) or not isinstance(candidates, list) or not candidates or not all(
                isinstance(c, dict) and {"label", "gains", "controller"} <= c.keys() for c in candidates):
            raise ValueError(f"{out_dir / 'sweep_table.json'}: the run's saved settings are damaged (table or "
                             f"candidates); start afresh with another --out")
        gains_files = {c["label"]: out_dir / "gains.toml" if len(candidates) == 1 else out_dir / c["label"] /
                       "gains.toml" for c in candidates}
    else:
        out_dir, table = folder.path, _command_table(config, "sweep")
        # only the writing process decides (it alone writes): another process of the same run may look after
        # process 0 has begun the run
        if is_writer() and folder.begun:
            raise ValueError(f"--out = {out_dir}: holds a sweep already; use --resume {out_dir} or another --out")
        candidates = sweep_candidates_of(gains, controllers, table)
        gains_files = {c["label"]: None if c["gains"] is None else Path(c["gains"]) for c in candidates}
    flags = {k: v for k, v in flags.items() if v is not None}
    if resume is not None:
        _refuse_changed_flags(flags, table, "sweep")
    table = {**table, **flags}
    config_ = sweep_config_from_table(table)
    for c in candidates:
        validate_config(replace(config_.sim, controller=c["controller"]))
    check_sweep(config_.n, config_.chunk, max_memory)
    if config_.worst:
        check_simulation(config_.sim, config_.worst, max_memory, "use a smaller sweep.worst (the worst scenarios "
                         "are re-run with their trajectories) or a shorter horizon")
    loaded = [Candidate(c["label"], load_gains(gains_files[c["label"]]) if gains_files[c["label"]] else paper_gains(),
                        c["controller"]) for c in candidates]
    check_candidates(loaded)
    if is_writer() and resume is None:
        write_atomic(out_dir / "sweep_table.json", json.dumps({"table": table, "candidates": candidates}))
        saved = ["sweep_table.json"]
        for c in loaded:
            name = "gains.toml" if len(loaded) == 1 else f"{c.label}/gains.toml"
            (out_dir / name).parent.mkdir(exist_ok=True)
            write_atomic(out_dir / name, gains_toml(c.gains, "Gains of this sweep") if len(loaded) == 1 else
                         candidate_gains_toml(c))
            saved.append(name)
        folder.begin(saved)
    report = progress if is_writer() else (lambda _: None)     # one process reports
    if len(loaded) == 1:
        summaries = {"sweep": sweep(replace(config_, sim=replace(config_.sim, controller=loaded[0].controller)),
                                    loaded[0].gains, out_dir, report)}
    else:
        summaries = sweep_candidates(config_, loaded, out_dir, report).summaries
    # the other processes of a multi-host run hold no summary (None)
    written = {label: s for label, s in summaries.items() if s is not None}
    warnings = [f"warning: {label}: {s.violations} of {s.n} scenarios left the envelope "
                f"(indices {s.violating_indices[:10]})" + _numerical_note(s)
                for label, s in written.items() if s.violations]
    real = {label: s.violations - s.numerical for label, s in written.items()}
    gates = {"violation": ", ".join(f"{label}: {k} of {written[label].n} scenarios left the envelope"
                                    for label, k in real.items() if k)} if any(real.values()) else {}
    return RunResult(out_dir, {}, warnings, [], gates)


def falsify_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path], gains: Optional[Path],
                    flags: Mapping[str, object], progress: Progress, max_memory: Optional[float] = None) -> RunResult:
    """``elppc falsify``: a new worst-case search in ``out`` (default runs/falsify) from the [falsify] table of
    ``config`` against ``gains`` (default the paper's), or the search in ``resume`` continued with its saved
    settings and gains (flags that differ from them are refused). The run folder is locked for the run."""
    flags = {k: v for k, v in flags.items() if v is not None}
    if resume is not None and gains is not None:
        raise ValueError("--resume: the gains are those of the run; do not give --gains")
    folder, flag = _run_folder_of(resume, out, "falsify")
    with run_folder(folder, flag, "elppc falsify", resume=resume is not None) as taken:
        if resume is not None:
            taken.verify_settings()
            saved = _saved_table(folder / "falsify_table.json", ("table", "label"))
            table, label = saved["table"], saved["label"]
            if not isinstance(table, dict) or not isinstance(label, str):
                raise ValueError(f"{folder / 'falsify_table.json'}: the run's saved settings are damaged; start "
                                 f"afresh with another --out")
            _refuse_changed_flags(flags, table, "search")
            gains_ = load_gains(folder / "gains.toml")
        else:
            if taken.begun:
                raise ValueError(f"--out = {folder}: holds a search already; use --resume {folder} or another --out")
            table = {**_command_table(config, "falsify"), **flags}
            gains_ = load_gains(gains) if gains is not None else paper_gains()
            label = _candidate_label(gains)
        run = falsify_run_from_table(table)
        search = run.search
        top = min(search.top, search.starts)
        check_simulation(search.sim, max(search.starts, run.chunk, top * (search.onset_points + 1)), max_memory,
                         "use fewer falsify.starts, a smaller falsify.chunk, fewer falsify.top x onset_points or a "
                         "shorter horizon")
        check_simulation(replace(search.sim, sample_interval=search.sim.dt), top, max_memory,
                         "use a smaller falsify.top (its closest approaches are sampled at every step) or a shorter "
                         "horizon")
        if resume is None:
            write_atomic(folder / "gains.toml", gains_toml(gains_, f"Gains of this search ({label})"))
            write_atomic(folder / "falsify_table.json", json.dumps({"table": table, "label": label}))
            taken.begin(["falsify_table.json", "gains.toml"])
        results = run_falsify(run, gains_, label, folder, progress)
    warnings = [f"warning: {label}: worst point {k} crosses the envelope with Kvaerno5 too (a real violation), "
                f"see worst_{k}.toml" for k in results.with_verdict("violation")]
    gates = {"violation": f"{len(warnings)} worst point(s) confirmed by Kvaerno5"} if warnings else {}
    warnings += [f"warning: {label}: worst point {k} is unconfirmed: Kvaerno5 did not finish within its step "
                 f"budget (see worst_{k}.toml)" for k in results.with_verdict("unconfirmed")]
    return RunResult(folder, {}, warnings, [], gates)
