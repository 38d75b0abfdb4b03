"""Which terms of the tuner's loss are rough, and whether the roughness is the integrator's or the model's.

    python bench/loss_parts.py [--point K1a,K1b,K2a,K2b,gamma_a,gamma_b,sigma0 ...] [--markdown]

On bench/tuning.py's 7-number problem (its 6 training scenarios x 10 s, implicit-kick at the tuner's dt), at the
paper's gains, at the end of a default tuner run and at each ``--point``: along one random unit direction e in
theta = log(gains), each cost term's exact directional derivative (forward mode, implicit-kick) against its central
differences at h = 1e-2 ... 1e-5, by implicit-kick and by Kvaerno5 (rtol 1e-8, the accurate path). Terms: the
mean over the scenarios of ISE, fuel and TV relative to the paper's gains' (the tuner's cost terms) and the fuel
ratio of the fuel budget. A term whose central differences agree across h and with its exact derivative is
smooth at the scales the tuner's steps take (1e-3 to 1e-1); one whose implicit-kick differences disagree with
Kvaerno5's is rough because of the fixed-step scheme, one whose Kvaerno5 differences vary with h is rough in the
model itself (the torque's total variation on a grid).
"""

from __future__ import annotations

import argparse
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script

STEPS = (1e-2, 1e-3, 1e-4, 1e-5)
TERMS = ("ISE", "fuel", "TV", "fuel ratio")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--point", action="append", default=[], help="gains K1,K1,K2,K2,gamma,gamma,sigma0 to add")
    args = parse_and_configure(ap)

    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax.simulate import cast_tree
    from tuning.parameters import DEFAULT_FREE
    from tuning.programs import cost_scale
    from tuning.tune import tune
    from tuning_problem import bench_problem

    run, train, _ = bench_problem(DEFAULT_FREE)
    config = run.tune
    base = ej.paper_gains()
    # host arrays: no device of their own
    scale = jax.device_get(cost_scale(base, train, config.sim, config.objective))
    base64 = cast_tree(base, jnp.float64)
    scenarios = cast_tree(train, jnp.float64)

    def terms(metrics) -> jax.Array:
        return jnp.stack([jnp.mean(metrics.ise / scale.ise), jnp.mean(metrics.fuel / scale.fuel),
                          jnp.mean(metrics.tv_total / scale.tv), jnp.mean(metrics.fuel) / jnp.mean(scale.fuel)])

    def fixed_step(theta):
        _, m = ej.simulate_batch(config.spec.unflatten(theta, base64), scenarios, config=config.sim)
        return terms(m)

    value, jacobian = jax.jit(fixed_step), jax.jit(jax.jacfwd(fixed_step))
    accurate_sim = ej.SimConfig(ej.Kvaerno5(), horizon=config.sim.horizon)

    def accurate(theta) -> np.ndarray:
        gains = jax.tree.map(np.asarray, config.spec.unflatten(jnp.asarray(theta), base64))
        return np.asarray(terms(ej.simulate(gains, train, config=accurate_sim, record=False).metrics))

    t0 = time.perf_counter()
    result = tune(config, train, base)
    points = {"paper's gains": config.spec.flatten(base),
              f"the tuner's end ({result.status}, {len(result.history)} iterations)": config.spec.flatten(result.gains)}
    for text in args.point:
        numbers = [float(x) for x in text.split(",")]
        points["gains " + text] = np.log(np.array(numbers))
    print(f"# tuner run {time.perf_counter() - t0:.0f} s", flush=True)

    direction = np.random.default_rng(0).standard_normal(len(points["paper's gains"]))
    direction /= np.linalg.norm(direction)
    lines = ["Directional derivative of each cost term along a random unit direction in log-gains: exact (forward "
             "mode, implicit-kick at dt 2e-3) and central differences (implicit-kick / Kvaerno5) at step h.", "",
             "| point | term | exact | " + " | ".join(f"h = {h:g}" for h in STEPS) + " |",
             "|---|---|---|" + "---|" * len(STEPS)]
    for label, theta in points.items():
        exact = np.asarray(jacobian(jnp.asarray(theta))) @ direction
        fixed, accurate_cd = [], []
        for h in STEPS:
            plus, minus = theta + h * direction, theta - h * direction
            fixed.append((np.asarray(value(jnp.asarray(plus))) - np.asarray(value(jnp.asarray(minus)))) / (2 * h))
            accurate_cd.append((accurate(plus) - accurate(minus)) / (2 * h))
            print(f"{label}: h {h:g} done ({time.perf_counter() - t0:.0f} s)", flush=True)
        gains = ", ".join(f"{np.exp(x):.4g}" for x in theta)
        for k, term in enumerate(TERMS):
            cells = " | ".join(f"{f[k]:.4g} / {a[k]:.4g}" for f, a in zip(fixed, accurate_cd))
            lines.append(f"| {label} ({gains}) | {term} | {exact[k]:.4g} | {cells} |" if k == 0 else
                         f"| | {term} | {exact[k]:.4g} | {cells} |")
    print("\n".join(lines))
    if args.markdown:
        from markdown import write_section
        write_section("loss-parts", "Which terms of the tuner's loss are rough (bench/loss_parts.py)", lines)


if __name__ == "__main__":
    main()
