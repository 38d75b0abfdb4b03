"""Monte Carlo fault sweeps: ``sweep(config, gains, out_dir, progress) -> summary`` behind ``elppc sweep``.

Scenario k is drawn from its own seeded generator (tuning.sampling), so results do not depend on N, the chunk
size or the device count. Chunks are simulated one at a time (memory bounded for any N; the batch axis of each
chunk is sharded over every device by elppc_jax.simulate) and each is written atomically to
``chunks/chunk_<first index>.csv``; ``--resume`` skips the chunks already there, and ``results.csv`` is their
concatenation in index order. The summary gives the envelope-violation rate with an exact one-sided
Clopper-Pearson upper bound, quantiles of every metric, the non-finite and violating scenarios by index, and
the worst scenarios by margin re-simulated at full resolution and plotted.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

import jax
import numpy as np

from elppc_jax import CONTROLLER_NAMES, METRIC_NAMES, METRIC_UNITS, Gains, Scenario, SimConfig, SimResult, simulate
from elppc_jax.validation import validate_config

from .config import simulation_config
from .digests import OtherSettings, file_sha256, settings_digest
from .hosts import from_writer, is_writer
from .outputs import atomic_open, failure_warning, metrics_row, write_atomic
from .progress import progress_bar
from .report import describe, gains_summary, sweep_report
from .sampling import DISTRIBUTION_TABLE, ScenarioDistribution, distribution_from_values, sample_scenarios
from .schema import AT_LEAST_ONE, BOOLEAN, COUNT, INTEGER, NUMBER, OPEN_UNIT, STRING, Field, Table, check_options, \
    from_dataclass, option, read
from .plots import margin_histogram_figure, save_figure
from .statistics import clopper_pearson_upper
from .summaries import SweepSummary
from .worst_cases import write_worst
from .tables import SCENARIO, SIMULATION

Progress = Callable[[str], None]
QUANTILES = (0.5, 0.9, 0.99, 1.0)


@dataclass(frozen=True)
class SweepConfig:
    n: int = option(1000, INTEGER, AT_LEAST_ONE, help="number of scenarios")
    chunk: int = option(256, INTEGER, AT_LEAST_ONE,
                        help="scenarios per chunk (bounds memory; results do not depend on it)")
    seed: int = option(0, INTEGER, COUNT, help="seed of the scenario stream (scenario k is the same for any n)")
    worst: int = option(3, INTEGER, COUNT, help="worst scenarios by margin re-simulated and plotted")
    confidence: float = option(0.95, NUMBER, OPEN_UNIT, help="level of the one-sided Clopper-Pearson upper bound")
    confirm: int = option(5, INTEGER, COUNT,
                          help="violations are re-simulated with the sweep's integrator at dt / confirm (0: not)")
    parquet: bool = option(False, BOOLEAN, help="also write results.parquet: the columns of results.csv in a "
                           "columnar file, with their units (needs pyarrow: pip install 'elppc-jax[parquet]')")
    distribution: ScenarioDistribution = field(default_factory=ScenarioDistribution)
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self):
        """Checks every field; a chunk larger than n is clamped to n (each chunk is padded to the chunk size)."""
        check_options(self, "sweep")
        if self.parquet and importlib.util.find_spec("pyarrow") is None:
            raise ValueError("sweep.parquet = true: needs pyarrow, which is not installed (pip install "
                             "'elppc-jax[parquet]'); without it, results.csv holds the same columns")
        object.__setattr__(self, "chunk", min(self.chunk, self.n))


def scenario_columns(batch: Scenario) -> dict[str, np.ndarray]:
    """The sampled parameters as flat columns (name.joint), one row per scenario."""
    columns = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(batch)[0]:
        name = ".".join(str(getattr(p, "name", p)) for p in path)
        leaf = np.asarray(leaf)
        if leaf.ndim == 1:
            columns[name] = leaf
        else:
            for j in range(leaf.shape[1]):
                columns[f"{name}.{j + 1}"] = leaf[:, j]
    return columns


def column_units(columns: Sequence[str]) -> dict[str, str]:
    """The unit of each column of results.csv: a metric's from ``METRIC_UNITS``, a sampled parameter's from the
    [scenario] schema (``tables.SCENARIO``; "1": dimensionless), ``index`` none."""
    units = {}
    for column in columns:
        if column in METRIC_UNITS:
            units[column] = METRIC_UNITS[column]
            continue
        parts = column.split(".")
        parts = parts[:-1] if parts[-1].isdigit() else parts          # the joint
        table, field = SCENARIO, None
        for part in parts:
            field = table[part] if table is not None and part in table.names else None
            table = field.table if field is not None else None
        units[column] = "" if column == "index" else (field.unit or "1") if field is not None else "?"
    return units


def _chunk_csv(indices: range, batch: Scenario, metrics) -> str:
    params = scenario_columns(batch)
    rows = [metrics_row(metrics, i) for i in range(len(indices))]
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["index", *params, *METRIC_NAMES])
    for i, k in enumerate(indices):
        writer.writerow([k, *(repr(float(v[i])) for v in params.values()),
                         *("" if rows[i][m] is None else rows[i][m] for m in METRIC_NAMES)])
    return out.getvalue()


def _as_array(cells: list[str]) -> np.ndarray:
    if cells and cells[0] in ("True", "False"):
        return np.array([v == "True" for v in cells])
    return np.array([float(v) if v != "" else np.nan for v in cells])


def read_columns(files: list[Path], names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Columns of results files (one or more CSVs with the same header) as arrays: booleans for True/False
    columns, floats otherwise (NaN for an empty cell: a metric that is not a finite number). Converted file by
    file, so that only the requested columns of all rows are held, as 8-byte numbers (the chunk files of a sweep
    keep this bounded per file whatever N). ``names`` None: every column."""
    parts: dict[str, list[np.ndarray]] = {}
    for path in files:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            wanted = list(names or header)
            positions = [header.index(name) for name in wanted]
            cells = [[] for _ in wanted]
            for row in reader:
                for column, j in zip(cells, positions):
                    column.append(row[j])
        for name, column in zip(wanted, cells):
            parts.setdefault(name, []).append(_as_array(column))
    return {name: np.concatenate(arrays) for name, arrays in parts.items()}


