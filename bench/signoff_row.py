"""The table cells the tuning benches report for one ``elppc tune`` run, from its ``summary.json`` dict."""

from __future__ import annotations


def ise_cell(summary: dict) -> str:
    """The held-out ISE change of the mean with its 95 % interval, in %."""
    h = summary["heldout"]
    low, high = h["ise_change_ci"]
    return f"{100 * h['ise_change']:+.1f} % [{100 * low:+.1f}, {100 * high:+.1f}]"


def outcome_cells(summary: dict, failing: list[str]) -> list[str]:
    """fuel change, violations, requirements passed, the failing ones, validated, seconds."""
    h, total = summary["heldout"], len(summary["requirements"])
    return [f"{100 * h['fuel_change']:+.1f} %", str(h["violations"]), f"{total - len(failing)} / {total}",
            ", ".join(failing) or "-", str(summary["validated"]), f"{summary['seconds']:.0f}"]


def row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"
