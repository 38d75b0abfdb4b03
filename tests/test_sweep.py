"""Monte Carlo sweeps: exact confidence bound, invariance to chunking, resume, counting of failures, config errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import beta

import elppc_jax as ej
from tuning.statistics import clopper_pearson_upper
from tuning.sweep import SweepConfig, summarise, sweep, sweep_config_from_table
from tuning.summaries import SweepSummary

SIM = ej.SimConfig(horizon=0.5)


@pytest.mark.parametrize("k,n", [(0, 10), (0, 1000), (3, 100), (7, 20), (50, 100), (10, 10)])
def test_clopper_pearson_against_scipy(k, n):
    expected = 1.0 if k == n else beta.ppf(0.95, k + 1, n - k)
    assert clopper_pearson_upper(k, n, 0.95) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("n", [6, 10, 37, 200, 4001])
def test_median_interval_is_the_sign_test_interval(n):
    """The ranks k and n + 1 - k of the sign test: P(Bin(n, 1/2) <= k - 1) <= 2.5 % < P(Bin(n, 1/2) <= k); on a
    heavy-tailed sample the interval brackets the median and is untouched by the tail."""
    from scipy.stats import binom

    from tuning.statistics import median_interval

    lo, hi = median_interval(np.arange(n, dtype=float))
    k = int(lo) + 1
    assert binom.cdf(k - 1, n, 0.5) <= 0.025 < binom.cdf(k, n, 0.5) and hi == n - k
    tail = np.random.default_rng(n).standard_cauchy(n)
    lo, hi = median_interval(tail)
    assert lo <= np.median(tail) <= hi
    if n >= 10:                  # the extremes are not the interval's ends: a wilder tail leaves it as it is
        assert median_interval(np.where(tail == tail.max(), 1e300, tail)) == (lo, hi)
    assert np.isnan(median_interval(np.arange(5.0))[0])         # too few for 95 %


def _run(tmp: Path, chunk: int, n: int = 5) -> str:
    sweep(SweepConfig(n=n, chunk=chunk, seed=3, worst=1, sim=SIM), ej.paper_gains(), tmp, progress=lambda _: None)
    return (tmp / "results.csv").read_text()


def _numbers(text: str) -> np.ndarray:
    rows = [line.split(",") for line in text.strip().splitlines()[1:]]
    return np.array([[float(v) if v not in ("", "True", "False") else (np.nan if v == "" else float(v == "True"))
                      for v in row] for row in rows])


def test_chunk_size_invariance_and_resume(tmp_path):
    """Same scenarios and metrics whatever the chunk size (to 1e-12 relative, 1e-14 absolute for the near-zero
    ones such as the fuel quadrature gap, a difference of two integrals: XLA compiles each batch size
    separately, so the last bits may differ), and bit-for-bit the same results after a resume."""
    by_two = _run(tmp_path / "a", chunk=2)
    by_five = _run(tmp_path / "b", chunk=5)
    assert by_two.splitlines()[0] == by_five.splitlines()[0]
    np.testing.assert_allclose(_numbers(by_two), _numbers(by_five), rtol=1e-12, atol=1e-14, equal_nan=True)
    assert len(by_two.strip().splitlines()) == 6
    # a sweep killed before its last chunk: resume writes the same results as the uninterrupted run
    (tmp_path / "a" / "chunks" / "chunk_000000004.csv").unlink()
    (tmp_path / "a" / "results.csv").unlink()
    assert _run(tmp_path / "a", chunk=2) == by_two
    assert (tmp_path / "a" / "summary.md").exists() and (tmp_path / "a" / "summary.json").exists()


def test_parquet_holds_the_columns_of_results_csv_with_their_units(tmp_path):
    """results.parquet (sweep.parquet): the same columns and values as results.csv (index int64, NaN where the
    CSV cell is empty), one row group per chunk, each column's unit from results_units.json in its metadata."""
    import json

    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    from tuning.sweep import read_columns

    sweep(SweepConfig(n=3, chunk=2, seed=3, worst=0, parquet=True, sim=SIM), ej.paper_gains(), tmp_path,
          progress=lambda _: None)
    table = pq.read_table(tmp_path / "results.parquet")
    columns = read_columns([tmp_path / "results.csv"])
    assert table.column_names == list(columns) and table.num_rows == 3
    assert pq.ParquetFile(tmp_path / "results.parquet").num_row_groups == 2
    assert table.schema.field("index").type == pa.int64()
    for name, values in columns.items():
        np.testing.assert_array_equal(table.column(name).to_numpy(zero_copy_only=False), values, err_msg=name)
    units = json.loads((tmp_path / "results_units.json").read_text())
    assert {f.name: f.metadata[b"unit"].decode() for f in table.schema} == units


