"""The advice of ``elppc simulate`` follows what is measured (issue 17, item 10): a flagged fixed-step run is
simulated again at dt / 2 and the warning reports the change with a verdict (``tuning.step_check``); a Kvaerno5
solve prints its progress and stops at ``--time-limit`` with a one-line message and its metrics written
(``elppc_jax.integrators.monitor``). Short horizons (0.5 s): the runs here share their compilations."""

from __future__ import annotations

import json
import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from elppc_jax import RK4, ImplicitKick, Kvaerno5, Sampled, SimConfig
from elppc_jax.integrators.monitor import MONITOR, stop_requested
from tuning.cli import main
from tuning.diagnostics import scenario_warnings
from tuning.report import describe
from tuning.step_check import TOLERANCES, compare

SHORT = ["--horizon", "0.5"]
KVAERNO5_FUEL_PAPER_C = 705.636
"""Fuel of paper-c over 0.5 s by Kvaerno5 (rtol 1e-8): 705.63606, from
``elppc simulate --case paper-c --horizon 0.5 --integrator kvaerno5`` (metrics.json); RK4 at dt 5e-4 gives
705.63620, at dt 1e-3 2156.8."""


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    """main() sets XLA_FLAGS in os.environ; restore it after each test."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)


def _run(argv, capsys) -> tuple[int, str, str]:
    """(exit status, the progress lines, the warning and error lines): all of them on standard error."""
    rc = main(argv)
    lines = capsys.readouterr().err.splitlines()
    said = [line for line in lines if line.startswith(("warning:", "error:"))]
    return rc, "\n".join(line for line in lines if line not in said), "\n".join(said)


def test_paper_c_at_dt_1e3_is_measured_and_not_converged(tmp_path, capsys):
    """The issue's case: RK4 at dt 1e-3 on paper-c is flagged by its fuel gap; the check at 5e-4 measures the
    fuel change (2157 -> 706 over the first 0.5 s), says "not converged", and, since 5e-4 is no longer flagged,
    advises --dt 0.0005, whose fuel is Kvaerno5's within 1 % (measured: 2e-7)."""
    out = tmp_path / "c"
    rc, printed, err = _run(["simulate", "--case", "paper-c", "--dt", "1e-3", "--out", str(out), *SHORT], capsys)
    assert rc == 0
    row = json.loads((out / "metrics.json").read_text())["scenarios"]["paper-c"]
    check = row["step_halving"]
    assert check["dt"] == 5e-4 and check["integrator"] == "rk4" and check["verdict"] == "not converged"
    assert check["flags_at_half"] == [] and check["fuel_quadrature_gap"] < RK4.gap_threshold
    assert check["changes"]["fuel"] == pytest.approx(check["fuel"] / row["fuel"] - 1)
    assert check["changes"]["fuel"] < -0.5 and check["changes"]["p_max_abs"] > TOLERANCES["p"]
    assert abs(check["fuel"] / KVAERNO5_FUEL_PAPER_C - 1) < 0.01
    assert "step-halving check of paper-c" in printed and "not converged" in printed
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "fuel_quadrature_gap" in lines[0] and "measured at dt / 2 below" in lines[0]
    assert "not converged" in lines[1] and "rerun with --dt 0.0005" in lines[1] and "-67 %" in lines[1]


def test_no_step_check_skips_it_and_keeps_the_generic_advice(tmp_path, capsys):
    out = tmp_path / "c"
    rc, printed, err = _run(["simulate", "--case", "paper-c", "--dt", "1e-3", "--out", str(out), "--no-step-check",
                             *SHORT], capsys)
    assert rc == 0
    assert "step_halving" not in json.loads((out / "metrics.json").read_text())["scenarios"]["paper-c"]
    assert "step-halving" not in printed
    (line,) = err.strip().splitlines()
    assert "fuel_quadrature_gap" in line and "rerun with --dt 0.0005 and compare the fuel" in line


