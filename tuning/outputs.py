"""Run outputs on disk: trajectories as ``.npz``, metrics as JSON (NaN and inf written as null)."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from contextlib import contextmanager
from typing import IO, Any, Callable, Iterator, Mapping, Optional

import numpy as np

from elppc_jax import Metrics, SimConfig, Trajectory

from .config import simulation_settings
from .digests import OtherSettings

METRICS_NOTE = ("null stands for a value that is not a finite number: for violation_time it means the envelope "
                "was never crossed; for settling and recovery times that the error did not settle within the "
                "horizon (or the run ended early); for fault_onset that the scenario has no fault. Times are in "
                "seconds, errors in rad, torques in N m. The metrics are those of elppc_jax.Metrics, measured at "
                "every integration node; fault_onset and peak_error_fault_window (max_i |p_e,i| on "
                "[t_f, t_f + 1]) are derived from the scenario and the output samples.")


def trajectory_arrays(trajectory: Trajectory, index: int | None = None) -> dict[str, np.ndarray]:
    """The trajectory (row ``index`` of a batch, or an unbatched one) as a dict of numpy arrays."""
    take = (lambda x: np.asarray(x)) if index is None else (lambda x: np.asarray(x)[index])
    return {name: take(value) for name, value in zip(Trajectory._fields, trajectory)}


def metrics_row(metrics: Metrics, index: int | None = None) -> dict[str, Any]:
    """One scenario's metrics as plain Python values (bools stay bools; NaN and inf become None)."""
    row = {}
    for name, value in zip(Metrics._fields, metrics):
        x = np.asarray(value) if index is None else np.asarray(value)[index]
        if x.dtype == bool:
            row[name] = bool(x)
        else:
            row[name] = _finite_or_none(x)
    return row


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def derived_metrics(arrays: Mapping[str, np.ndarray], onset: float) -> dict[str, Any]:
    """The fault onset and the peak tracking error in the second after it, from the output samples."""
    if not math.isfinite(onset):
        return {"fault_onset": None, "peak_error_fault_window": None}
    t = arrays["t"]
    window = (t >= onset) & (t <= onset + 1.0)
    err = np.abs(arrays["pe"][window])
    peak = float(np.max(err)) if err.size and np.all(np.isfinite(err)) else math.nan
    return {"fault_onset": float(onset), "peak_error_fault_window": _finite_or_none(peak)}


def simulation_summary(sim: SimConfig) -> dict[str, Any]:
    """The settings a reader needs to interpret the numbers."""
    s = simulation_settings(sim)
    return {"dt": s["dt"], "horizon": s["horizon"], "sample_interval": s["sample_interval"], "dtype": s["dtype"],
            "integrator": s["integrator"], "time_model": s["time_model"], "controller": s["controller"],
            "controller_period": s["controller_period"] if "controller_period" in sim.integrator.settings() else None}


def write_trajectories(path: Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """The arrays as a compressed ``.npz``, written atomically (``atomic_open``)."""
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def write_metrics(path: Path, rows: Mapping[str, Mapping[str, Any]], sim: SimConfig,
                  extra: Mapping[str, Any] | None = None) -> Path:
    """``{"note", "simulation", "scenarios": {name: metrics}, ...extra}`` as strict JSON."""
    doc = {"note": METRICS_NOTE, "simulation": simulation_summary(sim), "scenarios": dict(rows), **(extra or {})}
    return write_atomic(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


def failure_warning(what: str, err: BaseException, kept: str) -> str:
    """The one-line warning for an output that failed (figures) after ``kept`` was written."""
    return f"warning: {what} failed ({type(err).__name__}: {' '.join(str(err).split())}); {kept} is complete"


PREVIOUS_GENERATION = {"checkpoint.npz": "checkpoint.prev.npz"}
"""Files of which ``atomic_open`` keeps the version it replaces, under this name beside it (the tuner's
checkpoint: a resume falls back to it when the newest one is damaged)."""


def previous_generation(path: Path) -> Optional[Path]:
    """Where ``atomic_open`` keeps the replaced version of ``path`` (None: it keeps none)."""
    name = PREVIOUS_GENERATION.get(path.name)
    return path.with_name(name) if name else None


def why_unloadable(path: Path, load: Callable[[Path], object]) -> Optional[str]:
    """Why ``load(path)`` fails, in a few words ('missing', 'empty', 'unreadable: <kind of error>'); None if it
    loads."""
    if not path.exists():
        return "missing"
    if path.stat().st_size == 0:
        return "empty"
    try:
        load(path)
    except OtherSettings:      # intact, but another run's: refused, never replaced by the previous generation
        raise
    except Exception as err:   # any failure to parse the file means it is damaged
        return f"unreadable: {type(err).__name__}"
    return None


def usable_generation(path: Path, load: Callable[[Path], object]) -> tuple[Path, Optional[str]]:
    """The file a resume should read: (``path``, None) if ``load(path)`` succeeds, else (its previous generation,
    why ``path`` did not load) if ``atomic_open`` kept one that loads. ValueError naming both files if neither
    loads."""
    damage = why_unloadable(path, load)
    if damage is None:
        return path, None
    previous = previous_generation(path)
    if previous is not None and why_unloadable(previous, load) is None:
        return previous, damage
    kept = f", and {previous.name} is not usable either" if previous is not None else ""
    raise ValueError(f"{path} = damaged ({damage}){kept}: cannot resume; start afresh with another --out")


def _keep_previous(path: Path) -> None:
    previous = previous_generation(path)
    if previous is None or not path.exists():
        return
    tmp = previous.with_name(previous.name + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)            # the same bytes under a second name, no copy
    except OSError:
        shutil.copyfile(path, tmp)
    os.replace(tmp, previous)


@contextmanager
def atomic_open(path: Path, mode: str = "w") -> Iterator[IO]:
    """Open ``path`` for writing so that a reader (or a run resumed after a kill) sees the old file or the whole
    new one, never a part: the writes go to a temporary file, flushed to disk and renamed over ``path`` when
    the block ends without an exception (a failed block removes it). The replaced version of a file named in
    ``PREVIOUS_GENERATION`` is kept. Never through a link: ``path`` being a symbolic link is a ValueError, and
    the temporary file is created afresh (``O_EXCL | O_NOFOLLOW``)."""
    if path.is_symlink():
        raise ValueError(f"{path}: a symbolic link; the files of a run folder are never written through links: "
                         f"remove it")
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)          # a stale one (or a link: the link goes, never its target)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        with open(fd, mode, **({} if "b" in mode else {"newline": ""})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _keep_previous(path)
    os.replace(tmp, path)


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (``atomic_open``)."""
    with atomic_open(path) as fh:
        fh.write(text)
    return path