def test_parquet_without_pyarrow_is_refused_up_front(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pyarrow" else real(name, *a))
    with pytest.raises(ValueError, match=r"sweep.parquet = true: needs pyarrow.*elppc-jax\[parquet\]"):
        SweepConfig(parquet=True)


def test_failures_are_counted_and_listed():
    flags = [(False, True), (True, True), (True, False), (False, True)]
    columns = {name: np.ones(4) for name in ej.METRIC_NAMES}
    columns.update(index=np.arange(4.0), violated=np.array([v for v, _ in flags]),
                   finite=np.array([f for _, f in flags]), margin=np.array([0.5, -1.0, -1.0, 0.5]))
    s = summarise(columns.__getitem__, SweepConfig(n=4, worst=2))
    assert s["violations"] == 2 and s["violating_indices"] == [1, 2] and s["non_finite_indices"] == [2]
    assert s["violation_rate"] == 0.5 and s["violation_rate_upper"] == pytest.approx(beta.ppf(0.95, 3, 2))
    assert sorted(s["worst_by_margin"]) == [1, 2]


@pytest.mark.parametrize("table,pattern", [
    ({"nn": 10}, r"unknown key 'nn'"),
    ({"onset": [15.0, 5.0]}, r"sweep.onset"),
    ({"mass_spread": -0.1}, r"mass_spread"),
    ({"n": 0}, r"sweep.n"),
    ({"confidence": 1.5}, r"sweep.confidence"),
    ({"dtype": "float16"}, r"dtype = 'float16'"),
    ({"controller": "lqr"}, r"controller = 'lqr'"),
    ({"confirm": -1}, r"sweep.confirm"),
])
def test_config_errors(table, pattern):
    with pytest.raises(ValueError, match=pattern):
        sweep_config_from_table(table)


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    from tuning.sweep import read_columns

    return read_columns([path])


def test_candidates_see_the_same_scenarios_and_are_compared_pairwise(tmp_path):
    """Two gains and the log-PPC on the same seeded scenarios: identical sampled-parameter columns, and the
    paired statistics of comparison.json equal a direct computation from the three results.csv files."""
    from tuning.compare import Candidate, sweep_candidates

    fast = ej.paper_gains()._replace(K1=np.full(2, 0.5))
    candidates = [Candidate("paper", ej.paper_gains()), Candidate("fast", fast),
                  Candidate("ppc", ej.paper_gains(), "log-ppc")]
    out = sweep_candidates(SweepConfig(n=6, chunk=4, seed=5, worst=1, sim=SIM), candidates, tmp_path,
                           progress=lambda _: None)
    cols = {c.label: _csv_columns(tmp_path / c.label / "results.csv") for c in candidates}
    params = [k for k in cols["paper"] if k.startswith(("p0", "faults", "plant", "reference", "friction"))]
    assert len(params) > 10
    for label in ("fast", "ppc"):
        for k in params:
            np.testing.assert_array_equal(cols[label][k], cols["paper"][k])
    assert not np.array_equal(cols["fast"]["ise"], cols["paper"]["ise"])
    assert set(out.pairs) == {"paper vs fast", "paper vs ppc", "fast vs ppc"}
    pair = out.pairs["paper vs fast"]["metrics"]
    d = cols["paper"]["ise"] - cols["fast"]["ise"]
    assert pair["ise"]["mean_difference"] == pytest.approx(np.mean(d), rel=1e-12)
    assert pair["ise"]["wins_a"] == int(np.sum(d < 0)) and pair["ise"]["wins_b"] == int(np.sum(d > 0))
    m = cols["paper"]["margin"] - cols["fast"]["margin"]
    assert pair["margin"]["wins_a"] == int(np.sum(m > 0))        # a larger margin wins
    assert (tmp_path / "comparison.md").read_text().count("## ") == 3
    assert (tmp_path / "compare_paper_vs_fast.png").exists() and (tmp_path / "fast" / "gains.toml").exists()


def test_paired_comparison_counts_ties_and_leaves_out_nan():
    from tuning.compare import COMPARED_METRICS, paired_comparison

    base = {name: np.array([1.0, 2.0, 3.0, 4.0]) for name in COMPARED_METRICS}
    a = dict(base, index=np.arange(4), violated=np.array([0, 1, 0, 0]))
    b = dict(base, index=np.array([1, 2, 3, 9]), violated=np.array([1, 1, 1, 0]),
             ise=np.array([2.0, 1.0, np.nan, 0.0]))    # scenario 1: tie, 2: b wins, 3: NaN under b
    out = paired_comparison(a, b)
    assert out["n"] == 3
    ise = out["metrics"]["ise"]
    assert (ise["wins_a"], ise["wins_b"], ise["ties"], ise["left_out"]) == (0, 1, 1, 1)
    assert ise["mean_difference"] == pytest.approx(1.0)
    assert out["violations"] == {"a": 1, "b": 3, "only_a": 0, "only_b": 2, "both": 1}


def test_candidates_must_share_alpha0():
    from tuning.compare import Candidate, check_candidates

    wide = ej.paper_gains()._replace(alpha0=np.full(2, 5.0))
    with pytest.raises(ValueError, match=r"gains.alpha0 of 'wide'"):
        check_candidates([Candidate("paper", ej.paper_gains()), Candidate("wide", wide)])
    with pytest.raises(ValueError, match=r"labels must be distinct"):
        check_candidates([Candidate("x", ej.paper_gains()), Candidate("x", ej.paper_gains())])


@pytest.mark.slow
def test_violating_scenarios_are_counted_and_the_others_unaffected(tmp_path):
    """PD + gravity with the paper's K1 = 0.1: the error decays at ~0.1 /s, the envelope at 0.3 /s, so the
    scenarios with a large initial error leave it within 6 s and the others do not (a physical violation: the
    NumPy/LSODA reference agrees, tests/test_controllers.py). They are counted, listed and confirmed by the 5x
    finer step; every other scenario has the metrics it has when simulated alone.

    (A first version of this test forced violations with actuators at 0.1-2 % effectiveness and +-40 N m faults;
    the confirmation step showed that violation to be an RK4 instability: at dt 1e-4, 2e-5 and with Kvaerno5
    the adaptive controller keeps the envelope, with 1e6 N m of torque.)"""
    table = {"n": 8, "chunk": 8, "seed": 2, "horizon": 6.0, "controller": "pd", "p0_fraction": 0.8}
    config = sweep_config_from_table(table)
    s = sweep(config, ej.paper_gains(), tmp_path, progress=lambda _: None)
    cols = _csv_columns(tmp_path / "results.csv")
    violated = cols["violated"].astype(bool)
    assert 0 < s.violations < 8 and s.violating_indices == np.flatnonzero(violated).tolist()
    assert np.all(cols["margin"][violated] <= 0)
    assert s.confirmation["confirmed_indices"] == s.violating_indices
    assert s.confirmation["numerical_indices"] == [] and s.confirmation["dt"] == pytest.approx(1e-4)
    from tuning.sampling import sample_scenarios

    ok = int(np.flatnonzero(~violated)[0])
    alone = ej.simulate(ej.paper_gains(), sample_scenarios(config.distribution, config.seed, [ok], ej.paper_gains()),
                        config.sim, record=False).metrics
    np.testing.assert_allclose(cols["ise"][ok], float(alone.ise[0]), rtol=1e-12)
    np.testing.assert_allclose(cols["margin"][ok], float(alone.margin[0]), rtol=1e-12)


def test_progress_bar():
    from tuning.progress import duration, progress_bar

    line = progress_bar(250, 1000, 10.0, counted=50)
    assert line.startswith("[######" + "." * 18 + "]") and "250/1000 (25 %)" in line
    assert "5.0 scenarios/s" in line and "ETA 2 min 30 s" in line
    assert duration(7300) == "2 h 01 min"


@pytest.mark.slow
def test_numerical_violations_are_told_apart(tmp_path):
    """At K1 = gamma = 2, RK4 at dt 5e-4 leaves the envelope within 0.01 s through instability; at dt 1e-4 the
    same scenarios keep it. The sweep counts the violations (they are what the fast path gave) and marks them
    numerical, with the confirmed rate's bound beside the raw one."""
    aggressive = ej.paper_gains()._replace(K1=np.full(2, 2.0), gamma=np.full(2, 2.0))
    s = sweep(SweepConfig(n=4, chunk=4, seed=1, worst=1, sim=ej.SimConfig(horizon=0.2)), aggressive, tmp_path,
              progress=lambda _: None)
    c = s.confirmation
    assert s.violations > 0 and c["checked"] == s.violations
    assert sorted(c["numerical_indices"] + c["confirmed_indices"]) == s.violating_indices
    assert len(c["numerical_indices"]) > 0 and c["confirmed_rate"] < s.violation_rate
    assert "numerical (the finer step keeps the envelope)" in (tmp_path / "summary.md").read_text()


def test_worst_scenarios_rerun_from_their_toml_to_the_same_margin(tmp_path):
    """worst_<k>.toml (k = 1 the worst by margin) reruns with ``elppc simulate --config`` to the margin that
    results.csv holds for that scenario; worst_<k>.png beside it."""
    import csv
    import json

    from tuning.commands import simulate_command

    summary = sweep(SweepConfig(n=6, chunk=3, seed=4, worst=2, sim=SIM), ej.paper_gains(), tmp_path / "s",
                    progress=lambda _: None)
    saved = json.loads((tmp_path / "s" / "summary.json").read_text())    # the typed summary is the file's object
    assert SweepSummary(**saved) == summary and saved == summary.to_json()
    with open(tmp_path / "s" / "results.csv", newline="") as fh:
        margin = {int(row["index"]): float(row["margin"]) for row in csv.DictReader(fh)}
    for k, index in enumerate(summary.worst_by_margin, start=1):
        assert (tmp_path / "s" / f"worst_{k}.png").stat().st_size > 10_000
        simulate_command(None, tmp_path / "s" / f"worst_{k}.toml", None, {}, tmp_path / f"r{k}", lambda _: None,
                         step_check=False)
        rerun = json.loads((tmp_path / f"r{k}" / "metrics.json").read_text())["scenarios"][f"worst_{k}"]["margin"]
        assert rerun == pytest.approx(margin[index], rel=1e-9, abs=1e-12)
    assert margin[summary.worst_by_margin[0]] == min(margin.values())
    assert (tmp_path / "s" / "margins.png").stat().st_size > 10_000
    units = json.loads((tmp_path / "s" / "results_units.json").read_text())       # every column has its unit
    with open(tmp_path / "s" / "results.csv", newline="") as fh:
        assert list(units) == next(csv.reader(fh))
    assert "?" not in units.values() and set(ej.METRIC_UNITS) == set(ej.METRIC_NAMES)
    assert units["faults.onset"] == "s" and units["fuel"] == "N^2 m^2 s" and units["friction.chi1.2"] == "N m s/rad"
