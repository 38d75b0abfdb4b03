"""Gradient tuning against a gradient-free optimiser (CMA-ES, package `cma`, bench-only) at equal budgets.

    pip install cma; python bench/tuning.py [--iterations 30] [--horizon 10] [--n-random 3] [--n-heldout 50]

Both minimise the same loss (tuning.objective: relative ISE/fuel/TV cost + requirement barrier) over the same
training set from the paper's gains, in the same log-parameters and bounds, under the same acceptance rule
(feasible, RK4 no less trusted than at the start; CMA-ES sees a penalty of 1e3 otherwise). Two budgets:
- simulated scenario-steps: one loss evaluation simulates B scenarios x N steps; one gradient evaluation is
  charged at its measured cost in forward simulations (value-and-gradient time / forward time, measured here),
  each line-search candidate at one loss;
- wall-clock seconds after compilation, with each optimiser batched as well as it can be: the gradient tuner
  one value-and-gradient program per iteration, CMA-ES one program per generation (the whole population x the
  training set in one vmapped simulation). CMA-ES gets the gradient run's loop time.
The gradient tuner runs twice: with its default line search and without it (a step halved on each rejection).
Prints the best training loss each reaches, the held-out ISE and fuel of each result, and the budget each needs
to reach the other's loss. Both run with the batch split over 2 host devices (as the CLI does).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def budget_to_reach(curve: list[tuple[float, float]], target: float) -> float:
    """First budget at which the best-so-far loss of ``curve`` [(budget, loss)] is <= target (inf if never)."""
    best = float("inf")
    for budget, loss in curve:
        best = min(best, loss)
        if best <= target:
            return budget
    return float("inf")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--n-random", type=int, default=3)
    ap.add_argument("--n-heldout", type=int, default=50)
    ap.add_argument("--popsize", type=int, default=9)
    args = parse_and_configure(ap)

    import cma
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax.simulate import cast_tree
    from tuning.objective import evaluate
    from tuning.tune import TuneConfig, cost_scale, make_value_and_grad, tune
    from tuning.tune_run import TuneRunConfig, scenario_sets, set_summary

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

    def loss_and_trust(theta):
        tr, m = ej.simulate_batch(config.spec.unflatten(theta, base64), scen64, config=sim,
                                  record=True)
        ev = evaluate(tr, m, scale, config.objective)
        return ev.loss, ev.trust

    loss_fn = jax.jit(loss_and_trust)
    population_fn = jax.jit(jax.vmap(loss_and_trust))     # a CMA-ES generation in one program

    def timed(fn, x) -> float:
        jax.block_until_ready(fn(x))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        return time.perf_counter() - t0

    vg = make_value_and_grad(config, base, train, scale, "reverse")
    trust0 = np.asarray(loss_fn(jnp.asarray(theta0))[1])
    t_fwd, t_grad = timed(loss_fn, jnp.asarray(theta0)), timed(vg, jnp.asarray(theta0))
    grad_cost = t_grad / t_fwd
    print(f"# {batch} training scenarios x {args.horizon:g} s, {len(jax.devices())} devices; one loss = "
          f"{steps_per_eval:.3g} scenario-steps ({t_fwd:.3f} s); one gradient = {grad_cost:.1f} losses "
          f"({t_grad:.3f} s, measured)", flush=True)

    start_loss = float(loss_fn(jnp.asarray(theta0))[0])

    def gradient_run(cfg):
        """tune() with ``cfg``; its curves of (scenario-steps, loss) and (loop seconds, loss)."""
        res = tune(cfg, train, base)
        spent, seconds = grad_cost * steps_per_eval, 0.0        # the initial evaluation
        curve, clock_curve = [(spent, start_loss)], [(0.0, start_loss)]
        for row in res.history:
            spent += steps_per_eval * (grad_cost * row["gradients"] + row["losses"])   # line-search losses: 1 each
            seconds += row["seconds"]
            curve.append((spent, row["loss"]))
            clock_curve.append((seconds, row["loss"]))
        return res, curve, clock_curve

    # without the line search first: its compile is not charged to the default run either way (per-row seconds)
    halving, halving_curve, halving_clock = gradient_run(replace(config, line_search=()))
    result, grad_curve, grad_clock = gradient_run(config)
    budget, wall_budget = grad_curve[-1][0], grad_clock[-1][0]
    evaluations = sum(row["gradients"] for row in result.history)
    grad_best = min(loss for _, loss in grad_curve)
    halving_best = min(loss for _, loss in halving_curve)

    sizes = config.spec.sizes(base)
    lo = np.log([config.spec.bounds[n][0] for n, s in zip(config.spec.free, sizes) for _ in range(s)])
    hi = np.log([config.spec.bounds[n][1] for n, s in zip(config.spec.free, sizes) for _ in range(s)])
    es = cma.CMAEvolutionStrategy(theta0, 0.3, {"bounds": [lo.tolist(), hi.tolist()], "seed": 1, "verbose": -9,
                                                "popsize": args.popsize})
    jax.block_until_ready(population_fn(jnp.asarray(np.tile(theta0, (args.popsize, 1)))))   # compile
    cma_curve, cma_clock, spent_cma, clock, best_theta, best = [], [], 0.0, 0.0, theta0, float("inf")
    while spent_cma < budget or clock < wall_budget:
        candidates = es.ask()
        t0 = time.perf_counter()
        losses, trusts = jax.device_get(population_fn(jnp.asarray(np.array(candidates))))
        clock += time.perf_counter() - t0
        values = []
        for x, loss, trust in zip(candidates, losses, trusts):
            spent_cma += steps_per_eval
            # the tuner's acceptance rule: infeasible, or RK4 chattering more than at the start -> penalty
            ok = np.isfinite(float(loss)) and np.all(trust <= trust0 + config.trust_tolerances)
            value = float(loss) if ok else 1e3
            values.append(value)
            cma_curve.append((spent_cma, value))
            cma_clock.append((clock, value))
            if value < best:
                best, best_theta = value, np.asarray(x)
        es.tell(candidates, values)

    def best_within(curve, limit):
        return min([loss for b, loss in curve if b <= limit], default=float("inf"))

    cma_steps_best, cma_clock_best = best_within(cma_curve, budget), best_within(cma_clock, wall_budget)
    rows = {}
    for name, gains in (("paper", base), ("gradient", result.gains), ("halving", halving.gains),
                        ("cma-es", jax.tree.map(np.asarray, config.spec.unflatten(jnp.asarray(best_theta), base64)))):
        rows[name] = set_summary(gains, heldout, run)
    print(f"\nbudgets: {budget:.3g} scenario-steps ({evaluations} gradient evaluations + "
          f"{sum(row['losses'] for row in result.history)} line-search losses) and {wall_budget:.0f} s "
          f"(the gradient run's loop); CMA-ES ran {len(cma_curve)} losses, {clock:.0f} s")
    print("\n| optimiser | best training loss (steps budget) | (wall-clock budget) | held-out ISE | held-out fuel | "
          "held-out violations | scenario-steps to reach the other's best | seconds to reach it |")
    print("|---|---|---|---|---|---|---|---|")
    paper = rows["paper"]
    print(f"| paper's gains | {start_loss:.4f} | {start_loss:.4f} | {paper['ise']:.4g} | {paper['fuel']:.4g} | "
          f"{paper['violations']} | - | - |")
    for name, label, steps_best, clock_best, curve, clk, other in (
            ("gradient", "gradient (clip + Adam + line search, default)", grad_best, grad_best, grad_curve,
             grad_clock, min(cma_steps_best, cma_clock_best)),
            ("halving", f"gradient without line search ({halving_curve[-1][0]:.3g} steps, "
             f"{halving_clock[-1][0]:.0f} s)", halving_best, halving_best, halving_curve, halving_clock,
             min(cma_steps_best, cma_clock_best)),
            ("cma-es", f"CMA-ES (`cma`, popsize {args.popsize})", cma_steps_best, cma_clock_best, cma_curve,
             cma_clock, grad_best)):
        r = rows[name]
        d_ise, d_fuel = 100 * (r["ise"] / paper["ise"] - 1), 100 * (r["fuel"] / paper["fuel"] - 1)
        print(f"| {label} | {steps_best:.4f} | {clock_best:.4f} | {r['ise']:.4g} ({d_ise:+.1f} %) | "
              f"{r['fuel']:.4g} ({d_fuel:+.1f} %) | {r['violations']} | {budget_to_reach(curve, other):.3g} | "
              f"{budget_to_reach(clk, other):.1f} |")
    print("\n(CMA-ES's held-out row is its best point over the longer of the two budgets.)")


if __name__ == "__main__":
    main()
