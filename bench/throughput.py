"""Throughput of the batched simulator against baselines measured in the same run.

    python bench/throughput.py [--quick] [--devices N] [--vector-width 256|512] [--fusion xla-default] [--markdown]

Prints (markdown) scenario-steps per second of elppc_jax.simulate (20 s horizon, dt = 5e-4, metrics only) for
batch 1, 64, 512, 4096 in float64 and float32, compile time for growing horizons, and the same 20 s scenarios
run by scipy's solve_ivp (LSODA, one at a time) and by a plain NumPy RK4 loop (tests/reference_model.py); in
the same process, a device's share of the batch in chunks against one vmap (batch 4096, 5 s). The batch axis is
sharded over N host devices (default: every
core), set before jax is imported, as are XLA's preferred CPU vector width (default the CLI's 512;
``--vector-width 256`` measures XLA's own default) and its fusion (default the CLI's multi-output fusion;
``--fusion xla-default`` measures XLA's single-output kernels: a separate process, the flags are read once).
"""

from __future__ import annotations

import argparse
import os
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="batches 1, 64, 512 only and a 5 s horizon")
    return parse_and_configure(ap)


ARGS = _parse()

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from elppc_jax.simulate import cast_tree, program  # noqa: E402
from markdown import write_section  # noqa: E402
from tuning.host import BACKEND_OPTIONS_FLAG, VECTOR_WIDTH_FLAG  # noqa: E402
from tests.reference_model import RefParams, rk4_numpy, solve_reference  # noqa: E402

DT = 5e-4
DEVICE_CHUNK = ej.Execution().device_chunk


def paper_batch(size: int):
    cases = [ej.paper_case(c) for c in ej.PAPER_CASES]
    return ej.stack_scenarios([cases[i % 3] for i in range(size)])


def timed(fn, repeats: int = 1) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - start)
    return best


def simulator_rates(batches, horizon: float) -> dict:
    gains = ej.paper_gains()
    rows = {}
    for dtype in ("float64", "float32"):
        config = ej.SimConfig(ej.RK4(DT), horizon=horizon, dtype=dtype)
        for size in batches:
            scen = paper_batch(size)
            run = lambda: ej.simulate(gains, scen, config, record=False).metrics  # noqa: E731
            first = timed(run)
            seconds = timed(run, repeats=2 if size <= 512 else 1)
            rows[(dtype, size)] = (size * config.n_steps / seconds, seconds, first - seconds)
            print(f"  {dtype} batch {size}: {seconds:.3f} s  ({rows[(dtype, size)][0]:.3g} scenario-steps/s)",
                  flush=True)
    return rows


def paired_ratios(horizon: float, size: int, field: str, default, baseline) -> dict:
    """Execution.<field> = default against = baseline, same batch, same process: scenario-steps/s ratio per dtype,
    the baseline's rate, and the largest relative difference of the metrics between them."""
    gains = ej.paper_gains()
    scen = paper_batch(size)
    out = {}
    for dtype in ("float64", "float32"):
        rates, metrics = {}, {}
        for value in (default, baseline):
            config = ej.SimConfig(ej.RK4(DT), horizon=horizon, dtype=dtype)
            execution = ej.Execution(**{field: value})
            run = lambda: ej.simulate(gains, scen, config, record=False, execution=execution).metrics  # noqa: E731
            timed(run)
            rates[value] = size * config.n_steps / timed(run, repeats=2 if size <= 512 else 1)
            metrics[value] = run()
        rel = max(float(np.max(np.abs(np.asarray(getattr(metrics[default], k)) -
                                      np.asarray(getattr(metrics[baseline], k))) /
                               np.maximum(np.abs(np.asarray(getattr(metrics[baseline], k))), 1e-300)))
                  for k in ("ise", "fuel", "margin"))
        out[dtype] = (rates[default] / rates[baseline], rates[baseline], rel)
        print(f"  {dtype} batch {size}, {horizon:g} s: {field} {default} / {baseline} = {out[dtype][0]:.2f} "
              f"({baseline}: {rates[baseline]:.3g} scenario-steps/s; metrics differ by <= {rel:.1e} relative)",
              flush=True)
    return out


def compile_times(horizons) -> dict:
    gains = cast_tree(ej.paper_gains(), np.float64)
    scen = cast_tree(paper_batch(64), np.float64)
    out = {}
    for horizon in horizons:
        config = ej.SimConfig(ej.RK4(DT), horizon=horizon)
        seconds = []
        for _ in range(2):      # best of two (lower + compile; the machine is shared and noisy)
            jax.clear_caches()  # or the second compile is answered from the in-memory compilation cache
            start = time.perf_counter()
            program(config).lower(gains, scen, config=config, record=False).compile()
            seconds.append(time.perf_counter() - start)
        out[horizon] = min(seconds)
    return out


