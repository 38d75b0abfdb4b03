"""``report.md`` of ``elppc reproduce``: the metrics of the paper's three cases beside the paper's claims."""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from elppc_jax import Gains, SimConfig

ABOUT = 1.1   # "about X s" is read as "at most 1.1 X s"


class Claim(NamedTuple):
    """A claim of section IV checked on one case: ``metric`` must be <= ``limit`` (or > ``limit`` if ``above``)."""

    text: str
    case: str
    metric: str
    limit: float
    above: bool = False

    def met(self, value: float | None) -> bool:
        if value is None:
            return False
        return value > self.limit if self.above else value <= self.limit

    def condition(self) -> str:
        return f"{self.metric} {'>' if self.above else '<='} {self.limit:g}"


PAPER_CLAIMS = (
    Claim("joints settle within about 5 s", "paper-a", "settling_time_005", 5 * ABOUT),
    Claim("joints settle within about 5 s (before the faults)", "paper-b", "settling_pre_fault_005", 5 * ABOUT),
    Claim("the error stays inside the envelope", "paper-a", "margin", 0.0, above=True),
    Claim("after the faults at 10 s the error stays inside the envelope", "paper-b", "margin", 0.0, above=True),
    Claim("after the faults at 10 s the error stays inside the envelope", "paper-c", "margin", 0.0, above=True),
    Claim("the error recovers within about 1 s of the faults", "paper-b", "recovery_time_005", 1 * ABOUT),
    Claim("the error recovers within about 1 s of the faults", "paper-c", "recovery_time_005", 1 * ABOUT),
    Claim("tracking is achieved within about 7 s (and kept through the faults)", "paper-c", "settling_time_005",
          7 * ABOUT),
)

METRIC_ROWS = (
    ("settling_time_005", "settling time to 0.05 rad [s]"),
    ("settling_time_002", "settling time to 0.02 rad [s]"),
    ("settling_pre_fault_005", "settling to 0.05 rad before the faults [s]"),
    ("recovery_time_005", "recovery to 0.05 rad after the faults [s]"),
    ("peak_error_fault_window", "peak max_i |p_e,i| on [t_f, t_f + 1], output samples [rad]"),
    ("margin", "envelope margin min (1 - |p_e|/alpha)"),
    ("violation_time", "first envelope violation [s]"),
    ("ise", "ISE, int ||p_e||^2 dt [rad^2 s]"),
    ("iae", "IAE, int sum |p_e,i| dt [rad s]"),
    ("fuel", "fuel, int ||u||^2 dt [N^2 m^2 s]"),
    ("peak_u", "peak |u| [N m]"),
    ("tv_fault_window", "total variation of u on [t_f, t_f + 1] [N m]"),
    ("tv_after_window", "total variation of u on [t_f + 1, T] [N m]"),
    ("tv_total", "total variation of u on [0, T] [N m]"),
    ("x2_sign_change_fraction", "trust: fraction of steps where x2 chatters across 0 (0 = RK4 trusted)"),
    ("fuel_quadrature_gap", "trust: |RK4 fuel - Simpson on the nodes| / fuel (<= 1e-4: RK4 trusted)"),
    ("finite", "all states finite"),
)

NEVER = {"violation_time": "never", "settling_time_005": "not settled", "settling_time_002": "not settled",
         "settling_pre_fault_005": "not settled", "recovery_time_005": "not recovered"}


FAULT_METRICS = ("recovery_time_005", "peak_error_fault_window", "tv_fault_window", "tv_after_window")


def format_value(metric: str, value: Any, row: Mapping[str, Any] | None = None) -> str:
    """A table cell; fault metrics of a case without faults are "n/a (no faults)"."""
    if row is not None and metric in FAULT_METRICS and row.get("fault_onset", 0.0) is None:
        return "n/a (no faults)"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if value is None:
        return NEVER.get(metric, "n/a")
    return f"{value:.4g}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table; a "|" inside a cell is escaped."""
    line = lambda cells: "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"  # noqa: E731
    return [line(header), "|" + "|".join("---" for _ in header) + "|"] + [line(row) for row in rows]


def claims_table(rows: Mapping[str, Mapping[str, Any]]) -> list[str]:
    body = []
    for claim in PAPER_CLAIMS:
        if claim.case in rows:
            value = rows[claim.case][claim.metric]
            body.append((claim.text, claim.case, f"`{claim.condition()}`", format_value(claim.metric, value),
                         "met" if claim.met(value) else "**not met**"))
    return _table(("paper's claim", "case", "checked as", "value", "verdict"), body)