def concatenate_chunks(files: list[Path], path: Path) -> None:
    """results.csv: the chunk files in index order under one header, streamed (memory independent of N), written
    to a temporary file and renamed."""
    with atomic_open(path) as out:
        for i, chunk in enumerate(files):
            with open(chunk, newline="") as fh:
                header = fh.readline()
                if i == 0:
                    out.write(header)
                for line in fh:
                    out.write(line)


_SWEEP_SIM_KEYS = ("horizon", "dt", "dtype")
_SWEEP_OWN = from_dataclass(SweepConfig(), skip=("distribution", "sim"))


def _sweep_table() -> Table:
    sim = SweepConfig().sim
    settings = {"horizon": sim.horizon, "dt": sim.dt, "dtype": sim.dtype}
    controller = Field("controller", STRING, sim.controller, choices=CONTROLLER_NAMES,
                       help="the control law (--controller overrides)")
    return Table(_SWEEP_OWN + SIMULATION.select(_SWEEP_SIM_KEYS, settings) + (controller,) + DISTRIBUTION_TABLE.fields,
                 help="Monte Carlo sweep: its own keys, the simulation settings and the scenario distribution")


SWEEP_TABLE = _sweep_table()
"""The [sweep] table: SweepConfig's own keys (defaults from the dataclass), horizon, dt, dtype and controller of
its SimConfig, and the keys of the scenario distribution (``tuning.sampling.DISTRIBUTION_TABLE``)."""

SWEEP_KEYS = SWEEP_TABLE.names


