"""Field checks of the tuning configs: each failure is a ValueError naming the field, its value and the range."""

from __future__ import annotations

from typing import Any, Callable, Iterable


def require(obj: Any, prefix: str, names: Iterable[str], ok: Callable[[Any], bool], allowed: str) -> None:
    """Raise ValueError for the first field of ``obj`` among ``names`` for which ``ok(value)`` is false."""
    for name in names:
        value = getattr(obj, name)
        if not ok(value):
            raise ValueError(f"{prefix}.{name} = {value!r}: allowed range is {allowed}")


def is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0
