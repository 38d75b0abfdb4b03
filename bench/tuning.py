"""Gradient tuning against a gradient-free optimiser (CMA-ES, package `cma`, bench-only) at equal budgets.

    pip install cma; python bench/tuning.py [--problem paper|large] [--iterations N] [--horizon 10]
                                            [--n-random 3] [--n-heldout 50] [--cma-factor F] [--tv-weight W]
                                            [--markdown]

Both minimise the same loss (tuning.objective: relative ISE/fuel/TV cost + requirement barrier + fuel budget)
over the same training set from the paper's gains, in the same log-parameters and bounds, simulated by the
tuner's own integrator (implicit-kick at the tuner's dt), under the same acceptance rule (feasible, within the
fuel budget, the integrator no less trusted than at the start; CMA-ES sees a penalty of 1e3 otherwise).
Problems: ``paper`` tunes the 7 numbers of the default (K1, K2, gamma per joint, sigma0); ``large`` tunes every
field of ``TUNABLE_FIELDS`` (12 numbers: also the differentiator's c0, c1, c2 and the adaptive estimates'
initial values mu_hat0). ``--tv-weight`` sets the objective's weight of the torque's total variation (default
0.2), the loss's rough term (bench/loss_parts.py); its table gets a section of its own.
Two budgets:
- simulated scenario-steps: one loss evaluation simulates B scenarios x N steps; one gradient evaluation is
  charged at its measured cost in forward simulations (value-and-gradient time / forward time, measured here in
  the gradient mode the tuner uses), each line-search candidate at one loss;
- wall-clock seconds after compilation, each optimiser batched as well as it can be: the gradient tuner one
  value-and-gradient program per iteration and one program for its line-search candidates, CMA-ES one program
  per generation (the whole population x the training set in one vmapped simulation).
CMA-ES runs until it has spent ``--cma-factor`` times both of the gradient run's budgets (default 1 on the
paper problem, 3 on the large one, where the question is whether the gradient tuner reaches CMA-ES's final loss
with a third of its scenario-steps; the tuner gets 90 iterations there, 30 on the paper problem). "Reached" is
also reported to ``REACH_RTOL``, with both final losses re-simulated at dt / 2 and dt / 4 to show how that
compares with the loss's own discretisation error. Both results are then simulated on the held-out set and
validated by Kvaerno5 on it (``tuning.tune_run.accurate_check``). The batch is split over the host devices as the
CLI does.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


REACH_RTOL = 1e-4     # "reached" to this relative loss: far below the loss's discretisation error (printed)


def budget_to_reach(curve: list[tuple[float, float]], target: float) -> float:
    """First budget at which the best-so-far loss of ``curve`` [(budget, loss)] is <= target (inf if never)."""
    best = float("inf")
    for budget, loss in curve:
        best = min(best, loss)
        if best <= target:
            return budget
    return float("inf")


def best_within(curve: list[tuple[float, float]], limit: float) -> float:
    """Lowest loss of ``curve`` at a budget <= limit."""
    return min([loss for budget, loss in curve if budget <= limit], default=float("inf"))


def reach_sentence(who: str, target: str, steps: float, seconds: float, budget: str) -> str:
    """'- WHO needs N scenario-steps and S s to reach TARGET', or that it does not within ``budget`` (never 'inf')."""
    if not math.isfinite(steps):
        return f"- {who} does not reach {target} within {budget}."
    return f"- {who} needs {steps:.3g} scenario-steps and {seconds:.0f} s to reach {target}."


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", choices=("paper", "large"), default="paper")
    ap.add_argument("--iterations", type=int, default=None, help="the tuner's (default 30 paper, 90 large)")
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--n-random", type=int, default=3)
    ap.add_argument("--n-heldout", type=int, default=50)
    ap.add_argument("--tv-weight", type=float, default=None, help="the objective's w_tv (default: its default)")
    ap.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default: cma's, 4 + 3 ln n)")
    ap.add_argument("--cma-factor", type=float, default=None,
                    help="CMA-ES's budgets as multiples of the gradient run's (default 1 paper, 3 large)")
    args = parse_and_configure(ap)
    factor = args.cma_factor if args.cma_factor is not None else (1.0 if args.problem == "paper" else 3.0)
    iterations = args.iterations if args.iterations is not None else (30 if args.problem == "paper" else 90)

    import cma
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax.simulate import cast_tree
    from tuning.objective import evaluate
    from tuning.parameters import DEFAULT_FREE
    from tuning.programs import cost_scale, make_value_and_grad
    from tuning.tune import resolve_mode, tune
    from tuning.tune_run import accurate_check, set_summary
    from tuning_problem import bench_problem

    free = DEFAULT_FREE if args.problem == "paper" else ej.TUNABLE_FIELDS
    run, train, heldout = bench_problem(free, args.horizon, iterations, args.n_random, args.n_heldout,
                                        args.tv_weight)
    config = run.tune
    sim = config.sim
    base = ej.paper_gains()
    batch = int(np.shape(train.p0)[0])
    steps_per_eval = batch * sim.n_steps
    scale = cost_scale(base, train, sim, config.objective)
    theta0 = config.spec.flatten(base)
    n_params = theta0.size
    scen64, base64 = cast_tree(train, jnp.float64), cast_tree(base, jnp.float64)

    def training_evaluation(step_config, step_scale):
        """gains -> the objective's Evaluation on the training set, simulated with ``step_config`` (the cost scale
        ``step_scale`` is closed over: a constant of the program, whatever devices it lives on)."""
        def evaluation(gains):
            tr, m = ej.simulate_batch(gains, scen64, config=step_config, record=True)
            return evaluate(tr, m, step_scale, config.objective, scen64.faults.onset)
        return evaluation

    tuner_evaluation = training_evaluation(sim, scale)

    def loss_and_trust(theta):
        ev = tuner_evaluation(config.spec.unflatten(theta, base64))
        return jnp.where(ev.feasible, ev.loss, jnp.inf), ev.trust

    loss_fn = jax.jit(loss_and_trust)
    population_fn = jax.jit(jax.vmap(loss_and_trust))     # a CMA-ES generation in one program

    def timed(fn, x) -> float:
        jax.block_until_ready(fn(x))
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        return time.perf_counter() - t0

    mode = resolve_mode(config, n_params)
    vg = make_value_and_grad(config, base, train, scale, mode)
    trust0 = np.asarray(loss_fn(jnp.asarray(theta0))[1])
    t_fwd, t_grad = timed(loss_fn, jnp.asarray(theta0)), timed(vg, jnp.asarray(theta0))
    grad_cost = t_grad / t_fwd
    header = (f"{args.problem} problem: {n_params} tuned numbers ({', '.join(free)}); {batch} training scenarios x "
              f"{args.horizon:g} s, {sim.integrator.name} at dt = {sim.dt:g} s, {len(jax.devices())} devices; one "
              f"loss = {steps_per_eval:.3g} scenario-steps ({t_fwd:.3f} s); one {mode}-mode gradient = "
              f"{grad_cost:.1f} losses ({t_grad:.3f} s, measured)")
    print("# " + header, flush=True)
    start_loss = float(loss_fn(jnp.asarray(theta0))[0])

    tune(replace(config, iterations=1), train, base)      # compiles the line search's programs, not charged
    result = tune(config, train, base)
    spent, seconds = grad_cost * steps_per_eval, t_grad      # the initial value and gradient
    grad_curve, grad_clock = [(spent, start_loss)], [(seconds, start_loss)]
    for row in result.history:
        spent += steps_per_eval * (grad_cost * row["gradients"] + row["losses"])   # line-search losses: 1 each
        seconds += row["seconds"]
        grad_curve.append((spent, row["loss"]))
        grad_clock.append((seconds, row["loss"]))
    budget, wall_budget = grad_curve[-1][0], grad_clock[-1][0]
    grad_best = min(loss for _, loss in grad_curve)
    print(f"gradient tuner: {result.status} after {len(result.history)} iterations, loss {grad_best:.4f}, "
          f"{budget:.3g} scenario-steps, {wall_budget:.0f} s", flush=True)

    lo, hi = config.spec.log_bounds(base)
    options = {"bounds": [lo.tolist(), hi.tolist()], "seed": 1, "verbose": -9}
    if args.popsize:
        options["popsize"] = args.popsize
    es = cma.CMAEvolutionStrategy(theta0, 0.3, options)
    popsize = es.popsize
    jax.block_until_ready(population_fn(jnp.asarray(np.tile(theta0, (popsize, 1)))))   # compile
    cma_curve, cma_clock, spent_cma, clock, best_theta, best = [], [], 0.0, 0.0, theta0, float("inf")
    while spent_cma < factor * budget or clock < factor * wall_budget:
        candidates = es.ask()
        t0 = time.perf_counter()
        losses, trusts = jax.device_get(population_fn(jnp.asarray(np.array(candidates))))
        clock += time.perf_counter() - t0
        values = []
        for x, loss, trust in zip(candidates, losses, trusts):
            spent_cma += steps_per_eval
            ok = np.isfinite(float(loss)) and np.all(trust <= trust0 + config.trust_tolerances)
            value = float(loss) if ok else 1e3
            values.append(value)
            cma_curve.append((spent_cma, value))
            cma_clock.append((clock, value))
            if value < best:
                best, best_theta = value, np.asarray(x)
        es.tell(candidates, values)
    cma_steps_best, cma_clock_best = best_within(cma_curve, budget), best_within(cma_clock, wall_budget)
    cma_final = best
    print(f"CMA-ES (popsize {popsize}): {len(cma_curve)} losses, {spent_cma:.3g} scenario-steps, {clock:.0f} s, "
          f"final loss {cma_final:.4f}", flush=True)

    cma_gains = jax.tree.map(np.asarray, config.spec.unflatten(jnp.asarray(best_theta), base64))
    rows, checks = {}, {}
    for name, gains in (("paper", base), ("gradient", result.gains), ("cma-es", cma_gains)):
        rows[name] = set_summary(gains, heldout, run)
        if name != "paper":
            checks[name] = accurate_check(gains, heldout, rows[name], run)

    def validated(name: str) -> str:
        c = checks[name]
        verdict = "validated" if c["validated"] else "NOT validated"
        return (f"{verdict} (Kvaerno5 on {c['checked']} flagged + {c['sampled']} sampled: ISE "
                f"{100 * c['change_ise']:+.2f} %, fuel {100 * c['change_fuel']:+.2f} %)")

    paper = rows["paper"]
    lines = [header + ".", "",
             f"Budgets: the gradient run's {budget:.3g} scenario-steps ({sum(r['gradients'] for r in result.history)} "
             f"value-and-gradients + {sum(r['losses'] for r in result.history)} line-search losses, "
             f"{len(result.history)} iterations, {result.status}) and {wall_budget:.0f} s of its loop; CMA-ES "
             f"(`cma`, popsize {popsize}) ran {len(cma_curve)} losses: {spent_cma:.3g} scenario-steps, {clock:.0f} s.",
             "",
             "| optimiser | training loss at the steps budget | at the wall-clock budget | final | "
             "held-out ISE | held-out fuel | held-out violations | Kvaerno5 check |",
             "|---|---|---|---|---|---|---|---|",
             f"| paper's gains | {start_loss:.4f} | {start_loss:.4f} | - | {paper['ise']:.4g} | {paper['fuel']:.4g} | "
             f"{paper['violations']} | - |"]
    for name, label, steps_best, clock_best, final in (
            ("gradient", "gradient (Adam then L-BFGS, line search: the tuner)", grad_best, grad_best, grad_best),
            ("cma-es", "CMA-ES", cma_steps_best, cma_clock_best, cma_final)):
        r = rows[name]
        d_ise, d_fuel = 100 * (r["ise"] / paper["ise"] - 1), 100 * (r["fuel"] / paper["fuel"] - 1)
        lines.append(f"| {label} | {steps_best:.4f} | {clock_best:.4f} | {final:.4f} | {r['ise']:.4g} "
                     f"({d_ise:+.1f} %) | {r['fuel']:.4g} ({d_fuel:+.1f} %) | {r['violations']} | "
                     f"{validated(name)} |")
    steps_to_cma = budget_to_reach(grad_curve, cma_final)

    def loss_at(dt: float, gains) -> float:
        """The training loss with the tuner's integrator at step dt (and the cost scale at that step)."""
        refined = replace(sim, integrator=replace(sim.integrator, dt=dt))
        evaluation = training_evaluation(refined, cost_scale(base, train, refined, config.objective))
        return float(jax.jit(evaluation)(cast_tree(gains, jnp.float64)).loss)

    refinement = {name: [loss_at(sim.dt / k, gains) for k in (1, 2, 4)]
                  for name, gains in (("gradient", result.gains), ("cma-es", cma_gains))}
    (g1, g2, g4), (c1, c2, c4) = refinement["gradient"], refinement["cma-es"]
    steps_within = budget_to_reach(grad_curve, cma_final * (1 + REACH_RTOL))

    def gains_text(gains) -> str:
        return ", ".join(f"{name} {np.array2string(np.asarray(getattr(gains, name)), precision=4)}" for name in free)

    lines += ["",
              f"- At equal scenario-steps the gradient tuner's loss is {grad_best:.4f} against CMA-ES's "
              f"{cma_steps_best:.4f} ({'lower' if grad_best < cma_steps_best else 'NOT lower'}); at equal wall-clock "
              f"{grad_best:.4f} against {cma_clock_best:.4f} "
              f"({'lower' if grad_best < cma_clock_best else 'NOT lower'}).",
              reach_sentence("CMA-ES", "the gradient tuner's loss", budget_to_reach(cma_curve, grad_best),
                             budget_to_reach(cma_clock, grad_best), f"its {factor:g}x budget"),
              f"- The gradient tuner reaches CMA-ES's final loss {cma_final:.4f} "
              + (f"after {steps_to_cma:.3g} scenario-steps: {steps_to_cma / spent_cma:.3g} of CMA-ES's "
                 f"{spent_cma:.3g}" if math.isfinite(steps_to_cma) else "not at all within its run")
              + (f"; to within {REACH_RTOL:g} (relative) after {steps_within:.3g}: {steps_within / spent_cma:.3g} of "
                 f"them." if math.isfinite(steps_within) else f"; nor to within {REACH_RTOL:g} (relative)."),
              f"- Both finals re-simulated at dt / 2 and dt / 4 (the cost scale at the same step): gradient {g1:.6f} "
              f"-> {g2:.6f} -> {g4:.6f}, CMA-ES {c1:.6f} -> {c2:.6f} -> {c4:.6f}; their difference {g1 - c1:+.2e} at "
              f"dt, {g2 - c2:+.2e} and {g4 - c4:+.2e} refined, against the loss's own discretisation error "
              f"{abs(g1 - g2):.2e} (dt -> dt / 2).",
              f"- Tuned gains: gradient {gains_text(result.gains)}; CMA-ES {gains_text(cma_gains)}."]
    print("\n" + "\n".join(lines))
    if args.markdown:
        from markdown import write_section
        title = {"paper": "Gradient tuner against CMA-ES, the 7-number problem (bench/tuning.py)",
                 "large": "Gradient tuner against CMA-ES, the 12-number problem (bench/tuning.py --problem large)"}
        name, heading = f"tuning-{args.problem}", title[args.problem]
        if args.tv_weight is not None:
            name, heading = f"{name}-tv{args.tv_weight:g}", f"{heading}, TV weight {args.tv_weight:g}"
        write_section(name, heading, lines)


if __name__ == "__main__":
    main()