def baselines(horizon: float) -> dict:
    """Seconds per 20 s scenario (scaled from ``horizon``) for LSODA and a NumPy RK4 loop."""
    flags = [(False, False), (True, False), (True, True)]
    t_eval = np.array([0.0, horizon])
    start = time.perf_counter()
    for faults, tracking in flags:
        solve_reference(RefParams(faults=faults, tracking=tracking), t_eval, method="LSODA", rtol=1e-8, atol=1e-10)
    lsoda = (time.perf_counter() - start) / len(flags) * 20.0 / horizon
    numpy_horizon = min(horizon, 0.5)
    start = time.perf_counter()
    rk4_numpy(RefParams(faults=True, tracking=True), DT, numpy_horizon)
    numpy_rk4 = (time.perf_counter() - start) * 20.0 / numpy_horizon
    return {"lsoda": lsoda, "numpy_rk4": numpy_rk4}


def main() -> None:
    horizon = 5.0 if ARGS.quick else 20.0
    batches = (1, 64, 512) if ARGS.quick else (1, 64, 512, 4096)
    width = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if f.startswith((VECTOR_WIDTH_FLAG, BACKEND_OPTIONS_FLAG))]
    print(f"# elppc-jax throughput: {jax.device_count()} {jax.devices()[0].platform} device(s), dt = {DT}, "
          f"horizon {horizon} s, jax {jax.__version__}, {' '.join(width) or 'XLA default vector width'}", flush=True)
    rows = simulator_rates(batches, horizon)
    chunked = paired_ratios(5.0, 4096, "device_chunk", DEVICE_CHUNK, 4096)
    compiles = compile_times((1.0, 5.0, 20.0))
    base = baselines(horizon)
    steps_20s = int(round(20.0 / DT))
    lines = ["| dtype | batch | scenario-steps/s | s per 20 s scenario | x LSODA (per scenario) | x NumPy RK4 |",
             "|---|---|---|---|---|---|"]
    for (dtype, size), (rate, _, _) in rows.items():
        per_scenario = steps_20s / rate
        lines.append(f"| {dtype} | {size} | {rate:.3g} | {per_scenario:.4f} | {base['lsoda'] / per_scenario:.0f} | "
                     f"{base['numpy_rk4'] / per_scenario:.0f} |")
    single = rows[("float64", 1)]
    lines += ["", f"- single 20 s scenario (float64, batch 1): {steps_20s / single[0]:.3f} s",
              f"- baselines per 20 s scenario: LSODA (rtol 1e-8) {base['lsoda']:.3f} s, "
              f"NumPy RK4 loop {base['numpy_rk4']:.2f} s",
              "- compile time (batch 64, float64, metrics only): " +
              ", ".join(f"{h:g} s horizon: {c:.2f} s" for h, c in compiles.items()),
              f"- chunks of {DEVICE_CHUNK} scenarios per device / one vmap of 2048, batch 4096, 5 s (same "
              "process): " + ", ".join(f"{d} {r[0]:.2f}x (metrics within {r[2]:.0e})" for d, r in chunked.items()),
              "- accuracy at this dt: the paper's cases within ~1e-9 rad of an independent LSODA integration "
              "(`pytest tests/test_numerics.py`)"]
    print("\n" + "\n".join(lines))
    large = lambda dtype, goal: [f"{b}: {'met' if r[0] >= goal else 'NOT met'}"  # noqa: E731
                                 for (d, b), r in sorted(rows.items()) if d == dtype and b >= 512]
    print("throughput targets per batch >= 512: float64 >= 8e6 " + ", ".join(large("float64", 8e6)) +
          "; float32 >= 2e7 " + ", ".join(large("float32", 2e7)))
    targets = [
        ("float64 >= 8e6 scenario-steps/s at batch >= 512 (best batch)",
         max(r[0] for (d, b), r in rows.items() if d == "float64" and b >= 512) >= 8e6),
        ("float32 >= 2e7 scenario-steps/s at batch >= 512 (best batch)",
         max(r[0] for (d, b), r in rows.items() if d == "float32" and b >= 512) >= 2e7),
        ("single 20 s scenario <= 0.3 s", steps_20s / single[0] <= 0.3),
        ("per-scenario throughput >= 100x LSODA",
         max(base["lsoda"] * r[0] / steps_20s for r in rows.values()) >= 100),
        ("compile <= 3 s", max(compiles.values()) <= 3.0),
    ]
    print("\ntargets: " + "; ".join(f"{name}: {'met' if ok else 'NOT met'}" for name, ok in targets))
    if ARGS.markdown:
        write_section("throughput",
                      f"Throughput (`elppc_jax.simulate`, dt {DT:g}, {horizon:g} s horizon, metrics only)",
                      lines)


if __name__ == "__main__":
    main()