def sweep_config_from_table(table: dict, overrides: dict | None = None) -> SweepConfig:
    """SweepConfig from a ``[sweep]`` table (``SWEEP_TABLE``); ``overrides`` (e.g. from flags; None: not given)
    win. Missing keys keep SweepConfig's defaults; every error is a ValueError naming ``sweep.<key>``."""
    table = {**table, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    values = read(SWEEP_TABLE, table, "sweep")
    own = {f.name: values[f.name] for f in _SWEEP_OWN if f.name in values}
    sim = simulation_config({k: values[k] for k in _SWEEP_SIM_KEYS if k in values}, "sweep",
                            values.get("controller", SweepConfig().sim.controller))
    validate_config(sim)
    dist = distribution_from_values({k: v for k, v in values.items() if k in DISTRIBUTION_TABLE.names}, "sweep")
    return SweepConfig(**own, distribution=dist, sim=sim)


def summarise(column: Callable[[str], np.ndarray], config: SweepConfig) -> dict:
    """Violation rate with its exact bound, quantiles of every metric, failing and worst scenarios. ``column``
    gives one column (``index`` or a metric name) of all scenarios; columns are asked for one at a time, so that
    memory is a few columns whatever N."""
    index = column("index").astype(np.int64)
    n = index.size
    violated = column("violated").astype(bool)
    violating = index[violated].tolist()
    non_finite = index[~column("finite").astype(bool)].tolist()
    quantiles = {}
    for name in METRIC_NAMES:
        values = column(name).astype(float)
        values = values[np.isfinite(values)]
        quantiles[name] = {f"q{int(q * 100)}": (float(np.quantile(values, q)) if values.size else None)
                           for q in QUANTILES}
    margin = column("margin").astype(float)
    worst = index[np.argsort(np.where(np.isfinite(margin), margin, -np.inf), kind="stable")[:config.worst]].tolist()
    k = len(violating)
    return dict(n=n, violations=k, violation_rate=k / n if n else math.nan,
                violation_rate_upper=clopper_pearson_upper(k, n, config.confidence), confidence=config.confidence,
                violating_indices=violating, non_finite_indices=non_finite, worst_by_margin=worst,
                quantiles=quantiles)


def _dispatch(config: SweepConfig, gains: Gains, indices: range):
    """Sample the scenarios ``indices`` and start simulating them (JAX dispatches asynchronously: the work runs
    while the caller writes the previous chunk). The chunk is padded to the chunk size (repeating its last row)
    so that no chunk recompiles."""
    batch = sample_scenarios(config.distribution, config.seed, indices, gains)
    pad = config.chunk - len(indices)
    padded = jax.tree.map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]), batch) if pad else batch
    return indices, batch, simulate(gains, padded, config.sim, record=False).metrics


def _write_chunk(path: Path, pending, settings: str, writer: bool = True) -> int:
    """Wait for a dispatched chunk, write its rows atomically (on the writing process); returns its count.
    The metrics also go to a binary file beside the CSV, from which the summary reads one column at a time; the
    chunk's manifest (``chunk_manifest``, with the ``settings`` digest), written last, marks it complete."""
    indices, batch, metrics = pending
    metrics = jax.tree.map(lambda x: np.asarray(x)[:len(indices)], metrics)
    if writer:
        with atomic_open(path.with_suffix(".npz"), "wb") as fh:
            np.savez(fh, index=np.asarray(indices, dtype=np.int64), **metrics._asdict())
        write_atomic(path, _chunk_csv(indices, batch, metrics))
        write_atomic(path.with_suffix(".json"), json.dumps(chunk_manifest(path, indices, settings)))
    return len(indices)


def sweep_settings(config: SweepConfig, gains: Gains) -> str:
    """The digest of what a chunk's results depend on: the distribution, the seed, the simulation and the gains
    (``tuning.digests.settings_digest``)."""
    return settings_digest(config.distribution, config.seed, config.sim, gains)


