"""The ``elppc`` command line: ``elppc simulate``, ``elppc reproduce``, ``elppc tune`` and ``elppc sweep``.

Only ``main`` reads flags. Before jax is imported it sets ``XLA_FLAGS`` so that XLA exposes one host device per
CPU core (the batch is sharded over them by ``elppc_jax.simulate``), vectorises for 512-bit registers and uses
multi-output fusion, among the host flags of ``set_host_xla_flags``; that is why jax, elppc_jax and the modules
of this package that import them are imported inside the functions below, never at the top of this module. Then
it turns on JAX's persistent compilation cache (``enable_compilation_cache``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"
VECTOR_WIDTH_FLAG = "--xla_cpu_prefer_vector_width"
VECTOR_WIDTH = 512
"""XLA's CPU backend vectorises for 256-bit registers unless told otherwise; on a CPU with AVX-512 (this one) the
simulator's fused loops run 13-37 % faster with 512 (bench/throughput.py: float64 batch 512 8.0e6 -> 9.6e6
scenario-steps/s, float32 1.37e7 -> 1.88e7; the value-and-gradient 13 % faster), with bitwise identical results
(elementwise IEEE arithmetic, no reassociation). Where the CPU has no 512-bit vectors LLVM ignores the preference."""


COLLECTIVE_TIMEOUT_FLAG = "--xla_cpu_collective_call_terminate_timeout_seconds"
COLLECTIVE_TIMEOUT = 600
"""XLA ends the process (SIGABRT, "Termination timeout ... exceeded") when a host device has waited 40 s for the
others at a collective, such as the reduction of a batch sharded over the devices; 600 s turns a slow peer into a
delay instead of a dead process. (The second of the test-run deaths that led to it was a hang, not a slow peer:
see ``MULTI_THREAD_EIGEN``.)"""


MULTI_THREAD_EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
MULTI_THREAD_EIGEN = "false"
"""XLA:CPU's intra-op (Eigen) thread pool, which this simulator does not use (no dots or convolutions; each host
device runs its part of the batch on its own thread), has been seen to wedge: two fresh-clone test runs here (of
about 8 over two sessions, both in the same test) died of SIGABRT inside ``jnp.mean`` of a sharded result, the
second after hanging for the full collective timeout above with every thread parked on a futex (gdb).
Another project on the same JAX generation traced an intermittent hang of that kind to this pool and measured
``--xla_cpu_multi_thread_eigen=false`` avoiding it (PyAutoFit issues 1528 and 1530: 6/6 runs pass against 4/4
hanging). Off here: results bitwise identical (paper cases, both dtypes), throughput and compile time the same
within this machine's noise. Whether it removes our hang is not proven (it is too rare to A/B in a session)."""


BACKEND_OPTIONS_FLAG = "--xla_backend_extra_options"
MULTI_OUTPUT_FUSION = "xla_cpu_use_multi_output_fusion"
"""XLA:CPU's fusion pass, by default, copies a cheap producer into every kernel that uses it, so that each kernel
has one output: the two outputs of the 2 x 2 solve were two kernels that each recomputed both angles' sin/cos, M,
C, G and u, and the transposed RK4 step of reverse mode recomputed the controller law ~8.5 times (README,
Gradients). With this backend option (``--xla_backend_extra_options=xla_cpu_use_multi_output_fusion``) the pass
stops duplicating and a second pass merges sibling kernels into kernels with several outputs. Measured on this
2-core CPU (paired runs, same day): float32 batch 512 1.85e7 -> 2.0e7 scenario-steps/s, float64 9.6e6 -> 9.2e6,
compile 3.05 -> 2.27 s, reverse-mode value-and-gradient 24-28 % faster (bench/gradient.py, 5 s: ratio 6.5 -> 4.9
at batch 12, 6.7 -> 4.7 at 64); results equal to rounding (paper cases: 9e-16 rad in p in float64, 3.6e-7 in
float32; gradients 3e-16 relative), not bitwise: the kernels' floating-point contraction differs."""


