"""A worst scenario as the user gets it back from ``elppc sweep`` and ``elppc falsify``: ``worst_<k>.toml``, a
config that ``elppc simulate --config worst_<k>.toml`` reruns exactly (the gains, the scenario and the
simulation spelled out), and ``worst_<k>.png``, its errors in their band and its commanded and applied torques
over the whole horizon, the fault onset and a stop (the envelope crossed, a divergence) marked."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import jax
import numpy as np

from elppc_jax import Gains, Scenario, SimConfig, SimResult

from .config import Experiment
from .outputs import write_atomic
from .plots import fault_zoom_figure, mark_violation, save_figure
from .toml_dump import dump_experiment


def write_worst(out_dir: Path, k: int, gains: Gains, scenarios: Scenario, sim: SimConfig, result: SimResult,
                index: int, header: str, title: str, band: Optional[np.ndarray] = None,
                band_label: str = r"envelope $\pm\alpha$") -> list[Path]:
    """``worst_<k>.toml`` and ``worst_<k>.png`` of scenario ``index`` of the batch ``scenarios`` (simulated as
    ``result`` under ``sim``, trajectories recorded); ``header``: the TOML's comment (what the scenario is, how it
    was found); ``band`` (T, n): the bound the figure draws around the errors (default the controller's alpha)."""
    scenario = jax.tree.map(lambda x: np.asarray(x)[index], scenarios)
    toml = write_atomic(out_dir / f"worst_{k}.toml",
                        dump_experiment(Experiment(gains, scenario, sim),
                                        f"{header}\nRerun: elppc simulate --config worst_{k}.toml"))
    tr, m = result.trajectory, result.metrics
    t = np.asarray(tr.t[index])
    fig = fault_zoom_figure(t, np.asarray(tr.pe[index]),
                            np.asarray(tr.alpha[index]) if band is None else np.asarray(band),
                            np.asarray(tr.u[index]), np.asarray(tr.u_actual[index]),
                            float(np.asarray(scenario.faults.onset)), (0.0, sim.horizon), title=title,
                            band_label=band_label)
    if bool(np.asarray(m.violated)[index]):
        mark_violation(fig, float(np.asarray(m.violation_time)[index]), not bool(np.asarray(m.finite)[index]))
    return [toml, save_figure(fig, out_dir / f"worst_{k}.png")]
