"""Monte Carlo sweeps: exact confidence bound, invariance to chunking, resume, counting of failures, config errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import beta

import elppc_jax as ej
from tuning.sweep import SweepConfig, clopper_pearson_upper, summarise, sweep, sweep_config_from_table

SIM = ej.SimConfig(horizon=0.5)


@pytest.mark.parametrize("k,n", [(0, 10), (0, 1000), (3, 100), (7, 20), (50, 100), (10, 10)])
def test_clopper_pearson_against_scipy(k, n):
    expected = 1.0 if k == n else beta.ppf(0.95, k + 1, n - k)
    assert clopper_pearson_upper(k, n, 0.95) == pytest.approx(expected, abs=1e-12)


def _run(tmp: Path, chunk: int, n: int = 5) -> str:
    sweep(SweepConfig(n=n, chunk=chunk, seed=3, worst=1, sim=SIM), ej.paper_gains(), tmp, progress=lambda _: None)
    return (tmp / "results.csv").read_text()


def _numbers(text: str) -> np.ndarray:
    rows = [line.split(",") for line in text.strip().splitlines()[1:]]
    return np.array([[float(v) if v not in ("", "True", "False") else (np.nan if v == "" else float(v == "True"))
                      for v in row] for row in rows])


def test_chunk_size_invariance_and_resume(tmp_path):
    """Same scenarios and metrics whatever the chunk size (to 1e-12: XLA compiles each batch size separately, so
    the last bits may differ), and bit-for-bit the same results after a resume."""
    by_two = _run(tmp_path / "a", chunk=2)
    by_five = _run(tmp_path / "b", chunk=5)
    assert by_two.splitlines()[0] == by_five.splitlines()[0]
    np.testing.assert_allclose(_numbers(by_two), _numbers(by_five), rtol=1e-12, atol=1e-300, equal_nan=True)
    assert len(by_two.strip().splitlines()) == 6
    # a sweep killed before its last chunk: resume writes the same results as the uninterrupted run
    (tmp_path / "a" / "chunks" / "chunk_000000004.csv").unlink()
    (tmp_path / "a" / "results.csv").unlink()
    assert _run(tmp_path / "a", chunk=2) == by_two
    assert (tmp_path / "a" / "summary.md").exists() and (tmp_path / "a" / "summary.json").exists()


def test_failures_are_counted_and_listed():
    header = ["index", *ej.METRIC_NAMES]
    row = {name: "1.0" for name in ej.METRIC_NAMES}
    rows = []
    for k, (violated, finite) in enumerate([(False, True), (True, True), (True, False), (False, True)]):
        r = dict(row, violated=str(violated), finite=str(finite), margin="-1.0" if violated else "0.5")
        rows.append([str(k), *(r[name] for name in ej.METRIC_NAMES)])
    s = summarise(header, rows, SweepConfig(n=4, worst=2))
    assert s["violations"] == 2 and s["violating_indices"] == [1, 2] and s["non_finite_indices"] == [2]
    assert s["violation_rate"] == 0.5 and s["violation_rate_upper"] == pytest.approx(beta.ppf(0.95, 3, 2))
    assert sorted(s["worst_by_margin"]) == [1, 2]


@pytest.mark.parametrize("table,pattern", [
    ({"nn": 10}, r"unknown key 'nn'"),
    ({"onset": [15.0, 5.0]}, r"sweep.onset"),
    ({"mass_spread": -0.1}, r"mass_spread"),
    ({"n": 0}, r"sweep.n"),
    ({"confidence": 1.5}, r"sweep.confidence"),
])
def test_config_errors(table, pattern):
    with pytest.raises(ValueError, match=pattern):
        sweep_config_from_table(table)