@pytest.mark.slow
def test_stiff_gains_are_not_converged_and_the_advice_names_what_to_try(tmp_path, capsys):
    """K1 = gamma = 2: RK4 at dt 5e-4 leaves the envelope at 7 ms, at 2.5e-4 at 0.22 s with chatter (measured):
    not converged, still flagged at dt / 2, so the advice is the implicit kick, dt / 4 or Kvaerno5 with its
    time limit."""
    gains = tmp_path / "stiff.toml"
    gains.write_text("[gains]\nK1 = 2.0\ngamma = 2.0\n")
    out = tmp_path / "s"
    rc, _, err = _run(["simulate", "--case", "paper-c", "--gains", str(gains), "--out", str(out), *SHORT], capsys)
    assert rc == 0
    row = json.loads((out / "metrics.json").read_text())["scenarios"]["paper-c"]
    check = row["step_halving"]
    assert row["violated"] and check["verdict"] == "not converged" and check["flags_at_half"]
    assert check["changes"]["envelope"].startswith("left /")
    last = err.strip().splitlines()[-1]
    assert last.startswith("warning: scenario paper-c: step-halving check (rk4 at dt = 0.0005 s and 0.00025 s)")
    assert "still flagged at dt = 0.00025 s" in last and "--integrator implicit-kick" in last
    assert "--dt 0.000125" in last and "--time-limit" in last


def _row(**changes):
    row = {"violated": False, "finite": True, "violation_time": None, "x2_sign_change_fraction": 0.0,
           "fuel_quadrature_gap": 3e-3, "fuel": 100.0, "ise": 2.0}
    return {**row, **changes}


def test_verdicts_of_the_comparison():
    """compare is a pure function of the two rows and their p: converged within the tolerances (the warning
    then says the result stands), inconclusive where the run at dt / 2 is still flagged, not converged
    beyond a tolerance or where the envelope outcome differs."""
    sim, half = SimConfig(RK4(1e-3)), SimConfig(RK4(5e-4))
    t = np.arange(5) * 0.01
    p = np.zeros((5, 2))
    close = compare(_row(), _row(fuel=100.5, ise=2.01), t, p, p + 5e-4, sim, half, [])
    assert close["verdict"] == "converged" and close["changes"]["fuel"] == pytest.approx(0.005)
    lines = scenario_warnings("x", _row(), sim, close)
    assert lines[-1].startswith("note: scenario x: step-halving check") and "stands" in lines[-1]
    assert compare(_row(), _row(fuel=100.5), t, p, p, sim, half, ["fuel_quadrature_gap"])["verdict"] == \
        "inconclusive"
    assert compare(_row(), _row(fuel=102.0), t, p, p, sim, half, [])["verdict"] == "not converged"
    assert compare(_row(), _row(), t, p, p + 2e-3, sim, half, [])["verdict"] == "not converged"
    left = _row(violated=True, violation_time=0.02)
    ended = np.where(t[:, None] >= 0.02, np.nan, p)
    record = compare(left, _row(), t, ended, p, sim, half, [])
    assert record["verdict"] == "not converged" and record["changes"]["envelope"] == "left / held"
    assert record["changes"]["p_compared_until"] == 0.01
    both = compare(left, _row(violated=True, violation_time=0.025), t, ended, ended, sim, half, ["violated"])
    assert both["verdict"] == "converged"        # the same violation at both steps: not an artefact of dt
    assert "not an artefact of the step" in scenario_warnings("x", left, sim, both)[-1]


def test_halved_integrators_and_their_names():
    assert RK4(1e-3).finer() == RK4(5e-4) and ImplicitKick(2e-3).finer() == ImplicitKick(1e-3)   # factor 2
    assert Sampled(1e-3, 2).finer() == Sampled(1e-3, 4) and Kvaerno5().finer() is None
    assert describe(SimConfig(ImplicitKick(1e-3))).startswith("implicit-kick, dt = 0.001 s")
    assert describe(SimConfig(Kvaerno5())).startswith("kvaerno5, rtol = 1e-08")


