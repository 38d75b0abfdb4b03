"""Worst-case search by gradient (tuning/falsify.py) against random sampling and CMA-ES at an equal budget of
simulated scenario-steps, and its known answers.

    python bench/falsify.py [--starts 12] [--iterations 6] [--horizon 5] [--sweep 10000] [--tuned GAINS] [--markdown]
                            [--rows pd paper weak tuned] [--no-known-answers] [--learning-rate X] [--patience N]

Budget: the search's random screen (``--screen`` x starts forward runs, whose worst become the starts), one gradient
evaluation of every start per iteration, charged at its measured cost in forward runs (value-and-gradient time /
forward time of the same batch, measured here), and the onset grid of its ``top`` worst points (as ``elppc falsify``
does: ``onset_points`` + 1 forward runs each): screen + starts x (1 + iterations) x that cost + top x (onset_points
+ 1), in scenarios of the same horizon and integrator (``tuning.falsify_run.search_budget``). Compared at that
budget: a random sample of the same distribution (the stream's first scenarios, the screen's included) and CMA-ES
(the bench extra's ``cma``; every draw of the unit cube, the reference family and the onset included, popsize =
starts, bounds [0, 1]); and a random sweep of ``--sweep`` scenarios, of which the search uses the stated fraction.
Known answers, searched and confirmed by Kvaerno5 (violation, numerical or holds) with the iteration at which the
search first crossed: the PD baseline (``controller = "pd"``) against the envelope, and the paper's controller with
a weak K2 against a requirement stricter than its envelope (``--requirement-margin``: |e| <= (1 - m) alpha(t)),
beside the paper's K2 on the same requirement. Against its own envelope the paper's controller holds for any
K2 > 0 (its barrier), which the first table's weak-K2 row shows.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=12)
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--screen", type=int, default=8, help="scenarios screened per start (1: no screen)")
    ap.add_argument("--horizon", type=float, default=5.0)
    ap.add_argument("--sweep", type=int, default=10000)
    ap.add_argument("--weak-k2", type=float, default=5.0, dest="weak_k2")
    ap.add_argument("--objectives", nargs="+", default=["margin", "peak_torque", "torque_variation"],
                    help="settling and recovery are censored at the 5 s horizon for every method")
    ap.add_argument("--tuned", default=None, help="a gains file (e.g. runs/tune/gains.toml) for a tuned row")
    ap.add_argument("--requirement-margin", type=float, default=0.3, dest="requirement_margin",
                    help="the weak-K2 known answer's requirement: |e| <= (1 - this) alpha(t)")
    ap.add_argument("--rows", nargs="+", default=["pd", "paper", "weak", "tuned"],
                    choices=["pd", "paper", "weak", "tuned"], help="controller rows of the first table (tuned: with "
                    "--tuned)")
    ap.add_argument("--no-known-answers", action="store_false", dest="known_answers",
                    help="leave out the known-answer table")
    ap.add_argument("--learning-rate", type=float, default=None, dest="learning_rate",
                    help="the search's learning rate (default: falsify's)")
    ap.add_argument("--patience", type=int, default=None, help="the search's patience (default: falsify's)")
    args = parse_and_configure(ap)

    import cma
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax.simulate import cast_tree
    from elppc_jax.sim_config import Execution
    from tuning.falsify import FalsifyConfig, confirm, evaluate_points, falsify, held_columns, refine_onset, \
        search_values, start_points
    from tuning.falsify_run import gradient_cost, search_budget
    from tuning.objective import ObjectiveConfig
    from tuning.sampling import ScenarioDistribution, n_draws, unit_draws

    dist = ScenarioDistribution(onset=(0.25 * args.horizon, 0.75 * args.horizon))
    sim = ej.SimConfig(ej.ImplicitKick(2e-3), horizon=args.horizon)
    config = FalsifyConfig(starts=args.starts, iterations=args.iterations, screen=args.screen, sim=sim)
    config = replace(config, **{k: getattr(args, k) for k in ("learning_rate", "patience")
                                if getattr(args, k) is not None})
    width = n_draws(2)

    def forward_seconds(gains, config_) -> float:
        """One forward run of the search's batch (the program the search differentiates, without gradient)."""
        u0 = jnp.asarray(start_points(config_, 2))
        held, gains_j = jnp.asarray(held_columns(2)), cast_tree(gains, jnp.float64)
        program = jax.jit(lambda u: search_values(u, u0, held, gains_j, dist, config_, Execution()).hard)
        jax.block_until_ready(program(u0))
        times = []
        for _ in range(5):                     # the median of 5: one call of a small batch is noisy
            t0 = time.perf_counter()
            jax.block_until_ready(program(u0))
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    def sweep_values_of(gains, count: int, config_) -> np.ndarray:
        """The values of the stream's scenarios 0..count - 1 (the screen's first): a random sample of any
        budget is a prefix."""
        chunk = 1024
        return np.concatenate([evaluate_points(gains, dist, unit_draws(config_.seed, range(i, min(i + chunk, count)),
                                                                       2), config_) for i in range(0, count, chunk)])

    def cma_worst(gains, evaluations: int, config_) -> float:
        es = cma.CMAEvolutionStrategy(np.full(width, 0.5), 0.25, {"bounds": [0, 1], "popsize": config_.starts,
                                                                   "seed": 1, "verbose": -9})
        worst, done = np.inf, 0
        while done + config_.starts <= evaluations:
            xs = np.clip(np.asarray(es.ask()), 0, 1)
            values = evaluate_points(gains, dist, xs, config_)
            es.tell(list(xs), [float(v) for v in values])
            worst, done = min(worst, float(np.min(values))), done + config_.starts
        return worst

    paper = ej.paper_gains()
    weak = paper._replace(K2=np.full(2, args.weak_k2))
    controllers = [("PD", paper, "pd", "pd"), ("paper", paper, "paper", "paper"),
                   (f"paper, K2 = {args.weak_k2:g}", weak, "paper", "weak")]
    if args.tuned:
        from tuning.config import load_gains
        controllers.append((f"tuned ({args.tuned})", load_gains(args.tuned), "paper", "tuned"))
    controllers = [(label, gains, controller) for label, gains, controller, row in controllers if row in args.rows]
    screened = f" (the worst of a screen of {args.screen * args.starts})" if args.screen > 1 else ""
    lines = [f"{args.starts} starts{screened} x {args.iterations} iterations (projected Adam, learning rate "
             f"{config.learning_rate:g}, patience {config.patience}, soft-min sharpness annealed from "
             f"{config.sharpness:g} to a gap of "
             f"{config.gap_tolerance:g}), then the onset of its {config.top} worst on a {config.onset_points}-value "
             f"grid (as elppc falsify), {args.horizon:g} s scenarios, implicit-kick at dt 2e-3, the tuner's default "
             f"distribution with the onset in [{dist.onset[0]:g}, {dist.onset[1]:g}] s; {len(jax.devices())} "
             f"devices. Budgets in scenarios of this horizon and integrator, the screen and the onset grid "
             f"included. Values are "
             f"minimised: the envelope margin, or minus a requirement metric (N m for peak torque and torque "
             f"variation).",
             "", "| controller | objective | search (Kvaerno5) | random, same budget | CMA-ES, same budget | "
             f"sweep of {args.sweep} | budget (share of the sweep) | gradient cost (forward runs) | soft-hard gap at "
             "the end | search wins |", "|---|---|---|---|---|---|---|---|---|---|"]
    wins = []
    for label, gains, controller in controllers:
        for objective in args.objectives:
            config_ = replace(config, objective=objective, sim=replace(sim, controller=controller))
            result = falsify(gains, dist, config_)
            cost = gradient_cost(result.history, forward_seconds(gains, config_))
            budget = search_budget(config_, cost)        # the onset grid of the top points included
            refined_u, refined = refine_onset(gains, dist, result.u[result.order[:config_.top]], config_,
                                              points=config_.onset_points)
            worst = refined_u[np.argmin(refined)][None]
            found = min(float(result.hard.min()), float(refined.min()))
            values = sweep_values_of(gains, max(args.sweep, budget), config_)
            rand, sweep = float(values[:budget].min()), float(values[:args.sweep].min())
            cmaes = cma_worst(gains, budget, config_)
            checked = confirm(gains, dist, worst, config_)
            won = found <= min(rand, cmaes, sweep) and budget <= args.sweep / 10
            wins.append(won)
            verdict = f", {checked.verdict[0]}" if objective == "margin" else ""
            lines.append(f"| {label} | {objective} | {found:.4f} ({checked.accurate[0]:.4f}{verdict}) | "
                         f"{rand:.4f} | {cmaes:.4f} | {sweep:.4f} | {budget} ({100 * budget / args.sweep:.1f} %) | "
                         f"{cost:.1f} | {result.history[-1]['soft_gap']:.2g} | {'yes' if won else '**no**'} |")
            print(lines[-1], flush=True)
    lines += ["", f"The search wins on {sum(wins)} of {len(wins)} rows: at or below random and CMA-ES at its budget "
              f"and the sweep of {args.sweep} with at most a tenth of its scenario-steps, all on the search's "
              "integrator; Kvaerno5 confirms the search's worst."]
    if not args.known_answers:
        print("\n".join(lines))
        return
    lines += ["", "| known answer | envelope | margin of the starts | iteration of the first crossing | worst margin | "
              "Kvaerno5 | verdict |", "|---|---|---|---|---|---|---|"]
    pd_search = replace(config, sim=replace(sim, controller="pd"))
    fraction = 1 - args.requirement_margin
    strict = replace(config, envelope="requirement", requirement=ObjectiveConfig(margin=args.requirement_margin))
    strict_label = f"requirement \\|e\\| <= {fraction:g} alpha(t)"
    for label, envelope, gains, config_ in (("PD baseline", "controller", paper, pd_search),
                                            (f"paper, K2 = {args.weak_k2:g}", strict_label, weak, strict),
                                            ("paper (K2 = 100)", strict_label, paper, strict)):
        result = falsify(gains, dist, config_)
        crossed = [row["iteration"] for row in result.history if row["best"] <= 0]
        checked = confirm(gains, dist, result.u[result.order[:1]], config_)
        lines.append(f"| {label} | {envelope} | {result.start_hard.min():.4f} | {crossed[0] if crossed else 'none'} "
                     f"| {result.hard.min():.4f} | {checked.accurate[0]:.4f} | {checked.verdict[0]} |")
        print(lines[-1], flush=True)
    lines += ["", "Margins are min over joints and integration nodes of 1 - |p_e| / alpha (<= 0: the envelope was "
              "crossed); lower is worse for the controller. Iteration 0 is the starts themselves. Against its own "
              "envelope the paper's controller holds for any K2 > 0 within the distribution's assumptions (its "
              "barrier; the K2 row of the first table), so its weak-K2 known answer is a requirement stricter than "
              f"that envelope, |e| <= {fraction:g} alpha(t), which the paper's K2 meets and the weak K2 does not."]
    print("\n".join(lines))
    if args.markdown:
        from markdown import write_section
        write_section("falsify", "Worst-case search against random sampling and CMA-ES (bench/falsify.py)", lines)


if __name__ == "__main__":
    main()