def metrics_table(rows: Mapping[str, Mapping[str, Any]]) -> list[str]:
    cases = list(rows)
    body = [(label, *(format_value(metric, rows[c].get(metric), rows[c]) for c in cases))
            for metric, label in METRIC_ROWS]
    return _table(("metric", *cases), body)


def gains_summary(gains: Gains, names: Sequence[str] = ("K1", "K2", "gamma", "sigma0", "alpha0", "alpha_inf")) -> str:
    """``K1 = 0.1, K2 = [100, 50], ...``: per joint, in joint order (one number where every joint has the same
    value)."""
    parts = []
    for name in names:
        values = np.ravel(np.asarray(getattr(gains, name), dtype=np.float64))
        same = bool(np.all(values == values[0]))
        shown = f"{values[0]:g}" if same else "[" + ", ".join(f"{v:g}" for v in values) + "]"
        parts.append(f"{name} = {shown}")
    return ", ".join(parts)


def how_computed(sim: SimConfig, gains: Gains, elapsed: float) -> str:
    i = sim.integrator
    integrator = i.describe()
    return (f"Computed by `elppc reproduce` in one batched simulation of the three cases: {integrator}, "
            f"{sim.dtype}, {sim.time_model} time model, horizon {sim.horizon:g} s, gains {gains_summary(gains)}; "
            f"{elapsed:.1f} s "
            f"wall time including compilation. Errors are measured at every integration node (not only on the "
            f"{sim.sample_interval:g} s output grid). A settling time is the last time max_i |p_e,i| "
            f"exceeded the tolerance; the recovery time is the last such time after the onset t_f minus t_f "
            f"(0 when the error never exceeded 0.05 rad after the faults). \"About X s\" is read as at most "
            f"{ABOUT:g} X s.")


COMPARISON_ROWS = ("margin", "violation_time", "settling_time_005", "ise", "fuel", "peak_u", "tv_total")
CONTROLLER_TITLES = {"paper": "paper (adaptive BLF)", "log-ppc": "log-PPC (Bechlioulis-Rovithakis)",
                     "pd": "PD + gravity"}


def comparison_section(comparison: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[str]:
    """Per case, a table of the key metrics of every controller, and links to the comparison figures."""
    labels = dict(METRIC_ROWS)
    lines = ["## Controller comparison (same cases, same gains K1, K2, same envelope)", "",
             "The log-transformation prescribed-performance controller of Bechlioulis and Rovithakis (2008) "
             "(`elppc_jax/log_ppc.py`) and PD with gravity compensation, u = G(p) - K2 (p_e' + K1 p_e) "
             "(`elppc_jax/pd_gravity.py`), run in the same harness as the paper's controller.", ""]
    for case in next(iter(comparison.values())):
        body = [(labels[m], *(format_value(m, comparison[c][case].get(m), comparison[c][case]) for c in comparison))
                for m in COMPARISON_ROWS]
        lines += [f"### {case}", "", *_table(("metric", *(CONTROLLER_TITLES.get(c, c) for c in comparison)), body),
                  "", f"Figures: [errors](comparison/{case}_errors.png), [torques](comparison/{case}_torques.png)",
                  ""]
    return lines


def render_report(rows: Mapping[str, Mapping[str, Any]], sim: SimConfig, gains: Gains, elapsed: float,
                  figures: Mapping[str, Sequence[str]], warnings: Sequence[str] = (),
                  comparison: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None) -> str:
    """The markdown text of report.md; ``figures`` maps a case to its figure paths relative to the report;
    ``comparison`` (controller -> case -> metrics) adds the controller comparison."""
    lines = ["# Reproduction of the paper's simulations (section IV)", "", how_computed(sim, gains, elapsed), "",
             "## The paper's claims", "", *claims_table(rows), "", "## Metrics per case", "", *metrics_table(rows)]
    if warnings:
        lines += ["", "## Warnings", "", *(f"- {w}" for w in warnings)]
    lines += ["", "## Figures", ""]
    for case, paths in figures.items():
        lines.append(f"- {case}: " + ", ".join(f"[{p.rsplit('/', 1)[-1].removesuffix('.png')}]({p})"
                                               for p in paths))
    if comparison:
        lines += ["", *comparison_section(comparison)]
    return "\n".join(lines) + "\n"
