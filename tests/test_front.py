"""``elppc front``: the budgets' rule, each point's settings, and a tiny front end to end (two budgets, one
iteration each): every point a complete tuning run started from its neighbour's gains, front.csv and front.json
with one row per budget read from the points' own summaries, a gains file that reruns, the resume of a finished
front, and flags that differ on resume refused."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from tuning.cli import main
from tuning.config import load_gains
from tuning.front import FRONT_COLUMNS, check_budgets, point_settings
from tuning.tune_settings import TuneRunConfig

TINY = ["--n-train-random", "0", "--n-heldout", "2", "--n-trust-probe", "2", "--horizon", "0.5"]


@pytest.mark.parametrize("budgets", [[1.1], [0.9, 1.1], [1.0, 1.0], [1.2, 1.1], [1.0, math.inf]])
def test_budgets_must_be_increasing_from_one(budgets):
    with pytest.raises(ValueError, match=r"front.budgets = .*allowed are"):
        check_budgets(budgets)


def test_a_point_trades_the_fuel_weight_and_requirement_for_its_budget():
    run = TuneRunConfig()
    point = point_settings(run, 1.1, 7)
    objective = point.tune.objective
    assert objective.fuel_cap == 1.1 and objective.w_fuel == 0.0 and point.tune.iterations == 7
    metrics = [r.metric for r in objective.requirements.requirements]
    assert "fuel" not in metrics and len(metrics) == len(run.tune.objective.requirements.requirements) - 1
    assert objective.w_ise == run.tune.objective.w_ise and point.n_heldout == run.n_heldout


def test_each_point_starts_from_its_neighbours_gains_and_a_finished_one_is_read_back(tmp_path, monkeypatch):
    """run_front with the tuning replaced by a stand-in that writes a point's files: point k + 1 starts from
    point k's gains (the first from the initial gains: None), and a rerun reads finished points back."""
    import tuning.front as front
    from tuning.summaries import TuneSummary
    from tuning.toml_dump import gains_toml
    import elppc_jax as ej

    starts = []

    def fake_run_tune(run, folder, progress, start_gains):
        starts.append(None if start_gains is None else float(start_gains.K2[0]))
        folder.mkdir(parents=True)
        k2 = 100.0 + 10 * len(starts)
        (folder / "gains.toml").write_text(gains_toml(ej.paper_gains()._replace(K2=np.array([k2, 50.0])), "x"))
        summary = TuneSummary("converged", 1, "validated", dict(ise_change=-0.1 * len(starts), ise_change_ci=[-1, 0],
                                                                fuel_change=0.01, fuel_change_ci=[0, 0.02],
                                                                violations=0, violation_bound=0.5),
                              [], True, True, 1.0)
        (folder / "summary.json").write_text(json.dumps(summary.to_json()))
        (folder / "report.md").write_text("report")
        assert run.tune.objective.fuel_cap in (1.0, 1.1, 1.3)
        return summary

    monkeypatch.setattr(front, "run_tune", fake_run_tune)
    monkeypatch.setattr(front, "save_figure", lambda *a: None)
    result = front.run_front(TuneRunConfig(), [1.0, 1.1, 1.3], tmp_path, progress=lambda _: None)
    assert starts == [None, 110.0, 120.0]
    assert [p["ise_change"] for p in result.points] == pytest.approx([-0.1, -0.2, -0.3])
    again = front.run_front(TuneRunConfig(), [1.0, 1.1, 1.3], tmp_path, progress=lambda _: None)
    assert len(starts) == 3 and again == result           # nothing tuned again


@pytest.mark.slow
def test_a_tiny_front_end_to_end(tmp_path, capsys):
    out = tmp_path / "front"
    assert main(["front", "--out", str(out), "--budgets", "1", "1.1", "--iterations", "1",
                 "--iterations-per-point", "1", *TINY]) == 0
    with open(out / "front.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["budget"]) for r in rows] == [1.0, 1.1] and list(rows[0]) == list(FRONT_COLUMNS)
    saved = json.loads((out / "front.json").read_text())["points"]
    for k, (row, point) in enumerate(zip(rows, saved), start=1):
        summary = json.loads((out / f"point_{k}" / "summary.json").read_text())     # the point's own sign-off
        assert point["ise_change"] == summary["heldout"]["ise_change"] == pytest.approx(float(row["ise_change"]))
        assert point["validated"] == summary["validated"]
        assert (out / f"gains_{k}.toml").read_bytes() == (out / f"point_{k}" / "gains.toml").read_bytes()
    config = json.loads((out / "point_2" / "config.json").read_text())
    assert config["tune"]["objective"]["fuel_cap"] == 1.1 and config["tune"]["objective"]["w_fuel"] == 0.0
    assert (out / "front.png").stat().st_size > 10_000
    rerun = tmp_path / "sim"
    assert main(["simulate", "--case", "paper-a", "--gains", str(out / "gains_2.toml"), "--horizon", "0.5",
                 "--out", str(rerun)]) == 0
    np.testing.assert_array_equal(load_gains(out / "gains_2.toml").K2, load_gains(out / "point_2" / "gains.toml").K2)
    # a finished front resumes by reading its points back; another budget on resume is refused
    before = (out / "front.csv").read_bytes()
    assert main(["front", "--resume", str(out)]) == 0
    assert (out / "front.csv").read_bytes() == before
    assert main(["front", "--resume", str(out), "--budgets", "1", "1.2"]) == 2
    assert "--budgets differs" in capsys.readouterr().err
