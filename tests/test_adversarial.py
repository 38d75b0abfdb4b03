"""Robust tuning (tuning/adversarial.py, ``elppc tune --adversarial K``): every round adds the K worst scenarios its
search found, a run killed in round 2 resumes with the points found (not searched again), each round tuning with
the points found up to it as constraints, and the
report gives the worst requirement margin against the initial and the tuned gains, Kvaerno5's included."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.killing import Killed, kill_at
from tuning.commands import tune_command

SMALL = """[tune]
iterations = 1
n_train_random = 0
n_heldout = 2
n_trust_probe = 2
n_accurate = 0
n_accurate_sample = 0
horizon = 1.0
integrator = "rk4"
dt = 1e-3
[tune.train]
onset = [0.3, 0.7]
[tune.adversarial]
rounds = 2
starts = 4
iterations = 1
"""



@pytest.mark.slow
def test_robust_tuning_rounds_add_the_found_scenarios_and_resume(tmp_path: Path):
    config = tmp_path / "c.toml"
    config.write_text(SMALL)
    flags = {"adversarial": 2}
    with pytest.raises(Killed):       # killed after round 2's search, before its tuning
        tune_command(config, None, tmp_path / "run", flags, kill_at("round 2/2"))
    run = tmp_path / "run"
    with np.load(run / "adversarial.npz") as data:
        first = np.array(data["points"])
    assert first.shape[0] == 4 and np.all((first >= 0) & (first <= 1))
    lines: list[str] = []
    tune_command(None, run, None, {}, lines.append)
    assert not any(line.startswith("searching the worst requirement margin against the initial") for line in lines)
    assert any(line.startswith("round 1/2") and "tuning on 3 scenarios with the 2 found" in line
               for line in lines)  # its own points
    assert any(line.startswith("round 2/2") and "tuning on 3 scenarios with the 4 found" in line for line in lines)
    summary = json.loads((run / "adversarial.json").read_text())
    with np.load(run / "adversarial.npz") as data:
        points = np.array(data["points"])
    np.testing.assert_array_equal(points, first)                  # the points found kept, not searched again
    assert points.shape[0] == 4 and summary["points"] == 4 and len(summary["rounds"]) == 2
    assert all(r["added"] == 2 and r["iterations"] >= 1 for r in summary["rounds"])
    assert summary["initial_worst"] == summary["rounds"][0]["worst"]
    # the tuned gains' worst found, confirmed by Kvaerno5 within the fast path's error
    assert summary["tuned_accurate"][0] == pytest.approx(summary["tuned_fast"][0], abs=2e-2)
    report = (run / "report.md").read_text()
    assert "## Robust tuning" in report and f"{summary['tuned_worst']:.4f}" in report
    history = (run / "history.csv").read_text().splitlines()[1:]
    iterations = [int(row.split(",")[0]) for row in history]
    assert iterations == list(range(1, len(iterations) + 1))      # numbered on across the rounds


@pytest.mark.slow
def test_robust_tuning_for_a_requirement_metric(tmp_path: Path):
    """objective = "settling": each round's search looks for the worst settling time, the found scenarios hold
    settling no worse than the initial gains' (one more penalised ratio), and the report names the metric."""
    config = tmp_path / "c.toml"
    config.write_text(SMALL.replace("rounds = 2", 'rounds = 1\nobjective = "settling"'))
    tune_command(config, None, tmp_path / "run", {}, lambda _: None)
    summary = json.loads((tmp_path / "run" / "adversarial.json").read_text())
    assert summary["rounds"][0]["worst"] <= 0 and len(summary["tuned_accurate"]) >= 1     # minus a time
    report = (tmp_path / "run" / "report.md").read_text()
    assert "worst settling (s) found" in report