def chunk_manifest(path: Path, indices: range, settings: str) -> dict:
    """What a resume verifies of the chunk whose CSV is ``path``: its first index, row count, the SHA-256 of its
    CSV and binary file, and the digest of the settings it was simulated under (``sweep_settings``)."""
    return {"first": indices.start, "rows": len(indices), "csv_sha256": file_sha256(path),
            "npz_sha256": file_sha256(path.with_suffix(".npz")), "settings": settings}


def chunk_damage(path: Path, indices: range, settings: str) -> str | None:
    """None if the chunk ``indices`` in ``path`` (CSV, binary file, manifest) is complete and intact; else what is
    wrong, in a few words ('missing' for a chunk never written). ``OtherSettings`` if it is intact but was
    simulated under other settings than ``settings`` (a resume never mixes two)."""
    manifest_path = path.with_suffix(".json")
    if not any(p.exists() for p in (path, path.with_suffix(".npz"), manifest_path)):
        return "missing"
    try:
        manifest = json.loads(manifest_path.read_text())
        if not isinstance(manifest, dict):
            raise ValueError
    except (OSError, ValueError):
        return f"{manifest_path.name} missing or unreadable"
    if manifest.get("first") != indices.start or manifest.get("rows") != len(indices):
        return f"{manifest_path.name} is for another chunk (first {manifest.get('first')}, rows {manifest.get('rows')})"
    for key, file in (("csv_sha256", path), ("npz_sha256", path.with_suffix(".npz"))):
        try:
            digest = file_sha256(file)
        except OSError:
            return f"{file.name} missing"
        if digest != manifest.get(key):
            return f"{file.name} differs from its checksum"
    if manifest.get("settings") != settings:
        raise OtherSettings(f"{path}: simulated under other settings than this sweep's (seed, distribution, "
                            f"simulation or gains differ); a resume never mixes two settings: start afresh with "
                            f"another --out")
    return None


def chunk_file(out_dir: Path, start: int) -> Path:
    """The CSV of the chunk whose first scenario is ``start`` (its binary twin and manifest: the same name, .npz
    and .json)."""
    return out_dir / "chunks" / f"chunk_{start:09d}.csv"


def chunk_files(out_dir: Path, config: SweepConfig) -> list[Path]:
    """Every chunk CSV of the sweep ``config`` in ``out_dir``, in index order."""
    return [chunk_file(out_dir, start) for start in range(0, config.n, config.chunk)]


def _chunks_to_do(config: SweepConfig, out_dir: Path, settings: str, progress: Progress) -> list[int]:
    """The first indices of the chunks still to simulate: missing or damaged (a line for each damaged one)."""
    todo = []
    for start in range(0, config.n, config.chunk):
        indices = range(start, min(start + config.chunk, config.n))
        damage = chunk_damage(chunk_file(out_dir, start), indices, settings)
        if damage is not None:
            todo.append(start)
        if damage not in (None, "missing"):
            progress(f"{chunk_file(out_dir, start)}: damaged ({damage}); simulating its {len(indices)} "
                     f"scenarios again")
    return todo


def metric_column(chunk_files: list[Path], name: str) -> np.ndarray:
    """One metric (or ``index``) of every scenario, in index order, from the chunks' binary files: memory is one
    column, 8 bytes per scenario, whatever else the sweep recorded."""
    parts = []
    for path in chunk_files:
        with np.load(path.with_suffix(".npz")) as data:
            parts.append(data[name])
    return np.concatenate(parts)


