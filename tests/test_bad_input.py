"""Hostile input: every malformed config, flag and damaged run folder is one line ``error: ...`` naming the field or
the file, exit status 2, no traceback, and nothing left behind (table-driven, in-process, refused before any
simulation); the lock of a run folder (two processes); the memory guard (refuses at once)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from elppc_jax import paper_gains
from tuning.cli import main
from tuning.rundir import RunFolder
from tuning.toml_dump import gains_toml

ROOT = Path(__file__).resolve().parents[1]
SWEEP_TABLE = {"table": {"n": 8, "chunk": 4, "horizon": 0.05, "worst": 0, "confirm": 0},
               "candidates": [{"label": "sweep", "gains": None, "controller": "paper"}]}
FALSIFY_TABLE = {"table": {"starts": 2, "iterations": 1, "horizon": 0.05}, "label": "paper-gains"}
TUNE_TABLE = {"iterations": 1, "n_train_random": 0, "n_heldout": 2, "n_trust_probe": 2, "horizon": 0.05}


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``elppc argv`` in this process: (exit status, stdout, stderr)."""
    try:
        rc = main(argv)
    except SystemExit as exit_:
        rc = exit_.code
    captured = capsys.readouterr()
    said = [line for line in captured.err.splitlines() if not _is_progress(line)]
    return rc, captured.out, "\n".join(said) + ("\n" if said else "")


def _is_progress(line: str) -> bool:
    """A progress line (on standard error, beside the warnings and errors): not ``warning:``/``error:``, no
    traceback."""
    return not line.startswith(("warning:", "error:", "Traceback", "  File")) and "Error" not in line


