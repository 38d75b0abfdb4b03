"""Speed of the simulator across commits, for a restructuring that must leave it unchanged.

    python bench/across_commits.py BASE [OTHER ...] [--rounds 2] [--markdown]

Each commit (a git revision, or ``.`` for the working tree) is checked out in a temporary worktree and the same
probe (``--probe``, below) runs there in a fresh process, the commits alternated round after round so that the
machine's drift falls on all of them alike. The probe imports the commit's own code (its worktree first on
PYTHONPATH) through the API every commit since the integrators became values shares: forward throughput of
``simulate_batch`` (RK4 at dt 5e-4 and implicit-kick at dt 2e-3, batch 64 and 512, 5 s, metrics only) and the cost
of a gradient of the mean ISE over 64 scenarios with respect to K1, K2 and gamma (forward mode, ``jax.jacfwd``;
reverse mode, ``jax.grad`` over checkpointed blocks), each the median of 5 calls after a compiling one, with the
largest relative difference of the two gradients. Printed: per quantity the median over the rounds and its ratio
to BASE's, and the rounds' spread (max / min - 1) of each commit: a ratio within the spread is within noise.
Between processes, same code, the spread here reaches 40 % on one entry (measured on a loaded 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def probe() -> dict:
    """The quantities of one commit (module docstring), in seconds; runs inside the commit's worktree."""
    import time

    here = Path(__file__).resolve().parent          # bench/ holds a tuning.py: the package must win
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]

    from tuning.host import set_host_xla_flags
    set_host_xla_flags(os.environ, 2)
    import jax
    import jax.numpy as jnp
    import numpy as np
    jax.config.update("jax_enable_x64", True)
    import elppc_jax as ej
    from elppc_jax import Execution
    from tuning.sampling import ScenarioDistribution, sample_scenarios

    def median_seconds(fn, *args) -> float:
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(5):
            start = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - start)
        return float(np.median(times))

    out: dict = {"module": ej.__file__}
    g0 = ej.paper_gains()
    integrators = (("rk4", ej.RK4(5e-4)), ("implicit-kick", ej.ImplicitKick(2e-3)))
    for batch in (64, 512):
        scenarios = sample_scenarios(ScenarioDistribution(), 0, range(batch), g0)
        for name, integrator in integrators:
            config = ej.SimConfig(integrator=integrator, horizon=5.0)
            run = jax.jit(lambda g, s, c=config: ej.simulate_batch(g, s, config=c, record=False)[1].ise)
            out[f"forward {name}, batch {batch}"] = median_seconds(run, g0, scenarios)
    scenarios = sample_scenarios(ScenarioDistribution(), 0, range(64), g0)
    x0 = jnp.log(jnp.concatenate([jnp.asarray(g0.K1), jnp.asarray(g0.K2), jnp.asarray(g0.gamma)]))
    for name, integrator in integrators:
        config = ej.SimConfig(integrator=integrator, horizon=5.0)

        def loss(x, checkpoint, c=config):
            e = jnp.exp(x)
            gains = g0._replace(K1=e[0:2], K2=e[2:4], gamma=e[4:6])
            return jnp.mean(ej.simulate_batch(gains, scenarios, config=c, execution=Execution(checkpoint=checkpoint),
                                              record=False)[1].ise)

        forward = jax.jit(jax.jacfwd(lambda x: loss(x, False)))
        reverse = jax.jit(jax.grad(lambda x: loss(x, True)))
        out[f"ISE, {name}, batch 64"] = median_seconds(jax.jit(lambda x: loss(x, False)), x0)
        out[f"jacfwd, {name}, batch 64"] = median_seconds(forward, x0)
        out[f"grad (reverse), {name}, batch 64"] = median_seconds(reverse, x0)
        out[f"gradients' largest relative difference, {name}"] = float(
            jnp.max(jnp.abs(forward(x0) - reverse(x0)) / jnp.abs(forward(x0))))
    return out


def _worktree(revision: str, parent: Path) -> Path:
    if revision == ".":
        return REPO
    path = parent / revision.replace("/", "_")
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(path), revision], check=True,
                   capture_output=True)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("commits", nargs="*", help="revisions; the first is the base ('.': the working tree)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--markdown", action="store_true", help="write the table into docs/benchmarks.md")
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe:
        print(json.dumps(probe()))
        return
    if len(args.commits) < 2:
        ap.error("give a base and at least one other commit")
    runs: dict[str, list[dict]] = {c: [] for c in args.commits}
    with tempfile.TemporaryDirectory() as parent:
        trees = {c: _worktree(c, Path(parent)) for c in args.commits}
        try:
            for round_ in range(args.rounds):
                for commit, tree in trees.items():
                    env = {**os.environ, "PYTHONPATH": str(tree)}
                    done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--probe"], cwd=tree,
                                          env=env, capture_output=True, text=True)
                    if done.returncode:
                        raise SystemExit(f"the probe failed at {commit}:\n{done.stderr[-3000:]}")
                    runs[commit].append(json.loads(done.stdout.strip().splitlines()[-1]))
                    print(f"round {round_ + 1}: {commit} done", file=sys.stderr, flush=True)
        finally:
            for commit, tree in trees.items():
                if tree != REPO:
                    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                                   capture_output=True)
    import numpy as np
    base = args.commits[0]
    keys = [k for k in runs[base][0] if k != "module"]
    lines = [f"{args.rounds} rounds, commits alternated, each probe in a fresh process; seconds, the median over the "
             "rounds (ratio to the base) [the rounds' spread, max / min - 1].", "",
             "| quantity | " + " | ".join(f"`{c}`" for c in args.commits) + " |",
             "|---|" + "---|" * len(args.commits)]
    for key in keys:
        cells = []
        for commit in args.commits:
            values = np.array([r[key] for r in runs[commit]])
            median = float(np.median(values))
            if "difference" in key:
                cells.append(f"{median:.1e}")
                continue
            ratio = median / float(np.median([r[key] for r in runs[base]]))
            cells.append(f"{median:.3f} ({ratio:.2f}) [{100 * (values.max() / values.min() - 1):.0f} %]")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    if args.markdown:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from markdown import write_section
        write_section("across_commits", "Speed across commits (bench/across_commits.py)", lines)


if __name__ == "__main__":
    main()
