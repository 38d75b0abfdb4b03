"""The set of PNG figures written for one simulated scenario (file names and titles; drawing is in
``tuning.plots``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from . import plots

ZOOM_BEFORE, ZOOM_AFTER = 0.5, 2.0   # the fault-onset zoom shows [t_f - 0.5, t_f + 2] (the paper's [9.5, 12])


def write_case_figures(arrays: Mapping[str, np.ndarray], out_dir: Path, label: str, onset: float = math.inf,
                       metrics: Mapping[str, Any] | None = None) -> list[Path]:
    """angles, errors, velocities, torques, adaptive (and fault_zoom when the onset is inside the run) PNGs;
    with ``metrics`` (see ``tuning.outputs.metrics_row``) a run that stopped early is marked on every figure."""
    t = arrays["t"]
    figures = {
        "angles": plots.angles_figure(t, arrays["p"], arrays["pd"], arrays["alpha"], onset,
                                      f"{label}: joint angles and the envelope"),
        "errors": plots.errors_figure(t, arrays["pe"], arrays["alpha"], onset,
                                      f"{label}: tracking errors against the envelope"),
        "velocities": plots.velocities_figure(t, arrays["pdot"], onset, f"{label}: joint velocities"),
        "torques": plots.torques_figure(t, arrays["u"], arrays["u_actual"], onset,
                                        f"{label}: commanded and actual torques"),
        "adaptive": plots.adaptive_figure(t, arrays["mu_hat"], onset,
                                          f"{label}: adaptive parameters (29)"),
    }
    if math.isfinite(onset) and t[0] < onset < t[-1]:
        window = (onset - ZOOM_BEFORE, min(onset + ZOOM_AFTER, float(t[-1])))
        figures["fault_zoom"] = plots.fault_zoom_figure(
            t, arrays["pe"], arrays["alpha"], arrays["u"], arrays["u_actual"], onset, window,
            f"{label}: zoom on the fault onset t = {onset:g} s")
    if metrics is not None and metrics["violation_time"] is not None:
        for fig in figures.values():
            plots.mark_violation(fig, metrics["violation_time"], diverged=not metrics["finite"])
    return [plots.save_figure(fig, out_dir / f"{name}.png") for name, fig in figures.items()]