def sweep(config: SweepConfig, gains: Gains, out_dir: Path, progress: Progress = print) -> Optional[SweepSummary]:
    """Run (or resume) the sweep in ``out_dir`` with the controller ``config.sim.controller``; returns the
    summary. Chunk k + 1 is sampled and dispatched before chunk k is written, so that sampling and writing
    overlap the simulation. With several JAX processes (tuning.hosts) all of them compute and process 0 writes (and
    returns the summary; the others return None)."""
    writer = is_writer()
    chunks_dir = out_dir / "chunks"
    if writer:
        chunks_dir.mkdir(parents=True, exist_ok=True)
    starts = list(range(0, config.n, config.chunk))
    settings = sweep_settings(config, gains)
    todo_here = set(_chunks_to_do(config, out_dir, settings, progress)) if writer else set()
    missing = from_writer(np.array([s in todo_here for s in starts]))
    todo = [s for s, m in zip(starts, missing) if m]
    done = config.n - sum(len(range(s, min(s + config.chunk, config.n))) for s in todo)
    if len(todo) < len(starts):
        progress(f"resuming: {len(starts) - len(todo)} of {len(starts)} chunks already written")
    t0, simulated, pending = time.perf_counter(), 0, None
    for start in todo + [None]:
        nxt = None if start is None else _dispatch(config, gains, range(start, min(start + config.chunk, config.n)))
        if pending is not None:
            count = _write_chunk(chunk_file(out_dir, pending[0].start), pending, settings, writer)
            simulated, done = simulated + count, done + count
            progress("  " + progress_bar(done, config.n, time.perf_counter() - t0, counted=simulated))
        pending = nxt
    summary = _summarise_run(config, gains, out_dir, chunk_files(out_dir, config), progress) if writer else None
    worst = [int(k) for k in from_writer(np.array(((summary.worst_by_margin if summary else []) + [-1] * config.worst)
                                                  [:config.worst], dtype=np.int64)) if k >= 0]
    if worst:
        scenarios = sample_scenarios(config.distribution, config.seed, worst, gains)
        res = simulate(gains, scenarios, config.sim)           # every process takes part, process 0 writes
        if writer:
            try:
                _write_worst(config, gains, worst, scenarios, res, out_dir)
            except Exception as err:   # matplotlib on extreme values: the summary below is written regardless
                progress(failure_warning("the worst scenarios", err, "the summary"))
    confirmation = _confirm_violations(config, gains, summary.violating_indices if summary else [], progress)
    if summary is not None:
        if confirmation:
            summary = replace(summary, confirmation=confirmation)
        write_atomic(out_dir / "summary.json", json.dumps(summary.to_json(), indent=2))
        write_atomic(out_dir / "summary.md", sweep_report(summary))
        confirmed = (f", {len(confirmation['confirmed_indices'])} confirmed at dt = {confirmation['dt']:g} s (upper "
                     f"bound {confirmation['confirmed_rate_upper']:.3g})") if confirmation else ""
        progress(f"violations {summary.violations}/{summary.n} (upper bound "
                 f"{summary.violation_rate_upper:.3g} at {100 * config.confidence:.0f} %){confirmed}; wrote "
                 f"{out_dir}/summary.md, summary.json, results.csv" + (", results.parquet" if config.parquet else ""))
    return summary


