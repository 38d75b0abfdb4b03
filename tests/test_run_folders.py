"""Run folders under hostile conditions: links, signals, a broken environment, settings that changed under a run,
and reports of what was not computed. Each refusal is one line naming the flag, the variable or the file, exit 2
(or 128 + the signal), no traceback, and no file outside the run folder touched (content digests before and
after). The table-driven refusals are in tests/test_bad_input.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_bad_input import assert_refused, cli, contents, sweep_folder
from tuning.rundir import MANIFEST_NAME, RunFolder, changed_keys

ROOT = Path(__file__).resolve().parents[1]
QUICK_SWEEP = ["sweep", "--n", "4", "--chunk", "2", "--horizon", "0.05"]


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)


# --------------------------------------------------------------------------------------------------- links


def test_a_linked_lock_is_refused_and_its_target_untouched(tmp_path, capsys):
    """A ``.lock`` that is a link (to a file of the user's, or to nothing) is never opened through: refused, the
    target unchanged, nothing created where a dangling one points."""
    target = tmp_path / "precious.txt"
    target.write_text("the user's file\n")
    for name, points_to in (("linked", target), ("dangling", tmp_path / "elsewhere" / "created.txt")):
        folder = tmp_path / name
        folder.mkdir()
        (folder / ".lock").symlink_to(points_to)
        before = contents(tmp_path)
        rc, _, err = cli(["simulate", "--case", "paper-a", "--horizon", "0.05", "--out", str(folder)], capsys)
        assert_refused(rc, err, "its .lock is a symbolic link")
        assert contents(tmp_path) == before and not (tmp_path / "elsewhere").exists()


def test_a_link_inside_a_run_folder_is_refused_on_resume(tmp_path, capsys):
    """A sweep whose saved gains were replaced by a link to another file: the resume refuses the link (it never
    reads through it)."""
    run = tmp_path / "r"
    sweep_folder(run)
    other = tmp_path / "other.toml"
    other.write_text((run / "gains.toml").read_text())
    (run / "gains.toml").unlink()
    (run / "gains.toml").symlink_to(other)
    before = contents(tmp_path)
    rc, _, err = cli(["sweep", "--resume", str(run)], capsys)
    assert_refused(rc, err, "gains.toml is a symbolic link")
    assert contents(tmp_path) == before


def test_a_fifo_inside_a_run_folder_is_refused_at_once(tmp_path, capsys):
    run = tmp_path / "r"
    sweep_folder(run)
    (run / "sweep_table.json").unlink()
    os.mkfifo(run / "sweep_table.json")
    start = time.perf_counter()
    rc, _, err = cli(["sweep", "--resume", str(run)], capsys)
    assert_refused(rc, err, "sweep_table.json is not a regular file (a FIFO")
    assert time.perf_counter() - start < 5


def test_atomic_writes_never_follow_a_link(tmp_path):
    """A run-folder file that is a link is refused, and a stale temporary that is a link is replaced, never
    written through."""
    from tuning.outputs import write_atomic

    target = tmp_path / "target.txt"
    target.write_text("keep\n")
    (tmp_path / "report.md").symlink_to(target)
    with pytest.raises(ValueError, match="report.md: a symbolic link"):
        write_atomic(tmp_path / "report.md", "new\n")
    (tmp_path / "summary.md.tmp").symlink_to(target)
    write_atomic(tmp_path / "summary.md", "new\n")
    assert target.read_text() == "keep\n" and (tmp_path / "summary.md").read_text() == "new\n"
    assert not (tmp_path / "summary.md").is_symlink()


# ------------------------------------------------------------------------------------ settings and the manifest


def test_the_manifest_names_what_changed():
    old = json.dumps({"table": {"seed": 0, "n": 8}, "candidates": []})
    new = json.dumps({"table": {"seed": 3, "n": 8, "horizon": 1.0}, "candidates": []})
    assert changed_keys("sweep_table.json", old, new) == ['table.seed: 0 -> 3', 'table.horizon: "(absent)" -> 1.0']
    assert changed_keys("gains.toml", "[gains]\nK1 = 0.1\n", "[gains]\nK1 = 0.2\n") == ["gains.K1: 0.1 -> 0.2"]
    assert changed_keys("gains.toml", "[gains]\nK1 = 0.1\n", "[gains\n") == ["its content"]
    assert changed_keys("gains.toml", "[gains]\nK1 = 0.1\n", "[gains]\nK1 = 0.1 # same\n") == ["its formatting"]


def test_verify_settings_refuses_an_edited_or_missing_file(tmp_path):
    (tmp_path / "a.json").write_text('{"seed": 1}')
    folder = RunFolder(tmp_path, "--resume", "elppc sweep")
    folder.begin(["a.json"])
    folder.verify_settings()                              # unchanged: accepted
    (tmp_path / "a.json").write_text('{"seed": 2}')
    with pytest.raises(ValueError, match=r"a.json changed since the run began \(seed: 1 -> 2\)"):
        folder.verify_settings()
    (tmp_path / "a.json").unlink()
    with pytest.raises(ValueError, match="a.json .a setting of the run. is missing"):
        folder.verify_settings()


def test_a_chunk_of_other_settings_is_refused_not_mixed(tmp_path):
    """The second line of defence behind the manifest: a chunk records the digest of the settings it was
    simulated under, and a sweep of other settings refuses it rather than mixing two distributions."""
    from elppc_jax import paper_gains
    from tuning.digests import OtherSettings
    from tuning.sweep import SweepConfig, chunk_damage, chunk_file, chunk_manifest, sweep_settings

    path = chunk_file(tmp_path, 0)
    path.parent.mkdir()
    path.write_text("index\n0\n")
    np.savez(path.with_suffix(".npz"), index=np.arange(1))
    ours = sweep_settings(SweepConfig(n=1), paper_gains())
    path.with_suffix(".json").write_text(json.dumps(chunk_manifest(path, range(0, 1), ours)))
    assert chunk_damage(path, range(0, 1), ours) is None
    theirs = sweep_settings(SweepConfig(n=1, seed=7), paper_gains())
    assert theirs != ours
    with pytest.raises(OtherSettings, match="simulated under other settings"):
        chunk_damage(path, range(0, 1), theirs)


def test_settings_digest_is_stable_and_sees_every_field():
    from elppc_jax import paper_gains
    from tuning.digests import canonical, settings_digest
    from tuning.tune_config import tune_run_from_table

    run = tune_run_from_table({}, {})
    assert "0x" not in json.dumps(canonical(run))            # no memory address in the canonical form
    assert settings_digest(run, paper_gains()) == settings_digest(tune_run_from_table({}, {}), paper_gains())
    assert settings_digest(run) != settings_digest(tune_run_from_table({"horizon": 10.0}, {}))
    assert settings_digest(paper_gains()) != settings_digest(paper_gains()._replace(K1=np.full(2, 0.10000001)))


def test_a_rerun_of_simulate_replaces_the_previous_run(tmp_path, capsys):
    """simulate has no resume: run again into its own folder, the folder holds the new run only."""
    out = tmp_path / "s"
    assert cli(["simulate", "--case", "paper-a", "--horizon", "0.05", "--out", str(out)], capsys)[0] == 0
    (out / "left-over.png").write_bytes(b"old")
    assert cli(["simulate", "--case", "paper-a", "--horizon", "0.05", "--out", str(out)], capsys)[0] == 0
    assert not (out / "left-over.png").exists() and (out / MANIFEST_NAME).exists()
    assert json.loads((out / MANIFEST_NAME).read_text())["command"] == "elppc simulate"


# ------------------------------------------------------------------------------- reports of what was not done


def test_an_accurate_check_not_done_is_said_never_nan():
    """With the accurate check switched off, or nothing to check, the report says so and why: no nan, no claim
    that the integrators disagree."""
    from tuning.tune_config import tune_run_from_table
    from tuning.report import accurate_sentence
    from tuning.tune_run import accurate_check, accurate_verdict

    after = {"per_trust": np.zeros(4), "per_gap": np.zeros(4)}
    off = tune_run_from_table({"n_accurate": 0, "n_accurate_sample": 0}, {})
    nothing = tune_run_from_table({"n_accurate": 8, "n_accurate_sample": 0}, {})
    for run, why in ((off, "switched off"), (nothing, "no held-out scenario to check")):
        check = accurate_check(None, None, after, run)      # returns before it simulates anything
        assert check["validated"] is False and why in check["not_done"]
        text = accurate_sentence(run, check) + accurate_verdict(check)
        assert "nan" not in text.lower() and "not done" in text and "disagree" not in text


# --------------------------------------------------------------------------------------------- environment


@pytest.mark.parametrize("flags,needle", [
    ("garbage", "XLA_FLAGS: 'garbage' is not an XLA flag"),
    ("--nonsense_flag=1", "XLA_FLAGS: '--nonsense_flag=1' is not an XLA flag"),
    ("--xla_force_host_platform_device_count=abc", "--xla_force_host_platform_device_count = 'abc'"),
    ("--xla_force_host_platform_device_count=0", "--xla_force_host_platform_device_count = '0'"),
])
def test_a_malformed_xla_flags_is_one_line(flags, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", flags)
    rc, _, err = cli(["simulate", "--case", "paper-a", "--out", str(tmp_path / "o")], capsys)
    assert_refused(rc, err, needle)
    assert not (tmp_path / "o").exists()


def _elppc(args: list[str], env: dict, timeout: float = 120, **streams) -> subprocess.CompletedProcess:
    streams = streams or {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE}
    return subprocess.run([sys.executable, "-m", "tuning", *args], env={**os.environ, **env}, text=True,
                          timeout=timeout, cwd=ROOT, **streams)


def _one_error_line(done: subprocess.CompletedProcess, needle: str) -> None:
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], done.stderr


@pytest.mark.parametrize("platform", ["banana", "cuda"])
def test_a_platform_this_machine_lacks_is_one_line(platform, tmp_path):
    done = _elppc(["simulate", "--case", "paper-a", "--out", str(tmp_path / "o")],
                  {"JAX_PLATFORMS": platform, "XLA_FLAGS": ""})
    _one_error_line(done, f"JAX_PLATFORMS = {platform!r}: cannot start")
    assert not (tmp_path / "o").exists()


def test_a_full_standard_output_is_one_line():
    with open("/dev/full", "w") as full:
        done = _elppc(["config", "--show", "tune"], {}, stdout=full, stderr=subprocess.PIPE)
    _one_error_line(done, "cannot write to standard output")


def test_an_ascii_terminal_and_a_non_ascii_folder(tmp_path):
    """The outputs are written and the last line is printed with the name escaped, not a UnicodeEncodeError."""
    out = tmp_path / "résultats-ü"
    done = _elppc(["simulate", "--case", "paper-a", "--horizon", "0.05", "--out", str(out)],
                  {"PYTHONIOENCODING": "ascii", "XLA_FLAGS": ""})
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert (out / "metrics.json").exists() and "outputs in" in done.stdout


# ------------------------------------------------------------------------------------------------- signals


def _stop_after_progress(args: list[str], signum: int, marker: str, timeout: float = 240) -> tuple[int, str]:
    """Start ``elppc args``, send ``signum`` once ``marker`` is on its standard error; (exit status, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "tuning", *args], env={**os.environ, "XLA_FLAGS": ""},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    seen, deadline = [], time.monotonic() + timeout
    assert proc.stderr is not None
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            proc.send_signal(signum)
            break
        assert time.monotonic() < deadline, "".join(seen)
    rest = proc.communicate(timeout=timeout)[1]
    return proc.returncode, "".join(seen) + rest


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_sweep_with_its_exit_status_and_the_resume_line(signum, tmp_path):
    """Ctrl-C (SIGINT) or SIGTERM during a sweep: exit 130 / 143, a 'resume with' line, no traceback; the resume
    then gives the same results as an uninterrupted sweep."""
    out = tmp_path / "s"
    rc, err = _stop_after_progress([*QUICK_SWEEP, "--n", "8", "--out", str(out)], signum, "2/8")
    if rc == 0:       # the sweep ended before the signal arrived: nothing to check on this machine
        pytest.skip("the sweep ended before the signal")
    assert rc == 128 + signum and "Traceback" not in err, err
    assert f"resume with elppc sweep --resume {out}" in err.splitlines()[-1]
    assert not list(out.rglob("*.tmp"))
    done = _elppc(["sweep", "--resume", str(out)], {"XLA_FLAGS": ""}, timeout=240)
    assert done.returncode == 0, done.stderr
    whole = tmp_path / "w"
    assert _elppc([*QUICK_SWEEP, "--n", "8", "--out", str(whole)], {"XLA_FLAGS": ""}, timeout=240).returncode == 0
    assert (out / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()


@pytest.mark.slow
def test_ctrl_c_stops_a_tuning_run_with_exit_130(tmp_path):
    out = tmp_path / "t"
    rc, err = _stop_after_progress(["tune", "--out", str(out), "--horizon", "0.5", "--n-train-random", "0",
                                    "--n-heldout", "2", "--n-trust-probe", "2", "--iterations", "20"],
                                   signal.SIGINT, "it   1")
    assert rc == 130 and "Traceback" not in err, err
    assert f"resume with elppc tune --resume {out}" in err.splitlines()[-1]
    assert (out / "checkpoint.npz").exists() and not (out / "report.md").exists()


@pytest.mark.slow
def test_ctrl_c_stops_a_falsify_search_with_exit_130_and_it_resumes(tmp_path):
    out = tmp_path / "f"
    args = ["falsify", "--out", str(out), "--horizon", "0.5", "--starts", "4", "--iterations", "30"]
    rc, err = _stop_after_progress(args, signal.SIGINT, "iteration   1/")
    assert rc == 130 and "Traceback" not in err, err
    assert f"resume with elppc falsify --resume {out}" in err.splitlines()[-1]
    done = _elppc(["falsify", "--resume", str(out)], {"XLA_FLAGS": ""}, timeout=600)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "summary.json").read_text())["search_worst"] <= 1


