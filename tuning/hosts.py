"""Several JAX processes (hosts) running one sweep together (``jax.distributed``).

Every process runs the same program: it samples the same scenarios (sampling is a pure function of the seed and
the index) and takes part in every simulation, whose batch axis is sharded over the devices of all processes.
Only process 0 writes files; the decisions that depend on files (which chunks a resumed run still needs, which
scenarios are the worst) are taken by process 0 and broadcast, so that all processes run the same computations
in the same order, as JAX's multi-process model requires. A single process is the special case where all of
this is a no-op.
"""

from __future__ import annotations

from typing import Optional

import jax
import numpy as np


def initialize(coordinator: Optional[str], num_processes: Optional[int], process_id: Optional[int]) -> None:
    """``jax.distributed.initialize`` with the given address, count and id (all None: auto-detected on SLURM,
    Open MPI or TPU pods). CPU processes exchange data through gloo. Call before any computation."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)


def is_writer() -> bool:
    """True on the process that writes the run's files (process 0)."""
    return jax.process_index() == 0


def from_writer(values: np.ndarray) -> np.ndarray:
    """Process 0's ``values`` on every process (same shape and dtype everywhere); the identity for one process."""
    if jax.process_count() == 1:
        return np.asarray(values)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(values)))
