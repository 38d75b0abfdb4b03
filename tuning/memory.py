"""The memory guard: an estimate of what a run will hold, checked against a limit before anything is allocated.

Estimates (bytes; each a deliberate upper estimate of the arrays the run keeps at once, not of XLA's scratch):

- recorded trajectories: samples x scenarios x the numbers of one ``Trajectory`` sample x dtype size, three
  times (the device's result, the host's copy, the figures' curves);
- a sweep chunk: chunk x (the numbers of one ``Scenario`` + the metrics) x 8 bytes, four times (sampling, the
  padded copy, the device's copy, the results);
- a tuning run: the residuals of the gradient (one loop state per output sample per training scenario, for each
  line-search candidate) plus the trajectories its validation keeps (initial and tuned, training and held-out).

The limit is half of this machine's physical memory unless ``--max-memory GB`` says otherwise (the explicit
override). A refusal is a ValueError: ``memory = <estimate> (<what>): allowed range is <= <limit> (...); <what to
change>``.
"""

from __future__ import annotations

import math
import os
from typing import Optional

import jax
import numpy as np

from elppc_jax import METRIC_NAMES, SimConfig, Trajectory, paper_case

GB = 1e9
TRAJECTORY_COPIES, CHUNK_COPIES = 3, 4
SWEEP_COLUMNS = 4            # columns of one summary held at once (index, violated, a metric, its sort order)
CHUNK_RECORD_BYTES = 1000    # the host's bookkeeping of one chunk (file names, manifest, flags)
LOOP_STATE_NUMBERS = 16      # p, p', w, z1, z2 (2 each), mu_hat (2), three cost integrals, slack: per scenario


def physical_memory() -> float:
    """Bytes of physical memory (inf where the system does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def limit(max_memory_gb: Optional[float]) -> tuple[float, str]:
    """The limit in bytes and how it was set."""
    if max_memory_gb is not None:
        if not 0 < max_memory_gb < math.inf:
            raise ValueError(f"--max-memory = {max_memory_gb:g}: allowed range is > 0 and finite (GB)")
        return max_memory_gb * GB, "--max-memory"
    return physical_memory() / 2, "half of this machine's memory; --max-memory GB raises it"


def _numbers(tree) -> int:
    return int(sum(np.size(leaf) for leaf in jax.tree.leaves(tree)))


def sample_numbers(n_joints: int = 2) -> int:
    """Numbers of one output sample of one scenario: t, and every other ``Trajectory`` field per joint (mu_hat
    holds 2 numbers, as many as the 2-link arm's joints)."""
    return 1 + (len(Trajectory._fields) - 1) * max(n_joints, 2)


def _samples(sim: SimConfig) -> float:
    return sim.horizon / sim.sample_interval + 1


def check(estimate: float, what: str, max_memory_gb: Optional[float], advice: str) -> None:
    """ValueError if ``estimate`` bytes exceed the limit."""
    allowed, source = limit(max_memory_gb)
    if estimate > allowed:
        raise ValueError(f"memory = {estimate / GB:.3g} GB (estimate: {what}): allowed range is <= "
                         f"{allowed / GB:.3g} GB ({source}); {advice}")


def check_simulation(sim: SimConfig, n_scenarios: int, max_memory_gb: Optional[float],
                     advice: str = "use a larger --sample-every or a shorter --horizon") -> None:
    """Recorded trajectories of ``n_scenarios`` scenarios under ``sim`` (elppc simulate, reproduce; a sweep's
    worst scenarios)."""
    samples = _samples(sim)
    size = np.dtype(sim.dtype).itemsize
    estimate = TRAJECTORY_COPIES * samples * n_scenarios * sample_numbers() * size
    check(estimate, f"{samples:.3g} samples x {n_scenarios} scenario(s) x {sample_numbers()} numbers x {size} "
                    f"bytes x {TRAJECTORY_COPIES} copies", max_memory_gb, advice)


def scenario_numbers() -> int:
    """Numbers of one sampled ``Scenario`` (its arrays on the host, before it is simulated)."""
    return _numbers(paper_case("paper-a"))


def check_sweep(n: int, chunk: int, max_memory_gb: Optional[float]) -> None:
    """One chunk of a sweep (metrics only; the chunk is padded to its size), and what the whole sweep holds on
    the host: ``SWEEP_COLUMNS`` columns of 8 bytes per scenario while it is summarised, and its chunks' lists."""
    per = scenario_numbers() + len(METRIC_NAMES)
    estimate = CHUNK_COPIES * chunk * per * 8
    check(estimate, f"chunk of {chunk} scenarios x {per} numbers x 8 bytes x {CHUNK_COPIES} copies", max_memory_gb,
          "use a smaller --chunk (results do not depend on it)")
    whole = float(n) * SWEEP_COLUMNS * 8 + float(n) / chunk * CHUNK_RECORD_BYTES
    check(whole, f"sweep.n = {n} scenarios x {SWEEP_COLUMNS} summary columns x 8 bytes + {float(n) / chunk:.3g} "
                 f"chunk records", max_memory_gb, "use a smaller sweep.n (--n), or several sweeps with other seeds")


def check_tune(run, max_memory_gb: Optional[float]) -> None:
    """A tuning run (``TuneRunConfig``): gradient residuals of the training set and the validation's trajectories;
    the drawn scenarios of every set on the host."""
    sim = run.tune.sim
    samples = _samples(sim)
    n_train = 3 + run.n_train_random
    candidates = 1 + len(run.tune.line_search)
    residuals = samples * n_train * LOOP_STATE_NUMBERS * 8 * candidates
    kept = samples * 2 * (n_train + run.n_heldout) * sample_numbers() * 8
    check(residuals + kept, f"{samples:.3g} samples x ({n_train} training scenarios x {LOOP_STATE_NUMBERS} numbers "
                            f"x {candidates} candidates + 2 x {n_train + run.n_heldout} recorded scenarios x "
                            f"{sample_numbers()} numbers) x 8 bytes", max_memory_gb,
          "use a shorter tune.horizon or fewer scenarios (n_heldout, n_train_random)")
    drawn = float(n_train) + run.n_heldout + run.n_trust_probe
    check(CHUNK_COPIES * drawn * scenario_numbers() * 8,
          f"{drawn:.3g} drawn scenarios (training, held-out, trust probe) x {scenario_numbers()} numbers x 8 bytes x "
          f"{CHUNK_COPIES} copies", max_memory_gb, "use fewer scenarios (n_train_random, n_heldout, n_trust_probe)")
