"""Several JAX processes (hosts) running one sweep together (``jax.distributed``).

Every process runs the same program: it samples the same scenarios (sampling is a pure function of the seed and
the index) and takes part in every simulation, whose batch axis is sharded over the devices of all processes.
Only process 0 writes files; the decisions that depend on files (which chunks a resumed run still needs, which
scenarios are the worst) are taken by process 0 and broadcast, so that all processes run the same computations
in the same order, as JAX's multi-process model requires. A single process is the special case where all of
this is a no-op.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Callable, Optional

import jax
import numpy as np


def _address(coordinator: str) -> tuple[str, int]:
    """(host, port) of ``--coordinator HOST:PORT``; ValueError naming the flag."""
    host, sep, port = coordinator.rpartition(":")
    host = host.strip("[]")                          # [::1]:1234
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--coordinator = {coordinator[:100]!r}: expected HOST:PORT with a port in 1..65535")
    try:
        socket.getaddrinfo(host, int(port))
    except (socket.gaierror, UnicodeError) as err:
        raise ValueError(f"--coordinator = {coordinator[:100]!r}: cannot resolve the host {host[:60]!r} "
                         f"({getattr(err, 'strerror', None) or err})") from None
    return host, int(port)


def _wait_for(host: str, port: int, timeout: float, progress: Callable[[str], None]) -> None:
    """Until ``timeout`` seconds: connect to the coordinator (it may start after this process); ValueError naming
    --coordinator and the time waited if it never answers."""
    progress(f"waiting for the coordinator at {host}:{port} (up to {timeout:g} s) ...")
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=min(5.0, timeout)):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise ValueError(f"--coordinator = {host}:{port}: no answer within --coordinator-timeout = "
                                 f"{timeout:g} s ({err.strerror or err}); start process 0 first, or check the "
                                 f"address and the network") from None
            time.sleep(0.5)


def check_distributed(coordinator: Optional[str], num_processes: Optional[int], process_id: Optional[int],
                      timeout: float) -> None:
    """The flags of a multi-process run, each named in its CLI spelling: all three or none of --coordinator,
    --num-processes and --process-id; N >= 1; 0 <= K < N; a timeout > 0 seconds."""
    given = {"--coordinator": coordinator, "--num-processes": num_processes, "--process-id": process_id}
    if coordinator is not None and None in given.values():
        missing = [k for k, v in given.items() if v is None]
        raise ValueError(f"--coordinator needs {' and '.join(missing)}")
    if coordinator is None and (num_processes is not None or process_id is not None):
        raise ValueError("--num-processes and --process-id need --coordinator HOST:PORT")
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes = {num_processes}: allowed range is an integer >= 1")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id = {process_id}: allowed range is 0..{num_processes - 1} (--num-processes "
                         f"= {num_processes})")
    if not (timeout > 0 and math.isfinite(timeout)):
        raise ValueError(f"--coordinator-timeout = {timeout:g}: allowed range is > 0 seconds (finite)")


def initialize(coordinator: Optional[str], num_processes: Optional[int], process_id: Optional[int],
               timeout: float = 300.0, progress: Callable[[str], None] = lambda _: None) -> None:
    """``jax.distributed.initialize`` with the given address, count and id (all None: auto-detected on SLURM,
    Open MPI or TPU pods), after ``check_distributed``; a process other than 0 first waits up to ``timeout``
    seconds for the coordinator to answer (a ValueError naming --coordinator if it does not, instead of XLA's
    abort). CPU processes exchange data through gloo. Call before any computation."""
    check_distributed(coordinator, num_processes, process_id, timeout)
    if coordinator is not None:
        host, port = _address(coordinator)
        if process_id != 0:
            _wait_for(host, port, timeout, progress)
        else:
            progress(f"coordinating {num_processes} processes at {host}:{port}: waiting up to {timeout:g} s for "
                     f"the others to connect (if they do not, XLA ends this process with exit 134)")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id,
                               initialization_timeout=max(1, int(math.ceil(timeout))))


def is_writer() -> bool:
    """True on the process that writes the run's files (process 0)."""
    return jax.process_index() == 0


def from_writer(values: np.ndarray) -> np.ndarray:
    """Process 0's ``values`` on every process (same shape and dtype everywhere); the identity for one process."""
    if jax.process_count() == 1:
        return np.asarray(values)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(values)))
