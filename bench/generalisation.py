"""How much a tuning result depends on its training seed: the same tuning on several training seeds, each signed
off on one fixed held-out set that no seed trains on, beside a baseline row (by default today's 12-scenario
set-up, the paper's 3 cases + 9 random scenarios).

    python bench/generalisation.py [--seeds 0 2 3 4 5] [--n-train-random 61] [--iterations 30]
                                   [--n-heldout 1000] [--baseline-n-train-random 9] [--markdown]

Per seed: the held-out ISE change of the mean with its 95 % paired-bootstrap interval, the fuel change, the
violations, how many requirements pass (and which fail), validated, seconds; then the spread (max - min) of the
ISE change over the seeds. Every run is ``tuning.tune_run.run_tune`` on a temporary folder (the same code as
``elppc tune``), its figures included.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 2, 3, 4, 5], help="training seeds")
    ap.add_argument("--n-train-random", type=int, default=61, help="random training scenarios per seed")
    ap.add_argument("--baseline-n-train-random", type=int, default=9,
                    help="random training scenarios of the baseline row (seed: the first of --seeds; 0: no row)")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--n-heldout", type=int, default=1000)
    ap.add_argument("--heldout-seed", type=int, default=1)
    args = parse_and_configure(ap)

    import jax

    jax.config.update("jax_enable_x64", True)
    from tuning.tune_config import tune_run_from_table
    from tuning.tune_run import run_tune
    from signoff_row import ise_cell, outcome_cells, row

    if args.heldout_seed in args.seeds:
        sys.exit(f"--heldout-seed {args.heldout_seed} is one of the training seeds")
    base = tune_run_from_table({"iterations": args.iterations, "n_heldout": args.n_heldout,
                                "heldout_seed": args.heldout_seed})
    runs = [(f"seed {s}", replace(base, train_seed=s, n_train_random=args.n_train_random)) for s in args.seeds]
    if args.baseline_n_train_random:
        runs.append((f"baseline: seed {args.seeds[0]}, 3 + {args.baseline_n_train_random} scenarios",
                     replace(base, train_seed=args.seeds[0], n_train_random=args.baseline_n_train_random)))
    lines = [f"Training: the paper's 3 cases + {args.n_train_random} random scenarios per seed, {args.iterations} "
             f"iterations, the default objective and requirements; held-out: {args.n_heldout} scenarios of seed "
             f"{args.heldout_seed}, paired against the paper's gains, 95 % paired-bootstrap intervals.", "",
             "| run | held-out ISE change | fuel change | violations | requirements passed | failing | validated "
             "| seconds |", "|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    changes = []
    for name, run in runs:
        with tempfile.TemporaryDirectory() as folder:
            summary = run_tune(run, Path(folder), progress=lambda text: print(text, file=sys.stderr, flush=True))
        failing = summary.failed_requirements
        if name.startswith("seed"):
            changes.append(summary.heldout["ise_change"])
        line = row([name, ise_cell(summary)] + outcome_cells(summary, failing))
        lines.append(line)
        print(line, flush=True)
    spread = 100 * (max(changes) - min(changes))
    lines += ["", f"Spread of the held-out ISE change over the {len(changes)} seeds (max - min): {spread:.1f} points."]
    print(lines[-1])
    if args.markdown:
        from markdown import write_section
        write_section("generalisation", "Training seeds against one held-out set (bench/generalisation.py)", lines)


if __name__ == "__main__":
    main()
