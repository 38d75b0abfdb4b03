"""The ``elppc`` command line, run in-process on short horizons (0.5 s: every run here shares one compilation per
batch size), plus subprocess runs for the error path of the real entry point and its compilation cache."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from elppc_jax import METRIC_NAMES, ImplicitKick, Kvaerno5, SimConfig, Trajectory
from tuning.cli import main
from tuning.host import BACKEND_OPTIONS_FLAG, COLLECTIVE_TIMEOUT_FLAG, DEVICE_COUNT_FLAG, MULTI_THREAD_EIGEN_FLAG, \
    VECTOR_WIDTH_FLAG, compilation_cache_dir, enable_compilation_cache, set_host_xla_flags
from tuning.config import load_config
from tuning.diagnostics import scenario_warnings
from tuning.report import PAPER_CLAIMS

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["--horizon", "0.5"]
N_SAMPLES = 51   # 0.5 s every 0.01 s, both ends included


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    """main() sets XLA_FLAGS in os.environ; restore it after each test."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)


def test_host_xla_flags_are_appended_only_when_absent():
    env = {}
    rest = (f"{COLLECTIVE_TIMEOUT_FLAG}=600 {MULTI_THREAD_EIGEN_FLAG}=false "
            f"{BACKEND_OPTIONS_FLAG}=xla_cpu_use_multi_output_fusion")
    set_host_xla_flags(env, 4)
    assert env["XLA_FLAGS"] == f"{DEVICE_COUNT_FLAG}=4 {VECTOR_WIDTH_FLAG}=512 {rest}"
    env = {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    set_host_xla_flags(env, 2)
    assert env["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {DEVICE_COUNT_FLAG}=2 {VECTOR_WIDTH_FLAG}=512 {rest}"
    user = (f"{DEVICE_COUNT_FLAG}=1 {VECTOR_WIDTH_FLAG}=256 {COLLECTIVE_TIMEOUT_FLAG}=60 "
            f"{MULTI_THREAD_EIGEN_FLAG}=true {BACKEND_OPTIONS_FLAG}=xla_cpu_flatten_after_fusion")
    env = {"XLA_FLAGS": user}
    set_host_xla_flags(env, 8)
    assert env["XLA_FLAGS"] == user


def test_multi_output_fusion_reaches_xla():
    """The suite runs with the host flags (conftest). XLA ignores a backend option it does not know, so check
    that the option acts: two results sharing sin(x) come out of one kernel with two outputs (without it, two
    single-output kernels that each compute the shared part)."""
    two = jax.jit(lambda x: (jnp.sin(x) * x + 1, jnp.sin(x) * 3 - x))
    text = two.lower(jnp.ones(256, jnp.float32)).compile().as_text()
    assert re.search(r"= \(f32\[256\]\{0\}, f32\[256\]\{0\}\) fusion\(", text), text


def check_outputs(out: Path) -> None:
    """trajectories.npz with every Trajectory field on the 0.01 s grid, and the five figures."""
    data = np.load(out / "trajectories.npz")
    assert sorted(data.files) == sorted(Trajectory._fields)
    assert data["t"].shape == (N_SAMPLES,)
    for key in Trajectory._fields[1:]:
        assert data[key].shape == (N_SAMPLES, 2), key
    np.testing.assert_allclose(np.diff(data["t"]), 0.01, rtol=1e-9)
    for figure in ("angles", "errors", "velocities", "torques", "adaptive"):
        assert (out / f"{figure}.png").stat().st_size > 10_000


def check_run_dir(out: Path, name: str) -> dict:
    """check_outputs, and metrics.json with every metric of scenario ``name`` (returned)."""
    check_outputs(out)
    row = json.loads((out / "metrics.json").read_text())["scenarios"][name]
    assert set(METRIC_NAMES) <= set(row)
    return row


def test_simulate_case_writes_npz_metrics_and_figures(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--case", "paper-c", *SHORT]) == 0
    out = tmp_path / "runs" / "simulate-paper-c"
    row = check_run_dir(out, "paper-c")
    assert row["finite"] is True and row["violation_time"] is None and row["margin"] > 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["simulation"]["dt"] == 5e-4 and "null" in doc["note"]
    resolved = load_config(out / "config.toml")
    assert resolved.sim == SimConfig(horizon=0.5)
    printed = capsys.readouterr()
    assert "simulating paper-c" in printed.err and "done in" in printed.err     # progress: standard error
    assert printed.out.startswith("outputs in ") and "warning" not in printed.err
    verdict = json.loads((out / "summary.json").read_text())       # the verdicts, read from the same metrics
    assert verdict["scenarios"]["paper-c"] == {**{k: row[k] for k in ("finite", "violated", "margin", "violation_time",
                                                                      "settling_time_005")},
                                               "trust_flags": [], "step_halving": None}
    assert verdict["warnings"] == [] and "claims" not in verdict


def test_simulate_config_with_gains_file_and_fault_zoom(tmp_path, capsys):
    config = tmp_path / "early-fault.toml"
    config.write_text('case = "paper-b"\n[scenario.faults]\nonset = 0.25\n')
    gains = tmp_path / "gains.toml"
    gains.write_text("[gains]\nK1 = 0.2\n")
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(config), "--gains", str(gains), "--out", str(out), *SHORT]) == 0
    row = check_run_dir(out, "early-fault")
    assert (out / "fault_zoom.png").exists()
    assert row["fault_onset"] == 0.25 and row["peak_error_fault_window"] is not None
    np.testing.assert_array_equal(load_config(out / "config.toml").gains.K1, [0.2, 0.2])


def test_violation_is_warned_with_a_smaller_dt(tmp_path, capsys):
    """Without the step-halving check (tests/test_step_check.py) the warning gives the generic smaller step."""
    out = tmp_path / "near"
    assert main(["simulate", "--config", str(ROOT / "configs" / "example-near-envelope.toml"), "--dt", "5e-4",
                 "--out", str(out), "--no-step-check", *SHORT]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(err) == 1
    assert "example-near-envelope" in err[0] and "violation_time" in err[0] and "--dt 0.0002" in err[0]
    assert json.loads((out / "metrics.json").read_text())["scenarios"]["example-near-envelope"]["violated"]


def test_trust_warnings_name_the_scenario_and_the_cure():
    row = {"violated": False, "finite": True, "violation_time": None, "x2_sign_change_fraction": 0.02}
    (line,) = scenario_warnings("gainy", row, SimConfig())
    assert "gainy" in line and "--integrator implicit-kick" in line      # RK4's chatter: the implicit kick
    assert scenario_warnings("gainy", {**row, "x2_sign_change_fraction": 0.0}, SimConfig()) == []
    # the second trust metric: a fuel quadrature gap above 1e-4 warns too, even without chatter
    quiet = {**row, "x2_sign_change_fraction": 0.0}
    (line,) = scenario_warnings("gappy", {**quiet, "fuel_quadrature_gap": 8e-3}, SimConfig())
    assert "gappy" in line and "fuel_quadrature_gap" in line and "--dt 0.00025" in line and "implicit-kick" in line
    assert scenario_warnings("gappy", {**quiet, "fuel_quadrature_gap": 1e-7}, SimConfig()) == []
    assert scenario_warnings("gappy", {**quiet, "fuel_quadrature_gap": 8e-3}, SimConfig(Kvaerno5())) == []
    # the implicit kick's gap is its extrapolation's correction: its own threshold, its own cure (dt / 2)
    kick = SimConfig(ImplicitKick(1e-3))
    assert scenario_warnings("gappy", {**quiet, "fuel_quadrature_gap": 8e-3}, kick) == []
    (line,) = scenario_warnings("gappy", {**quiet, "fuel_quadrature_gap": 0.08}, kick)
    assert "--dt 0.0005" in line and "extrapolation" in line


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--config", "{bad}"], "did you mean 'K1'"),
    (["simulate", "--config", "{broken}"], "line 2"),
    (["simulate", "--case", "paper-z"], "unknown case"),
    (["simulate", "--case", "paper-a", "--dt", "-1"], "simulation.dt"),
    (["simulate", "--case", "paper-a", "--sample-every", "0.0007"], "sample_interval"),
    (["simulate", "--case", "paper-a", "--gains", "{bad}"], "gains"),
])
def test_bad_input_is_one_error_line_and_exit_2(argv, needle, tmp_path, capsys):
    (tmp_path / "bad.toml").write_text("[gains]\nk1 = 0.3\n")
    (tmp_path / "broken.toml").write_text("[gains]\nK1 = = 0.3\n")
    argv = [a.format(bad=tmp_path / "bad.toml", broken=tmp_path / "broken.toml") for a in argv]
    assert main(argv + ["--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and needle in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv", [["simulate"], ["simulate", "--case", "paper-a", "--dt", "abc"], ["optimise"],
                                  ["simulate", "--case", "paper-a", "--config", "x.toml"]])
def test_usage_error_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: elppc") and err.count("\n") == 1, err


def test_entry_point_error_has_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario.faults]\nB_after = [0.3, 0.2, 0.1]\n")
    proc = subprocess.run([sys.executable, "-m", "tuning.cli", "simulate", "--config", str(bad)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env={"PYTHONPATH": str(ROOT),
                                                                           "PATH": "/usr/bin:/bin",
                                                                           "ELPPC_CACHE_DIR": "off"})
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1, proc.stderr
    assert "scenario.faults.B_after" in proc.stderr and "Traceback" not in proc.stderr


def test_version_is_the_package_metadata_and_python_m_tuning_runs(capsys):
    """``elppc --version`` prints the installed version, which is pyproject.toml's; ``python -m tuning`` is the
    same command line."""
    import tomllib
    from importlib.metadata import version

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert version("elppc-jax") == declared
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"elppc {declared}"
    proc = subprocess.run([sys.executable, "-m", "tuning", "--version"], capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0 and proc.stdout.strip() == f"elppc {declared}", proc.stderr


def test_compilation_cache_folder_choices(tmp_path):
    assert compilation_cache_dir({"ELPPC_CACHE_DIR": "off"}) is None
    assert compilation_cache_dir({"ELPPC_CACHE_DIR": " "}) is None
    assert compilation_cache_dir({"ELPPC_CACHE_DIR": str(tmp_path / "c")}) == tmp_path / "c"
    assert compilation_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "elppc-jax" / "xla"
    assert compilation_cache_dir({}).parts[-3:] == (".cache", "elppc-jax", "xla")


def test_unwritable_compilation_cache_is_a_warning_not_an_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    path, warning = enable_compilation_cache({"ELPPC_CACHE_DIR": str(blocker / "xla")})
    assert path is None and warning.startswith("warning: compilation cache off") and str(blocker) in warning


@pytest.mark.slow
def test_repeated_run_loads_its_programs_from_the_compilation_cache(tmp_path):
    """Two runs of the real entry point with one cache folder: the first writes the compiled simulation, the
    second reads them (no entry added or rewritten) and gives the same metrics."""
    cache = tmp_path / "cache"
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "ELPPC_CACHE_DIR": str(cache)}
    metrics, entries = [], []
    for run in ("first", "second"):
        proc = subprocess.run([sys.executable, "-m", "tuning.cli", "simulate", "--case", "paper-b", "--horizon", "1",
                               "--out", str(tmp_path / run)], capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr
        entries.append(sorted((p.name, p.stat().st_mtime_ns) for p in cache.iterdir()))
        m = json.loads((tmp_path / run / "metrics.json").read_text())
        m.pop("elapsed_s")
        metrics.append(m)
    assert entries[0] and entries[1] == entries[0]
    assert metrics[1] == metrics[0]


@pytest.mark.slow
def test_reproduce_short_run(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), *SHORT]) == 0
    for case in ("paper-a", "paper-b", "paper-c"):
        check_outputs(out / case)
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["scenarios"]) == ["paper-a", "paper-b", "paper-c"]
    report = (out / "report.md").read_text()
    assert "| paper's claim |" in report and "dt = 0.0005 s" in report
    assert report.count("not met") + report.count("| met |") == len(PAPER_CLAIMS)
    claims = json.loads((out / "summary.json").read_text())             # the same verdicts as the report's
    assert len(claims["claims"]) == len(PAPER_CLAIMS) and report.count("not met") == sum(
        not c["met"] for c in claims["claims"]) and claims["claims_met"] == all(c["met"] for c in claims["claims"])
    assert "simulating paper-a, paper-b, paper-c" in capsys.readouterr().err
    # the comparison controllers on the same cases: figures, metrics and a report section per case
    compared = json.loads((out / "comparison" / "metrics.json").read_text())["scenarios"]
    assert set(compared) == {f"{c}/{n}" for c in ("paper-a", "paper-b", "paper-c") for n in ("paper", "log-ppc", "pd")}
    assert compared["paper-a/paper"] == doc["scenarios"]["paper-a"]
    for case in ("paper-a", "paper-b", "paper-c"):
        assert (out / "comparison" / f"{case}_errors.png").stat().st_size > 10_000
        assert (out / "comparison" / f"{case}_torques.png").stat().st_size > 10_000
        assert f"### {case}" in report
    assert "log-PPC (Bechlioulis-Rovithakis)" in report and "PD + gravity" in report


