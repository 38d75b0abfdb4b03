"""A stand-in for a kill in the middle of a run: a progress callback that raises at a given line."""

from __future__ import annotations

from typing import Callable


class Killed(Exception):
    """Raised by ``kill_at``'s callback: the run stops there as if killed."""


def kill_at(prefix: str) -> Callable[[str], None]:
    """A progress callback that raises ``Killed`` at the first line starting with ``prefix``."""
    def progress(line: str) -> None:
        if line.startswith(prefix):
            raise Killed(line)
    return progress
