"""The tuning problem the tuner benches share (bench/tuning.py, bench/loss_parts.py): the default tuner on a
short horizon, from the paper's gains, on a small training set and a held-out set. Import after jax is set up
(``setup_devices.parse_and_configure``)."""

from __future__ import annotations

from dataclasses import replace
from typing import Optional


def bench_problem(free: tuple[str, ...], horizon: float = 10.0, iterations: int = 30, n_random: int = 3,
                  n_heldout: int = 50, w_tv: Optional[float] = None):
    """(TuneRunConfig, training set, held-out set): the default ``TuneConfig`` with the horizon ``horizon`` s,
    the tuned fields ``free``, ``iterations`` and (given) the TV weight ``w_tv``; ``n_random`` random training
    scenarios besides the paper's cases, ``n_heldout`` held-out ones; Kvaerno5 checks 16 flagged + 8 sampled."""
    import elppc_jax as ej
    from tuning.parameters import ParameterSpec
    from tuning.tune_run import scenario_sets
    from tuning.tune_settings import TuneConfig, TuneRunConfig

    default = TuneConfig()
    objective = default.objective if w_tv is None else replace(default.objective, w_tv=w_tv)
    config = TuneConfig(sim=replace(default.sim, horizon=horizon), spec=ParameterSpec(free=free),
                        objective=objective, iterations=iterations)
    run = TuneRunConfig(tune=config, n_train_random=n_random, n_heldout=n_heldout, n_accurate=16,
                        n_accurate_sample=8)
    train, heldout = scenario_sets(run, ej.paper_gains())
    return run, train, heldout
