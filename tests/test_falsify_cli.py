"""``elppc falsify`` in a run folder (tuning/falsify_run.py): every worst scenario it writes reruns from its TOML
through ``elppc simulate`` to the same margin; no point leaves the distribution's box; the report and results
agree with the stage files; a run killed in the search or in the random comparison and resumed ends with the
same search result (slow); (slow) the PD baseline's known answer: a violation confirmed by Kvaerno5."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import elppc_jax as ej
from tests.killing import Killed, kill_at
from tuning.commands import falsify_command, simulate_command
from tuning.config import load_config
from tuning.falsify import start_state
from tuning.falsify_config import falsify_run_from_table
from tuning.sampling import scenarios_from_unit

SMALL = {"starts": 4, "iterations": 2, "top": 2, "chunk": 4, "onset_points": 3, "integrator": "rk4", "dt": 1e-3,
         "horizon": 1.0, "onset": [0.3, 0.7], "screen": 1, "onset_step": 0.0}
# RK4: its reverse mode compiles in seconds; no screen and no onset compass step (their programs are compiled for
# the search alone; tests/test_falsify.py checks them)


def write_config(folder: Path, table: dict) -> Path:
    path = folder / "c.toml"
    lines = ["[falsify]"] + [f"{k} = {json.dumps(v) if isinstance(v, str) else v}" for k, v in table.items()]
    path.write_text("\n".join(lines).replace("True", "true").replace("False", "false") + "\n")
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("falsify")
    falsify_command(write_config(d, SMALL), None, d / "run", None, {}, lambda _: None)
    return d / "run"


def test_worst_scenarios_rerun_from_their_toml_to_the_same_margin(run_dir, tmp_path):
    points = json.loads((run_dir / "worst.json").read_text())["points"]
    assert len(points) == SMALL["top"]
    for k, point in enumerate(points, start=1):
        simulate_command(None, run_dir / f"worst_{k}.toml", None, {}, tmp_path / f"sim{k}", lambda _: None,
                         step_check=False)
        margin = json.loads((tmp_path / f"sim{k}" / "metrics.json").read_text())["scenarios"][f"worst_{k}"]["margin"]
        assert margin == pytest.approx(point["fast"], rel=1e-9, abs=1e-12)
        assert point["fast"] <= point["search"] + 1e-12        # the onset grid never makes a point worse
        assert (run_dir / f"worst_{k}.png").stat().st_size > 0


def test_no_point_leaves_the_box(run_dir):
    run = falsify_run_from_table(SMALL)
    _, fresh, _ = start_state(ej.paper_gains(), run.distribution, run.search, run_dir / "checkpoint.npz")
    points = np.asarray([p["u"] for p in json.loads((run_dir / "worst.json").read_text())["points"]])
    for u in (fresh.u, fresh.best_u, points):
        assert np.all((u >= 0) & (u <= 1))
    dist, gains = run.distribution, ej.paper_gains()
    for k in range(1, len(points) + 1):
        exp = load_config(run_dir / f"worst_{k}.toml")
        s = exp.scenario
        pd0 = np.asarray(s.reference.offset) + np.asarray(s.reference.amplitude) * np.sin(s.reference.phase)
        assert np.all(np.abs(np.asarray(s.p0) - pd0) <= dist.p0_fraction * np.asarray(gains.alpha0) + 1e-12)
        assert dist.onset[0] <= float(s.faults.onset) <= dist.onset[1]
        assert np.all((np.asarray(s.faults.B_after) >= dist.B_after[0])
                      & (np.asarray(s.faults.B_after) <= dist.B_after[1]))
        nominal = ej.paper_case(dist.base_case).plant.masses
        assert np.all(np.abs(np.asarray(s.plant.masses) / nominal - 1) <= dist.mass_spread + 1e-12)


def test_report_and_results_agree_with_the_stage_files(run_dir):
    results = json.loads((run_dir / "summary.json").read_text())
    random = json.loads((run_dir / "random.json").read_text())
    report = (run_dir / "report.md").read_text()
    assert results["random"] == random and random["done"] == random["budget"]
    assert random["budget"] >= SMALL["starts"] * (1 + SMALL["iterations"])      # the gradient costs >= 1 run
    assert random["best"] <= results["start_worst"]                             # the starts are in the sample
    assert f"{results['search_worst']:.6g}" in report and f"{random['best']:.6g}" in report
    fast = [p["fast"] for p in results["points"]]
    assert fast == sorted(fast) and results["worst"] == min([results["search_worst"]] + fast)   # worst first
    history = (run_dir / "history.csv").read_text().splitlines()
    assert len(history) == 1 + SMALL["iterations"] + 1
    assert float(history[-1].split(",")[1]) == pytest.approx(results["search_worst"])
    u = np.asarray([results["points"][0]["u"]])
    scenario = scenarios_from_unit(falsify_run_from_table(SMALL).distribution, u, ej.paper_gains())
    assert float(scenario.faults.onset[0]) == pytest.approx(
        float(load_config(run_dir / "worst_1.toml").scenario.faults.onset))



@pytest.mark.slow
def test_a_run_killed_and_resumed_ends_with_the_same_search(run_dir, tmp_path):
    config = write_config(tmp_path, SMALL)
    with pytest.raises(Killed):                       # killed in the search
        falsify_command(config, None, tmp_path / "run", None, {}, kill_at("iteration   1"))
    with pytest.raises(Killed):                       # resumed, killed again in the random comparison
        falsify_command(None, tmp_path / "run", None, None, {}, kill_at("random comparison"))
    assert not (tmp_path / "run" / "summary.json").exists()
    falsify_command(None, tmp_path / "run", None, None, {}, lambda _: None)
    again = json.loads((tmp_path / "run" / "summary.json").read_text())
    first = json.loads((run_dir / "summary.json").read_text())
    assert again["search_worst"] == first["search_worst"]
    assert [p["u"] for p in again["points"]] == [p["u"] for p in first["points"]]
    assert again["random"]["done"] == again["random"]["budget"]


@pytest.mark.slow
def test_pd_leaves_the_envelope_and_kvaerno5_confirms_it(tmp_path):
    table = {**SMALL, "controller": "pd", "horizon": 3.0, "onset": [0.5, 1.5], "starts": 8, "iterations": 8,
             "top": 1, "compare_random": False}
    result = falsify_command(write_config(tmp_path, table), None, tmp_path / "run", None, {}, lambda _: None)
    points = json.loads((tmp_path / "run" / "summary.json").read_text())["points"]
    assert points[0]["verdict"] == "violation" and points[0]["accurate"] <= 0
    assert any("real violation" in w for w in result.warnings)
    history = (tmp_path / "run" / "history.csv").read_text().splitlines()[1:]
    assert min(float(row.split(",")[1]) for row in history) <= 0           # found by the search itself


@pytest.mark.parametrize("objective, envelope", [
    ("post_fault", "controller"),       # the one that once failed for every config: in the default run
    pytest.param("ise", "controller", marks=pytest.mark.slow),
    pytest.param("torque", "controller", marks=pytest.mark.slow),
    pytest.param("margin", "requirement", marks=pytest.mark.slow),
    ("settling", "controller"),         # the tuner's requirement metrics: one in the default run
    *(pytest.param(m, "controller", marks=pytest.mark.slow)
      for m in ("recovery", "peak_torque", "torque_variation", "fuel", "late_envelope"))])
def test_every_objective_and_envelope_runs_end_to_end(objective, envelope, tmp_path):
    """Each objective and envelope choice (besides the fixture's margin against the controller's envelope) runs
    from its TOML to summary.json, with finite values at every stage and the worst no better than the search's."""
    table = {**SMALL, "starts": 2, "iterations": 1, "top": 1, "onset_points": 2, "compare_random": False,
             "objective": objective, "envelope": envelope}
    falsify_command(write_config(tmp_path, table), None, tmp_path / "run", None, {}, lambda _: None)
    result = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert result["objective"] == objective and result["envelope"] == envelope
    assert np.isfinite(result["search_worst"]) and result["worst"] <= result["search_worst"]
    assert result["points"] and all(np.isfinite([p["fast"], p["fine"]]).all() for p in result["points"])
    assert all(p["verdict"] == "unconfirmed" if p["accurate"] is None else np.isfinite(p["accurate"])
               for p in result["points"])