def set_host_xla_flags(environ=os.environ, count: Optional[int] = None) -> None:
    """XLA_FLAGS for the host: append ``--xla_force_host_platform_device_count=<cores>`` (the batch is sharded
    over the devices), ``--xla_cpu_prefer_vector_width=512`` (``VECTOR_WIDTH``), the collective timeout
    (``COLLECTIVE_TIMEOUT``), ``--xla_cpu_multi_thread_eigen=false`` (``MULTI_THREAD_EIGEN``) and XLA:CPU's
    multi-output fusion (``MULTI_OUTPUT_FUSION``, as ``--xla_backend_extra_options``), each unless the user set
    that flag."""
    flags = environ.get("XLA_FLAGS", "")
    for flag, value in ((DEVICE_COUNT_FLAG, count or os.cpu_count() or 1), (VECTOR_WIDTH_FLAG, VECTOR_WIDTH),
                        (COLLECTIVE_TIMEOUT_FLAG, COLLECTIVE_TIMEOUT), (MULTI_THREAD_EIGEN_FLAG, MULTI_THREAD_EIGEN),
                        (BACKEND_OPTIONS_FLAG, MULTI_OUTPUT_FUSION)):
        if flag not in flags:
            flags = f"{flags} {flag}={value}"
    environ["XLA_FLAGS"] = flags.strip()


CACHE_DIR_ENV = "ELPPC_CACHE_DIR"
CACHE_MIN_COMPILE_SECONDS = 0.5
"""Programs that compile faster than this are not written to the compilation cache (JAX's default is 1 s)."""


