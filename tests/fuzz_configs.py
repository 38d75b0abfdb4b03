"""Seeded fuzzing of the ``elppc`` config files: random mutations of the annotated defaults (``elppc config --show
simulate | sweep | tune``), each run through the CLI in a worker process with a per-case time limit.

    python -m tests.fuzz_configs --cases 300 --seed 0        # prints the figures; exit 1 on any failure

A case mutates one to three keys of a command's file (a hostile value: NaN, inf, huge, negative, zero, a wrong
type or shape, a table; the default scaled or negated; a key removed or misspelt; a sub-table replaced by a
number; or, in ``PLAUSIBLE`` of the cases, numbers scaled by 0.5 to 2 only, so that most of those run), or damages
the file's text (cut off, binary bytes); or (``FAMILY_SHARE`` of the cases) comes from a hostile family: the
config a FIFO, nesting 50 to 10^5 deep, a value of 10^4 to 2 x 10^5 numbers or characters, a count of 10^9 to
10^19 scenarios, an --out holding the user's own file, malformed or unreachable distributed flags. Runs are kept
tiny by flags
(simulate: --horizon 0.05; sweep: --n 4 --chunk 4 --horizon 0.05; tune: validated, then stopped by the memory
guard with --max-memory 1e-9, since one tuning run takes minutes). A case fails on: an exit status other than 0
or 2, a traceback, an error that is not one line ``error: ...``, a run past the time limit (the worker is killed
and restarted), a run folder left without its metrics (metrics.json, summary.json), a refused run that left
anything in --out or touched a file already there, an error line longer than ``MAX_ERROR_LINE``, or a diverged
simulation without a warning.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("simulate", "sweep", "tune")
HOSTILE = [math.nan, math.inf, -math.inf, -1.0, 0.0, 1e308, -1e308, 1e-300, 0, -1, 2 ** 63 - 1, 1e7, "x", "",
           True, [], [1.0, 2.0, 3.0], [[1.0]], ["a", 1.0], {"a": 1.0}]
FLAGS = {"simulate": ["--horizon", "0.05"], "sweep": ["--n", "4", "--chunk", "4", "--horizon", "0.05"],
         "tune": ["--max-memory", "1e-9"]}
PLAUSIBLE = 0.3     # share of the cases whose mutations only scale numbers (most of them run)
METRICS = {"simulate": "metrics.json", "sweep": "summary.json", "tune": "report.md"}
MAX_ERROR_LINE = 600    # characters: a value is quoted short (tuning.cli.error_line cuts at 400)


def _literal(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_literal(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_literal(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    return json.dumps(value)


def to_toml(doc: dict, path: str = "") -> str:
    """``doc`` as TOML text: plain keys first, then each sub-table under its dotted header."""
    plain = [f"{k} = {_literal(v)}" for k, v in doc.items() if not (isinstance(v, dict) and v)]
    lines = ([f"[{path}]"] if path and plain else []) + plain
    for k, v in doc.items():
        if isinstance(v, dict) and v:
            lines += ["", to_toml(v, f"{path}.{k}" if path else k)]
    return "\n".join(lines)


def _leaves(doc: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in doc.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out += _leaves(v, prefix + (k,))
    return out


def _mutate(doc: dict, key: tuple, rng: np.random.Generator, plausible: bool) -> None:
    parent = doc
    for k in key[:-1]:
        parent = parent[k]
    old = parent[key[-1]]
    how = "plausible" if plausible else rng.choice(["hostile", "hostile", "plausible", "remove", "misspell"])
    if how == "remove":
        del parent[key[-1]]
    elif how == "misspell":
        parent[key[-1] + "x"] = parent.pop(key[-1])
    elif how == "plausible" and isinstance(old, (int, float, list)) and not isinstance(old, bool):
        factor = float(rng.choice([0.5, 0.8, 1.25, 2.0] if plausible else [0.5, 2.0, -1.0, 0.1, 10.0]))
        scale = lambda x: type(x)(x * factor) if isinstance(x, (int, float)) and not isinstance(x, bool) else x  # noqa: E731
        parent[key[-1]] = [scale(x) for x in old] if isinstance(old, list) else scale(old)
    else:
        parent[key[-1]] = HOSTILE[int(rng.integers(len(HOSTILE)))]


def _family_case(family: str, command: str, rng: np.random.Generator) -> dict:
    """The parts of a case of one of the hostile families (besides the mutated configs) that differ from a plain
    run: the config text, extra flags, files already in --out, a FIFO as the config."""
    if family == "fifo":
        return {"fifo": True}
    if family == "deep":
        depth = int(10 ** rng.uniform(1.7, 5))
        inner = "[" * depth + "]" * depth if rng.random() < 0.5 else "{a = " * depth + "1" + "}" * depth
        return {"config": f"a = {inner}\n"}
    if family == "huge-value":
        count = int(10 ** rng.uniform(4, 5.3))
        value = "[" + ", ".join(["1.5"] * count) + "]" if rng.random() < 0.5 else json.dumps("x" * count)
        table, key = ("gains", "K1") if command == "simulate" else (command, "dt")
        return {"config": f"[{table}]\n{key} = {value}\n"}
    if family == "huge-count":
        count = str(int(10 ** rng.uniform(9, 19)))
        key = {"simulate": None, "sweep": "n", "tune": str(rng.choice(["n_heldout", "n_trust_probe",
                                                                     "n_train_random"]))}[command]
        if key is None:
            return {"flags": ["--horizon", str(10 ** rng.uniform(7, 300))]}
        return {"config": f"[{command}]\n{key} = {count}\n"}
    if family == "foreign-out":
        name = str(rng.choice(["results.csv", "summary.md", "metrics.json", "gains.toml", "notes.txt"]))
        return {"prefill": {name: f"the user's own {name}\n"}}
    if family == "distributed":
        coordinator = str(rng.choice(["garbage", "localhost:0", "localhost:99999", "127.0.0.1:9", ":80", "a:b"]))
        n, k = int(rng.integers(-1, 4)), int(rng.choice([-1, 1, 2, 3, 4]))   # never 0: process 0 would serve
        flags = ["--coordinator", coordinator, "--num-processes", str(n), "--process-id", str(k),
                 "--coordinator-timeout", "1"]
        keep = rng.random(len(flags) // 2) < 0.8
        return {"flags": [f for i, f in enumerate(flags) if keep[i // 2]]}
    raise ValueError(family)


FAMILIES = ("fifo", "deep", "huge-value", "huge-count", "foreign-out", "distributed")
FAMILY_SHARE = 0.3      # share of the cases drawn from FAMILIES (the rest mutate the annotated defaults)


def make_case(seed: int, index: int) -> dict:
    """Case ``index`` of the fuzz run ``seed``: the command, the config text (or bytes) and the flags."""
    from tuning.documents import show

    rng = np.random.default_rng([seed, index])
    command = COMMANDS[int(rng.integers(len(COMMANDS)))]
    if rng.random() < FAMILY_SHARE:
        family = str(rng.choice(FAMILIES))
        if family == "distributed":
            command = "sweep"
        case = {"index": index, "command": command, "family": family, "config": "", "flags": FLAGS[command]}
        extra = _family_case(family, command, rng)
        case["flags"] = case["flags"] + extra.pop("flags", [])
        return {**case, **extra}
    doc = tomllib.loads(show(command))
    keys = [k for k in _leaves(doc) if k[-1] != "horizon"]       # the horizon comes from the flags
    plausible = rng.random() < PLAUSIBLE
    for _ in range(int(rng.integers(1, 4))):
        key = keys[int(rng.integers(len(keys)))]
        with contextlib.suppress(KeyError, TypeError):
            _mutate(doc, key, rng, plausible)
    text: Any = to_toml(doc) + "\n"
    damage = rng.random()
    if damage < 0.05:
        text = text[:int(rng.integers(len(text)))]
    elif damage < 0.08:
        text = text.encode()[:200] + bytes(rng.integers(0, 256, 16).astype(np.uint8))
    return {"index": index, "command": command, "family": "mutated", "config": text, "flags": FLAGS[command]}


def run_case(case: dict, folder: Path) -> dict:
    """Run one case through ``tuning.cli.main`` in this process; the check's findings (empty ``problems``: passed)."""
    from tuning.cli import main

    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "config.toml"
    if case.get("fifo"):
        os.mkfifo(config)
    else:
        (config.write_bytes if isinstance(case["config"], bytes) else config.write_text)(case["config"])
    out = folder / "out"
    for name, text in case.get("prefill", {}).items():
        out.mkdir(exist_ok=True)
        (out / name).write_text(text)
    before = {p.name: p.read_bytes() for p in out.iterdir()} if out.exists() else None
    argv = [case["command"], "--config", str(config), "--out", str(out), *case["flags"]]
    err, printed = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(printed):
        try:
            rc = main(argv)
        except SystemExit as exit_:
            rc = exit_.code
        except BaseException:      # any escape is a finding: a traceback
            import traceback

            rc, err = "exception", io.StringIO(traceback.format_exc())
    stderr = err.getvalue()
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]   # beside the progress lines
    problems = []
    if rc not in (0, 2):
        problems.append(f"exit status {rc}")
    if "Traceback" in stderr:
        problems.append("traceback: " + stderr.strip().splitlines()[-1])
    if rc == 2 and not (len(errors) == 1 and stderr.strip().splitlines()[-1] == errors[0]):
        problems.append(f"not a one-line error: {stderr.strip()[-300:]!r}")
    if errors and len(errors[0]) > MAX_ERROR_LINE:
        problems.append(f"an error line of {len(errors[0])} characters")
    if before is not None:         # the user's own files: never touched, the folder refused
        after = {p.name: p.read_bytes() for p in out.iterdir()}
        if after != before or rc != 2:
            problems.append(f"the user's files in --out were touched (exit {rc})")
    elif rc == 2 and out.exists():
        problems.append(f"a refused run left {sorted(p.name for p in out.iterdir())} in --out")
    elif out.exists() and not (out / METRICS[case["command"]]).exists():
        problems.append(f"folder without {METRICS[case['command']]}: {sorted(p.name for p in out.iterdir())}")
    if rc == 0 and case["command"] == "simulate":
        rows = json.loads((out / "metrics.json").read_text())["scenarios"]
        if any(not row["finite"] for row in rows.values()) and "diverged" not in stderr:
            problems.append("diverged without a warning")
    return {"index": case["index"], "command": case["command"], "family": case["family"], "rc": rc,
            "seconds": time.perf_counter() - start,
            "problems": problems, "message": stderr.strip().splitlines()[-1][:200] if stderr.strip() else ""}


