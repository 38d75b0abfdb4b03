"""Several candidates (gains file x controller) swept over the same scenarios and compared pair by pair.

Each candidate is a full sweep in ``out_dir/<label>/`` (results.csv, summary, worst cases, its gains.toml), so
it resumes like a single sweep. Scenario k is the same for every candidate: sampling depends on the seed, the
distribution and alpha0 only, and the candidates must share alpha0 (checked). ``comparison.json`` and
``comparison.md`` give, for every pair (A, B), the paired differences A - B of each metric (mean with a 95 %
normal-approximation interval, median) and how many scenarios each wins; ``compare_<A>_vs_<B>.png`` plots them.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from elppc_jax import Gains
from .plots import paired_metrics_figure, save_figure

from .hosts import is_writer
from .outputs import failure_warning, write_atomic
from .statistics import median_interval
from .sweep import SweepConfig, chunk_files, metric_column, sweep
from .report import comparison_report
from .summaries import CandidatesSummary, SweepSummary
from .toml_dump import gains_toml

Progress = Callable[[str], None]

# metric -> True when larger is better
COMPARED_METRICS = {"ise": False, "iae": False, "fuel": False, "tv_total": False, "peak_u": False, "margin": True}
Z95 = 1.959963984540054


class Candidate(NamedTuple):
    """A labelled controller configuration: gains and the controller name (elppc_jax.CONTROLLERS)."""

    label: str
    gains: Gains
    controller: str = "paper"


def candidate_gains_toml(candidate: Candidate) -> str:
    """The ``gains.toml`` of a candidate's folder (what a resumed sweep of the candidates reads back)."""
    return gains_toml(candidate.gains, f"Gains of sweep candidate {candidate.label} (controller "
                                       f"{candidate.controller})")


def check_candidates(candidates: Sequence[Candidate]) -> None:
    """Distinct labels, and one alpha0 for all (so that every candidate sees the same scenarios)."""
    labels = [c.label for c in candidates]
    if len(set(labels)) != len(labels):
        raise ValueError(f"candidates: labels must be distinct, got {labels}")
    first = np.asarray(candidates[0].gains.alpha0, dtype=float)
    for c in candidates[1:]:
        if not np.array_equal(np.asarray(c.gains.alpha0, dtype=float), first):
            raise ValueError(f"gains.alpha0 of {c.label!r} = {np.asarray(c.gains.alpha0).tolist()} differs from "
                             f"{candidates[0].label!r} = {first.tolist()}: initial angles are drawn within alpha0, "
                             f"so compared gains must share it")


def paired_comparison(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict:
    """Paired differences A - B and win counts over the scenarios both have (by index); NaN metrics (a run
    that ended early) are left out of that metric and counted."""
    common, ia, ib = np.intersect1d(a["index"], b["index"], return_indices=True)
    metrics: dict[str, dict] = {}
    out = {"n": int(common.size), "metrics": metrics}
    for name, larger_is_better in COMPARED_METRICS.items():
        x, y = a[name][ia], b[name][ib]
        ok = np.isfinite(x) & np.isfinite(y)
        d = x[ok] - y[ok]
        better_a = (x[ok] > y[ok]) if larger_is_better else (x[ok] < y[ok])
        better_b = (y[ok] > x[ok]) if larger_is_better else (y[ok] < x[ok])
        se = float(np.std(d, ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.nan
        mean = float(np.mean(d)) if d.size else math.nan
        metrics[name] = dict(
            mean_difference=mean, ci95=[mean - Z95 * se, mean + Z95 * se], median_difference=float(np.median(d))
            if d.size else math.nan, median_ci95=list(median_interval(d)),
            wins_a=int(better_a.sum()), wins_b=int(better_b.sum()),
            ties=int(d.size - better_a.sum() - better_b.sum()), left_out=int((~ok).sum()),
            larger_is_better=larger_is_better)
    va, vb = a["violated"][ia].astype(bool), b["violated"][ib].astype(bool)
    out["violations"] = dict(a=int(va.sum()), b=int(vb.sum()), only_a=int((va & ~vb).sum()),
                             only_b=int((vb & ~va).sum()), both=int((va & vb).sum()))
    return out


def _columns(folder: Path, config: SweepConfig) -> dict[str, np.ndarray]:
    files = chunk_files(folder, config)
    return {name: metric_column(files, name) for name in ("index", "violated", *COMPARED_METRICS)}


def _finite_json(value):
    """NaN/inf -> None, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def sweep_candidates(config: SweepConfig, candidates: Sequence[Candidate], out_dir: Path,
                     progress: Progress = print) -> CandidatesSummary:
    """Sweep every candidate over the same scenarios (each in out_dir/<label>), then compare them pairwise
    (comparison.json, comparison.md and a figure per pair); returns their summaries and comparisons."""
    check_candidates(candidates)
    summaries: dict[str, Optional[SweepSummary]] = {}
    writer = is_writer()
    for c in candidates:
        folder = out_dir / c.label
        if writer:
            folder.mkdir(parents=True, exist_ok=True)
            write_atomic(folder / "gains.toml", candidate_gains_toml(c))
        progress(f"candidate {c.label} (controller {c.controller}):")
        summaries[c.label] = sweep(replace(config, sim=replace(config.sim, controller=c.controller)), c.gains,
                                   folder, progress)
    if not writer:          # the other processes of a multi-host run only compute
        return CandidatesSummary(summaries, {})
    columns = {c.label: _columns(out_dir / c.label, config) for c in candidates}
    pairs = {}
    for a, b in itertools.combinations([c.label for c in candidates], 2):
        pair = {"a": a, "b": b, **paired_comparison(columns[a], columns[b])}
        pairs[f"{a} vs {b}"] = pair
    write_atomic(out_dir / "comparison.json", json.dumps(_finite_json(pairs), indent=2))
    write_atomic(out_dir / "comparison.md", comparison_report(pairs))
    try:                  # figures last: a failure there must not lose the comparison
        for pair in pairs.values():
            a, b = pair["a"], pair["b"]
            save_figure(paired_metrics_figure(columns[a], columns[b], a, b), out_dir / f"compare_{a}_vs_{b}.png")
    except Exception as err:   # matplotlib on extreme values
        progress(failure_warning("the comparison figures", err, "comparison.md"))
    for key, pair in pairs.items():
        ise = pair["metrics"]["ise"]
        progress(f"{key}: ISE wins {ise['wins_a']}:{ise['wins_b']}, violations {pair['violations']['a']}:"
                 f"{pair['violations']['b']}")
    progress(f"wrote {out_dir}/comparison.md, comparison.json")
    return CandidatesSummary(summaries, pairs)
