"""The ``elppc`` command line: ``elppc simulate``, ``reproduce``, ``tune``, ``sweep``, ``falsify`` and ``config``:
parse the flags, call the command's function (``tuning.commands``, ``tuning.runs``), print.

Only ``main`` reads flags. Before jax is imported it sets the host's XLA flags (``tuning.host``, from the
environment only), which is why jax, elppc_jax and the modules of this package that import them are imported
inside the functions below, never at the top of this module; then it builds the parser (the integrator choices
come from ``elppc_jax.INTEGRATORS``) and turns on JAX's persistent compilation cache.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Optional, Sequence

from .host import CACHE_DIR_ENV, enable_compilation_cache, set_host_xla_flags, start_backend
from .progress import KVAERNO5_TIME_LIMIT_S, TimeLimitReached
from .step_check import TOLERANCES as STEP_TOLERANCES

EXIT_BAD_INPUT = 2
"""Bad input (a flag, a config, a run folder, the environment): nothing was run."""
EXIT_GATE = 3
"""The run completed and wrote every output, but its result failed a check named by --fail-on."""
EXIT_TIME_LIMIT = 4
"""A Kvaerno5 solve reached --time-limit: metrics.json holds what it computed."""


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line ``error: ...`` on stderr and exit status 2 (like bad input), and
    every number a value, not an option: ``--dt -5e-4`` and ``--horizon -inf`` reach the range checks."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|nan)$", re.I)

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def _folder_path(text: str) -> Path:
    """A run folder flag's value (--out, --resume): an empty one would name the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} names no run folder (the current folder is not one); name a new "
                                         f"or empty folder, or a run folder of this command")
    return Path(text)


def _gate_flag(parser: argparse.ArgumentParser, gates: Sequence[str]) -> None:
    parser.add_argument("--fail-on", action="append", choices=gates, dest="fail_on", metavar="CHECK",
                        help=f"exit {EXIT_GATE} (after writing every output) if the result fails this check: "
                             f"{', '.join(gates)}; repeat for several (tuning.runs.GATES)")


