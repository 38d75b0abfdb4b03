"""How much tracking error can the gains buy at no more fuel, where the fast path is trusted? A grid over
(K1, K2, gamma) on the tuner's default training set, each grid one compiled program (elppc_jax.simulate with
gains_axis=True),
then the best trusted, feasible setting re-evaluated on the held-out set like `elppc tune` evaluates its result.

    python bench/frontier.py [--points 7] [--devices N]

Feasible: every training scenario keeps the requirement (1 - m) alpha_req (tuning.objective, hard margin > 0),
no chattering scenario (trust metric 0 on all), mean fuel <= the paper's gains' mean fuel. Prints the best
settings by mean ISE and their held-out ISE / fuel change, to set the 50 % aim of the tuning issue against
what the trusted gain space offers (a grid, so a lower bound on what is reachable).
"""

from __future__ import annotations

import argparse
import itertools
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=7, help="grid points per gain (default 7)")
    return parse_and_configure(ap)


ARGS = _parse()

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from tuning.tune_run import scenario_sets, set_summary  # noqa: E402
from tuning.tune_settings import TuneRunConfig  # noqa: E402


def main() -> None:
    run = TuneRunConfig()
    paper = ej.paper_gains()
    train, heldout = scenario_sets(run, paper)
    sim = run.tune.sim
    k = ARGS.points
    grid = list(itertools.product(np.geomspace(0.05, 1.0, k), np.geomspace(20.0, 200.0, k),
                                  np.geomspace(0.3, 1.2, k)))
    settings = [paper._replace(K1=np.full(2, k1), K2=np.full(2, k2), gamma=np.full(2, g)) for k1, k2, g in grid]
    start = time.perf_counter()
    m = jax.tree.map(np.asarray, ej.simulate(ej.stack_gains(settings), train, sim, gains_axis=True,
                                             record=False).metrics)
    print(f"{len(settings)} settings x {ej.batch_size(train)} training scenarios in "
          f"{time.perf_counter() - start:.0f} s")
    base = set_summary(paper, train, run)
    trusted = np.all(m.x2_sign_change_fraction == 0, axis=1)
    cheap = np.mean(m.fuel, axis=1) <= base["fuel"]
    inside = np.all(~m.violated, axis=1)
    ise = np.mean(m.ise, axis=1)
    print(f"paper's gains on training: ISE {base['ise']:.4g}, fuel {base['fuel']:.4g}; settings trusted "
          f"{trusted.sum()}, fuel <= paper {cheap.sum()}, inside own envelope {inside.sum()}, all three "
          f"{(trusted & cheap & inside).sum()}")
    best_any = np.argsort(np.where(cheap & inside, ise, np.inf))[:3]
    print("\nbest by training ISE at fuel <= paper's, ignoring trust:")
    for i in best_any:
        print(f"  K1 {grid[i][0]:.3g} K2 {grid[i][1]:.3g} gamma {grid[i][2]:.3g}: ISE {ise[i] / base['ise'] - 1:+.1%}"
              f", fuel {np.mean(m.fuel[i]) / base['fuel'] - 1:+.1%}, chattering scenarios "
              f"{int(np.sum(m.x2_sign_change_fraction[i] > 0))}")
    order = np.argsort(np.where(trusted & cheap & inside, ise, np.inf))[:5]
    print("\nbest trusted, at fuel <= paper's, checked against the requirement on training and held-out:")
    print("| K1 | K2 | gamma | train ISE | train fuel | train hard margin | held-out ISE | held-out fuel | "
          "held-out violations | held-out chattering |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    held_base = set_summary(paper, heldout, run)
    for i in order:
        if not np.isfinite(np.where(trusted & cheap & inside, ise, np.inf)[i]):
            break
        tr = set_summary(settings[i], train, run)
        ho = set_summary(settings[i], heldout, run)
        print(f"| {grid[i][0]:.3g} | {grid[i][1]:.3g} | {grid[i][2]:.3g} | {tr['ise'] / base['ise'] - 1:+.1%} | "
              f"{tr['fuel'] / base['fuel'] - 1:+.1%} | {tr['hard_margin']:.3f} | "
              f"{ho['ise'] / held_base['ise'] - 1:+.1%} | "
              f"{ho['fuel'] / held_base['fuel'] - 1:+.1%} | {ho['violations']} | {ho['chattering']} |")
    print(f"\n(held-out baseline: paper's gains ISE {held_base['ise']:.4g}, fuel {held_base['fuel']:.4g}, "
          f"chattering {held_base['chattering']})")


if __name__ == "__main__":
    main()