def test_monitor_reports_and_stops_a_vmapped_jitted_solve():
    """The host call of the terminating event works under jit and vmap: without a limit the solve finishes
    (the monitor saw the slowest scenario reach t1); with one it stops every scenario early (event_occurred)."""
    @jax.jit
    def solve(rate):
        def one(k):
            return diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, args: -k * y), diffrax.Kvaerno5(), 0.0, 1.0,
                                       1e-3, jnp.ones(2), stepsize_controller=diffrax.PIDController(1e-8, 1e-10),
                                       saveat=diffrax.SaveAt(ts=jnp.linspace(0, 1, 11)), throw=False,
                                       event=diffrax.Event(stop_requested))
        return jax.vmap(one)(rate)

    reports = []
    MONITOR.start(1.0, report=reports.append, every_s=0.0)
    sol = solve(jnp.array([1.0, 50.0, 400.0]))
    status = MONITOR.status()
    assert np.all(sol.result == diffrax.RESULTS.successful) and status.t_reached == 1.0 and not status.stopped
    assert status.steps >= int(np.max(sol.stats["num_steps"])) and reports and reports[-1].t_reached == 1.0
    MONITOR.start(1.0, limit_s=1e-9)
    sol = solve(jnp.array([1.0, 50.0, 400.0]))
    status = MONITOR.status()
    assert np.all(sol.result == diffrax.RESULTS.event_occurred) and status.stopped and status.t_reached < 1.0
    assert np.all(~np.isfinite(np.asarray(sol.ys)[:, -1]))     # the samples it did not reach
    with pytest.raises(ValueError, match="--time-limit = 0"):
        MONITOR.start(1.0, limit_s=0.0)


@pytest.mark.slow
def test_kvaerno5_time_limit_stops_with_exit_4_and_keeps_its_metrics(tmp_path, capsys):
    """A tiny --time-limit: one error line (exit 4) naming the time reached of the horizon, the steps, the
    seconds and the estimated total; metrics.json holds the metrics of the samples reached and adaptive_solve."""
    out = tmp_path / "k"
    rc, printed, err = _run(["simulate", "--case", "paper-a", "--integrator", "kvaerno5", "--time-limit", "0.3",
                             "--out", str(out), *SHORT], capsys)
    assert rc == 4 and "Traceback" not in err      # EXIT_TIME_LIMIT
    (line,) = err.strip().splitlines()
    assert line.startswith("error: kvaerno5 stopped at --time-limit 0.3 s: it reached t = ")
    assert "of the 0.5 s horizon in " in line and " steps and " in line and "the whole horizon takes about" in line
    doc = json.loads((out / "metrics.json").read_text())
    solve = doc["adaptive_solve"]
    assert solve["stopped_by_time_limit"] and 0 <= solve["t_reached"] < 0.5 and solve["steps"] > 0
    assert solve["solve_s"] >= 0.3 and solve["time_limit_s"] == 0.3 and solve["metrics_until"] <= solve["t_reached"]
    row = doc["scenarios"]["paper-a"]
    assert row["finite"] and not row["violated"] and math.isfinite(row["margin"])
    assert "stopped in" in printed and "kvaerno5:" in printed


@pytest.mark.parametrize("value", ["0", "-1", "nan"])
def test_time_limit_out_of_range_is_one_error_line(value, tmp_path, capsys):
    rc, _, err = _run(["simulate", "--case", "paper-a", "--time-limit", value, "--out", str(tmp_path / "x"), *SHORT],
                      capsys)
    assert rc == 2 and err.strip() == f"error: --time-limit = {value}: allowed range is > 0 seconds (inf: no limit)"


def test_simulate_help_documents_the_check_and_the_time_limit(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--no-step-check do not check a flagged run at half the step" in text and "step_halving" in text
    assert "within 1 %, p within 0.001 rad" in text and "--time-limit SECONDS stop a kvaerno5 solve" in text