def compilation_cache_dir(environ=os.environ) -> Optional[Path]:
    """Where ``elppc`` keeps its compiled XLA programs between runs: ``$ELPPC_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/elppc-jax/xla``, else ``~/.cache/elppc-jax/xla``; None (no cache) when ELPPC_CACHE_DIR is
    empty or "off"."""
    value = environ.get(CACHE_DIR_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off") else Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "elppc-jax" / "xla"


def enable_compilation_cache(environ=os.environ) -> tuple[Optional[Path], Optional[str]]:
    """Turn on JAX's persistent compilation cache in ``compilation_cache_dir``: a repeated run loads its
    compiled programs instead of compiling them (the simulator's 20 s program: 3.7 s -> 0.8 s, of which 0.56 s
    is tracing and lowering, which are not cached). JAX keys each entry by the program, the jax/XLA versions,
    the backend and XLA_FLAGS, so a changed device count or vector width compiles afresh. Returns (the folder or
    None, a warning when the folder cannot be created - the run then goes on without the cache)."""
    path = compilation_cache_dir(environ)
    if path is None:
        return None, None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return None, f"warning: compilation cache off: cannot create {path} ({err.strerror or err})"
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    return path, None


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line ``error: ...`` on stderr and exit status 2 (like bad input)."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="elppc", description="Simulate the adaptive fault-tolerant "
                                     "prescribed-performance controller of a 2-link arm (JAX).",
                     epilog=f"Compiled programs are kept between runs in ${CACHE_DIR_ENV} (default "
                            f"$XDG_CACHE_HOME/elppc-jax/xla or ~/.cache/elppc-jax/xla; {CACHE_DIR_ENV}=off: none).")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = commands.add_parser("simulate", help="simulate one built-in case or one TOML config",
                              description="Simulate one scenario; writes trajectories.npz, metrics.json, "
                                          "config.toml and PNG figures into --out.")
    source = sim.add_mutually_exclusive_group(required=True)
    source.add_argument("--case", metavar="NAME", help="a built-in case of the paper (elppc_jax.PAPER_CASES: "
                        "paper-a, paper-b, paper-c)")
    source.add_argument("--config", type=Path, metavar="FILE", help="a TOML config (see configs/)")
    sim.add_argument("--gains", type=Path, metavar="FILE", help="a TOML file with a [gains] table, applied on top")
    sim.add_argument("--dt", type=float, help="integration step in seconds (default 5e-4)")
    sim.add_argument("--horizon", type=float, help="simulated time T in seconds (default 20)")
    sim.add_argument("--sample-every", type=float, metavar="SECONDS", dest="sample_interval",
                     help="output interval in seconds, a multiple of dt (default 0.01)")
    sim.add_argument("--float32", action="store_const", const="float32", dest="dtype",
                     help="simulate in float32 (default float64)")
    sim.add_argument("--integrator", choices=("rk4", "kvaerno5"), help="fixed-step RK4 (default) or diffrax "
                     "Kvaerno5 (implicit, adaptive, accurate)")
    sim.add_argument("--time-model", choices=("continuous", "sampled"), dest="time_model",
                     help="the paper's continuous loop (default) or a sampled-data controller with ZOH")
    sim.add_argument("--out", type=Path, metavar="DIR", help="output folder (default runs/simulate-<name>)")

    rep = commands.add_parser("reproduce", help="the paper's three cases, figures and report.md",
                              description="Run paper-a, paper-b and paper-c with the paper's gains in one batch; "
                                          "writes figures, trajectories, metrics.json and report.md.")
    rep.add_argument("--out", type=Path, metavar="DIR", default=Path("runs/reproduce"),
                     help="output folder (default runs/reproduce)")
    rep.add_argument("--horizon", type=float, default=20.0, help=argparse.SUPPRESS)   # for quick tests

    tun = commands.add_parser("tune", help="tune K1, K2, gamma, sigma0 by gradient descent under the envelope",
                              description="Tune the gains on a training set (the paper's cases + seeded random "
                                          "faults), validate on a held-out set; writes report.md, gains.toml, "
                                          "history.csv, a checkpoint and figures into --out.")
    tun.add_argument("--config", type=Path, metavar="FILE", help="a TOML file with a [tune] table (optional)")
    tun.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the run in RUN_DIR from its checkpoint")
    tun.add_argument("--out", type=Path, metavar="DIR", help="run folder (default runs/tune)")
    tun.add_argument("--iterations", type=int, help="maximum iterations (default 30)")
    for name in ("n-train-random", "n-heldout", "n-trust-probe", "horizon"):   # small settings for tests, quick looks
        tun.add_argument(f"--{name}", type=float if name == "horizon" else int, help=argparse.SUPPRESS)
    swp = commands.add_parser("sweep", help="Monte Carlo fault sweep: violation rate with a confidence bound",
                              description="Simulate N seeded random fault scenarios in chunks; writes results.csv, "
                                          "summary.md, summary.json and the worst cases into --out.")
    swp.add_argument("--config", type=Path, metavar="FILE", help="a TOML file with a [sweep] table (optional)")
    swp.add_argument("--gains", type=Path, metavar="FILE", action="append",
                     help="gains.toml (e.g. from elppc tune); default the paper's. Repeat to compare several on "
                          "the same scenarios (pairwise comparison in comparison.md)")
    swp.add_argument("--controller", action="append", metavar="NAME",
                     help="paper (default), log-ppc or pd; repeat to compare controllers")
    swp.add_argument("--float32", action="store_const", const="float32", dest="dtype",
                     help="simulate in float32 (default float64; accuracy in the README)")
    swp.add_argument("--n", type=int, help="number of scenarios (default 1000)")
    swp.add_argument("--chunk", type=int, help="scenarios per chunk (default 256)")
    swp.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the sweep in RUN_DIR")
    swp.add_argument("--out", type=Path, metavar="DIR", help="run folder (default runs/sweep)")
    swp.add_argument("--horizon", type=float, help=argparse.SUPPRESS)
    multi = swp.add_argument_group("several hosts (jax.distributed; run the same command on every host)")
    multi.add_argument("--distributed", action="store_true",
                       help="call jax.distributed.initialize() (auto-detects SLURM, Open MPI, TPU pods)")
    multi.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0 (implies --distributed)")
    multi.add_argument("--num-processes", type=int, metavar="N", help="number of processes (with --coordinator)")
    multi.add_argument("--process-id", type=int, metavar="K", help="this process, 0..N-1 (with --coordinator)")
    return parser


