"""What each ``elppc`` command does with its inputs and its run folder, behind the thin CLI: load the configs,
start a run or resume the one in the folder (refusing a folder that holds another run), call the run function,
and return a ``RunResult`` (the folder and the warnings to print)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

from .runs import RunResult

Progress = Callable[[str], None]


def simulate_command(case: Optional[str], config: Optional[Path], gains: Optional[Path],
                     overrides: Mapping[str, object], out: Optional[Path], progress: Progress) -> RunResult:
    """``elppc simulate``: a built-in case or a config file, optionally with a gains file on top."""
    from .config import experiment_from_dict, load_config, load_gains, validate_experiment
    from .runs import run_simulate

    if case:
        name, exp = case, experiment_from_dict({"case": case}, f"case {case}", overrides)
    else:
        name, exp = config.stem, load_config(config, overrides)
    if gains:
        exp = validate_experiment(exp._replace(gains=load_gains(gains, exp.gains)))
    return run_simulate(exp, name, out or Path("runs") / f"simulate-{name}", progress)


def _command_table(path: Optional[Path], command: str) -> dict:
    """The [command] table of a config file (empty without a file); other top-level keys are errors."""
    from .config import read_toml

    data = read_toml(path) if path else {}
    unknown = [k for k in data if k != command]
    if unknown:
        raise ValueError(f"{path}: unknown top-level key {unknown[0]!r} for elppc {command} (expected [{command}])")
    return dict(data.get(command, {}))


def _saved_table(path: Path) -> dict:
    """A run folder's saved settings (JSON); a damaged file is an error naming it."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read the run's saved settings ({err}); start afresh with another --out")


def tune_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path],
                 flags: Mapping[str, object], progress: Progress) -> RunResult:
    """``elppc tune``: a new run in ``out`` (default runs/tune) from the [tune] table of ``config``, or the run in
    ``resume`` continued from its checkpoint with its saved settings."""
    from .outputs import write_atomic
    from .tune_config import tune_run_from_table
    from .tune_run import run_tune

    if resume is not None:
        if not (resume / "checkpoint.npz").exists():
            raise ValueError(f"--resume {resume}: no checkpoint.npz there")
        if out is not None and out != resume:
            raise ValueError("--resume and --out name different folders; give one of them")
        table, out_dir = _saved_table(resume / "tune_table.json"), resume
    else:
        table, out_dir = _command_table(config, "tune"), out or Path("runs/tune")
        if (out_dir / "checkpoint.npz").exists():
            raise ValueError(f"--out {out_dir}: holds a run already; use --resume {out_dir} or another --out")
    run = tune_run_from_table(table, flags)
    out_dir.mkdir(parents=True, exist_ok=True)
    table = {**table, **{k: v for k, v in flags.items() if v is not None}}
    write_atomic(out_dir / "tune_table.json", json.dumps(table))
    summary = run_tune(run, out_dir, progress)
    warnings = [] if summary["validated"] else ["warning: tuned gains not validated by the accurate integrator"]
    return RunResult(out_dir, {}, warnings, [])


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


def _numerical_note(summary: dict) -> str:
    """How many of a sweep's violations the finer re-simulation did not reproduce."""
    c = summary.get("confirmation")
    if not c or not c["numerical_indices"]:
        return ""
    return (f"; {len(c['numerical_indices'])} of them keep the envelope at dt = {c['dt']:g} s (numerical: RK4 "
            f"instability; indices {c['numerical_indices'][:10]}), see summary.md")


def sweep_command(config: Optional[Path], resume: Optional[Path], out: Optional[Path],
                  gains: Optional[Sequence[Path]], controllers: Optional[Sequence[str]],
                  flags: Mapping[str, object], progress: Progress) -> RunResult:
    """``elppc sweep``: a new sweep in ``out`` (default runs/sweep) of every gains file under every controller,
    or the sweep in ``resume`` continued with its saved settings (flags that differ from them are refused)."""
    from elppc_jax import paper_gains

    from .compare import Candidate, sweep_candidates
    from .config import load_gains
    from .hosts import is_writer
    from .outputs import write_atomic
    from .sweep import sweep, sweep_config_from_table
    from .toml_dump import gains_toml

    if resume is not None:
        if not (resume / "sweep_table.json").exists():
            raise ValueError(f"--resume {resume}: not a sweep folder (no sweep_table.json)")
        if gains or controllers:
            raise ValueError("--resume: the gains and controllers are those of the run; do not give --gains or "
                             "--controller")
        out_dir = resume
        saved = _saved_table(out_dir / "sweep_table.json")
        table, candidates = saved["table"], saved["candidates"]
        gains_files = {c["label"]: out_dir / "gains.toml" if len(candidates) == 1 else out_dir / c["label"] /
                       "gains.toml" for c in candidates}
    else:
        out_dir, table = out or Path("runs/sweep"), _command_table(config, "sweep")
        if (out_dir / "sweep_table.json").exists():
            raise ValueError(f"--out {out_dir}: holds a sweep already; use --resume {out_dir} or another --out")
        candidates = sweep_candidates_of(gains, controllers, table)
        gains_files = {c["label"]: None if c["gains"] is None else Path(c["gains"]) for c in candidates}
    flags = {k: v for k, v in flags.items() if v is not None}
    changed = [k for k, v in flags.items() if resume is not None and table.get(k) != v]
    if changed:
        raise ValueError(f"--resume: --{changed[0]} differs from the run's {changed[0]} = {table.get(changed[0])!r}; "
                         f"a resumed sweep keeps its settings")
    table = {**table, **flags}
    config_ = sweep_config_from_table(table)
    loaded = [Candidate(c["label"], load_gains(gains_files[c["label"]]) if gains_files[c["label"]] else paper_gains(),
                        c["controller"]) for c in candidates]
    if is_writer():
        out_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(out_dir / "sweep_table.json", json.dumps({"table": table, "candidates": candidates}))
        if len(loaded) == 1:
            write_atomic(out_dir / "gains.toml", gains_toml(loaded[0].gains, "Gains of this sweep"))
    report = progress if is_writer() else (lambda _: None)     # one process reports
    if len(loaded) == 1:
        summaries = {"sweep": sweep(replace(config_, sim=replace(config_.sim, controller=loaded[0].controller)),
                                    loaded[0].gains, out_dir, report)}
    else:
        summaries = sweep_candidates(config_, loaded, out_dir, report)["summaries"]
    warnings = [f"warning: {label}: {s['violations']} of {s['n']} scenarios left the envelope "
                f"(indices {s['violating_indices'][:10]})" + _numerical_note(s)
                for label, s in summaries.items() if s.get("violations")]
    return RunResult(out_dir, {}, warnings, [])
