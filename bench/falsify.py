"""Worst-case search by gradient (tuning/falsify.py) against random sampling at an equal budget of simulated
scenario-steps.

    python bench/falsify.py [--starts 64] [--iterations 20] [--horizon 10] [--markdown]

For each gains setting (the paper's; the paper's with a weak K2 = 5), the search runs ``--starts`` starts for
``--iterations`` Adam steps; one iteration simulates every start once with its reverse-mode gradient, charged
at its measured cost in forward runs (value-and-gradient time / forward time, measured here). The random
sweep of the same budget simulates that many scenario-steps' worth of further scenarios of the same
distribution and seed. Reported: the worst margin each finds, the search's worst re-simulated by Kvaerno5
(confirmed: the violation or the margin holds on the accurate path), and the search's worst after the onset's
1-D grid refinement.
"""

from __future__ import annotations

import argparse
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--horizon", type=float, default=10.0)
    args = parse_and_configure(ap)

    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax.sim_config import Execution
    from elppc_jax.simulate import cast_tree
    from tuning.falsify import FalsifyConfig, search_values, evaluate_points, falsify, held_columns, refine_onset
    from tuning.sampling import ScenarioDistribution, unit_draws

    dist = ScenarioDistribution(onset=(0.25 * args.horizon, 0.75 * args.horizon))
    config = FalsifyConfig(starts=args.starts, iterations=args.iterations,
                           sim=ej.SimConfig(ej.ImplicitKick(2e-3), horizon=args.horizon))
    steps = config.sim.n_steps
    accurate = ej.SimConfig(ej.Kvaerno5(1e-6, 1e-8), horizon=args.horizon)
    lines = [f"{args.starts} starts x {args.iterations} iterations, {args.horizon:g} s scenarios, implicit-kick at "
             f"dt 2e-3, the tuner's default distribution with the onset in [{dist.onset[0]:g}, {dist.onset[1]:g}] s; "
             f"{len(jax.devices())} devices.", "",
             "| gains | search: worst margin | Kvaerno5 | after onset grid | random, same budget: worst margin "
             "(scenarios) | search's starts: worst | gradient cost (forward runs) | search s |",
             "|---|---|---|---|---|---|---|---|"]
    held = jnp.asarray(held_columns(2))
    for label, gains in (("paper", ej.paper_gains()), ("paper, K2 = 5", ej.paper_gains()._replace(K2=np.full(2, 5.0)))):
        gains_j = cast_tree(gains, jnp.float64)
        u0 = jnp.asarray(np.clip(unit_draws(config.seed, range(args.starts), 2), 1e-6, 1 - 1e-6))
        z0 = jnp.log(u0) - jnp.log1p(-u0)
        forward = jax.jit(lambda z: search_values(z, u0, held, gains_j, dist, config, Execution()).soft)
        vg = jax.jit(jax.grad(lambda z: jnp.sum(search_values(z, u0, held, gains_j, dist, config,
                                                          Execution(checkpoint=True)).soft)))

        def timed(fn) -> float:
            jax.block_until_ready(fn(z0))
            t0 = time.perf_counter()
            jax.block_until_ready(fn(z0))
            return time.perf_counter() - t0

        cost = timed(vg) / timed(forward)
        t0 = time.perf_counter()
        result = falsify(gains, dist, config)
        seconds = time.perf_counter() - t0
        budget = args.starts * steps * (1 + args.iterations) * cost
        n_random = int(budget // steps)
        u_random = unit_draws(config.seed, range(args.starts, args.starts + n_random), 2)
        random_hard = np.concatenate([evaluate_points(gains, dist, u_random[i:i + 1024], config)
                                      for i in range(0, n_random, 1024)])
        worst = result.u[result.order[:1]]
        confirmed = float(evaluate_points(gains, dist, worst, config, accurate)[0])
        _, refined = refine_onset(gains, dist, worst, config)
        lines.append(f"| {label} | {result.hard[result.order[0]]:.4f} | {confirmed:.4f} | {refined[0]:.4f} | "
                     f"{random_hard.min():.4f} ({n_random}) | {result.start_hard.min():.4f} | {cost:.1f} | "
                     f"{seconds:.0f} |")
        print(lines[-1], flush=True)
    lines += ["", "Margins are min over joints and integration nodes of 1 - |p_e| / alpha (<= 0: the envelope was "
              "crossed); lower is worse for the controller."]
    print("\n".join(lines))
    if args.markdown:
        from markdown import write_section
        write_section("falsify", "Worst-case search against random sampling (bench/falsify.py)", lines)


if __name__ == "__main__":
    main()