def _progress(message: str) -> None:
    print(message, flush=True)


def _simulate(args: argparse.Namespace):
    from .config import experiment_from_dict, load_config, load_gains, validate_experiment
    from .runs import run_simulate

    overrides = {key: getattr(args, key) for key in ("dt", "horizon", "sample_interval", "dtype", "integrator",
                                                      "time_model")}
    if args.case:
        name, exp = args.case, experiment_from_dict({"case": args.case}, f"case {args.case}", overrides)
    else:
        name, exp = args.config.stem, load_config(args.config, overrides)
    if args.gains:
        exp = validate_experiment(exp._replace(gains=load_gains(args.gains, exp.gains)))
    return run_simulate(exp, name, args.out or Path("runs") / f"simulate-{name}", _progress)


def _reproduce(args: argparse.Namespace):
    from .runs import run_reproduce

    return run_reproduce(args.out, args.horizon, _progress)


def _tune(args: argparse.Namespace):
    import json

    from .config import read_toml
    from .runs import RunResult
    from .tune_config import tune_run_from_table
    from .tune_run import run_tune

    if args.resume is not None:
        if not (args.resume / "checkpoint.npz").exists():
            raise ValueError(f"--resume {args.resume}: no checkpoint.npz there")
        if args.out is not None and args.out != args.resume:
            raise ValueError("--resume and --out name different folders; give one of them")
        table = json.loads((args.resume / "tune_table.json").read_text())
        out_dir = args.resume
    else:
        data = read_toml(args.config) if args.config else {}
        unknown = [k for k in data if k != "tune"]
        if unknown:
            raise ValueError(f"{args.config}: unknown top-level key {unknown[0]!r} for elppc tune (expected [tune])")
        table = dict(data.get("tune", {}))
        out_dir = args.out or Path("runs/tune")
        if (out_dir / "checkpoint.npz").exists():
            raise ValueError(f"--out {out_dir}: holds a run already; use --resume {out_dir} or another --out")
    flags = {"iterations": args.iterations, "n_train_random": args.n_train_random, "n_heldout": args.n_heldout,
             "n_trust_probe": args.n_trust_probe, "horizon": args.horizon}
    run = tune_run_from_table(table, flags)
    out_dir.mkdir(parents=True, exist_ok=True)
    table = {**table, **{k: v for k, v in flags.items() if v is not None}}
    (out_dir / "tune_table.json").write_text(json.dumps(table))
    summary = run_tune(run, out_dir, _progress)
    warnings = [] if summary["validated"] else ["warning: tuned gains not validated by the accurate integrator"]
    return RunResult(out_dir, {}, warnings, [])


def _candidate_label(path: Optional[Path]) -> str:
    """``paper-gains`` for the default, else the file's stem (its folder's name for a ``gains.toml``)."""
    if path is None:
        return "paper-gains"
    return path.parent.name if path.stem == "gains" and path.parent.name else path.stem


def _sweep_candidates(args: argparse.Namespace, table: dict) -> list[dict]:
    """The (label, gains file, controller) triples of the flags: every gains file under every controller."""
    files = args.gains or [None]
    controllers = args.controller or [table.get("controller", "paper")]
    out = []
    for path, controller in ((f, c) for f in files for c in controllers):
        parts = ([_candidate_label(path)] if len(files) > 1 else []) + ([controller] if len(controllers) > 1 else [])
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


