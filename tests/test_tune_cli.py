"""``elppc tune`` end to end on a tiny setting: the run directory, resume, loadable gains, config errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tuning.cli import main
from tuning.config import load_gains
from tuning.tune_config import tune_run_from_table

TINY = ["--n-train-random", "0", "--n-heldout", "2", "--n-trust-probe", "2", "--horizon", "0.5"]


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)


def _history(run: Path) -> list[dict]:
    with open(run / "history.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_tune_writes_the_run_directory_and_resumes(tmp_path):
    run = tmp_path / "run"
    assert main(["tune", "--out", str(run), "--iterations", "1", *TINY]) == 0
    for name in ("config.json", "history.csv", "checkpoint.npz", "gains.toml", "report.md", "history.png",
                 "worst_heldout.png", "summary.json"):
        assert (run / name).exists(), name
    assert len(_history(run)) == 1
    summary = json.loads((run / "summary.json").read_text())
    held = summary["heldout"]
    assert held["n"] == 2 and held["ise_change_ci"][0] <= held["ise_change_ci"][1]
    assert 0 < held["violation_bound"] <= 1 and isinstance(summary["validated"], bool)
    rows = summary["requirements"]
    assert len(rows) == 18 and {"name", "statement", "initial", "tuned", "ci", "pass"} <= set(rows[0])
    for row in rows:   # relative rows: the change of the statements, a pass exactly when the interval is <= 0
        assert row["value"] == pytest.approx(row["tuned"] / max(row["initial"], 0.01) - 1, rel=1e-9, abs=1e-12)
        assert row["pass"] == (row["ci"][1] <= 0)
    assert "## Sign-off" in (run / "report.md").read_text()
    gains = load_gains(run / "gains.toml")
    assert np.all(np.asarray(gains.K2) > 0)
    assert "held-out" in (run / "report.md").read_text()
    # resume continues to 2 iterations from the checkpoint (the killed-run path)
    assert main(["tune", "--resume", str(run), "--iterations", "2"]) == 0
    assert [row["iteration"] for row in _history(run)] == ["1", "2"]
    # the tuned gains drive `elppc simulate --gains`
    out = tmp_path / "sim"
    assert main(["simulate", "--case", "paper-b", "--gains", str(run / "gains.toml"), "--horizon", "0.5",
                 "--out", str(out)]) == 0


@pytest.mark.slow   # 190 s once the heavier tune test (slow) no longer compiles its programs first
def test_tune_refuses_to_overwrite_and_bad_resume(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["tune", "--out", str(run), "--iterations", "1", *TINY]) == 0
    assert main(["tune", "--out", str(run), "--iterations", "1", *TINY]) == 2
    assert main(["tune", "--resume", str(tmp_path / "nothing")]) == 2
    assert "error:" in capsys.readouterr().err


@pytest.mark.parametrize("table,pattern", [
    ({"iteratons": 3}, r"unknown key 'iteratons'.*did you mean 'iterations'"),
    ({"objective": {"w_ise": -1.0}}, r"objective.w_ise"),
    ({"objective": {"wise": 1.0}}, r"unknown key 'wise' in table \[tune.objective\]"),
    ({"bounds": {"K2": [100.0, 10.0]}}, r"tune.bounds.K2"),
    ({"free": ["K1", "K9"]}, r"tune.free"),
    ({"heldout_seed": 0, "train_seed": 0}, r"heldout_seed"),
    ({"train": {"onset": [15.0, 5.0]}}, r"tune.train.onset"),
    ({"learning_rate": 0.0}, r"learning_rate"),
    ({"line_search": [1.0, 8.0]}, r"tune.line_search.*\(0, 4\]"),
    ({"time_model": "sampled", "controller_period": 7e-4}, r"controller_period"),
    ({"time_model": "discrete"}, r"time_model"),
])
def test_tune_config_errors(table, pattern):
    with pytest.raises(ValueError, match=pattern):
        tune_run_from_table(table)


def test_line_search_from_toml():
    assert tune_run_from_table({"line_search": []}).tune.line_search == ()
    assert tune_run_from_table({"line_search": [1, 0.5]}).tune.line_search == (1.0, 0.5)


@pytest.mark.slow
def test_accurate_check_estimates_the_set_change():
    """The stratified Kvaerno5 check: with a sample that covers every unchecked scenario it is the exact relative
    change of the set's mean ISE and fuel (recomputed here from a full Kvaerno5 run); at the paper's gains, where
    RK4 is accurate, the change is far below the tolerance and the result is validated."""
    import elppc_jax as ej
    from tuning.sampling import sample_scenarios
    from tuning.tune_run import accurate_check, set_summary
    from tuning.tune_settings import TuneConfig, TuneRunConfig

    run = TuneRunConfig(tune=TuneConfig(sim=ej.SimConfig(horizon=0.5)), n_accurate_sample=10, n_heldout=3)
    gains = ej.paper_gains()
    heldout = sample_scenarios(run.distribution, run.heldout_seed, range(3), gains)
    fast = set_summary(gains, heldout, run)
    check = accurate_check(gains, heldout, fast, run)
    slow = set_summary(gains, heldout, run, accurate=True)
    assert check["checked"] + check["sampled"] == 3
    np.testing.assert_allclose(check["change_ise"], slow["ise"] / fast["ise"] - 1, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(check["change_fuel"], slow["fuel"] / fast["fuel"] - 1, rtol=1e-6, atol=1e-15)
    assert abs(check["change_ise"]) < 1e-5 and abs(check["change_fuel"]) < 1e-5 and check["validated"]


def test_envelope_warning_when_gamma_may_go_below_the_requirement():
    from tuning.tune_run import envelope_warning

    assert envelope_warning(tune_run_from_table({}).tune) == ""
    loose = envelope_warning(tune_run_from_table({"bounds": {"gamma": [0.1, 3.0]}}).tune)
    assert "tune.bounds.gamma" in loose and "requirement_gamma = 0.3" in loose
    assert envelope_warning(tune_run_from_table({"bounds": {"gamma": [0.1, 3.0]}, "free": ["K1", "K2"]}).tune) == ""