@pytest.mark.slow
def test_sweep_cli_compares_gains_and_controllers(tmp_path, capsys):
    """Two --gains under one controller, then two controllers: a folder per candidate, comparison files, a
    resume that refuses new candidates or settings."""
    fast = tmp_path / "fast.toml"
    fast.write_text("[gains]\nK1 = [0.5, 0.5]\n")
    out = tmp_path / "sw"
    paper = tmp_path / "paper.toml"
    paper.write_text("[gains]\n")
    assert main(["sweep", "--gains", str(paper), "--gains", str(fast), "--n", "4", "--chunk", "2",
                 "--horizon", "0.5", "--out", str(out)]) == 0
    assert (out / "paper" / "results.csv").exists() and (out / "fast" / "summary.md").exists()
    assert "## paper vs fast (4 scenarios)" in (out / "comparison.md").read_text()
    printed = capsys.readouterr().err
    assert "4/4 (100 %)" in printed and "scenarios/s" in printed and "ETA" in printed
    assert main(["sweep", "--resume", str(out), "--controller", "pd"]) == 2
    assert main(["sweep", "--resume", str(out), "--n", "5"]) == 2
    assert "differs from the run's n = 4" in capsys.readouterr().err
    assert main(["sweep", "--resume", str(out)]) == 0
    both = tmp_path / "both"
    assert main(["sweep", "--controller", "paper", "--controller", "log-ppc", "--n", "2", "--horizon", "0.5",
                 "--out", str(both)]) == 0
    summary = json.loads((both / "log-ppc" / "summary.json").read_text())
    assert summary["controller"] == "log-ppc" and summary["n"] == 2


def test_gains_summary_keeps_the_joint_order():
    """Reports name per-joint gains in joint order, every joint shown (a sorted, de-duplicated list swapped the
    joints of K1 = [0.76, 0.074] and dropped the repeated joint of [1, 2, 1])."""
    import elppc_jax as ej
    from tuning.report import gains_summary

    gains = ej.paper_gains()._replace(K1=np.array([0.76, 0.074]), K2=np.array([100.0, 100.0]))
    assert gains_summary(gains, ("K1", "K2")) == "K1 = [0.76, 0.074], K2 = 100"
    assert gains_summary(gains._replace(K1=np.array([1.0, 2.0, 1.0])), ("K1",)) == "K1 = [1, 2, 1]"
