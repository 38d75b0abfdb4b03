"""Progress of long work: a one-line text progress bar with throughput and ETA for chunked work (sweeps), and
the time limit of adaptive solves (``elppc simulate --integrator kvaerno5 --time-limit``)."""

from __future__ import annotations

KVAERNO5_TIME_LIMIT_S = 1800.0
"""Default ``--time-limit`` (wall seconds of a Kvaerno5 solve, compilation not counted): stiff gains can stall
the adaptive solve (K1 = gamma = 2 on paper-c: t = 0.0095 s after 60 s of solving, docs/numerics.md)."""


class TimeLimitReached(Exception):
    """An adaptive solve stopped at its ``--time-limit``; the message says how far it got and what it wrote (the
    command line prints it as one ``error:`` line, exit status 2)."""


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 05 s`` or ``2 h 07 min``."""
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes, secs = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {secs:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


def progress_bar(done: int, total: int, elapsed: float, unit: str = "scenarios", width: int = 24,
                 counted: int | None = None) -> str:
    """``[#########...............]  3584/10000 (36 %)  61.2 scenarios/s  ETA 1 min 45 s``.

    The rate is ``counted`` (default ``done``: the items processed in this process, e.g. not those a resumed run
    found already done) over ``elapsed`` seconds; the ETA is the remaining items at that rate."""
    counted = done if counted is None else counted
    filled = int(width * done / total) if total else width
    rate = counted / elapsed if elapsed > 0 else float("nan")
    eta = duration((total - done) / rate) if rate and rate == rate and rate > 0 else "?"
    return (f"[{'#' * filled}{'.' * (width - filled)}]  {done}/{total} ({100 * done / max(total, 1):.0f} %)  "
            f"{rate:.1f} {unit}/s  ETA {eta}")
