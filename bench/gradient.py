"""Cost of exact gradients through the 20 s simulation, against the forward simulation in the same run.

    python bench/gradient.py [--batches 64 512] [--horizon 20] [--devices N] [--markdown]

For forward mode (jacfwd: one tangent per tunable number) and checkpointed reverse mode (jax.checkpoint per block
of steps), prints value-and-gradient time / forward time (marking the mode the tuner's "auto" picks) and the
compiled program's memory (XLA memory analysis: arguments + outputs + temporaries, per device), at each batch
size. The batch is split over N host devices
(default: every core; the tuner does the same).
"""

from __future__ import annotations

import argparse
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 512])
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--modes", nargs="+", default=["forward", "reverse"], choices=["forward", "reverse"])
    return parse_and_configure(ap)


ARGS = _parse()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from tuning.programs import cost_scale  # noqa: E402
from tuning.tune import resolve_mode  # noqa: E402
from tuning.tune_settings import TuneConfig  # noqa: E402
from tuning.objective import evaluate  # noqa: E402
from elppc_jax.simulate import cast_tree  # noqa: E402
from markdown import write_section  # noqa: E402


def memory_bytes(compiled) -> float:
    m = compiled.memory_analysis()
    return float(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


def timed(fn, arg) -> float:
    jax.block_until_ready(fn(arg))
    start = time.perf_counter()
    jax.block_until_ready(fn(arg))
    return time.perf_counter() - start


def main() -> None:
    args = ARGS
    config = TuneConfig(sim=ej.SimConfig(horizon=args.horizon))
    base = ej.paper_gains()
    cases = [ej.paper_case(c) for c in ej.PAPER_CASES]
    print(f"# gradient cost, {args.horizon:g} s horizon, dt {config.sim.dt:g}, 7 tunable numbers, "
          f"{len(jax.devices())} device(s)")
    lines = ["| batch | mode | forward s | value+grad s | ratio | memory (XLA) |", "|---|---|---|---|---|---|"]
    print("\n".join(lines))

    def emit(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    for batch in args.batches:
        scen = ej.stack_scenarios([cases[i % 3] for i in range(batch)])
        scale = cost_scale(base, scen, config.sim, config.objective)
        theta = jnp.asarray(config.spec.flatten(base))
        scen64, base64 = cast_tree(scen, jnp.float64), cast_tree(base, jnp.float64)

        def loss(th, execution=ej.Execution()):
            tr, m = ej.simulate_batch(config.spec.unflatten(th, base64), scen64, config=config.sim,
                                      execution=execution, record=True)
            return evaluate(tr, m, scale, config.objective, scen64.faults.onset).loss

        forward = jax.jit(loss)
        t_fwd = timed(forward, theta)
        mem_fwd = memory_bytes(forward.lower(theta).compile())
        emit(f"| {batch} | forward only | {t_fwd:.2f} | - | 1 | {mem_fwd / 2**20:.0f} MiB |")
        for mode in args.modes:
            if mode == "forward":
                vg = jax.jit(jax.jacfwd(lambda th: (lambda v: (v, v))(loss(th)), has_aux=True))
            else:
                vg = jax.jit(jax.value_and_grad(lambda th: loss(th, ej.Execution(checkpoint=True))))
            t = timed(vg, theta)
            mem = memory_bytes(vg.lower(theta).compile())
            label = "jacfwd" if mode == "forward" else "reverse, checkpointed blocks"
            if mode == resolve_mode(config, int(theta.size), batch):
                label += " (the tuner's choice)"
            emit(f"| {batch} | {label} | {t_fwd:.2f} | {t:.2f} | {t / t_fwd:.1f} | {mem / 2**20:.0f} MiB |")
    lines.append("")
    lines.append("Exact gradients: forward and reverse agree to 1e-8 and match central differences "
                 "(`pytest tests/test_tuning.py -k finite_differences`).")
    if args.markdown:
        write_section("gradient", f"Gradient cost (value and gradient / forward run, {args.horizon:g} s horizon, "
                      "7 tunable numbers)", lines)


if __name__ == "__main__":
    main()
