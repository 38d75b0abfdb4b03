"""The batch axis sharded over 2 simulated CPU devices gives the single-device results (subprocess, so that the
XLA flag does not leak into the other tests)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np

import elppc_jax as ej
from tuning.sampling import ScenarioDistribution, sample_scenarios

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = """
import json, jax
jax.config.update("jax_enable_x64", True)
import numpy as np, elppc_jax as ej
from tuning.sampling import ScenarioDistribution, sample_scenarios
assert jax.device_count() == 2, jax.devices()
batch = sample_scenarios(ScenarioDistribution(), 7, range(5), ej.paper_gains())
m = ej.simulate(ej.paper_gains(), batch, ej.SimConfig(horizon=0.5), record=False).metrics
print(json.dumps({"ise": np.asarray(m.ise).tolist(), "fuel": np.asarray(m.fuel).tolist(),
                  "margin": np.asarray(m.margin).tolist()}))
"""


def test_two_devices_equal_one():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    sharded = json.loads(out.stdout.strip().splitlines()[-1])
    assert jax.device_count() == 1
    batch = sample_scenarios(ScenarioDistribution(), 7, range(5), ej.paper_gains())
    m = ej.simulate(ej.paper_gains(), batch, ej.SimConfig(horizon=0.5), record=False).metrics
    for name in ("ise", "fuel", "margin"):
        np.testing.assert_allclose(sharded[name], np.asarray(getattr(m, name)), rtol=1e-12)