def _worker(seed: int, start: int, stop: int, folder: Path) -> None:
    """Run cases start..stop-1, reporting each on the real stdout: ``start <i>`` before, the JSON result after."""
    from tuning.host import set_host_xla_flags

    set_host_xla_flags()           # before jax is first used, as the CLI does
    report = sys.__stdout__
    for index in range(start, stop):
        print(f"start {index}", file=report, flush=True)
        result = run_case(make_case(seed, index), folder / f"case_{index}")
        shutil.rmtree(folder / f"case_{index}", ignore_errors=True)
        print("done " + json.dumps(result), file=report, flush=True)


def run_fuzz(cases: int, seed: int = 0, limit: float = 300.0) -> dict:
    """The fuzz run: ``cases`` cases in worker processes (a worker that passes ``limit`` seconds on a case is
    killed, the case counted as a hang, and a new worker goes on with the next). Returns the figures."""
    folder = Path(tempfile.mkdtemp(prefix="elppc-fuzz-"))
    env = {**os.environ, "ELPPC_CACHE_DIR": "off"}
    env.pop("XLA_FLAGS", None)
    results, index, start = [], 0, time.perf_counter()
    while index < cases:
        worker = subprocess.Popen([sys.executable, "-m", "tests.fuzz_configs", "--worker", "--seed", str(seed),
                                   "--start", str(index), "--cases", str(cases), "--dir", str(folder)],
                                  cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        current, began = None, time.perf_counter()
        while True:
            ready, _, _ = select.select([worker.stdout], [], [], 1.0)
            if ready:
                line = worker.stdout.readline()
                if not line:                       # the worker ended (all its cases, or it died)
                    if current is not None:
                        results.append({"index": current, "rc": worker.wait(), "seconds": 0.0,
                                        "problems": ["worker died"], "message": ""})
                        index = current + 1
                    break
                if line.startswith("start "):
                    current, began = int(line.split()[1]), time.perf_counter()
                elif line.startswith("done "):
                    results.append(json.loads(line[5:]))
                    current, index = None, results[-1]["index"] + 1
            elif current is not None and time.perf_counter() - began > limit:
                worker.kill()
                worker.wait()
                results.append({"index": current, "rc": None, "seconds": limit,
                                "problems": [f"over the time limit of {limit:g} s"], "message": ""})
                index = current + 1
                break
        worker.wait()
    shutil.rmtree(folder, ignore_errors=True)
    failures = [r for r in results if r["problems"]]
    families = sorted({r.get("family", "?") for r in results})
    return {"cases": len(results), "failures": failures, "refused": sum(r["rc"] == 2 for r in results),
            "by_family": {f: sum(r.get("family") == f for r in results) for f in families},
            "ran": sum(r["rc"] == 0 for r in results), "seconds": time.perf_counter() - start,
            "slowest": max((r["seconds"] for r in results), default=0.0)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=float, default=300.0, help="seconds per case")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--start", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.seed, args.start, args.cases, args.dir)
        return 0
    figures = run_fuzz(args.cases, args.seed, args.limit)
    for failure in figures["failures"]:
        print(f"FAILED case {failure['index']} ({failure.get('command', '?')}): {'; '.join(failure['problems'])}")
    print(f"{figures['cases']} cases (seed {args.seed}): {len(figures['failures'])} failures, {figures['refused']} "
          f"refused with exit 2, {figures['ran']} ran; {figures['seconds']:.0f} s, slowest case "
          f"{figures['slowest']:.1f} s (limit {args.limit:g} s); by family: "
          + ", ".join(f"{k} {v}" for k, v in figures["by_family"].items()))
    return 1 if figures["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