def _sweep(args: argparse.Namespace):
    import json

    from elppc_jax import paper_gains

    from .compare import Candidate, sweep_candidates
    from .config import load_gains, read_toml
    from .hosts import initialize, is_writer
    from .runs import RunResult
    from .sweep import sweep, sweep_config_from_table

    if args.distributed or args.coordinator:
        given = [args.coordinator, args.num_processes, args.process_id]
        if args.coordinator and None in given:
            raise ValueError("--coordinator needs --num-processes and --process-id")
        initialize(*given)

    if args.resume is not None:
        if not (args.resume / "sweep_table.json").exists():
            raise ValueError(f"--resume {args.resume}: not a sweep folder (no sweep_table.json)")
        if args.gains or args.controller:
            raise ValueError("--resume: the gains and controllers are those of the run; do not give --gains or "
                             "--controller")
        out_dir = args.resume
        saved = json.loads((out_dir / "sweep_table.json").read_text())
        table, candidates = saved["table"], saved["candidates"]
        gains_files = {c["label"]: out_dir / "gains.toml" if len(candidates) == 1 else out_dir / c["label"] /
                       "gains.toml" for c in candidates}
    else:
        data = read_toml(args.config) if args.config else {}
        unknown = [k for k in data if k != "sweep"]
        if unknown:
            raise ValueError(f"{args.config}: unknown top-level key {unknown[0]!r} for elppc sweep (expected [sweep])")
        out_dir, table = args.out or Path("runs/sweep"), dict(data.get("sweep", {}))
        if (out_dir / "sweep_table.json").exists():
            raise ValueError(f"--out {out_dir}: holds a sweep already; use --resume {out_dir} or another --out")
        candidates = _sweep_candidates(args, table)
        gains_files = {c["label"]: None if c["gains"] is None else Path(c["gains"]) for c in candidates}
    flags = {k: v for k, v in {"n": args.n, "chunk": args.chunk, "horizon": args.horizon,
                                "dtype": args.dtype}.items() if v is not None}
    changed = [k for k, v in flags.items() if args.resume is not None and table.get(k) != v]
    if changed:
        raise ValueError(f"--resume: --{changed[0]} differs from the run's {changed[0]} = {table.get(changed[0])!r}; "
                         f"a resumed sweep keeps its settings")
    table = {**table, **flags}
    config = sweep_config_from_table(table)
    loaded = [Candidate(c["label"], load_gains(gains_files[c["label"]]) if gains_files[c["label"]] else paper_gains(),
                        c["controller"]) for c in candidates]
    if is_writer():
        from .outputs import write_atomic
        from .toml_dump import gains_toml

        out_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(out_dir / "sweep_table.json", json.dumps({"table": table, "candidates": candidates}))
        if len(loaded) == 1:
            write_atomic(out_dir / "gains.toml", gains_toml(loaded[0].gains, "Gains of this sweep"))
    progress = _progress if is_writer() else (lambda _: None)     # one process reports
    if len(loaded) == 1:
        from dataclasses import replace

        summaries = {"sweep": sweep(replace(config, sim=replace(config.sim, controller=loaded[0].controller)),
                                    loaded[0].gains, out_dir, progress)}
    else:
        summaries = sweep_candidates(config, loaded, out_dir, progress)["summaries"]
    warnings = [f"warning: {label}: {s['violations']} of {s['n']} scenarios left the envelope "
                f"(indices {s['violating_indices'][:10]})" + _numerical_note(s)
                for label, s in summaries.items() if s.get("violations")]
    return RunResult(out_dir, {}, warnings, [])


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``elppc`` console script. Exit status 0 on success, 2 on bad input."""
    args = build_parser().parse_args(argv)
    set_host_xla_flags()
    import jax

    jax.config.update("jax_enable_x64", True)
    _, cache_warning = enable_compilation_cache()
    if cache_warning:
        print(cache_warning, file=sys.stderr)
    try:
        result = {"simulate": _simulate, "reproduce": _reproduce, "tune": _tune, "sweep": _sweep}[args.command](args)
    except (ValueError, OSError) as err:   # bad input, or an output folder that cannot be written
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    for line in result.warnings:
        print(line, file=sys.stderr)
    print(f"outputs in {result.out_dir}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