def write_parquet(files: list[Path], path: Path, units: Mapping[str, str]) -> None:
    """results.parquet: the columns of the chunk files, one row group per chunk (memory bounded by a chunk, as
    ``concatenate_chunks``), ``index`` as int64, True/False columns as booleans, the others float64 (null where
    results.csv has an empty cell); each column's unit in its field metadata (``unit``). Written to a temporary
    file and renamed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    writer = None
    with atomic_open(path, "wb") as fh:
        for chunk in files:
            columns = read_columns([chunk])
            arrays = {name: pa.array(values.astype(np.int64) if name == "index" else values,
                                     from_pandas=values.dtype.kind == "f")
                      for name, values in columns.items()}
            if writer is None:
                schema = pa.schema([pa.field(name, a.type, metadata={"unit": units.get(name, "")})
                                    for name, a in arrays.items()])
                writer = pq.ParquetWriter(fh, schema)
            writer.write_table(pa.Table.from_arrays(list(arrays.values()), schema=schema))
        if writer is not None:
            writer.close()


def _summarise_run(config: SweepConfig, gains: Gains, out_dir: Path, files: list[Path],
                   progress: Progress) -> SweepSummary:
    """results.csv (the chunks in index order; with ``parquet``, results.parquet too), margins.png (their
    histogram) and the summary (written by the caller once it is complete)."""
    concatenate_chunks(files, out_dir / "results.csv")
    with open(out_dir / "results.csv", newline="") as fh:
        header = fh.readline().strip().split(",")
    units = column_units(header)
    write_atomic(out_dir / "results_units.json", json.dumps(units, indent=1))
    if config.parquet:
        write_parquet(files, out_dir / "results.parquet", units)
    summary = SweepSummary(**summarise(lambda name: metric_column(files, name), config),
                           controller=config.sim.controller, gains=gains_summary(gains),
                           simulation=describe(config.sim))
    try:
        save_figure(margin_histogram_figure(metric_column(files, "margin"), f"Envelope margins of {config.n} "
                                            f"scenarios (seed {config.seed}, controller {config.sim.controller})",
                                            summary.violation_rate_upper, config.confidence),
                    out_dir / "margins.png")
    except Exception as err:   # matplotlib on extreme values: the summary stands without its figure
        progress(failure_warning("the margin histogram", err, "the summary"))
    return summary


CONFIRM_MAX = 4096


def _confirm_violations(config: SweepConfig, gains: Gains, violating: list[int], progress: Progress) -> dict:
    """Re-simulate the violating scenarios (the first CONFIRM_MAX) with the sweep's integrator at dt /
    config.confirm (``finer``; nothing for an adaptive one): an explicit integrator can leave the envelope
    through instability at aggressive gains (K1 = gamma = 2 "violates" within
    0.01 s at dt 5e-4 and keeps the envelope at 1e-4), and such a violation is a numerical artefact, not a
    property of the controller. Returns which violations persist ("confirmed") and which do not ("numerical"),
    with the confirmed rate's exact bound; {} when there is nothing to confirm or confirm = 0."""
    padded = np.full(CONFIRM_MAX, -1, dtype=np.int64)
    padded[:min(len(violating), CONFIRM_MAX)] = violating[:CONFIRM_MAX]
    indices = [int(k) for k in from_writer(padded) if k >= 0]          # the same list on every process
    finer = config.sim.integrator.finer(config.confirm) if config.confirm else None
    if finer is None or not indices:
        return {}
    fine = replace(config.sim, integrator=finer)
    progress(f"confirming {len(indices)} violation(s) at dt = {fine.dt:g} s ...")
    m = simulate(gains, sample_scenarios(config.distribution, config.seed, indices, gains), fine, record=False).metrics
    still = np.asarray(m.violated)
    confirmed = [k for k, v in zip(indices, still) if v]
    unchecked = max(0, len(violating) - CONFIRM_MAX)        # counted as confirmed (conservative)
    k = len(confirmed) + unchecked
    return dict(dt=fine.dt, integrator=fine.integrator.name, checked=len(indices), confirmed_indices=confirmed,
                numerical_indices=[k_ for k_, v in zip(indices, still) if not v], unchecked=unchecked,
                confirmed_rate=k / config.n, confirmed_rate_upper=clopper_pearson_upper(k, config.n, config.confidence))


def _write_worst(config: SweepConfig, gains: Gains, worst: list[int], scenarios: Scenario, res: SimResult,
                 out_dir: Path) -> None:
    """``worst_<k>.toml`` and ``worst_<k>.png`` of the ``worst`` scenarios by margin (k = 1 the worst; their batch
    ``scenarios`` re-simulated with trajectories as ``res``; ``tuning.worst_cases``)."""
    for k, index in enumerate(worst, start=1):
        margin = float(np.asarray(res.metrics.margin)[k - 1])
        write_worst(out_dir, k, gains, scenarios, config.sim, res, k - 1,
                    f"Worst scenario {k} of elppc sweep by margin: scenario {index} of seed {config.seed} (margin "
                    f"{margin:.6g}, controller {config.sim.controller}).",
                    f"sweep scenario {index} (worst {k}): margin {margin:.4g}")