def test_a_signal_before_the_run_began_leaves_nothing(tmp_path):
    """A run stopped before it began (here: while it waits for a distributed coordinator) keeps no folder and
    says so."""
    out = tmp_path / "s"
    rc, err = _stop_after_progress(["sweep", "--n", "4", "--coordinator", "127.0.0.1:9", "--num-processes", "2",
                                    "--process-id", "1", "--coordinator-timeout", "60", "--out", str(out)],
                                   signal.SIGTERM, "waiting for the coordinator")
    assert rc == 143 and "Traceback" not in err, err
    assert "nothing was kept" in err and not out.exists()


# ------------------------------------------------------------------------------------------------- CI gates


def test_fail_on_violation_gates_a_sweep_and_stdout_holds_only_the_result(tmp_path, capsys):
    """--fail-on violation: exit 3 after every output is written when a scenario leaves the envelope (here without
    the re-simulation that could call it numerical), 0 when none does; progress and warnings on standard error."""
    (tmp_path / "c.toml").write_text("[sweep]\nconfirm = 0\nworst = 0\n")
    (tmp_path / "weak.toml").write_text("[gains]\ngamma = [3.0, 3.0]\nK2 = [5.0, 5.0]\n")
    common = ["sweep", "--config", str(tmp_path / "c.toml"), "--n", "4", "--chunk", "4", "--horizon", "2",
              "--fail-on", "violation"]
    rc, out, _ = cli([*common, "--gains", str(tmp_path / "weak.toml"), "--out", str(tmp_path / "w")], capsys)
    assert rc == 3 and json.loads((tmp_path / "w" / "summary.json").read_text())["violations"] > 0
    rc, out, _ = cli([*common, "--out", str(tmp_path / "p")], capsys)
    assert rc == 0 and out == f"outputs in {tmp_path / 'p'}/\n"        # stdout: the result line only
