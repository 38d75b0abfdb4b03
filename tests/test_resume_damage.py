"""Resume after damage: every file a resume relies on is verified. A damaged sweep chunk (CSV, binary file or
manifest: truncated, emptied, garbage, removed) is detected, named and simulated again, and the outputs equal an
undamaged run's; a damaged tune checkpoint falls back to the previous generation or is refused naming the file."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tuning.cli import main

CHUNK = "chunks/chunk_000000004"


@pytest.fixture(autouse=True)
def _keep_environment(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)


@pytest.fixture(scope="module")
def undamaged(tmp_path_factory) -> Path:
    """A finished sweep of 8 scenarios in 2 chunks (0.05 s each)."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "c.toml").write_text("[sweep]\nworst = 0\nconfirm = 0\n")
    assert main(["sweep", "--config", str(d / "c.toml"), "--n", "8", "--chunk", "4", "--horizon", "0.05",
                 "--out", str(d / "run")]) == 0
    return d / "run"


def _cut(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


DAMAGE = {
    "csv-truncated": (f"{CHUNK}.csv", _cut),
    "csv-emptied": (f"{CHUNK}.csv", lambda p: p.write_bytes(b"")),
    "csv-garbage": (f"{CHUNK}.csv", lambda p: p.write_bytes(b"index,margin\n1,2\n\xff\xfe")),
    "csv-one-row-less": (f"{CHUNK}.csv", lambda p: p.write_text("".join(p.read_text().splitlines(True)[:-1]))),
    "csv-removed": (f"{CHUNK}.csv", Path.unlink),
    "npz-truncated": (f"{CHUNK}.npz", _cut),
    "npz-garbage": (f"{CHUNK}.npz", lambda p: p.write_bytes(b"PK\x03\x04" + b"\x00" * 64)),
    "npz-removed": (f"{CHUNK}.npz", Path.unlink),
    "manifest-removed": (f"{CHUNK}.json", Path.unlink),
    "manifest-garbage": (f"{CHUNK}.json", lambda p: p.write_text("{\"rows\": ")),
    "manifest-other-rows": (f"{CHUNK}.json", lambda p: p.write_text(json.dumps({**json.loads(p.read_text()),
                                                                                 "rows": 3}))),
}


def _csv_rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_a_damaged_chunk_is_named_and_redone_to_identical_outputs(kind, undamaged, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(undamaged, run)
    name, damage = DAMAGE[kind]
    damage(run / name)
    assert main(["sweep", "--resume", str(run)]) == 0
    out = capsys.readouterr().err
    assert f"{CHUNK}.csv: damaged" in out and "simulating its 4 scenarios again" in out
    assert "chunk_000000000.csv: damaged" not in out
    assert (run / "results.csv").read_bytes() == (undamaged / "results.csv").read_bytes()
    assert len(_csv_rows(run / "results.csv")) == 1 + 8
    assert json.loads((run / "summary.json").read_text()) == json.loads((undamaged / "summary.json").read_text())
    for suffix in (".csv", ".json"):
        assert (run / f"{CHUNK}{suffix}").read_bytes() == (undamaged / f"{CHUNK}{suffix}").read_bytes()
    with np.load(run / f"{CHUNK}.npz") as a, np.load(undamaged / f"{CHUNK}.npz") as b:
        assert a.files == b.files and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)


@pytest.mark.parametrize("name", ["results.csv", "summary.json", "summary.md"])
def test_damaged_outputs_of_a_finished_sweep_are_rewritten_from_the_chunks(name, undamaged, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(undamaged, run)
    _cut(run / name)
    assert main(["sweep", "--resume", str(run)]) == 0
    assert ".csv: damaged" not in capsys.readouterr().err           # no chunk simulated again
    assert (run / name).read_bytes() == (undamaged / name).read_bytes()


# ------------------------------------------------------------------------------------------ tune checkpoint


def _save(path: Path, iteration: int) -> None:
    """A checkpoint as the tuner writes it (tuning.tune.save_checkpoint), at ``iteration``."""
    from tuning.tune import save_checkpoint

    state = SimpleNamespace(opt_state=(np.full(3, float(iteration)),), iteration=iteration, step_scale=1.0,
                            status="running", stable=0, best_theta=np.zeros(3), best_loss=1.0,
                            theta=np.full(3, float(iteration)))
    save_checkpoint(path, state, [{"iteration": k} for k in range(1, iteration + 1)])


def test_the_checkpoint_keeps_its_previous_generation(tmp_path):
    from tuning.tune import load_checkpoint

    ckpt = tmp_path / "checkpoint.npz"
    _save(ckpt, 1)
    assert not (tmp_path / "checkpoint.prev.npz").exists()
    _save(ckpt, 2)
    _save(ckpt, 3)
    assert load_checkpoint(ckpt)["iteration"] == 3
    assert load_checkpoint(tmp_path / "checkpoint.prev.npz")["iteration"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz", "checkpoint.prev.npz"]


@pytest.mark.parametrize("damage", ["truncated", "emptied", "garbage", "removed"])
def test_a_damaged_checkpoint_falls_back_to_the_previous_generation(damage, tmp_path):
    from tuning.commands import _verified_checkpoint
    from tuning.tune import load_checkpoint

    ckpt = tmp_path / "checkpoint.npz"
    _save(ckpt, 1)
    _save(ckpt, 2)
    {"truncated": _cut, "emptied": lambda p: p.write_bytes(b""), "garbage": lambda p: p.write_bytes(b"x" * 300),
     "removed": Path.unlink}[damage](ckpt)
    lines = []
    _verified_checkpoint(tmp_path, lines.append)
    assert load_checkpoint(ckpt)["iteration"] == 1
    assert len(lines) == 1 and str(ckpt) in lines[0] and "checkpoint.prev.npz" in lines[0]
    if damage != "removed":
        assert "damaged" in lines[0]


def test_no_usable_checkpoint_is_refused_naming_the_file(tmp_path):
    from tuning.commands import _verified_checkpoint

    ckpt = tmp_path / "checkpoint.npz"
    _save(ckpt, 1)
    _save(ckpt, 2)
    _cut(ckpt)
    _cut(tmp_path / "checkpoint.prev.npz")
    with pytest.raises(ValueError, match=r"checkpoint.npz = damaged .*checkpoint.prev.npz is not usable.*afresh"):
        _verified_checkpoint(tmp_path, print)
    lines = []
    _verified_checkpoint(tmp_path / "nothing", lines.append)        # no checkpoint yet: starts afresh
    assert "no checkpoint yet" in lines[0]


@pytest.mark.slow
def test_tune_resumed_from_a_damaged_checkpoint_equals_an_undamaged_run(tmp_path, capsys):
    """Two iterations uninterrupted, then the run's last checkpoint damaged and resumed: the previous generation
    is taken, the last iteration computed again, and the results are identical to the uninterrupted run's."""
    tiny = ["--iterations", "2", "--n-train-random", "0", "--n-heldout", "2", "--n-trust-probe", "2",
            "--horizon", "0.05"]
    run = tmp_path / "b"
    assert main(["tune", "--out", str(run), *tiny]) == 0
    drop = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    gains = (run / "gains.toml").read_bytes()
    with open(run / "history.csv") as fh:
        history = drop(csv.DictReader(fh))
    _cut(run / "checkpoint.npz")
    capsys.readouterr()
    assert main(["tune", "--resume", str(run)]) == 0
    assert "resuming from the previous checkpoint checkpoint.prev.npz" in capsys.readouterr().err
    assert (run / "gains.toml").read_bytes() == gains
    with open(run / "history.csv") as fh:
        assert drop(csv.DictReader(fh)) == history


@pytest.mark.parametrize("command, marker", [("sweep", "sweep_table.json"), ("tune", "tune_table.json"),
                                             ("falsify", "falsify_table.json")])
def test_resume_into_another_folder_is_refused(command, marker, tmp_path, capsys):
    """``--resume DIR --out OTHER``: refused before anything runs or is written, naming both folders."""
    run, other = tmp_path / "run", tmp_path / "other"
    run.mkdir()
    (run / marker).write_text("{}")
    assert main([command, "--resume", str(run), "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert "name different folders" in err and str(run) in err and str(other) in err
    assert not other.exists()
