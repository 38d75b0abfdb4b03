"""The batch axis sharded over 2 simulated CPU devices gives the single-device results. Both runs are
subprocesses with the device count set before jax starts, so the flag does not leak into other tests (and the
test does not depend on how many devices this process happens to have)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tuning.host import set_host_xla_flags

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
import numpy as np, elppc_jax as ej
from tuning.sampling import ScenarioDistribution, sample_scenarios
assert jax.device_count() == int(sys.argv[1]), jax.devices()
batch = sample_scenarios(ScenarioDistribution(), 7, range(5), ej.paper_gains())
m = ej.simulate(ej.paper_gains(), batch, ej.SimConfig(horizon=0.5), record=False).metrics
print(json.dumps({"ise": np.asarray(m.ise).tolist(), "fuel": np.asarray(m.fuel).tolist(),
                  "margin": np.asarray(m.margin).tolist()}))
"""


GRADIENT_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
from dataclasses import replace
import numpy as np, elppc_jax as ej
from tuning.sampling import ScenarioDistribution, sample_scenarios
from tuning.tune import tune
from tuning.tune_settings import TuneConfig
assert jax.device_count() == int(sys.argv[1]), jax.devices()
config = TuneConfig(sim=replace(TuneConfig().sim, horizon=0.2), iterations=2)
batch = sample_scenarios(ScenarioDistribution(), 7, range(5), ej.paper_gains())
result = tune(config, batch)
out = {"tuned": np.asarray(config.spec.flatten(result.gains)).tolist(),
       "history": [row["loss"] for row in result.history]}
print(json.dumps(out))
"""


def _start(devices: int, script: str) -> subprocess.Popen:
    env = dict(os.environ, XLA_FLAGS="", PYTHONPATH=str(ROOT))
    set_host_xla_flags(env, devices)          # as the CLI and conftest run (the tuner compiles 3x slower without)
    return subprocess.Popen([sys.executable, "-c", script, str(devices)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _results(procs: list[subprocess.Popen], timeout: float) -> list[dict]:
    """Each process's last stdout line as JSON (processes started together, so their compilations overlap)."""
    outs = []
    try:
        for proc in procs:
            stdout, stderr = proc.communicate(timeout=timeout)
            assert proc.returncode == 0, stderr[-2000:]
            outs.append(json.loads(stdout.strip().splitlines()[-1]))
    finally:
        for proc in procs:
            proc.kill()
    return outs


def _run(devices: int, script: str = SCRIPT, timeout: float = 300) -> dict:
    return _results([_start(devices, script)], timeout)[0]


@pytest.mark.slow
def test_two_devices_equal_one():
    """5 scenarios (odd: the batch is padded to a multiple of the device count) on 2 devices and on 1."""
    sharded, single = _run(2), _run(1)
    for name in ("ise", "fuel", "margin"):
        np.testing.assert_allclose(sharded[name], single[name], rtol=1e-12)


@pytest.mark.slow
def test_tuning_on_two_devices_equals_one_bitwise():
    """The tuner's programs dispatch the single-device program on each device's share and combine per-scenario
    results in a fixed order (tuning.programs), so a 2-iteration tuning run in forward mode (line search
    included) on 5 scenarios (padded to 8 per device) ends bit for bit the same on 2 devices and on 1. Slow: two
    subprocesses, run at the same time, that compile the tuner's programs."""
    sharded, single = _results([_start(2, GRADIENT_SCRIPT), _start(1, GRADIENT_SCRIPT)], timeout=900)
    assert sharded == single
    assert len(single["history"]) == 2 and single["tuned"] != ej_theta0()


def ej_theta0() -> list:
    import elppc_jax as ej
    from tuning.tune_settings import TuneConfig

    return np.asarray(TuneConfig().spec.flatten(ej.paper_gains())).tolist()


@pytest.mark.slow
def test_reverse_mode_gradient_on_two_devices_equals_one_bitwise():
    """The reverse-mode value-and-gradient (per-scenario vector-Jacobian products summed on the first device) with
    the batch on both devices and on the first alone, in this process: the same bits."""
    import jax

    import elppc_jax as ej
    from elppc_jax.batching import DeviceShares
    from elppc_jax.simulate import cast_tree
    from tuning.programs import Problem, value_and_grad_program
    from tuning.sampling import ScenarioDistribution, sample_scenarios
    from tuning.programs import cost_scale
    from tuning.tune_settings import TuneConfig

    config = TuneConfig(sim=replace(TuneConfig().sim, horizon=0.2))
    batch = cast_tree(sample_scenarios(ScenarioDistribution(), 7, range(5), ej.paper_gains()), np.float64)
    base = cast_tree(ej.paper_gains(), np.float64)
    scale = cost_scale(base, batch, config.sim, config.objective)
    theta = np.asarray(config.spec.flatten(ej.paper_gains()))
    results = [value_and_grad_program(theta, DeviceShares.of(batch, devices), base, scale, Problem.of(config),
                                      "reverse") for devices in (jax.devices()[:1], jax.devices()[:2])]
    (one_grad, one_ev), (two_grad, two_ev) = jax.device_get(results)
    assert np.array_equal(one_grad, two_grad) and float(one_ev.loss) == float(two_ev.loss)
    assert np.any(np.abs(one_grad) > 1e-3)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # 21 s: three sweep processes
def test_sweep_over_two_processes_equals_one(tmp_path):
    """`elppc sweep --coordinator ...` in two JAX processes (jax.distributed, one CPU device each, the batch of
    each chunk sharded over both): process 0 writes a results.csv identical to a single-process sweep's, and
    the other process writes nothing."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1", PYTHONPATH=str(ROOT))
    common = [sys.executable, "-m", "tuning.cli", "sweep", "--n", "6", "--chunk", "4", "--horizon", "0.5"]
    port = _free_port()
    procs = [subprocess.Popen(common + ["--out", str(tmp_path / "multi"), "--coordinator", f"localhost:{port}",
                                        "--num-processes", "2", "--process-id", str(k)],
                              env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k in (1, 0)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    single = subprocess.run(common + ["--out", str(tmp_path / "single")], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert single.returncode == 0, single.stderr[-2000:]
    assert (tmp_path / "multi" / "results.csv").read_text() == (tmp_path / "single" / "results.csv").read_text()
    assert (sorted(p.name for p in (tmp_path / "multi").iterdir())
            == sorted(p.name for p in (tmp_path / "single").iterdir()))
