"""What each requirement costs in held-out ISE: the default tuning with every requirement, with each metric's
requirement left out in turn, and with none, all signed off on the same held-out set against the paper's gains.

    python bench/requirement_cost.py [--metrics settling recovery ...] [--iterations 30] [--n-heldout 1000]
                                     [--markdown]

Per run: the held-out ISE change of the mean with its 95 % paired-bootstrap interval, the fuel change, the
violations, the requirements of the default set that pass (a left-out requirement keeps its row, with a limit
so loose that it never binds in training, and is signed off by the default rule: so each run shows what
leaving one out gives away), validated, seconds. The ISE a
requirement costs is the change with it left out minus the change with all of them. Every run is
``tuning.tune_run.run_tune`` on a temporary folder (the code of ``elppc tune``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


LEFT_OUT_LIMIT = 1e9
"""The relative limit of a left-out requirement: its constraint is still computed and signed off, but its penalty
never binds (the tuned statement would have to grow a billionfold)."""


def leaving_out(run, metric: str):
    """``run`` with ``metric``'s requirement (None: every requirement) at ``LEFT_OUT_LIMIT``."""
    objective = run.tune.objective
    settings = objective.requirements
    kept = tuple(r if metric not in (None, r.metric) else replace(r, relative_limit=LEFT_OUT_LIMIT)
                 for r in settings.requirements)
    settings = replace(settings, requirements=kept)
    return replace(run, tune=replace(run.tune, objective=replace(objective, requirements=settings)))


def failing_by_default(summary: dict) -> list[str]:
    """The failing rows under the default rule (relative limit 1: the whole interval of the change <= 0), for
    every row, left out or not."""
    return [r["name"] for r in summary.requirements if not r["ci"][1] <= 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--metrics", nargs="+", default=None, help="the metrics to leave out in turn (default: all)")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--n-heldout", type=int, default=1000)
    args = parse_and_configure(ap)

    import jax

    jax.config.update("jax_enable_x64", True)
    from tuning.requirements import METRICS
    from tuning.tune_config import tune_run_from_table
    from tuning.tune_run import run_tune
    from signoff_row import ise_cell, outcome_cells, row

    base = tune_run_from_table({"iterations": args.iterations, "n_heldout": args.n_heldout})
    metrics = args.metrics or list(METRICS)
    runs = [("every requirement (the default)", base)]
    runs += [(f"without {m}", leaving_out(base, m)) for m in metrics]
    runs.append(("no requirement", leaving_out(base, None)))
    lines = [f"Training: the default `elppc tune` ({base.n_train_random + 3} scenarios, {args.iterations} "
             f"iterations) with the requirements named; held-out: {args.n_heldout} scenarios, paired against the "
             "paper's gains, 95 % paired-bootstrap intervals; every run signed off against the default "
             "requirements.", "",
             "| training requirements | held-out ISE change | ISE cost of the left-out one | fuel change | "
             "violations | default requirements passed | failing | validated | seconds |",
             "|---|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines), flush=True)
    full_change = None
    for name, run in runs:
        with tempfile.TemporaryDirectory() as folder:
            summary = run_tune(run, Path(folder), progress=lambda text: print(text, file=sys.stderr, flush=True))
        change = summary.heldout["ise_change"]
        if full_change is None:
            full_change = change
        cost = "-" if run is base else f"{100 * (change - full_change):+.1f} points"
        line = row([name, ise_cell(summary), cost] + outcome_cells(summary, failing_by_default(summary)))
        lines.append(line)
        print(line, flush=True)
    lines += ["", "A negative cost: leaving the requirement out lowers the held-out ISE by that many points "
              "(what keeping it costs)."]
    if args.markdown:
        from markdown import write_section
        write_section("requirement_cost", "What each requirement costs in ISE (bench/requirement_cost.py)", lines)


if __name__ == "__main__":
    main()
