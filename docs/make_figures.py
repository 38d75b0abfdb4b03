"""The figures of the README and docs/, written into docs/figures/ from today's code (``make figures``):

- ``paper_c.png``: the paper's tracking case c with the paper's gains (section IV-B), errors in the envelope band
  and commanded / applied torques over the 20 s horizon, the fault onset marked (as ``elppc simulate --case
  paper-c`` computes it);
- ``sweep_margins.png``: the envelope margins of a 1000-scenario sweep of the paper's gains (``elppc sweep --n
  1000``'s ``margins.png``);
- ``tuning_history.png`` and ``tuned_worst_heldout.png``: copied from a finished ``elppc tune`` run folder
  (``--tune-run``, default ``runs/tune``, the folder ``make tune`` writes), when there is one.

    python docs/make_figures.py [--tune-run runs/tune] [--n 1000]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"
DPI = 100


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tune-run", type=Path, default=ROOT / "runs" / "tune")
    ap.add_argument("--n", type=int, default=1000, help="scenarios of the sweep")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from tuning.host import start_host

    start_host()
    import numpy as np

    from elppc_jax import SimConfig, paper_case, paper_gains, simulate, stack_scenarios
    from tuning.plots import fault_zoom_figure, save_figure
    from tuning.sweep import SweepConfig, sweep

    FIGURES.mkdir(parents=True, exist_ok=True)
    sim = SimConfig()
    case = paper_case("paper-c")
    tr = simulate(paper_gains(), stack_scenarios([case]), sim).trajectory
    fig = fault_zoom_figure(np.asarray(tr.t[0]), np.asarray(tr.pe[0]), np.asarray(tr.alpha[0]),
                            np.asarray(tr.u[0]), np.asarray(tr.u_actual[0]), float(case.faults.onset),
                            (0.0, sim.horizon), title="Paper case c (tracking, faults at t = 10 s), the paper's gains")
    written = [save_figure(fig, FIGURES / "paper_c.png", dpi=DPI)]
    with tempfile.TemporaryDirectory() as tmp:
        sweep(SweepConfig(n=args.n, worst=0, confirm=0), paper_gains(), Path(tmp), progress=lambda _: None)
        written.append(Path(shutil.copyfile(Path(tmp) / "margins.png", FIGURES / "sweep_margins.png")))
    for name, target in (("history.png", "tuning_history.png"), ("worst_heldout.png", "tuned_worst_heldout.png")):
        source = args.tune_run / name
        if source.exists():
            written.append(Path(shutil.copyfile(source, FIGURES / target)))
        else:
            print(f"{source}: not there (run make tune first); {target} left as it is", file=sys.stderr)
    for path in written:
        print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