def _memory_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--max-memory", type=float, metavar="GB", dest="max_memory",
                        help="refuse a run whose memory estimate exceeds this (default half of this machine's "
                             "memory; tuning.memory)")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (imports jax: call it after ``set_host_xla_flags``)."""
    from elppc_jax import INTEGRATORS, SimConfig, __version__
    from elppc_jax.integrators import options, time_models

    from .runs import GATES

    parser = _Parser(prog="elppc", description="Simulate the adaptive fault-tolerant "
                                     "prescribed-performance controller of a 2-link arm (JAX).",
                     epilog=f"Compiled programs are kept between runs in ${CACHE_DIR_ENV} (default "
                            f"$XDG_CACHE_HOME/elppc-jax/xla or ~/.cache/elppc-jax/xla; {CACHE_DIR_ENV}=off: none).")
    parser.add_argument("--version", action="version", version=f"elppc {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = commands.add_parser("simulate", help="simulate one built-in case or one TOML config",
                              description="Simulate one scenario; writes trajectories.npz, metrics.json, "
                                          "summary.json (the verdicts), config.toml and PNG figures into --out.")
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
    sim.add_argument("--integrator", choices=options(), help="; ".join(
        f"{cls.option}: {cls.summary}" for cls in INTEGRATORS.values() if cls.option == cls.name)
        + f" (default {SimConfig().integrator.option})")
    sim.add_argument("--time-model", choices=time_models(), dest="time_model",
                     help="the paper's continuous loop (default) or a sampled-data controller with ZOH")
    sim.add_argument("--out", type=_folder_path, metavar="DIR", help="output folder (default runs/simulate-<name>)")
    sim.add_argument("--no-step-check", action="store_false", dest="step_check",
                     help="do not check a flagged run at half the step. By default a fixed-step run that its trust "
                          "metrics flag (x2 chatter, fuel quadrature gap) or that leaves the envelope is simulated "
                          "again at dt / 2, and the warning reports the measured change of fuel, ISE and p with a "
                          f"verdict (converged: fuel and ISE within {100 * STEP_TOLERANCES['fuel']:g} %%, p within "
                          f"{STEP_TOLERANCES['p']:g} rad; inconclusive; not converged) and what to try; "
                          "metrics.json records it as step_halving")
    sim.add_argument("--time-limit", type=float, metavar="SECONDS", dest="time_limit",
                     default=KVAERNO5_TIME_LIMIT_S,
                     help="stop a kvaerno5 solve after this many seconds of solving (compilation not counted; "
                          f"default {KVAERNO5_TIME_LIMIT_S:g}, inf: none) with a one-line error (exit 4) saying how "
                          "far it got and the estimated total; metrics.json keeps the metrics up to the time "
                          "reached. A progress line with the ETA is printed every 10 s")
    _memory_flag(sim)

    rep = commands.add_parser("reproduce", help="the paper's three cases, figures and report.md",
                              description="Run paper-a, paper-b and paper-c with the paper's gains in one batch; "
                                          "writes figures, trajectories, metrics.json, summary.json (the paper's "
                                          "claims met or not) and report.md.")
    rep.add_argument("--out", type=_folder_path, metavar="DIR", default=Path("runs/reproduce"),
                     help="output folder (default runs/reproduce)")
    rep.add_argument("--horizon", type=float, default=20.0, help=argparse.SUPPRESS)   # for quick tests

    tun = commands.add_parser("tune", help="tune K1, K2, gamma, sigma0 by gradient descent under the envelope",
                              description="Tune the gains on a training set (the paper's cases + seeded random "
                                          "faults), validate on a held-out set; writes report.md, gains.toml, "
                                          "history.csv, a checkpoint and figures into --out.")
    tun.add_argument("--config", type=Path, metavar="FILE", help="a TOML file with a [tune] table (optional)")
    tun.add_argument("--resume", type=_folder_path, metavar="RUN_DIR",
                     help="continue the run in RUN_DIR from its checkpoint (only --iterations may change)")
    tun.add_argument("--out", type=_folder_path, metavar="DIR", help="run folder (default runs/tune)")
    tun.add_argument("--iterations", type=int, help="maximum iterations (default 30; per round with --adversarial)")
    tun.add_argument("--adversarial", type=int, metavar="K", help="robust tuning: rounds (default 2, "
                     "[tune.adversarial] rounds) alternated with a worst-case search against the current gains, each "
                     "adding its K worst scenarios as constraints (their requirement margin must stay positive; they "
                     "do not count in the cost or fuel budget); the report gives the worst requirement "
                     "margin found against the initial and the tuned gains")
    _memory_flag(tun)
    _gate_flag(tun, GATES["tune"])
    for name in ("n-train-random", "n-heldout", "n-trust-probe", "horizon"):   # small settings for tests, quick looks
        tun.add_argument(f"--{name}", type=float if name == "horizon" else int, help=argparse.SUPPRESS)
    frt = commands.add_parser("front", help="the ISE-fuel trade-off: tuned gains for a series of fuel budgets",
                              description="Tune (as elppc tune) for each fuel budget in turn, each from the previous "
                                          "budget's gains, each signed off on the same held-out set; writes "
                                          "front.csv, front.json, front.png, gains_<k>.toml and a tuning run per "
                                          "point (point_<k>/) into --out.")
    frt.add_argument("--config", type=Path, metavar="FILE", help="a TOML file with a [tune] table (optional)")
    frt.add_argument("--budgets", type=float, nargs="+", metavar="B", help="fuel budgets, mean fuel over the "
                     "training set relative to the initial gains', increasing, each >= 1 (default 1 1.02 1.05 1.1 1.2 "
                     "1.35 1.5)")
    frt.add_argument("--iterations", type=int, help="tuning iterations of the first budget (default [tune]'s, 30)")
    frt.add_argument("--iterations-per-point", type=int, metavar="N", help="tuning iterations of every later "
                     "budget (default 10: each starts from its neighbour's gains)")
    frt.add_argument("--resume", type=_folder_path, metavar="RUN_DIR", help="continue the front in RUN_DIR")
    frt.add_argument("--out", type=_folder_path, metavar="DIR", help="run folder (default runs/front)")
    _memory_flag(frt)
    _gate_flag(frt, GATES["front"])
    for name in ("n-train-random", "n-heldout", "n-trust-probe", "horizon"):   # small settings for tests, quick looks
        frt.add_argument(f"--{name}", type=float if name == "horizon" else int, help=argparse.SUPPRESS)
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
                     help="simulate in float32 (default float64; accuracy in docs/numerics.md)")
    swp.add_argument("--n", type=int, help="number of scenarios (default 1000)")
    swp.add_argument("--chunk", type=int, help="scenarios per chunk (default 256)")
    swp.add_argument("--parquet", action="store_const", const=True, help="also write results.parquet (columnar, "
                     "with units; needs pyarrow: pip install 'elppc-jax[parquet]')")
    swp.add_argument("--resume", type=_folder_path, metavar="RUN_DIR", help="continue the sweep in RUN_DIR")
    swp.add_argument("--out", type=_folder_path, metavar="DIR", help="run folder (default runs/sweep)")
    swp.add_argument("--horizon", type=float, help=argparse.SUPPRESS)
    _memory_flag(swp)
    _gate_flag(swp, GATES["sweep"])
    multi = swp.add_argument_group("several hosts (jax.distributed; run the same command on every host)")
    multi.add_argument("--distributed", action="store_true",
                       help="call jax.distributed.initialize() (auto-detects SLURM, Open MPI, TPU pods)")
    multi.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0 (implies --distributed)")
    multi.add_argument("--num-processes", type=int, metavar="N", help="number of processes (with --coordinator)")
    multi.add_argument("--process-id", type=int, metavar="K", help="this process, 0..N-1 (with --coordinator)")
    multi.add_argument("--coordinator-timeout", type=float, metavar="SECONDS", default=300.0,
                       help="how long a process waits for the coordinator to answer (default 300); then exit 2")

    fal = commands.add_parser("falsify", help="worst-case fault search by gradient, confirmed by Kvaerno5",
                              description="Search the scenario distribution for the fault that brings the error "
                                          "closest to the envelope (or maximises ISE, peak torque, the post-fault "
                                          "error) by projected gradient steps from many starts at once; confirm "
                                          "the worst at dt/5 and with Kvaerno5; compare with a random sample of "
                                          "the same budget. Writes report.md, worst_<k>.toml (rerun with elppc "
                                          "simulate --config), worst_<k>.png, history.csv and summary.json.")
    fal.add_argument("--config", type=Path, metavar="FILE", help="a TOML file with a [falsify] table (optional; "
                     "elppc config --show falsify)")
    fal.add_argument("--gains", type=Path, metavar="FILE", help="gains.toml (e.g. from elppc tune); default the "
                     "paper's")
    fal.add_argument("--controller", metavar="NAME", help="paper (default), log-ppc or pd")
    fal.add_argument("--objective", metavar="NAME", help="margin (default), ise, torque, post_fault or a "
                     "requirement metric: settling, recovery, peak_torque, torque_variation, fuel, late_envelope")
    fal.add_argument("--starts", type=int, help="starts of the search (default 256)")
    fal.add_argument("--iterations", type=int, help="gradient steps of every start (default 30)")
    fal.add_argument("--resume", type=_folder_path, metavar="RUN_DIR", help="continue the search in RUN_DIR")
    fal.add_argument("--out", type=_folder_path, metavar="DIR", help="run folder (default runs/falsify)")
    fal.add_argument("--horizon", type=float, help=argparse.SUPPRESS)
    _memory_flag(fal)
    _gate_flag(fal, GATES["falsify"])

    cfg = commands.add_parser("config", help="print the annotated defaults of a command's config file",
                              description="Print every key of the config file of elppc simulate, tune or sweep "
                                          "with its default and a '# unit; allowed range; help' comment, as TOML "
                                          "that the command reads back to its defaults.")
    cfg.add_argument("--show", required=True, choices=("simulate", "tune", "sweep", "falsify"), metavar="COMMAND",
                     help="simulate, tune, sweep or falsify")
    return parser


def _progress(message: str) -> None:
    """Progress lines go to standard error (standard output carries only the result line)."""
    _emit(sys.stderr, message)


def _simulate(args: argparse.Namespace):
    from .commands import simulate_command

    overrides = {key: getattr(args, key) for key in ("dt", "horizon", "sample_interval", "dtype", "integrator",
                                                      "time_model")}
    return simulate_command(args.case, args.config, args.gains, overrides, args.out, _progress, args.max_memory,
                            args.step_check, args.time_limit)


def _reproduce(args: argparse.Namespace):
    from .commands import reproduce_command

    return reproduce_command(args.out, args.horizon, _progress)


def _tune(args: argparse.Namespace):
    from .commands import tune_command

    flags = {"iterations": args.iterations, "n_train_random": args.n_train_random, "n_heldout": args.n_heldout,
             "n_trust_probe": args.n_trust_probe, "horizon": args.horizon, "adversarial": args.adversarial}
    return tune_command(args.config, args.resume, args.out, flags, _progress, args.max_memory)


def _front(args: argparse.Namespace):
    from .commands import front_command

    flags = {"budgets": args.budgets, "iterations": args.iterations, "iterations_per_point": args.iterations_per_point,
             "n_train_random": args.n_train_random, "n_heldout": args.n_heldout, "n_trust_probe": args.n_trust_probe,
             "horizon": args.horizon}
    return front_command(args.config, args.resume, args.out, flags, _progress, args.max_memory)


def _sweep(args: argparse.Namespace):
    from .commands import sweep_command
    from .hosts import initialize

    if args.distributed or args.coordinator:
        initialize(args.coordinator, args.num_processes, args.process_id, args.coordinator_timeout, _progress)
        start_backend()          # after jax.distributed.initialize (_run starts it for a single process)
    flags = {"n": args.n, "chunk": args.chunk, "horizon": args.horizon, "dtype": args.dtype, "parquet": args.parquet}
    return sweep_command(args.config, args.resume, args.out, args.gains, args.controller, flags, _progress,
                         args.max_memory)


def _falsify(args: argparse.Namespace):
    from .commands import falsify_command

    flags = {"controller": args.controller, "objective": args.objective, "starts": args.starts,
             "iterations": args.iterations, "horizon": args.horizon}
    return falsify_command(args.config, args.resume, args.out, args.gains, flags, _progress, args.max_memory)


def _config(args: argparse.Namespace) -> int:
    """``elppc config --show COMMAND``: the annotated defaults (tuning.documents.show) on stdout."""
    from .documents import show

    sys.stdout.write(show(args.show))
    sys.stdout.flush()
    return 0


MAX_ERROR_CHARS = 400
"""An error line longer than this (a huge value echoed back) is cut, saying how much was left out."""


def error_line(err: BaseException) -> str:
    """The error's text on one line, at most about ``MAX_ERROR_CHARS`` characters."""
    text = " ".join(str(err).split())
    if len(text) <= MAX_ERROR_CHARS:
        return text
    return f"{text[:MAX_ERROR_CHARS]} ... ({len(text) - MAX_ERROR_CHARS:,} characters left out)"


