"""What each command's run returns, typed: ``run_tune`` a ``TuneSummary`` (summary.json), ``sweep`` a
``SweepSummary`` (summary.json), ``sweep_candidates`` a ``CandidatesSummary`` (comparison.json beside the
candidates' summaries), ``run_falsify`` a ``FalsifySummary`` (summary.json). The command line's warnings and exit
gates (``tuning.commands``) and Python callers read their fields; ``to_json`` is the file's object, key for key.
The nested statements (held-out changes, requirement rows, quantiles, confirmed points) stay JSON records: they are
written and read as such, and ``tuning.signoff`` / ``tuning.falsify_run`` document their keys."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Optional


@dataclass(frozen=True)
class TuneSummary:
    """A tuning run's verdict (summary.json). ``accurate_check``: 'validated', 'NOT validated' or 'not done:
    <why>'; ``heldout``: the held-out statement (n, seed, ise_change and fuel_change, relative, with their 95 %
    intervals ``*_ci``, violations and the violation rate's bound); ``requirements``: one row per requirement
    statement (``signoff.Row.as_dict``: name, pass, ci, ...); ``passed``: every requirement passes;
    ``validated``: the accurate integrator agrees with the fast one on the tuned gains; ``seconds``: the run's
    wall time."""

    status: str
    iterations: int
    accurate_check: str
    heldout: dict[str, Any]
    requirements: list[dict[str, Any]]
    passed: bool
    validated: bool
    seconds: float

    @property
    def failed_requirements(self) -> list[str]:
        """The names of the requirement statements that fail on the held-out set."""
        return [r["name"] for r in self.requirements if not r["pass"]]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SweepSummary:
    """A Monte Carlo sweep's summary (summary.json): ``violations`` of ``n`` scenarios with the rate's exact
    one-sided upper bound at ``confidence``, the scenario indices that violate, diverge and are worst by margin,
    every metric's quantiles (``quantiles[metric]["q50"]``, None where no value is finite), what was swept
    (controller, gains, simulation in words) and, when the violations were re-simulated at a finer step,
    ``confirmation`` (``sweep._confirm_violations``)."""

    n: int
    violations: int
    violation_rate: float
    violation_rate_upper: float
    confidence: float
    violating_indices: list[int]
    non_finite_indices: list[int]
    worst_by_margin: list[int]
    quantiles: dict[str, dict[str, Optional[float]]]
    controller: str
    gains: str
    simulation: str
    confirmation: Optional[dict[str, Any]] = None

    @property
    def numerical(self) -> int:
        """Violations that the finer step does not confirm (artefacts of the step)."""
        return len((self.confirmation or {}).get("numerical_indices", []))

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        if self.confirmation is None:
            del out["confirmation"]
        return out


@dataclass(frozen=True)
class CandidatesSummary:
    """A sweep of several candidates over the same scenarios: each one's summary (None on the processes of a
    multi-host run that do not write) and the pairwise comparisons ``"A vs B"`` (comparison.json;
    ``compare.paired_comparison``)."""

    summaries: dict[str, Optional[SweepSummary]]
    pairs: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class FalsifySummary:
    """A worst-case search's results (summary.json): the worst value of its starts, of the search, and after the
    onset grid (``worst``); the random sample of the same budget (None when not compared); the confirmed worst
    points (``falsify_run._worst_points``: u, fast, accurate, verdict, ...) and how many Kvaerno5 confirms as
    violations."""

    objective: str
    envelope: str
    label: str
    start_worst: float
    search_worst: float
    worst: float
    random: Optional[dict[str, Any]]
    points: list[dict[str, Any]]
    violations: int

    def with_verdict(self, verdict: str) -> list[int]:
        """The ranks k (1 = the worst) of the points with this verdict."""
        return [k for k, p in enumerate(self.points, start=1) if p["verdict"] == verdict]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class SimulationSummary:
    """The verdicts of ``elppc simulate`` and ``elppc reproduce`` (summary.json; the full metrics are in
    metrics.json): per scenario whether it stayed finite and inside the envelope (margin, first violation time,
    settling time to 0.05 rad), the trust flags its integrator raised (``diagnostics.trust_flags``; empty: the
    result is trusted) and the step-halving check's verdict where one ran (None otherwise); the run's warnings
    (trust, step halving, outputs that failed; the input warnings the command line adds are not among them);
    for reproduce, ``claims``: each of the paper's claims checked (claim, case, condition, value, met)."""

    scenarios: dict[str, dict[str, Any]]
    warnings: list[str]
    claims: Optional[list[dict[str, Any]]] = None

    @property
    def claims_met(self) -> bool:
        """Every checked claim of the paper holds (True without claims)."""
        return all(c["met"] for c in self.claims or ())

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        if self.claims is None:
            del out["claims"]
        else:
            out["claims_met"] = self.claims_met
        return out


@dataclass(frozen=True)
class FrontSummary:
    """The trade-off front (front.json; front.csv holds the same rows): per budget, in the order tuned, its
    ``TuneSummary`` fields that the front reports (``front.FRONT_COLUMNS``), one dict each."""

    points: list[dict[str, Any]]

    @property
    def validated(self) -> int:
        """How many points the accurate integrator validated."""
        return sum(bool(p["validated"]) for p in self.points)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)
