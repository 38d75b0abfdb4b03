"""The sign-off of tuned gains: every requirement and cost term, paired against the initial gains on the same
held-out scenarios, with a 95 % interval, and the violation rate's exact bound.

A relative statement (``Constraint.relative``) is the change statement(tuned) / statement(initial) - 1 (-0.3 is
30 % lower); it passes when the whole interval lies at or below ``bound - 1`` (1.0, "no worse", needs the
interval at or below 0). An absolute statement is statement(tuned) itself and passes when its interval lies at or
below the bound. Intervals are percentile intervals of a paired bootstrap: the same resampled scenario indices for
the initial and the tuned gains and for every row, seeded, so a sign-off is reproducible. Statements over a
held-out set are exact (``requirements.exact_statement``).
"""

from __future__ import annotations

import math
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from .requirements import UNITS, Constraint, exact_statement, floor
from .statistics import clopper_pearson_upper

RESAMPLES = 2000
CONFIDENCE = 0.95


class Row(NamedTuple):
    """One line of the sign-off table."""

    name: str            # "settling q90"
    statement: str       # "q90 relative to the initial gains <= 1" or "q99 <= 250 N m"
    initial: float       # the statement at the initial gains
    tuned: float         # at the tuned gains
    value: float         # relative: the change tuned / initial - 1; absolute: tuned
    ci: tuple[float, float]
    passed: bool

    def as_dict(self) -> dict:
        return dict(name=self.name, statement=self.statement, initial=self.initial, tuned=self.tuned,
                    value=self.value, ci=list(self.ci), **{"pass": self.passed})


def resample_indices(n: int, seed: int, resamples: int = RESAMPLES) -> np.ndarray:
    """(resamples, n) scenario indices drawn with replacement, seeded."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def _interval(samples: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    finite = np.where(np.isnan(samples), np.inf, samples)
    tail = (1 - confidence) / 2
    low, high = np.quantile(finite, [tail, 1 - tail], method="inverted_cdf")
    return float(low), float(high)


def relative_change(initial: np.ndarray, tuned: np.ndarray, statement: str, index: np.ndarray,
                    floor: float = 1e-12) -> tuple[float, float, float, tuple[float, float]]:
    """(statement at initial, at tuned, change tuned / initial - 1, its paired-bootstrap interval)."""
    def change(a, b):
        with np.errstate(invalid="ignore", divide="ignore"):
            return b / np.maximum(a, floor) - 1

    s0, s1 = float(exact_statement(initial, statement)), float(exact_statement(tuned, statement))
    boot = change(exact_statement(initial[index], statement), exact_statement(tuned[index], statement))
    return s0, s1, float(change(s0, s1)), _interval(boot)


def requirement_rows(initial: Mapping[str, np.ndarray], tuned: Mapping[str, np.ndarray],
                     rows: Sequence[Constraint], index: np.ndarray) -> list[Row]:
    """One ``Row`` per constraint from the exact per-scenario metrics of both gains on the same scenarios."""
    out = []
    for c in rows:
        a, b = np.asarray(initial[c.metric], float), np.asarray(tuned[c.metric], float)
        s0, s1, change, ci = relative_change(a, b, c.statement, index, floor(c.metric))
        if c.relative:
            text = f"{c.statement} <= {c.bound:g} x initial"
            out.append(Row(c.name, text, s0, s1, change, ci, bool(ci[1] <= c.bound - 1)))
        else:
            unit = UNITS[c.metric]
            ci_abs = _interval(exact_statement(b[index], c.statement))
            text = f"{c.statement} <= {c.bound:g}{' ' + unit if unit else ''}"
            out.append(Row(c.name, text, s0, s1, s1, ci_abs, bool(ci_abs[1] <= c.bound)))
    return out


def cost_change(initial: np.ndarray, tuned: np.ndarray, index: np.ndarray) -> dict:
    """The relative change of a cost term's mean (ISE, fuel) with its paired-bootstrap interval."""
    s0, s1, change, ci = relative_change(np.asarray(initial, float), np.asarray(tuned, float), "mean", index)
    return dict(initial=s0, tuned=s1, change=change, ci=list(ci))


def violation_statement(violations: int, n: int) -> dict:
    """The violation count and the exact (Clopper-Pearson) one-sided 95 % upper bound on the rate."""
    return dict(violations=int(violations), n=int(n), bound=clopper_pearson_upper(int(violations), int(n)))


def format_value(value: float, relative: bool) -> str:
    if not math.isfinite(value):
        return str(value)
    return f"{100 * value:+.1f} %" if relative else f"{value:.4g}"


def markdown_table(rows: Sequence[Row], constraints: Sequence[Constraint]) -> list[str]:
    """The sign-off table: requirement, statement, initial, tuned, change or value with its interval, pass."""
    lines = ["| requirement | statement | initial | tuned | change / value (95 % interval) | pass |",
             "|---|---|---|---|---|---|"]
    for row, c in zip(rows, constraints):
        ci = ", ".join(format_value(v, c.relative) for v in row.ci)
        lines.append(f"| {row.name} | {row.statement} | {row.initial:.4g} | {row.tuned:.4g} | "
                     f"{format_value(row.value, c.relative)} [{ci}] | {'yes' if row.passed else '**no**'} |")
    return lines
