"""Cost of the tuner's exact gradients through the 20 s simulation, against its forward program in the same run.

    python bench/gradient.py [--batches 12 64 256] [--free paper large] [--modes forward reverse]
                             [--horizon 20] [--devices N] [--markdown]

Times the tuner's own programs (``tuning.programs``, the default objective with its requirements, implicit-kick
at dt 2e-3) on the tuner's scenario distribution: the forward program (one loss), forward mode (jacfwd: one
tangent per tuned number) and reverse mode (per-scenario vector-Jacobian products over checkpointed blocks), for
the paper's 7 tuned numbers (K1, K2, gamma, sigma0) and 12 (also c0, c1, c2, mu_hat0). Per row: the steady time,
value-and-gradient / forward, value-and-gradient scenario-steps per second, and the compile time (first call
minus a steady call; no persistent compilation cache). Checks that both modes give the same gradient.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script

FREE = {"paper": ("K1", "K2", "gamma", "sigma0"),
        "large": ("K1", "K2", "gamma", "sigma0", "c0", "c1", "c2", "mu_hat0")}


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="+", default=[12, 64, 256])
    ap.add_argument("--free", nargs="+", default=["paper", "large"], choices=sorted(FREE))
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--modes", nargs="+", default=["forward", "reverse"], choices=["forward", "reverse"])
    return parse_and_configure(ap)


ARGS = _parse()

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from tuning.parameters import ParameterSpec  # noqa: E402
from tuning.programs import cost_scale, make_candidate_losses, make_value_and_grad  # noqa: E402
from tuning.tune import resolve_mode  # noqa: E402
from tuning.tune_run import scenario_sets  # noqa: E402
from tuning.tune_settings import TuneConfig, TuneRunConfig  # noqa: E402
from markdown import write_section  # noqa: E402


def first_and_steady(fn, arg) -> tuple[float, float, object]:
    """(first call s, steady call s, result)."""
    start = time.perf_counter()
    jax.block_until_ready(fn(arg))
    first = time.perf_counter() - start
    start = time.perf_counter()
    out = jax.block_until_ready(fn(arg))
    return first, time.perf_counter() - start, out


def main() -> None:
    args = ARGS
    default = TuneConfig()
    base = ej.paper_gains()
    print(f"# gradient cost, {args.horizon:g} s horizon, {default.sim.integrator.__class__.__name__} at dt "
          f"{default.sim.dt:g}, {len(jax.devices())} device(s)")
    lines = ["| tuned numbers | batch | program | steady s | / forward | scenario-steps/s | compile s |",
             "|---|---|---|---|---|---|---|"]
    print("\n".join(lines))
    notes = []

    def emit(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    for free_name in args.free:
        config = TuneConfig(sim=replace(default.sim, horizon=args.horizon),
                            spec=ParameterSpec(free=FREE[free_name]))
        steps = config.sim.n_steps
        for batch in args.batches:
            run = TuneRunConfig(tune=config, n_train_random=max(batch - 3, 0), n_heldout=1)
            scenarios, _ = scenario_sets(run, base)
            scale = cost_scale(base, scenarios, config.sim, config.objective)
            theta = config.spec.flatten(base)
            n = int(theta.size)
            forward = make_candidate_losses(config, base, scenarios, scale)
            first, t_fwd, _ = first_and_steady(forward, theta[None])
            emit(f"| {n} | {batch} | forward (one loss) | {t_fwd:.2f} | 1 | {batch * steps / t_fwd:.3g} | "
                 f"{first - t_fwd:.1f} |")
            grads = {}
            for mode in args.modes:
                vg = make_value_and_grad(config, base, scenarios, scale, mode)
                first, t, (grad, _) = first_and_steady(vg, theta)
                grads[mode] = np.asarray(grad)
                label = "jacfwd" if mode == "forward" else "reverse, checkpointed"
                if mode == resolve_mode(config, n):
                    label += " (the tuner's choice)"
                emit(f"| {n} | {batch} | {label} | {t:.2f} | {t / t_fwd:.1f} | {batch * steps / t:.3g} | "
                     f"{first - t:.1f} |")
            if len(grads) == 2:
                g_f, g_r = grads["forward"], grads["reverse"]
                notes.append(f"{n} numbers, batch {batch}: forward and reverse gradients differ by "
                             f"{np.max(np.abs(g_f - g_r)) / np.max(np.abs(g_f)):.1e} (max, relative).")
    lines += [""] + [f"- {note}" for note in notes]
    lines.append("- Both match central differences: `pytest tests/test_tuning.py -k finite_differences`.")
    print("\n".join(lines[-len(notes) - 1:]))
    if args.markdown:
        write_section("gradient", f"Gradient cost (the tuner's programs, {args.horizon:g} s horizon)", lines)


if __name__ == "__main__":
    main()
