"""Gradient tuning against a gradient-free optimiser (CMA-ES, package `cma`, bench-only) at equal budgets.

    pip install cma; python bench/tuning.py [--iterations 15] [--horizon 10] [--n-random 3] [--n-heldout 50]

Both minimise the same loss (tuning.objective: relative ISE/fuel/TV cost + requirement barrier) over the same
training set from the paper's gains, in the same log-parameters and bounds, under the same acceptance rule
(feasible, RK4 no less trusted than at the start; CMA-ES sees a penalty of 1e3 otherwise). Budgets are counted in simulated
scenario-steps: one loss evaluation simulates B scenarios x N steps; one gradient evaluation is charged at its
measured cost in forward simulations (value-and-grad time / forward time, measured here). Prints the best training
loss each reaches, the held-out ISE and fuel of each result, and the budget each needs to reach the other's loss.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from elppc_jax.simulate import cast_tree  # noqa: E402
from tuning.objective import evaluate  # noqa: E402
from tuning.tune import TuneConfig, cost_scale, make_value_and_grad, tune  # noqa: E402
from tuning.tune_run import TuneRunConfig, scenario_sets, set_summary  # noqa: E402


def budget_to_reach(curve: list[tuple[float, float]], target: float) -> float:
    """First budget at which the best-so-far loss of ``curve`` [(budget, loss)] is <= target (inf if never)."""
    best = np.inf
    for budget, loss in curve:
        best = min(best, loss)
        if best <= target:
            return budget
    return np.inf


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--n-random", type=int, default=3)
    ap.add_argument("--n-heldout", type=int, default=50)
    args = ap.parse_args()
    import cma

    sim = ej.SimConfig(horizon=args.horizon)
    config = TuneConfig(sim=sim, iterations=args.iterations)
    run = TuneRunConfig(tune=config, n_train_random=args.n_random, n_heldout=args.n_heldout, n_accurate=0)
    base = ej.paper_gains()
    train, heldout = scenario_sets(run, base)
    batch = int(np.shape(train.p0)[0])
    steps_per_eval = batch * sim.n_steps
    scale = cost_scale(base, train, sim)
    theta0 = config.spec.flatten(base)
    scen64, base64 = cast_tree(train, jnp.float64), cast_tree(base, jnp.float64)

    @jax.jit
    def loss_fn(theta):
        tr, m = ej.simulate_batch(config.spec.unflatten(theta, base64), scen64, plant=ej.TWO_LINK, config=sim,
                                  record=True)
        ev = evaluate(tr, m, scale, config.objective)
        return ev.loss, ev.trust

    vg = make_value_and_grad(config, base, train, scale, "reverse")
    trust0 = np.asarray(loss_fn(jnp.asarray(theta0))[1])
    jax.block_until_ready(vg(jnp.asarray(theta0)))
    t0 = time.perf_counter(); jax.block_until_ready(loss_fn(jnp.asarray(theta0))); t_fwd = time.perf_counter() - t0
    t0 = time.perf_counter(); jax.block_until_ready(vg(jnp.asarray(theta0))); t_grad = time.perf_counter() - t0
    grad_cost = t_grad / t_fwd
    print(f"# {batch} training scenarios x {args.horizon:g} s; one loss = {steps_per_eval:.3g} scenario-steps; "
          f"one gradient = {grad_cost:.1f} losses (measured)", flush=True)

    start = time.perf_counter()
    result = tune(config, train, base)
    t_gradient = time.perf_counter() - start
    evaluations = 1 + sum(1 + row["rejected"] for row in result.history)
    spent = grad_cost * steps_per_eval        # the initial evaluation
    grad_curve = [(spent, float(loss_fn(jnp.asarray(theta0))[0]))]
    for row in result.history:
        spent += grad_cost * steps_per_eval * (1 + row["rejected"])
        grad_curve.append((spent, row["loss"]))
    budget = spent
    grad_best = min(loss for _, loss in grad_curve)

    lo = np.log([config.spec.bounds[n][0] for n, s in zip(config.spec.free, config.spec.sizes(base)) for _ in range(s)])
    hi = np.log([config.spec.bounds[n][1] for n, s in zip(config.spec.free, config.spec.sizes(base)) for _ in range(s)])
    es = cma.CMAEvolutionStrategy(theta0, 0.3, {"bounds": [lo.tolist(), hi.tolist()], "seed": 1, "verbose": -9})
    cma_curve, spent_cma, best_theta, best = [], 0.0, theta0, np.inf
    start = time.perf_counter()
    while spent_cma < budget:
        candidates = es.ask()
        values = []
        for x in candidates:
            loss, trust = loss_fn(jnp.asarray(x))
            spent_cma += steps_per_eval
            # the tuner's acceptance rule: infeasible, or RK4 chattering more than at the start -> penalty
            ok = np.isfinite(float(loss)) and np.all(np.asarray(trust) <= trust0 + config.trust_tolerance)
            value = float(loss) if ok else 1e3
            values.append(value)
            cma_curve.append((spent_cma, value))
            if value < best:
                best, best_theta = value, np.asarray(x)
        es.tell(candidates, values)
    t_cma = time.perf_counter() - start

    rows = {}
    for name, gains in (("paper", base), ("gradient", result.gains),
                        ("cma-es", jax.tree.map(np.asarray, config.spec.unflatten(jnp.asarray(best_theta), base64)))):
        rows[name] = set_summary(gains, heldout, run)
    print(f"\nbudget: {budget:.3g} scenario-steps each ({evaluations} gradient evaluations; "
          f"{len(cma_curve)} CMA-ES losses); wall time gradient {t_gradient:.0f} s, CMA-ES {t_cma:.0f} s")
    print("\n| optimiser | best training loss | held-out ISE | held-out fuel | held-out violations | "
          "budget to reach the other's best |")
    print("|---|---|---|---|---|---|")
    print(f"| paper's gains | {grad_curve[0][1]:.4f} | {rows['paper']['ise']:.4g} | {rows['paper']['fuel']:.4g} | "
          f"{rows['paper']['violations']} | - |")
    print(f"| gradient (Adam) | {grad_best:.4f} | {rows['gradient']['ise']:.4g} | {rows['gradient']['fuel']:.4g} | "
          f"{rows['gradient']['violations']} | {budget_to_reach(grad_curve, best):.3g} |")
    print(f"| CMA-ES | {best:.4f} | {rows['cma-es']['ise']:.4g} | {rows['cma-es']['fuel']:.4g} | "
          f"{rows['cma-es']['violations']} | {budget_to_reach(cma_curve, grad_best):.3g} |")


if __name__ == "__main__":
    main()
