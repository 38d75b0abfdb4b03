"""Adding an integrator is one class and one registry line: a toy explicit-midpoint integrator, written in this
file and registered in ``elppc_jax.INTEGRATORS`` before the application is imported, reaches TOML, the command
line, the step check, the tuner's and falsify's readers and a sweep, with no other change anywhere; and it is a
real integrator (second order: it agrees with RK4 where both are accurate).

It runs in a subprocess so that the registration precedes every import of ``tuning`` (the schema and the
command line read the registry when they are built)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent('''
    import json, sys
    from dataclasses import dataclass
    from functools import partial
    from pathlib import Path
    from typing import ClassVar

    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)

    import elppc_jax as ej
    from elppc_jax.integrators._fixed_step import FixedStep, accept, stage
    from elppc_jax.integrators.rk4 import axpy
    from elppc_jax.metrics import observe_control


    def _midpoint_step(rhs, gains, scenario, carry, step):
        x, m = carry
        (start, mid, end), node_weight = step
        h = end.t - start.t
        k1, signals = rhs(x, start, gains, scenario)
        k2, _ = rhs(axpy(x, h / 2, k1), mid, gains, scenario)
        m = observe_control(m, start.t, signals.u, signals.x2, scenario.faults.onset, node_weight)
        return accept(m, x, axpy(x, h, k2), end, scenario.faults.onset), None


    @dataclass(frozen=True)
    class Midpoint(FixedStep):
        """Explicit midpoint rule (second order), step dt."""

        dt: float = 1e-4
        name: ClassVar[str] = "midpoint"
        option: ClassVar[str] = "midpoint"
        label: ClassVar[str] = "fixed-step explicit midpoint"
        summary: ClassVar[str] = "a toy: the explicit midpoint rule"
        gap_tolerance: ClassVar[float] = 0.125

        def make_step(self, plant, law, execution, gains, scenario, field):
            return partial(_midpoint_step, stage(field, execution.checkpoint), gains, scenario)


    ej.INTEGRATORS["midpoint"] = Midpoint          # the one registry line

    from tuning.cli import main
    from tuning.config import simulation_config, simulation_settings
    from tuning.documents import show
    from tuning.falsify_config import falsify_run_from_table
    from tuning.sweep import SweepConfig, sweep
    from tuning.tune_config import tune_run_from_table

    out = Path(sys.argv[1])
    # TOML: the schema offers it, reads it (its own default step where dt is not given) and writes it back
    assert "midpoint" in show("simulate")
    sim = simulation_config({"integrator": "midpoint", "horizon": 0.5})
    assert sim.integrator == Midpoint() and simulation_config(simulation_settings(sim)) == sim
    assert simulation_config({"integrator": "midpoint", "dt": 5e-5}).integrator == Midpoint(5e-5)
    # the tuner's and falsify's readers take it, with its own gap tolerance
    tune = tune_run_from_table({"integrator": "midpoint", "dt": 2e-4}).tune
    assert tune.sim.integrator == Midpoint(2e-4) and tune.gap_tolerance == 0.125
    assert falsify_run_from_table({"integrator": "midpoint"}).search.sim.integrator == Midpoint()
    # the step check and validation: its finer and accurate counterparts
    assert Midpoint(1e-4).finer(2) == Midpoint(5e-5)
    assert Midpoint(1e-4).reference(1e-8, 1e-10) == ej.Kvaerno5(1e-8, 1e-10, dt0=1e-4)
    # the command line
    assert main(["simulate", "--case", "paper-a", "--integrator", "midpoint", "--horizon", "0.5",
                 "--out", str(out / "simulate")]) == 0
    metrics = json.loads((out / "simulate" / "metrics.json").read_text())
    assert "midpoint" in json.dumps(metrics)
    # a sweep on it (from Python: the [sweep] table keeps the default integrator)
    summary = sweep(SweepConfig(n=4, chunk=4, worst=0, sim=ej.SimConfig(Midpoint(), horizon=0.5)),
                    ej.paper_gains(), out / "sweep", progress=lambda _: None)
    assert summary.n == 4
    # and it integrates: against RK4 on the paper's case a over 1 s
    case = ej.paper_case("paper-a")
    a = ej.simulate(ej.paper_gains(), case, ej.SimConfig(Midpoint(1e-4), horizon=1.0))
    b = ej.simulate(ej.paper_gains(), case, ej.SimConfig(ej.RK4(1e-4), horizon=1.0))
    gap = float(np.max(np.abs(np.asarray(a.trajectory.p) - np.asarray(b.trajectory.p))))
    assert 0 < gap < 1e-4, gap
    print("toy integrator ok", gap)
''')


def test_a_toy_integrator_reaches_every_layer(tmp_path):
    script = tmp_path / "toy.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, cwd=ROOT,
                          timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "toy integrator ok" in done.stdout
