"""End-to-end throughput of a Monte Carlo sweep against the raw batched simulator, in the same run.

    python bench/sweep.py [--n 4096] [--chunk 512] [--horizon 20] [--devices N]

Raw: the same chunks, sampled beforehand (not timed), each simulated by elppc_jax.simulate (metrics only) and
copied to numpy. End-to-end: tuning.sweep.sweep, i.e. what `elppc sweep` does: sampling, simulation, metrics,
per-chunk CSV written atomically, results.csv, summary and the worst cases re-simulated at full resolution and
plotted. Both run after one warm-up chunk (the chunk compile is shared); the worst-case re-simulation compiles a
recorded batch inside the end-to-end time, as it does in a real sweep. Order: raw, sweep, repeated sweep, raw
(the raw figure is the mean of its two runs, to cancel drift on a shared machine). The repeated sweep runs as a
second ``elppc sweep`` would: in-memory caches cleared, its compiled programs read from the CLI's persistent
compilation cache (a temporary folder here). Prints scenarios/s and the ratios; then the raw run in float32 on the
same scenarios: its throughput and its accuracy against float64.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096, help="scenarios (default 4096)")
    ap.add_argument("--chunk", type=int, default=512, help="scenarios per chunk (default 512)")
    ap.add_argument("--horizon", type=float, default=20.0, help="simulated seconds (default 20)")
    return parse_and_configure(ap)


ARGS = _parse()

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from tuning.host import enable_compilation_cache  # noqa: E402
from tuning.sampling import sample_scenarios  # noqa: E402
from tuning.sweep import SweepConfig, sweep  # noqa: E402


def raw(config: SweepConfig, chunks) -> tuple[float, ej.Metrics]:
    """Wall time of simulating the chunks one after the other, and their metrics (numpy, concatenated)."""
    start = time.perf_counter()
    out = []
    for batch in chunks:
        out.append(jax.tree.map(np.asarray, ej.simulate(ej.paper_gains(), batch, config.sim, record=False).metrics))
    return time.perf_counter() - start, jax.tree.map(lambda *xs: np.concatenate(xs), *out)


def float32_accuracy(m32: ej.Metrics, m64: ej.Metrics) -> str:
    """How far float32 sweep results are from float64 ones on the same scenarios."""
    rel = lambda a, b: float(np.nanmax(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))  # noqa: E731
    flags = int(np.sum(np.asarray(m32.violated) != np.asarray(m64.violated)))
    return (f"max |margin32 - margin64| {float(np.nanmax(np.abs(m32.margin - m64.margin))):.2g}, max relative "
            f"difference of ISE {rel(m32.ise, m64.ise):.2g}, fuel {rel(m32.fuel, m64.fuel):.2g}, TV "
            f"{rel(m32.tv_total, m64.tv_total):.2g}; violation flags that differ: {flags} of {m64.ise.size}; "
            f"chattering flags that differ: "
            f"{int(np.sum((m32.x2_sign_change_fraction > 0) != (m64.x2_sign_change_fraction > 0)))}")


def end_to_end(config: SweepConfig) -> tuple[float, float]:
    """Wall time of the whole sweep, and of its chunk phase (up to the last chunk written)."""
    stamps = []

    def progress(line: str) -> None:
        if f"{config.n}/{config.n}" in line:
            stamps.append(time.perf_counter())

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        sweep(config, ej.paper_gains(), Path(tmp), progress=progress)
        return time.perf_counter() - start, stamps[-1] - start


def main() -> None:
    config = SweepConfig(n=ARGS.n, chunk=ARGS.chunk, sim=ej.SimConfig(horizon=ARGS.horizon))
    gains = ej.paper_gains()
    starts = range(0, config.n, config.chunk)
    chunks = []
    for s in starts:
        batch = sample_scenarios(config.distribution, config.seed, range(s, min(s + config.chunk, config.n)), gains)
        pad = config.chunk - ej.batch_size(batch)
        chunks.append(jax.tree.map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]), batch)
                      if pad else batch)
    cache = tempfile.TemporaryDirectory()
    enable_compilation_cache({"ELPPC_CACHE_DIR": cache.name})   # every compile below is also written there
    raw(config, chunks[:1])                                   # warm-up: compile the chunk once
    t_raw1, m64 = raw(config, chunks)
    t_sweep, t_chunks = end_to_end(config)
    jax.clear_caches()                                        # as a new process: trace, lower, read the cache
    t_repeat, _ = end_to_end(config)
    t_raw2, _ = raw(config, chunks)
    from dataclasses import replace

    config32 = replace(config, sim=replace(config.sim, dtype="float32"))
    raw(config32, chunks[:1])
    t_raw32, m32 = raw(config32, chunks)
    t_raw = (t_raw1 + t_raw2) / 2
    steps = config.sim.n_steps
    print(f"# Sweep throughput: {config.n} scenarios x {config.sim.horizon:g} s (dt {config.sim.dt:g} s, "
          f"{steps} steps), chunk {config.chunk}, {len(jax.devices())} device(s)\n")
    print("| path | wall [s] | scenarios/s | scenario-steps/s |")
    print("|---|---|---|---|")
    for name, t in (("raw simulate (mean of 2)", t_raw), ("elppc sweep end-to-end", t_sweep),
                    ("  of which sampling + simulation + CSV of all chunks", t_chunks),
                    ("raw simulate, float32", t_raw32)):
        print(f"| {name} | {t:.1f} | {config.n / t:.1f} | {config.n * steps / t:.3g} |")
    print(f"\nend-to-end / raw throughput: {t_raw / t_sweep:.3f} (target >= 0.90); chunk phase / raw: "
          f"{t_raw / t_chunks:.3f}; the rest ({t_sweep - t_chunks:.1f} s, once per sweep whatever N) is results.csv, "
          f"the summary and the {config.worst} worst cases re-simulated at full resolution (a recorded batch, "
          f"compiled here) and plotted. Raw runs {t_raw1:.1f} s and {t_raw2:.1f} s.")
    print(f"\nrepeated sweep, compiled programs from the persistent cache: {t_repeat:.1f} s, end-to-end / raw "
          f"{t_raw / t_repeat:.3f} (the rest {t_repeat - t_raw:.1f} s)")
    print(f"\nfloat32 / float64 raw throughput: {t_raw / t_raw32:.2f}; float32 accuracy on these {config.n} "
          f"scenarios: {float32_accuracy(m32, m64)}")


if __name__ == "__main__":
    main()
