"""A one-line text progress bar with throughput and ETA for long, chunked work (sweeps)."""

from __future__ import annotations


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