def assert_refused(rc: int, err: str, needle: str) -> None:
    """Exit 2, one line ``error: ...`` naming ``needle``, no traceback."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"


def begun(folder: Path, command: str, settings: list[str]) -> None:
    """The manifest a run writes when it begins (``tuning.rundir.RunFolder.begin``) over ``settings``."""
    RunFolder(folder, "--out", command).begin(settings)


def sweep_folder(folder: Path) -> None:
    """The files a resumed sweep reads first (its saved settings and gains), as a sweep writes them."""
    folder.mkdir(parents=True)
    (folder / "sweep_table.json").write_text(json.dumps(SWEEP_TABLE))
    (folder / "gains.toml").write_text(gains_toml(paper_gains(), "Gains of this sweep"))
    begun(folder, "elppc sweep", ["sweep_table.json", "gains.toml"])


def tune_folder(folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "tune_table.json").write_text(json.dumps(TUNE_TABLE))
    begun(folder, "elppc tune", ["tune_table.json"])


def falsify_folder(folder: Path) -> None:
    folder.mkdir(parents=True)
    (folder / "falsify_table.json").write_text(json.dumps(FALSIFY_TABLE))
    (folder / "gains.toml").write_text(gains_toml(paper_gains(), "Gains of this search"))
    begun(folder, "elppc falsify", ["falsify_table.json", "gains.toml"])


def make_files(d: Path, files: dict) -> None:
    """``files``: name -> text or bytes; the names '@sweep', '@tune' and '@falsify' create a run folder named by
    the value (further entries then damage it)."""
    for name, content in files.items():
        if name == "@sweep":
            sweep_folder(d / content)
        elif name == "@falsify":
            falsify_folder(d / content)
        elif name == "@tune":
            tune_folder(d / content)
        else:
            path = d / name
            path.parent.mkdir(parents=True, exist_ok=True)
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)


def S(text: str) -> dict:       # noqa: N802  (a config file c.toml)
    return {"c.toml": text}


SIM = ["simulate", "--config", "{d}/c.toml", "--out", "{d}/out"]
CASE = ["simulate", "--case", "paper-a", "--out", "{d}/out"]
SWEEP = ["sweep", "--config", "{d}/c.toml", "--n", "4", "--chunk", "4", "--out", "{d}/out"]
TUNE = ["tune", "--config", "{d}/c.toml", "--out", "{d}/out"]
FALS = ["falsify", "--config", "{d}/c.toml", "--out", "{d}/out"]
FALS_RESUME = ["falsify", "--resume", "{d}/r"]
PK = b"PK\x03\x04" + b"\x00" * 30        # the start of a zip file, cut off

CASES = [
    # ---- the inputs of issue 17
    ("horizon-inf-flag", ["simulate", "--case", "paper-c", "--horizon", "inf", "--out", "{d}/out"], {},
     "horizon = inf"),
    ("horizon-1e308", SIM, S("[simulation]\nhorizon = 1e308\n"), "horizon = 1e+308"),
    ("sample-every-inf-flag", CASE + ["--sample-every", "inf"], {}, "sample_interval = inf"),
    ("sample-interval-inf", SIM, S("[simulation]\nsample_interval = inf\n"), "sample_interval = inf"),
    ("sweep-dt-0", SWEEP, S("[sweep]\ndt = 0\n"), "sweep.dt = 0"),
    ("tune-dt-0", TUNE, S("[tune]\ndt = 0\n"), "tune.dt = 0"),
    ("horizon-list", SIM, S("[simulation]\nhorizon = [1, 2]\n"), "simulation.horizon = [1, 2]"),
    ("bounds-nested", TUNE, S("[tune.bounds]\nK1 = [[0.01], [5]]\n"), "tune.bounds.K1"),
    ("free-5", TUNE, S("[tune]\nfree = 5\n"), "tune.free = 5"),
    ("tune-3", TUNE, S("tune = 3\n"), "tune = 3"),
    ("w-ise-string", TUNE, S("[tune.objective]\nw_ise = \"x\"\n"), "tune.objective.w_ise = 'x'"),
    ("alpha-inf-above-alpha0", SIM, S("[gains]\nalpha_inf = 5\n"), "gains.alpha_inf = 5"),
    ("binary-config", SIM, {"c.toml": b"\xff\xfe\x00\x01 = 3"}, "c.toml: not a text file"),
    ("binary-gains", CASE + ["--gains", "{d}/g.toml"], {"g.toml": b"[gains]\nK1 = \xff\n"}, "g.toml: not a text file"),
    ("binary-tune", TUNE, {"c.toml": b"\x89PNG\r\n\x1a\n"}, "c.toml: not a text file"),
    ("huge-config", SIM, S("# " + "x" * (1 << 20) + "\n"), "c.toml: larger than 1 MiB"),
    ("deep-config", SIM, S("a = " + "[" * 20000 + "]" * 20000 + "\n"), "c.toml: arrays or tables nested too deeply"),
    ("deep-inline-tables", SIM, S("a = " + "{b = " * 20000 + "1" + "}" * 20000 + "\n"), "nested too deeply"),
    ("folder-as-config", SIM, {"c.toml/inside": "x"}, "c.toml: not a regular file"),
    ("huge-value-echoed-short", SIM, S("[gains]\nK1 = [" + "1.0, " * 100000 + "1.0]\n"), "... (100001 values)]"),
    ("sweep-dt-fast", SWEEP, S("[sweep]\ndt = \"fast\"\n"), "sweep.dt = 'fast'"),
    ("sweep-dt-nan", SWEEP, S("[sweep]\ndt = nan\n"), "sweep.dt = nan"),
    ("tune-dt-fast", TUNE, S("[tune]\ndt = \"fast\"\n"), "tune.dt = 'fast'"),
    ("bounds-string", TUNE, S("[tune.bounds]\nK1 = [\"a\", 5]\n"), "tune.bounds.K1"),
    ("line-search-string", TUNE, S("[tune]\nline_search = \"abc\"\n"), "tune.line_search = 'abc'"),
    ("dt-negative-flag", CASE + ["--dt", "-5e-4"], {}, "dt = -0.0005"),
    ("alpha0-inf", SIM, S("[gains]\nalpha0 = inf\n"), "gains.alpha0 = inf"),
    ("K2-1e308", SIM, S("[gains]\nK2 = 1e308\n"), "gains.K2 = 1e+308"),
    ("sweep-dt-inf", SWEEP, S("[sweep]\ndt = inf\n"), "sweep.dt = inf"),
    ("out-existing-file", ["simulate", "--case", "paper-a", "--out", "{d}/f"], {"f": "x"}, "--out = "),
    ("out-dev-null", ["simulate", "--case", "paper-a", "--out", "/dev/null"], {}, "--out = /dev/null"),
    ("out-unwritable", ["simulate", "--case", "paper-a", "--out", "/proc/elppc/out"], {}, "--out = /proc/elppc/out"),
    ("sweep-out-file", ["sweep", "--n", "4", "--out", "{d}/f"], {"f": "x"}, "--out = "),
    ("tune-out-file", ["tune", "--out", "{d}/f"], {"f": "x"}, "--out = "),
    ("sweep-table-truncated", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/sweep_table.json": '{"table": {"n'},
     "sweep_table.json"),
    ("tune-table-truncated", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/tune_table.json": '{"iterat'},
     "tune_table.json"),
    ("checkpoint-truncated", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/checkpoint.npz": PK}, "checkpoint.npz"),
    ("checkpoint-empty", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/checkpoint.npz": b""}, "checkpoint.npz"),
    ("checkpoint-garbage", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/checkpoint.npz": b"\x93NUMPY" + b"x" * 99},
     "checkpoint.npz"),
    # ---- [simulation] and flags
    ("unknown-top-key", SIM, S("simulaton = 3\n"), "'simulaton'"),
    ("unknown-gains-key", SIM, S("[gains]\nK3 = 1\n"), "'K3'"),
    ("case-unknown", SIM, S("case = \"paper-z\"\n"), "case = 'paper-z'"),
    ("dtype-float16", SIM, S("[simulation]\ndtype = \"float16\"\n"), "simulation.dtype = 'float16'"),
    ("integrator-euler", SIM, S("[simulation]\nintegrator = \"euler\"\n"), "simulation.integrator = 'euler'"),
    ("time-model-discrete", SIM, S("[simulation]\ntime_model = \"discrete\"\n"), "simulation.time_model"),
    ("dt-negative", SIM, S("[simulation]\ndt = -1.0\n"), "simulation.dt = -1"),
    ("dt-string", SIM, S("[simulation]\ndt = \"1e-3\"\n"), "simulation.dt = '1e-3'"),
    ("dt-bool", SIM, S("[simulation]\ndt = true\n"), "simulation.dt = true"),
    ("dt-nan", SIM, S("[simulation]\ndt = nan\n"), "simulation.dt = nan"),
    ("dt-huge", SIM, S("[simulation]\ndt = 1e300\n"), "dt = 1e+300"),
    ("dt-table", SIM, S("[simulation.dt]\na = 1\n"), "simulation.dt"),
    ("sample-interval-0", SIM, S("[simulation]\nsample_interval = 0.0\n"), "simulation.sample_interval = 0"),
    ("sample-interval-not-multiple", SIM, S("[simulation]\nsample_interval = 3e-4\n"), "sample_interval = 0.0003"),
    ("controller-period", SIM, S("[simulation]\ntime_model = \"sampled\"\ncontroller_period = 7e-4\n"),
     "controller_period = 0.0007"),
    ("rtol-1", SIM, S("[simulation]\nintegrator = \"kvaerno5\"\nrtol = 1.0\n"), "simulation.rtol = 1"),
    ("atol-0", SIM, S("[simulation]\nintegrator = \"kvaerno5\"\natol = 0.0\n"), "simulation.atol = 0"),
    ("max-steps-0", SIM, S("[simulation]\nmax_adaptive_steps = 0\n"), "max_adaptive_steps = 0"),
    ("max-steps-float", SIM, S("[simulation]\nmax_adaptive_steps = 1.5\n"), "max_adaptive_steps = 1.5"),
    ("kvaerno5-sampled", SIM, S("[simulation]\nintegrator = \"kvaerno5\"\ntime_model = \"sampled\"\n"),
     "simulation.integrator"),
    ("horizon-0", SIM, S("[simulation]\nhorizon = 0\n"), "simulation.horizon = 0"),
    ("horizon-negative", SIM, S("[simulation]\nhorizon = -1.0\n"), "simulation.horizon = -1"),
    ("horizon-not-whole-steps", SIM, S("[simulation]\nhorizon = 1.00001\n"), "horizon = 1.00001"),
    ("horizon-string-flag", CASE + ["--horizon", "abc"], {}, "--horizon"),
    ("dt-nan-flag", CASE + ["--dt", "nan"], {}, "dt = nan"),
    ("dt-0-flag", CASE + ["--dt", "0"], {}, "dt = 0"),
    ("horizon-minus-inf-flag", CASE + ["--horizon", "-inf"], {}, "horizon = -inf"),
    ("integrator-flag", CASE + ["--integrator", "euler"], {}, "--integrator"),
    ("case-flag", ["simulate", "--case", "paper-z", "--out", "{d}/out"], {}, "paper-z"),
    ("sample-every-negative-flag", CASE + ["--sample-every", "-0.01"], {}, "sample_interval = -0.01"),
    ("max-memory-0", CASE + ["--max-memory", "0"], {}, "--max-memory = 0"),
    ("max-memory-negative", CASE + ["--max-memory", "-1"], {}, "--max-memory = -1"),
    ("config-missing", ["simulate", "--config", "{d}/none.toml", "--out", "{d}/out"], {}, "none.toml"),
    ("config-directory", ["simulate", "--config", "{d}/sub", "--out", "{d}/out"], {"sub/x": ""}, "sub"),
    ("config-bad-toml", SIM, S("[gains\nK1 = 1\n"), "c.toml: not valid TOML"),
    # ---- [gains] and gains files
    ("K1-0", SIM, S("[gains]\nK1 = 0\n"), "gains.K1 = 0"),
    ("K1-negative", SIM, S("[gains]\nK1 = -1\n"), "gains.K1 = -1"),
    ("K1-nan", SIM, S("[gains]\nK1 = nan\n"), "gains.K1 = nan"),
    ("K1-three", SIM, S("[gains]\nK1 = [1, 2, 3]\n"), "gains.K1 = [1, 2, 3]"),
    ("K1-empty", SIM, S("[gains]\nK1 = []\n"), "gains.K1 = []"),
    ("K1-string", SIM, S("[gains]\nK1 = \"a\"\n"), "gains.K1 = 'a'"),
    ("K1-table", SIM, S("[gains]\nK1 = {a = 1}\n"), "gains.K1"),
    ("K1-joint-string", SIM, S("[gains]\nK1 = [1, \"a\"]\n"), "gains.K1"),
    ("K2-huge", SIM, S("[gains]\nK2 = 1e7\n"), "gains.K2 = 1e+07"),
    ("gamma-inf", SIM, S("[gains]\ngamma = inf\n"), "gains.gamma = inf"),
    ("sigma0-negative", SIM, S("[gains]\nsigma0 = -1e-3\n"), "gains.sigma0 = -0.001"),
    ("sigma0-list", SIM, S("[gains]\nsigma0 = [1, 2]\n"), "gains.sigma0"),
    ("c0-0", SIM, S("[gains]\nc0 = 0\n"), "gains.c0 = 0"),
    ("mu-hat0-negative", SIM, S("[gains]\nmu_hat0 = -1\n"), "gains.mu_hat0 = -1"),
    ("mu-hat0-one", SIM, S("[gains]\nmu_hat0 = [1]\n"), "gains.mu_hat0 = [1]"),
    ("alpha0-below-alpha-inf", SIM, S("[gains]\nalpha0 = 0.05\n"), "gains.alpha_inf = 0.1"),
    ("gains-file-other-table", CASE + ["--gains", "{d}/g.toml"], {"g.toml": "[simulation]\ndt = 1e-3\n"}, "g.toml"),
    ("gains-file-missing", CASE + ["--gains", "{d}/none.toml"], {}, "none.toml"),
    ("gains-file-bad-value", CASE + ["--gains", "{d}/g.toml"], {"g.toml": "[gains]\nK2 = -5\n"}, "gains.K2 = -5"),
    # ---- [scenario]
    ("p0-outside-envelope", SIM, S("[scenario]\np0 = [100.0, 0.0]\n"), "scenario.p0"),
    ("p0-nan", SIM, S("[scenario]\np0 = nan\n"), "scenario.p0 = nan"),
    ("pdot0-three", SIM, S("[scenario]\npdot0 = [1, 2, 3]\n"), "scenario.pdot0"),
    ("frequency-huge", SIM, S("[scenario.reference]\nfrequency = 1e7\n"), "scenario.reference.frequency"),
    ("onset-nan", SIM, S("[scenario.faults]\nonset = nan\n"), "scenario.faults.onset = nan"),
    ("B-after-0", SIM, S("[scenario.faults]\nB_after = 0\n"), "scenario.faults.B_after = 0"),
    ("B-after-above-1", SIM, S("[scenario.faults]\nB_after = 1.5\n"), "scenario.faults.B_after = 1.5"),
    ("b-low-after-0", SIM, S("[scenario.faults]\nb_low_after = 0\n"), "scenario.faults.b_low_after = 0"),
    ("b-low-before-2", SIM, S("[scenario.faults]\nb_low_before = 2\n"), "scenario.faults.b_low_before = 2"),
    ("B-below-b-low", SIM, S("case = \"paper-b\"\n[scenario.faults]\nB_after = 0.05\n"), "scenario.faults.B_after"),
    ("additive-inf", SIM, S("[scenario.faults.additive_before]\namplitude = inf\n"), "additive_before.amplitude"),
    ("masses-0", SIM, S("[scenario.plant]\nmasses = 0\n"), "scenario.plant.masses = 0"),
    ("masses-negative", SIM, S("[scenario.plant]\nmasses = [-1, 1]\n"), "scenario.plant.masses"),
    ("lengths-inf", SIM, S("[scenario.plant]\nlengths = inf\n"), "scenario.plant.lengths = inf"),
    ("g-negative", SIM, S("[scenario.plant]\ng = -1\n"), "scenario.plant.g = -1"),
    ("chi0-0", SIM, S("[scenario.friction]\nchi0 = 0\n"), "scenario.friction.chi0 = 0"),
    ("chi1-negative", SIM, S("[scenario.friction]\nchi1 = -1\n"), "scenario.friction.chi1 = -1"),
    ("Fc-negative", SIM, S("[scenario.friction]\nFc = -1\n"), "scenario.friction.Fc = -1"),
    ("Fs-nan", SIM, S("[scenario.friction]\nFs = nan\n"), "scenario.friction.Fs = nan"),
    ("ps-0", SIM, S("[scenario.friction]\nps = 0\n"), "scenario.friction.ps = 0"),
    ("friction-unknown", SIM, S("[scenario.friction]\nmu = 1\n"), "'mu'"),
    # ---- elppc sweep
    ("n-0-flag", ["sweep", "--n", "0", "--out", "{d}/out"], {}, "sweep.n = 0"),
    ("n-negative-flag", ["sweep", "--n", "-5", "--out", "{d}/out"], {}, "sweep.n = -5"),
    ("chunk-0-flag", ["sweep", "--n", "4", "--chunk", "0", "--out", "{d}/out"], {}, "sweep.chunk = 0"),
    ("n-float", SWEEP[:3] + ["--out", "{d}/out"], S("[sweep]\nn = 1.5\n"), "sweep.n = 1.5"),
    ("seed-negative", SWEEP, S("[sweep]\nseed = -1\n"), "sweep.seed = -1"),
    ("confidence-1", SWEEP, S("[sweep]\nconfidence = 1.0\n"), "sweep.confidence = 1"),
    ("confidence-0", SWEEP, S("[sweep]\nconfidence = 0.0\n"), "sweep.confidence = 0"),
    ("worst-negative", SWEEP, S("[sweep]\nworst = -1\n"), "sweep.worst = -1"),
    ("sweep-controller", SWEEP, S("[sweep]\ncontroller = \"xx\"\n"), "sweep.controller = 'xx'"),
    ("controller-flag", ["sweep", "--n", "4", "--controller", "xx", "--out", "{d}/out"], {}, "controller = 'xx'"),
    ("sweep-dtype", SWEEP, S("[sweep]\ndtype = \"float16\"\n"), "sweep.dtype = 'float16'"),
    ("sweep-unknown-key", SWEEP, S("[sweep]\nsamples = 3\n"), "'samples'"),
    ("sweep-3", SWEEP, S("sweep = 3\n"), "sweep = 3"),
    ("sweep-top-level", SWEEP, S("n = 3\n"), "'n'"),
    ("sweep-onset-reversed", SWEEP, S("[sweep]\nonset = [15.0, 5.0]\n"), "sweep.onset"),
    ("sweep-B-after-0", SWEEP, S("[sweep]\nB_after = [0.0, 1.0]\n"), "sweep.B_after"),
    ("sweep-mass-spread", SWEEP, S("[sweep]\nmass_spread = 2.0\n"), "sweep.mass_spread = 2"),
    ("sweep-p0-fraction-nan", SWEEP, S("[sweep]\np0_fraction = nan\n"), "sweep.p0_fraction"),
    ("sweep-gains-missing", ["sweep", "--n", "4", "--gains", "{d}/none.toml", "--out", "{d}/out"], {}, "none.toml"),
    ("sweep-gains-binary", ["sweep", "--n", "4", "--gains", "{d}/g.toml", "--out", "{d}/out"], {"g.toml": b"\xff"},
     "g.toml"),
    ("sweep-resume-missing", ["sweep", "--resume", "{d}/none"], {}, "--resume = "),
    ("sweep-resume-not-sweep", ["sweep", "--resume", "{d}/r"], {"r/x.txt": "x"}, "not an elppc sweep run folder"),
    ("sweep-resume-with-gains", ["sweep", "--resume", "{d}/r", "--gains", "{d}/r/gains.toml"], {"@sweep": "r"},
     "--resume"),
    ("sweep-resume-other-n", ["sweep", "--resume", "{d}/r", "--n", "9"], {"@sweep": "r"}, "--n differs"),
    ("sweep-out-holds-sweep", ["sweep", "--n", "4", "--out", "{d}/r"], {"@sweep": "r"}, "holds a sweep already"),
    ("sweep-table-empty", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/sweep_table.json": ""},
     "sweep_table.json"),
    ("sweep-table-binary", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/sweep_table.json": b"\xff\x00"},
     "sweep_table.json"),
    ("sweep-table-list", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/sweep_table.json": "[]"},
     "sweep_table.json"),
    ("sweep-table-no-candidates", ["sweep", "--resume", "{d}/r"],
     {"@sweep": "r", "r/sweep_table.json": '{"table": {}}'},
     "sweep_table.json"),
    ("sweep-table-bad-candidates", ["sweep", "--resume", "{d}/r"],
     {"@sweep": "r", "r/sweep_table.json": '{"table": {}, "candidates": [3]}'}, "sweep_table.json"),
    ("sweep-table-bad-setting", ["sweep", "--resume", "{d}/r"],
     {"@sweep": "r", "r/sweep_table.json": json.dumps({**SWEEP_TABLE, "table": {"n": "x"}})},
     "sweep_table.json changed since the run began (table.n: 8 -> \"x\";"),
    ("sweep-gains-toml-binary", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/gains.toml": b"\xff\xfe"},
     "gains.toml"),
    ("sweep-gains-toml-bad", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/gains.toml": "[gains]\nK1 = -1\n"},
     "gains.toml changed since the run began (gains.K1: [0.1, 0.1] -> -1"),
    ("sweep-gains-toml-missing", ["sweep", "--resume", "{d}/r"], {"@sweep": "r", "r/gains.toml": None}, "gains.toml"),
    # ---- elppc tune
    ("iterations-negative", TUNE, S("[tune]\niterations = -1\n"), "tune.iterations = -1"),
    ("iterations-flag", ["tune", "--iterations", "-1", "--out", "{d}/out"], {}, "tune.iterations = -1"),
    ("learning-rate-0", TUNE, S("[tune]\nlearning_rate = 0.0\n"), "tune.learning_rate = 0"),
    ("n-heldout-0", TUNE, S("[tune]\nn_heldout = 0\n"), "tune.n_heldout = 0"),
    ("seeds-equal", TUNE, S("[tune]\nheldout_seed = 0\ntrain_seed = 0\n"), "tune.heldout_seed = 0"),
    ("gradient-mode", TUNE, S("[tune]\ngradient_mode = \"x\"\n"), "tune.gradient_mode = 'x'"),
    ("line-search-8", TUNE, S("[tune]\nline_search = [8.0]\n"), "tune.line_search"),
    ("bounds-reversed", TUNE, S("[tune.bounds]\nK2 = [100.0, 10.0]\n"), "tune.bounds.K2"),
    ("bounds-unknown", TUNE, S("[tune.bounds]\nK9 = [1.0, 2.0]\n"), "'K9'"),
    ("free-unknown", TUNE, S("[tune]\nfree = [\"K9\"]\n"), "tune.free"),
    ("margin-1", TUNE, S("[tune.objective]\nmargin = 1.0\n"), "tune.objective.margin = 1"),
    ("fuel-cap-0", TUNE, S("[tune.objective]\nfuel_cap = 0.0\n"), "tune.objective.fuel_cap = 0"),
    ("aggregate", TUNE, S("[tune.objective]\naggregate = \"max\"\n"), "tune.objective.aggregate = 'max'"),
    ("requirement-order", TUNE, S("[tune.objective]\nrequirement_alpha_inf = 5.0\n"), "requirement_alpha_inf = 5"),
    ("train-onset", TUNE, S("[tune.train]\nonset = [15.0, 5.0]\n"), "tune.train.onset"),
    ("tune-sampled-period", TUNE, S("[tune]\ntime_model = \"sampled\"\ncontroller_period = 7e-4\n"),
     "controller_period = 0.0007"),
    ("tune-horizon-inf", TUNE, S("[tune]\nhorizon = inf\n"), "tune.horizon = inf"),
    ("tune-objective-3", TUNE, S("[tune]\nobjective = 3\n"), "tune.objective = 3"),
    ("tune-resume-and-out", ["tune", "--resume", "{d}/r", "--out", "{d}/other"], {"@tune": "r"},
     "name different folders"),
    ("tune-resume-missing", ["tune", "--resume", "{d}/none"], {}, "--resume = "),
    ("tune-table-binary", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/tune_table.json": b"\xff\x00"},
     "tune_table.json"),
    ("tune-table-list", ["tune", "--resume", "{d}/r"], {"@tune": "r", "r/tune_table.json": "[1, 2]"},
     "tune_table.json"),
    ("tune-table-bad-setting", ["tune", "--resume", "{d}/r"],
     {"@tune": "r", "r/tune_table.json": '{"iterations": "many"}'}, "tune_table.json changed since the run began"),
    ("checkpoints-both-damaged", ["tune", "--resume", "{d}/r"],
     {"@tune": "r", "r/checkpoint.npz": PK, "r/checkpoint.prev.npz": b""}, "checkpoint.npz = damaged"),
    ("tune-out-holds-run", ["tune", "--out", "{d}/r"], {"@tune": "r", "r/checkpoint.npz": PK}, "holds a run already"),
    # ---- elppc falsify
    ("falsify-starts-0", FALS, S("[falsify]\nstarts = 0\n"), "falsify.starts = 0"),
    ("falsify-starts-flag", ["falsify", "--starts", "-3", "--out", "{d}/out"], {}, "falsify.starts = -3"),
    ("falsify-iterations-float", FALS, S("[falsify]\niterations = 2.5\n"), "falsify.iterations = 2.5"),
    ("falsify-objective", FALS, S("[falsify]\nobjective = \"speed\"\n"), "falsify.objective = 'speed'"),
    ("falsify-objective-flag", ["falsify", "--objective", "x", "--out", "{d}/out"], {}, "falsify.objective = 'x'"),
    ("falsify-envelope", FALS, S("[falsify]\nenvelope = \"tight\"\n"), "falsify.envelope = 'tight'"),
    ("falsify-kvaerno5", FALS, S("[falsify]\nintegrator = \"kvaerno5\"\n"), "falsify.integrator = 'kvaerno5'"),
    ("falsify-learning-rate-0", FALS, S("[falsify]\nlearning_rate = 0.0\n"), "falsify.learning_rate = 0"),
    ("falsify-onset-points-1", FALS, S("[falsify]\nonset_points = 1\n"), "falsify.onset_points = 1"),
    ("falsify-top-negative", FALS, S("[falsify]\ntop = -1\n"), "falsify.top = -1"),
    ("falsify-compare-random", FALS, S("[falsify]\ncompare_random = \"yes\"\n"), "falsify.compare_random"),
    ("falsify-requirement-order", FALS, S("[falsify.requirement]\nrequirement_alpha_inf = 5.0\n"),
     "falsify.requirement.requirement_alpha_inf = 5"),
    ("falsify-unknown-key", FALS, S("[falsify]\nstart = 3\n"), "'start'"),
    ("falsify-controller-flag", ["falsify", "--controller", "xx", "--out", "{d}/out"], {}, "falsify.controller = 'xx'"),
    ("falsify-onset-reversed", FALS, S("[falsify]\nonset = [15.0, 5.0]\n"), "falsify.onset"),
    ("falsify-dt-0", FALS, S("[falsify]\ndt = 0\n"), "falsify.dt = 0"),
    ("falsify-top-level", FALS, S("starts = 3\n"), "'starts'"),
    ("falsify-gains-missing", ["falsify", "--gains", "{d}/none.toml", "--out", "{d}/out"], {}, "none.toml"),
    ("falsify-gains-bad", ["falsify", "--gains", "{d}/g.toml", "--out", "{d}/out"], {"g.toml": "[gains]\nK2 = -5\n"},
     "gains.K2 = -5"),
    ("falsify-resume-missing", ["falsify", "--resume", "{d}/none"], {}, "--resume = "),
    ("falsify-resume-not-run", FALS_RESUME, {"r/x.txt": "x"}, "not an elppc falsify run folder"),
    ("falsify-resume-with-gains", FALS_RESUME + ["--gains", "{d}/r/gains.toml"], {"@falsify": "r"}, "--resume"),
    ("falsify-resume-other-starts", FALS_RESUME + ["--starts", "9"], {"@falsify": "r"}, "--starts differs"),
    ("falsify-resume-and-out", FALS_RESUME + ["--out", "{d}/other"], {"@falsify": "r"}, "name different folders"),
    ("falsify-table-truncated", FALS_RESUME, {"@falsify": "r", "r/falsify_table.json": '{"tab'}, "falsify_table.json"),
    ("falsify-table-no-label", FALS_RESUME, {"@falsify": "r", "r/falsify_table.json": '{"table": {}}'},
     "falsify_table.json"),
    ("falsify-table-bad-setting", FALS_RESUME,
     {"@falsify": "r", "r/falsify_table.json": json.dumps({**FALSIFY_TABLE, "table": {"starts": "x"}})},
     "falsify_table.json changed since the run began"),
    ("falsify-gains-toml-missing", FALS_RESUME, {"@falsify": "r", "r/gains.toml": None}, "gains.toml"),
    ("falsify-checkpoint-garbage", FALS_RESUME, {"@falsify": "r", "r/checkpoint.npz": PK}, "checkpoint.npz"),
    ("falsify-checkpoints-both-damaged", FALS_RESUME,
     {"@falsify": "r", "r/checkpoint.npz": b"", "r/checkpoint.prev.npz": PK}, "checkpoint.npz"),
    ("falsify-out-holds-run", ["falsify", "--out", "{d}/r"], {"@falsify": "r"}, "holds a search already"),
    ("memory-falsify", ["falsify", "--starts", "100000000", "--out", "{d}/out"], {}, "falsify.starts"),
    # ---- the memory guard
    ("memory-simulate-horizon", ["simulate", "--case", "paper-c", "--horizon", "1e6", "--out", "{d}/out"], {},
     "memory = "),
    ("memory-simulate-limit", CASE + ["--horizon", "0.05", "--max-memory", "1e-6"], {}, "--max-memory"),
    ("memory-sweep-chunk", ["sweep", "--n", "100000000", "--chunk", "100000000", "--out", "{d}/out"], {},
     "--chunk"),
    ("memory-sweep-worst", ["sweep", "--n", "64", "--horizon", "100000", "--out", "{d}/out"], {}, "sweep.worst"),
    ("memory-tune", ["tune", "--out", "{d}/out", "--horizon", "0.05", "--max-memory", "1e-6"], {}, "memory = "),
    # ---- issue 31: refused up front, no debris, no internal message
    ("free-empty", TUNE, S("[tune]\nfree = []\n"), "tune.free = []: name at least one of"),
    ("free-twice", TUNE, S("[tune]\nfree = [\"K1\", \"K1\"]\n"), "each field at most once"),
    ("bounds-exclude-start", TUNE, S("[tune.bounds]\nK2 = [200.0, 300.0]\n"),
     "tune.bounds.K2 = [200, 300]: excludes the initial gains.K2 = [100.0, 100.0]"),
    ("falsify-post-fault-no-fault", FALS, S("[falsify]\nobjective = \"post_fault\"\nhorizon = 2.0\n"),
     "no fault begins inside the horizon (2 s)"),
    ("sweep-alpha0-differs", ["sweep", "--n", "4", "--gains", "{d}/a.toml", "--gains", "{d}/b.toml", "--out",
                              "{d}/out"], {"a.toml": "[gains]\n", "b.toml": "[gains]\nalpha0 = [3.0, 3.0]\n"},
     "gains.alpha0 of 'b' = [3.0, 3.0] differs"),
    ("float32-kvaerno5", CASE + ["--integrator", "kvaerno5", "--float32"], {},
     "dtype = 'float32' with integrator = 'kvaerno5': not supported"),
    ("dt-subnormal", SIM, S("[simulation]\ndt = 5e-324\n"), "simulation.dt = 4.94066e-324"),
    ("dt-subnormal-tune", TUNE, S("[tune]\ndt = 5e-324\n"), "tune.dt = 4.94066e-324"),
    ("sweep-n-1e12", ["sweep", "--n", "1000000000000", "--out", "{d}/out"], {}, "sweep.n = 1000000000000"),
    ("sweep-n-2-63", SWEEP[:3] + ["--out", "{d}/out"], S("[sweep]\nn = 9223372036854775807\n"),
     "sweep.n = 9223372036854775807"),
    ("tune-trust-probe-1e9", TUNE, S("[tune]\nn_trust_probe = 1000000000\n"), "n_trust_probe"),
    ("tune-heldout-1e9", TUNE, S("[tune]\nn_heldout = 1000000000\n"), "n_heldout"),
    ("falsify-onset-grid-1e7", FALS, S("[falsify]\nonset_points = 10000000\n"), "onset_points"),
    ("out-empty", ["simulate", "--case", "paper-a", "--out", ""], {}, "argument --out: '' names no run folder"),
    ("sweep-out-empty", ["sweep", "--n", "4", "--out", ""], {}, "argument --out: '' names no run folder"),
    ("out-name-too-long", ["simulate", "--case", "paper-a", "--out", "{d}/" + "x" * 300], {},
     "cannot create the folder (File name too long)"),
    ("coordinator-garbage", ["sweep", "--n", "4", "--coordinator", "garbage", "--num-processes", "2",
                             "--process-id", "1", "--out", "{d}/out"], {},
     "--coordinator = 'garbage': expected HOST:PORT"),
    ("coordinator-port", ["sweep", "--n", "4", "--coordinator", "localhost:99999", "--num-processes", "2",
                          "--process-id", "1", "--out", "{d}/out"], {}, "port in 1..65535"),
    ("process-id-out-of-range", ["sweep", "--n", "4", "--coordinator", "localhost:1234", "--num-processes", "2",
                                 "--process-id", "2", "--out", "{d}/out"], {},
     "--process-id = 2: allowed range is 0..1"),
    ("num-processes-0", ["sweep", "--n", "4", "--coordinator", "localhost:1234", "--num-processes", "0",
                         "--process-id", "0", "--out", "{d}/out"], {}, "--num-processes = 0"),
    ("process-id-alone", ["sweep", "--n", "4", "--process-id", "1", "--distributed", "--out", "{d}/out"], {},
     "--num-processes and --process-id need --coordinator"),
    ("coordinator-missing-id", ["sweep", "--n", "4", "--coordinator", "localhost:1234", "--out", "{d}/out"], {},
     "--coordinator needs --num-processes and --process-id"),
    ("coordinator-unreachable", ["sweep", "--n", "4", "--coordinator", "127.0.0.1:9", "--num-processes", "2",
                                 "--process-id", "1", "--coordinator-timeout", "1", "--out", "{d}/out"], {},
     "no answer within --coordinator-timeout = 1 s"),
    ("coordinator-timeout-0", ["sweep", "--n", "4", "--coordinator", "127.0.0.1:9", "--num-processes", "2",
                               "--process-id", "1", "--coordinator-timeout", "0", "--out", "{d}/out"], {},
     "--coordinator-timeout = 0"),
    # ---- issue 31: a folder that is not this command's run folder is refused, its files untouched
    ("sweep-into-tune-folder", ["sweep", "--n", "4", "--out", "{d}/r"], {"@tune": "r", "r/gains.toml": "mine"},
     "holds an elppc tune run, not an elppc sweep run folder"),
    ("tune-into-sweep-folder", ["tune", "--out", "{d}/r"], {"@sweep": "r"}, "holds an elppc sweep run"),
    ("sweep-into-falsify-folder", ["sweep", "--n", "4", "--out", "{d}/r"], {"@falsify": "r"}, "holds an elppc falsify"),
    ("simulate-into-sweep-folder", CASE[:3] + ["--out", "{d}/r"], {"@sweep": "r"}, "holds an elppc sweep run"),
    ("sweep-into-user-files", ["sweep", "--n", "4", "--out", "{d}/mine"],
     {"mine/results.csv": "a,b\n1,2\n", "mine/summary.md": "# mine\n"},
     "holds files that are not an elppc sweep run folder (results.csv, summary.md)"),
    ("simulate-into-user-files", CASE[:3] + ["--out", "{d}/mine"], {"mine/metrics.json": "{}"},
     "holds files that are not an elppc simulate run folder (metrics.json)"),
    ("resume-legacy-folder", ["sweep", "--resume", "{d}/old"], {"old/sweep_table.json": json.dumps(SWEEP_TABLE)},
     "a run folder of an elppc older than 0.3.0"),
    ("tune-resume-other-horizon-flag", ["tune", "--resume", "{d}/r", "--horizon", "1.0"], {"@tune": "r"},
     "--horizon differs from the run's horizon = 0.05"),
    ("tune-resume-free-edited", ["tune", "--resume", "{d}/r"],
     {"@tune": "r", "r/tune_table.json": json.dumps({**TUNE_TABLE, "free": ["K1"]})},
     "tune_table.json changed since the run began (free: \"(absent)\" -> [\"K1\"]"),
    ("tune-resume-horizon-edited", ["tune", "--resume", "{d}/r"],
     {"@tune": "r", "r/tune_table.json": json.dumps({**TUNE_TABLE, "horizon": 1.0})},
     "tune_table.json changed since the run began (horizon: 0.05 -> 1.0)"),
    ("sweep-resume-seed-edited", ["sweep", "--resume", "{d}/r"],
     {"@sweep": "r", "r/sweep_table.json": json.dumps({**SWEEP_TABLE, "table": {**SWEEP_TABLE["table"], "seed": 7}})},
     "sweep_table.json changed since the run began (table.seed: \"(absent)\" -> 7)"),
    ("sweep-resume-gains-edited", ["sweep", "--resume", "{d}/r"],
     {"@sweep": "r", "r/gains.toml": gains_toml(paper_gains()._replace(K1=np.full(2, 0.5)), "edited")},
     "gains.toml changed since the run began (gains.K1: [0.1, 0.1] -> [0.5, 0.5])"),
    ("falsify-resume-gains-replaced", FALS_RESUME, {"@falsify": "r", "r/gains.toml": "[gains]\nK1 = 0.2\n"},
     "gains.toml changed since the run began"),
]


def _argv(template: list[str], d: Path) -> list[str]:
    return [a.replace("{d}", str(d)) for a in template]


@pytest.mark.parametrize("argv,files,needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_the_field(argv, files, needle, tmp_path, capsys):
    make_files(tmp_path, {k: v for k, v in files.items() if v is not None})
    for name in [k for k, v in files.items() if v is None]:
        (tmp_path / name).unlink()
    before = contents(tmp_path)
    start = time.perf_counter()
    rc, _, err = cli(_argv(argv, tmp_path), capsys)
    assert_refused(rc, err, needle.replace("{d}", str(tmp_path)))
    assert time.perf_counter() - start < 5, "refused only after work"
    assert contents(tmp_path) == before, "a refused run left files behind or changed one"


def contents(folder: Path) -> dict[str, str]:
    """Every entry under ``folder``: its SHA-256 (a file), 'folder' or 'link -> target'."""
    out = {}
    for path in sorted(folder.rglob("*")):
        key = str(path.relative_to(folder))
        if path.is_symlink():
            out[key] = f"link -> {os.readlink(path)}"
        elif path.is_dir():
            out[key] = "folder"
        else:
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def test_a_fifo_as_config_or_gains_is_refused_at_once(tmp_path, capsys):
    """A named pipe would be waited on for ever: it is refused before it is opened."""
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    for argv in (["simulate", "--config", str(fifo), "--out", str(tmp_path / "out")],
                 CASE[:3] + ["--gains", str(fifo), "--out", str(tmp_path / "out")]):
        start = time.perf_counter()
        rc, _, err = cli(argv, capsys)
        assert_refused(rc, err, "pipe.toml: not a regular file")
        assert time.perf_counter() - start < 5


def test_enough_cases():
    assert len(CASES) >= 30 + 60


# ------------------------------------------------------------------------------------------------- the lock

_HOLD = """
import sys, time
from pathlib import Path
from tuning.rundir import acquire
acquire(Path(sys.argv[1]), "--out", "elppc sweep")
print("locked", flush=True)
time.sleep(120)
"""


def test_a_second_run_on_a_locked_folder_is_refused_and_a_dead_holders_lock_taken_over(tmp_path, capsys):
    """A second process holds the folder's lock: the sweep is refused naming the holder's pid and writes nothing;
    once the holder is killed (-9, its lock file left behind) the same command runs."""
    folder = tmp_path / "run"
    folder.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(folder)], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        (tmp_path / "c.toml").write_text("[sweep]\nworst = 0\nconfirm = 0\n")
        argv = ["sweep", "--config", str(tmp_path / "c.toml"), "--n", "4", "--chunk", "4", "--horizon", "0.05",
                "--out", str(folder)]
        rc, _, err = cli(argv, capsys)
        assert_refused(rc, err, f"pid {holder.pid}")
        assert "in use by another run" in err and "elppc sweep" in err
        assert sorted(p.name for p in folder.iterdir()) == [".lock"]
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert json.loads((folder / ".lock").read_text())["pid"] == holder.pid      # stale: its holder is dead
    rc, _, err = cli(argv, capsys)
    assert rc == 0, err
    assert (folder / "summary.json").exists() and not (folder / ".lock").exists()


@pytest.mark.slow
def test_two_sweeps_started_at_once_on_one_folder(tmp_path):
    """The issue's race, with two real ``elppc`` processes: one sweep runs, the other is refused (in use, or the
    folder holds a sweep already), and the folder's settings, results and summary are one controller's."""
    folder = tmp_path / "run"
    env = {**os.environ, "ELPPC_CACHE_DIR": "off"}
    env.pop("XLA_FLAGS", None)
    base = [sys.executable, "-m", "tuning.cli", "sweep", "--n", "16", "--chunk", "8", "--horizon", "0.05",
            "--out", str(folder)]
    runs = [subprocess.Popen(base + extra, cwd=ROOT, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                             text=True) for extra in ([], ["--controller", "pd"])]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in runs]
    assert sorted(rc for rc, _ in results) == [0, 2], results
    err = next(e for rc, e in results if rc == 2)
    assert "Traceback" not in err and ("in use by another run" in err or "holds a sweep already" in err), err
    winner = "paper" if results[0][0] == 0 else "pd"
    table = json.loads((folder / "sweep_table.json").read_text())
    assert [c["controller"] for c in table["candidates"]] == [winner]
    assert json.loads((folder / "summary.json").read_text())["controller"] == winner


def test_lock_without_flock_decides_by_pid_and_host(tmp_path, monkeypatch):
    """Where flock is unavailable, a lock naming a live pid of this host refuses, a dead one is taken over."""
    import errno
    import fcntl
    import socket

    from tuning import rundir

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "no locks")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    lock = tmp_path / rundir.LOCK_NAME
    lock.write_text(json.dumps(dict(pid=os.getppid(), host=socket.gethostname(), command="elppc tune",
                                    started="now")))
    with pytest.raises(rundir.FolderInUse, match=f"pid {os.getppid()}"):
        rundir.acquire(tmp_path, "--out", "elppc sweep")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(json.dumps(dict(pid=dead.pid, host=socket.gethostname(), command="elppc tune", started="x")))
    fd = rundir.acquire(tmp_path, "--out", "elppc sweep")
    assert json.loads(lock.read_text())["pid"] == os.getpid()
    rundir.release(tmp_path, fd)
    lock.write_text(json.dumps(dict(pid=1, host="elsewhere", command="elppc tune", started="x")))
    with pytest.raises(rundir.FolderInUse, match="host elsewhere"):
        rundir.acquire(tmp_path, "--out", "elppc sweep")


# ---------------------------------------------------------------------------------------- accepted, warned


def test_a_failing_figure_keeps_the_metrics_and_fs_below_fc_is_warned(tmp_path, capsys, monkeypatch):
    """The run is accepted: LuGre's Fs < Fc is a warning naming the field; figures that fail are a warning, and
    metrics.json (written first) is complete."""
    import tuning.runs

    def broken(*args, **kwargs):
        raise ValueError("arange: cannot compute length")

    monkeypatch.setattr(tuning.runs, "write_case_figures", broken)
    (tmp_path / "c.toml").write_text("[scenario.friction]\nFs = 0.1\n")
    rc, _, err = cli(["simulate", "--config", str(tmp_path / "c.toml"), "--horizon", "0.05", "--out",
                      str(tmp_path / "out")], capsys)
    assert rc == 0, err
    assert "warning: scenario.friction.Fs = 0.1 (joint 1) is below Fc = 0.22" in err
    assert "warning: writing trajectories and figures failed (ValueError: arange" in err
    assert "metrics.json is complete" in err and "Traceback" not in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["scenarios"]["c"]["finite"] is True
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["config.toml", "metrics.json", "run.json",
                                                                        "summary.json", "trajectories.npz"]
    warned = json.loads((tmp_path / "out" / "summary.json").read_text())["warnings"]     # after the figures
    assert any("writing trajectories and figures failed" in w for w in warned)


# ----------------------------------------------------------------------------------------- the memory guard


def test_memory_guard_refuses_before_allocating(tmp_path, capsys):
    """The issue's runs: a 1e6 s trajectory is refused at once with the estimate, the limit and the flags; the
    sweep's chunk is clamped to n; --max-memory overrides the limit both ways."""
    start = time.perf_counter()
    rc, _, err = cli(["simulate", "--case", "paper-c", "--horizon", "1e6", "--out", str(tmp_path / "a")], capsys)
    assert_refused(rc, err, "--sample-every")
    assert "GB" in err and "--max-memory" in err and "--horizon" in err
    assert time.perf_counter() - start < 2
    assert not (tmp_path / "a").exists()
    from elppc_jax import SimConfig
    from tuning import memory
    from tuning.sweep import SweepConfig

    assert SweepConfig(n=64, chunk=10_000_000).chunk == 64
    memory.check_simulation(SimConfig(horizon=1e6), 1, 1e3)          # the override lets it through
    with pytest.raises(ValueError, match=r"memory = .* GB .*allowed range is <= 0.001 GB \(--max-memory\)"):
        memory.check_sweep(10_000, 10_000, 1e-3)


# ----------------------------------------------------------------------------------------------- the fuzz run


@pytest.mark.slow
def test_fuzzed_configs_never_crash_hang_or_leave_a_folder_without_metrics():
    """300 seeded cases (tests/fuzz_configs.py), each under a time limit: mutations of the annotated configs and
    the hostile families (FIFOs, deep nesting, huge values and counts, foreign --out folders, distributed flags);
    a refused run must leave --out as it was."""
    from tests.fuzz_configs import FAMILIES, run_fuzz

    figures = run_fuzz(300, seed=0, limit=300.0)
    assert figures["cases"] == 300
    assert figures["failures"] == [], figures["failures"][:5]
    assert figures["ran"] >= 20      # the plausible share runs through simulate and sweep
    assert all(figures["by_family"].get(family, 0) >= 5 for family in FAMILIES), figures["by_family"]