class Stopped(BaseException):
    """A termination signal (SIGTERM, SIGHUP) received while a command ran: raised in the main thread at the next
    Python instruction (after the XLA call in progress returns), so the run stops between atomic writes."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum: int, frame) -> None:
    signal.signal(signum, signal.SIG_DFL)          # a second signal ends the process at once
    raise Stopped(signum)


def _stopped_line(args: argparse.Namespace, signum: int) -> str:
    """What the user is told after a signal: what is kept and how to go on."""
    from .commands import DEFAULT_FOLDERS
    from .rundir import read_manifest

    name = signal.Signals(signum).name
    folder = getattr(args, "resume", None) or getattr(args, "out", None) or DEFAULT_FOLDERS.get(args.command)
    if args.command in DEFAULT_FOLDERS and folder is not None and read_manifest(Path(folder)):
        return (f"stopped by {name}: every completed step is kept in {folder}; resume with elppc {args.command} "
                f"--resume {folder}")
    return f"stopped by {name}: nothing was kept; run the command again"


EXIT_SIGNAL_BASE = 128
"""A run stopped by signal N exits 128 + N (130 for SIGINT, 143 for SIGTERM), as a shell reports it."""


def _emit(stream, text: str) -> None:
    """Write a line; an unwritable stream (a full disk, a closed pipe) is sent to /dev/null instead of ending in a
    traceback, here or when Python flushes it at exit."""
    try:
        stream.write(text + "\n")
        stream.flush()
    except OSError:
        _silence(stream)


def _silence(stream) -> None:
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())
    except (OSError, ValueError):
        pass


def _run(args: argparse.Namespace) -> int:
    """The command of ``args``: its exit status, its warnings and result line printed."""
    if args.command == "config":
        try:
            return _config(args)
        except OSError as err:
            _silence(sys.stdout)
            _emit(sys.stderr, f"error: cannot write to standard output ({err.strerror or err})")
            return EXIT_BAD_INPUT
    _, cache_warning = enable_compilation_cache()
    if cache_warning:
        _emit(sys.stderr, cache_warning)
    if args.command != "sweep" or not (args.distributed or args.coordinator):
        start_backend()        # a distributed sweep starts it after jax.distributed.initialize
    result = {"simulate": _simulate, "reproduce": _reproduce, "tune": _tune, "front": _front, "sweep": _sweep,
              "falsify": _falsify}[args.command](args)
    for line in result.warnings:
        _emit(sys.stderr, line)
    _emit(sys.stdout, f"outputs in {result.out_dir}/")
    failed = [gate for gate in dict.fromkeys(getattr(args, "fail_on", None) or []) if gate in result.failed_gates]
    for gate in failed:
        _emit(sys.stderr, f"failed: --fail-on {gate}: {result.failed_gates[gate]}")
    return EXIT_GATE if failed else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``elppc`` console script. Exit status 0 on success, ``EXIT_BAD_INPUT`` (2) on bad input
    (a flag, a config, the environment), ``EXIT_GATE`` (3) when a --fail-on check failed, ``EXIT_TIME_LIMIT`` (4)
    when a Kvaerno5 solve reached its time limit, 128 + N when stopped by signal N (130: Ctrl-C, 143: SIGTERM)."""
    for stream in (sys.stdout, sys.stderr):     # a name the terminal cannot encode is escaped, never fatal
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    try:
        set_host_xla_flags()
    except ValueError as err:
        _emit(sys.stderr, f"error: {error_line(err)}")
        return EXIT_BAD_INPUT
    args = build_parser().parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    handlers = {signum: signal.signal(signum, _on_signal) for signum in (signal.SIGTERM, signal.SIGHUP)} \
        if threading.current_thread() is threading.main_thread() else {}
    try:
        return _run(args)
    except (ValueError, OSError) as err:       # bad input, an unwritable output folder
        _emit(sys.stderr, f"error: {error_line(err)}")
        return EXIT_BAD_INPUT
    except TimeLimitReached as err:
        _emit(sys.stderr, f"error: {error_line(err)}")
        return EXIT_TIME_LIMIT
    except KeyboardInterrupt:
        _emit(sys.stderr, _stopped_line(args, signal.SIGINT))
        return EXIT_SIGNAL_BASE + signal.SIGINT
    except Stopped as stop:
        _emit(sys.stderr, _stopped_line(args, stop.signum))
        return EXIT_SIGNAL_BASE + stop.signum
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


if __name__ == "__main__":
    sys.exit(main())
