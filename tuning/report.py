"""The Markdown every command writes, rendered in one place from the results the computing modules return:
``report.md`` of ``elppc simulate`` / ``reproduce`` (the paper's claims and metrics per case, ``render_report``),
of ``elppc tune`` (``tune_report``: gains, scenario sets, sign-off, robust tuning) and of ``elppc falsify``
(``falsify_report``); ``summary.md`` of ``elppc sweep`` (``sweep_report``) and ``comparison.md`` of a sweep of
several candidates (``comparison_report``). Also the one-line descriptions the progress output shares with them
(``describe``, ``gains_summary``)."""

from __future__ import annotations

import math
import re
from typing import Any, Mapping, NamedTuple, Optional, Sequence

import numpy as np

from elppc_jax import Gains, SimConfig
from .falsify import REQUIREMENT_OBJECTIVES, FalsifyConfig, FalsifyResult, screen_size
from .falsify_config import FalsifyRunConfig
from .progress import duration
from .requirements import UNITS
from .statistics import clopper_pearson_upper
from .summaries import SweepSummary
from .tune import TuneResult
from .tune_settings import TuneRunConfig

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


def claim_rows(rows: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The paper's claims checked on the cases of ``rows`` that have them: claim, case, condition, value (None:
    never reached), met (summary.json of ``elppc reproduce``)."""
    return [dict(claim=c.text, case=c.case, condition=c.condition(), value=rows[c.case][c.metric],
                 met=c.met(rows[c.case][c.metric])) for c in PAPER_CLAIMS if c.case in rows]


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


def describe(sim: SimConfig) -> str:
    """One line of settings for the progress output."""
    i = sim.integrator
    return f"{i.name}, {i.step_text}, horizon {sim.horizon:g} s, {sim.dtype}, {sim.time_model} time model"


# ---------------------------------------------------------------------- elppc tune: report.md


def phases(history: list[dict]) -> str:
    """'N Adam + M L-BFGS' (the optimiser's phases, ``tuning.tune.step``) from the history rows."""
    lbfgs = sum(row.get("phase") == "bfgs" for row in history)
    return f"{len(history) - lbfgs} Adam + {lbfgs} L-BFGS"


def refused_steps(history: list[dict]) -> str:
    """One sentence: how many iterations had refused trial steps, and why (the reasons by count)."""
    refused = [row for row in history if row.get("rejected")]
    reasons: dict[str, int] = {}
    for row in refused:
        for reason in filter(None, str(row.get("reasons", "")).split("; ")):
            kind = re.sub(r"\[[^]]*\]|[-+]?\d[\d.e+-]*", "N", reason)
            reasons[kind] = reasons.get(kind, 0) + 1
    why = "; ".join(f"{kind}: {count}" for kind, count in sorted(reasons.items(), key=lambda kv: -kv[1]))
    return (f"Refused trial steps: in {len(refused)} of {len(history)} iterations"
            + (f" (why, by iterations: {why})." if why else "."))


def violation_bound(k: int, n: int) -> str:
    """The held-out violation count as a rate bound: with 0 of 200 the requirement can still fail on up to 1.5 %
    of the distribution (exact one-sided 95 % Clopper-Pearson bound, as in the sweeps)."""
    return f"violation rate <= {clopper_pearson_upper(k, n):.2g} at 95 % confidence"


def accurate_sentence(run: TuneRunConfig, check: dict) -> str:
    """The report's paragraph on the accurate-integrator check (what was checked, the changes, the verdict)."""
    if "not_done" in check:
        return (f"Accurate-integrator check (Kvaerno5) of the tuned gains on the held-out set: **not done**, "
                f"{check['not_done']}; the result is therefore **not validated**.")
    return ("Accurate-integrator check (Kvaerno5) of the tuned gains on the held-out set: "
            f"{check['checked']} of the {check.get('untrusted', 0)} scenarios on which {run.tune.sim.integrator.name} "
            f"is not trusted (x2 chatters, or fuel quadrature gap > {run.tune.sim.integrator.gap_threshold:g}) and a "
            f"random sample of {check['sampled']} of the others, standing for the rest. Estimated relative change "
            f"of the set's mean ISE {check['change_ise']:+.2e}, mean fuel {check['change_fuel']:+.2e}, hard margin "
            f"{check['change_margin']:.2e}; largest change of ISE + fuel on one scenario "
            f"{check['max_change_scenario']:.2e} (held-out scenario {check.get('worst_scenario', '-')}): "
            + ("**validated**" if check["validated"] else
               f"**NOT validated** (tolerance {run.validation_tolerance:g}): the fast path may be exploiting "
               f"discretisation artefacts; do not use these gains without checking them"))


def _signoff_lines(run: TuneRunConfig, statement: dict) -> list[str]:
    h = statement["heldout"]
    ci = lambda pair: f"[{100 * pair[0]:+.1f}, {100 * pair[1]:+.1f}] %"  # noqa: E731
    return ["", "## Sign-off (held-out set, paired against the initial gains)", "",
            f"{h['n']} held-out scenarios (seed {h['seed']}), never seen by the optimiser, each simulated under "
            f"both gains. Mean ISE {100 * h['ise_change']:+.1f} % {ci(h['ise_change_ci'])}, mean fuel "
            f"{100 * h['fuel_change']:+.1f} % {ci(h['fuel_change_ci'])}; {h['violations']} violations (rate <= "
            f"{h['violation_bound']:.2g} at 95 % confidence, exact). Intervals: 95 %, paired bootstrap of the "
            f"scenarios. A relative requirement passes when its whole interval lies at or below its bound's change "
            f"(\"no worse\": at or below 0), an absolute one when the interval of the tuned statement lies at or "
            f"below the limit. Times are censored at the horizon.", "", *statement["table"], "",
            "**Every requirement passes.**" if statement["passed"] else
            "**Not every requirement passes**: do not sign these gains off for the requirements that fail."]


def _adversarial_lines(run: TuneRunConfig, adversarial: dict) -> list[str]:
    """The robust-tuning section of the report: per round the worst value (the requirement margin, or the
    requirement metric searched) the search found against the gains it started from, and the final search
    against the tuned gains with Kvaerno5's values."""
    a = run.adversarial
    margin = a.objective == "margin"
    what = "requirement margin" if margin else f"{a.objective} ({UNITS[a.objective]})"
    shown = (lambda v: v) if margin else (lambda v: -v)     # noqa: E731  (the search minimises -metric)
    held = ("their requirement margin is constrained" if margin else
            f"their requirement margin is constrained and their {a.objective} held no worse than the initial gains'")
    lines = ["", "## Robust tuning", "",
             f"{a.rounds} rounds; before each, a worst-case search ({a.starts} starts x {a.iterations} steps, the "
             f"{what}) against the current gains added its {a.add} worst scenarios as constraint scenarios "
             f"({adversarial['points']} in all, kept in adversarial.npz): {held}, the cost and the fuel budget stay "
             f"the training set's.", "",
             f"| round | searched against | worst {what} found | tuning iterations |", "|---|---|---|---|"]
    for r in adversarial["rounds"]:
        against = "the initial gains" if r["round"] == 0 else f"round {r['round']}'s tuned gains"
        lines.append(f"| {r['round'] + 1} | {against} | {shown(r['worst']):.4f} | {r.get('iterations', '-')} |")
    fast, accurate = adversarial["tuned_fast"], adversarial["tuned_accurate"]
    initial = adversarial["initial_worst"]
    lines += ["", f"Against the tuned gains the search finds a worst {what} of {shown(adversarial['tuned_worst']):.4f}"
              f" (initial gains: {'-' if initial is None else format(shown(initial), '.4f')}); its {len(fast)} worst "
              f"scenarios by Kvaerno5: " + ", ".join(f"{shown(x):.4f}" for x in accurate)
              + ((" (" + ("all positive: the requirement holds on every scenario found" if min(accurate) > 0 else
                          "**a scenario crosses the requirement**") + ").") if margin else ".")]
    return lines


def tune_report(run: TuneRunConfig, result: TuneResult, rows: dict, check: dict, elapsed: float,
                adversarial: Optional[dict] = None, statement: Optional[dict] = None) -> str:
    """report.md of ``elppc tune``: the gains before and after, the per-set rows (``tune_run.set_summary``, keyed
    (set, "initial" | "tuned")), the accurate check (``tune_run.accurate_check``), the sign-off ``statement``
    (``tune_run.sign_off``) and the robust-tuning rounds (``adversarial``, ``adversarial.robust_tune``'s
    summary); ``elapsed`` in seconds."""
    names = ("K1", "K2", "gamma", "sigma0")
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["# Gain tuning report", "",
             f"Status: **{result.status}** after {len(result.history)} iterations ({phases(result.history)}, "
             f"{elapsed:.0f} s). Training set: "
             f"the paper's 3 cases + {run.n_train_random} random scenarios (seed {run.train_seed}); held-out: "
             f"{run.n_heldout} scenarios (seed {run.heldout_seed}), never seen by the optimiser; the integrator's "
             f"trust checked at every step on {run.n_trust_probe} more training-seed scenarios. "
             f"{run.tune.sim.integrator.name}, dt = "
             f"{run.tune.sim.dt:g} s, horizon {run.tune.sim.horizon:g} s. Hard margin: min over scenarios, joints "
             f"and the 0.01 s grid of 1 - |p_e| / ((1 - {run.tune.objective.margin:g}) alpha_req).", "",
             refused_steps(result.history), "", "| gain | initial | tuned |", "|---|---|---|"]
    for name in names:
        lines.append(f"| {name} | {np.round(np.asarray(getattr(result.initial_gains, name), float), 5).tolist()} | "
                     f"{np.round(np.asarray(getattr(result.gains, name), float), 5).tolist()} |")
    lines += ["", "| set | gains | ISE (mean) | fuel (mean) | TV of u (mean) | peak torque | hard margin | "
              "violations | chattering scenarios |", "|---|---|---|---|---|---|---|---|---|"]
    for (set_name, which), s in rows.items():
        lines.append(f"| {set_name} | {which} | {fmt(s['ise'])} | {fmt(s['fuel'])} | {fmt(s['tv'])} | "
                     f"{fmt(s['peak_u'])} | {fmt(s['hard_margin'])} | {s['violations']} | {s['chattering']} |")
    before, after = rows[("held-out", "initial")], rows[("held-out", "tuned")]
    lines += ["", f"On the held-out set the tuned gains change ISE by "
              f"{100 * (after['ise'] / before['ise'] - 1):+.1f} % "
              f"and fuel by {100 * (after['fuel'] / before['fuel'] - 1):+.1f} %, with {after['violations']} violations "
              f"({violation_bound(after['violations'], run.n_heldout)}).",
              "", accurate_sentence(run, check), "",
              "Figures: `history.png` (loss and margin per iteration), `worst_heldout.png` (errors of the worst "
              "held-out scenario before and after, against the requirement)."]
    if statement is not None:
        lines += _signoff_lines(run, statement)
    if adversarial is not None:
        lines += _adversarial_lines(run, adversarial)
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- elppc falsify: report.md


def accurate_text(point: dict, spec: str) -> str:
    """A point's Kvaerno5 value, or "not finished" (None: the solve did not finish within its step budget)."""
    return "not finished" if point["accurate"] is None else format(point["accurate"], spec)


def _value_name(config: FalsifyConfig) -> str:
    if config.objective in REQUIREMENT_OBJECTIVES:
        return f"-{config.objective} ({UNITS[config.objective]}; the tuner's requirement metric)"
    return {"margin": f"envelope margin ({config.envelope} envelope; <= 0: crossed)", "ise": "-ISE (rad^2 s)",
            "torque": "-peak |u| (N m)", "post_fault": "-max |p_e| after the onset (rad)"}[config.objective]


def screen_words(config: FalsifyConfig) -> str:
    return f" (the worst of a random screen of {screen_size(config)})" if screen_size(config) else ""


def _starts_words(config: FalsifyConfig) -> str:
    return (f"the worst {config.starts} of a random screen of {screen_size(config)}" if screen_size(config)
            else f"a random sample of {config.starts}")


def falsify_report(run: FalsifyRunConfig, label: str, gains: Gains, result: FalsifyResult, worst: dict,
                   random: Optional[dict], seconds: float) -> str:
    """report.md of ``elppc falsify`` against the gains ``label``: the search's worst values beside the random
    sample of the same budget (``random``, None when not compared), the confirmed worst points (``worst``:
    ``falsify_run._worst_points``) and their verdicts; ``seconds`` the run's wall time."""
    search = run.search
    lines = [f"# Worst-case search against {label}", "",
             f"Objective: {search.objective}; the value minimised is the {_value_name(search)}. Search: "
             f"{search.starts} starts{screen_words(search)} x {search.iterations} projected Adam steps (learning rate "
             f"{search.learning_rate:g}), {describe(search.sim)}, controller {search.sim.controller}; seed "
             f"{search.seed}. The reference family and the fault onset are held during the gradient search; the "
             f"onset of the worst points is then searched on a {search.onset_points}-value grid.", "",
             "| | worst value |", "|---|---|",
             f"| the search's starts ({_starts_words(search)}) | {np.min(result.start_hard):.6g} |",
             f"| the search | {np.min(result.hard):.6g} |",
             f"| the search, after the onset grid of its {len(worst['points'])} worst | "
             f"{min([np.min(result.hard)] + [p['fast'] for p in worst['points']]):.6g} |"]
    if random:
        lines.append(f"| random sample, same budget ({random['budget']} scenarios, the screen and the onset grid "
                     f"included; gradient charged at {random['cost']:.1f} forward runs) | {random['best']:.6g} "
                     f"(scenario "
                     f"{random['best_index']}) |")
    lines += ["", "## Worst points, confirmed", "",
              "| k | start | search | after onset grid | dt/5 | Kvaerno5 | verdict | closest approach |",
              "|---|---|---|---|---|---|---|---|"]
    for k, p in enumerate(worst["points"], start=1):
        lines.append(f"| {k} | {p['start']} | {p['search']:.6g} | {p['refined']:.6g} | {p['fine']:.6g} | "
                     f"{accurate_text(p, '.6g')} | {p['verdict']} | t = {p['time']:.4g} s, joint {p['joint']} |")
    lines += ["", "Verdicts: violation = Kvaerno5 crosses the envelope too (a real violation); numerical = only a "
              "fixed-step path crosses (an artefact of the step, not of the controller); unconfirmed = Kvaerno5 did "
              "not finish within its step budget (no verdict); holds = no crossing. "
              "worst_<k>.toml reruns point k: `elppc simulate --config worst_<k>.toml`.", "",
              f"Gains ({label}): {gains_summary(gains)}.", "",
              f"Search history in history.csv; this run took {duration(seconds)}."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- elppc sweep: summary.md, comparison.md


def sweep_report(s: SweepSummary) -> str:
    """summary.md of ``elppc sweep``: the violation rate with its exact bound, the confirmation at a finer step,
    the metrics' quantiles."""
    lines = ["# Monte Carlo sweep", "",
             f"Controller {s.controller}, gains {s.gains}; {s.simulation}.", "",
             f"{s.n} scenarios; envelope violations: {s.violations} (rate {s.violation_rate:.4g}, "
             f"exact one-sided {100 * s.confidence:.0f} % Clopper-Pearson upper bound "
             f"{s.violation_rate_upper:.4g}).",
             f"Non-finite (diverged) scenarios: {len(s.non_finite_indices)} {s.non_finite_indices[:20]}; "
             f"violating: {s.violating_indices[:20]}; worst by margin: {s.worst_by_margin}.", "",
             "| metric | 50 % | 90 % | 99 % | max |", "|---|---|---|---|---|"]
    c = s.confirmation
    if c:
        lines[6:6] = [f"Re-simulated at dt = {c['dt']:g} s ({c.get('integrator', 'rk4')}, "
                      f"{c['checked']} violating scenario(s)): "
                      f"{len(c['confirmed_indices'])} confirmed {c['confirmed_indices'][:20]}, "
                      f"{len(c['numerical_indices'])} numerical (the finer step keeps the envelope) "
                      f"{c['numerical_indices'][:20]}" + (f", {c['unchecked']} not re-checked (counted as confirmed)"
                                                          if c["unchecked"] else "") +
                      f"; confirmed rate {c['confirmed_rate']:.4g}, upper bound {c['confirmed_rate_upper']:.4g}."]
    for name, q in s.quantiles.items():
        cells = ["-" if v is None else f"{v:.4g}" for v in q.values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def comparison_report(pairs: dict[str, dict]) -> str:
    """comparison.md of a sweep of several candidates: per pair (``compare.paired_comparison`` with its labels
    ``a``, ``b``) the violations and every compared metric's paired differences, intervals and wins."""
    lines = ["# Paired comparison of the candidates", "",
             "Each pair (A, B) on the same scenarios: mean paired difference A - B with a 95 % normal-approximation "
             "interval, the median difference with a distribution-free 95 % interval (sign test: it holds for heavy "
             "tails, as of fuel and peak torque, where the normal interval of the mean may not), and the scenarios "
             "each one wins (lower is better except for the margin).", ""]
    for key, pair in pairs.items():
        a, b = pair["a"], pair["b"]
        v = pair["violations"]
        lines += [f"## {a} vs {b} ({pair['n']} scenarios)", "",
                  f"Envelope violations: {a} {v['a']}, {b} {v['b']} (only {a}: {v['only_a']}, only {b}: "
                  f"{v['only_b']}, both: {v['both']}).", "",
                  f"| metric | mean {a} - {b} | 95 % interval | median | its 95 % interval | {a} wins | {b} wins | "
                  f"ties |", "|---|---|---|---|---|---|---|---|"]
        for name, m in pair["metrics"].items():
            lo, hi = m["ci95"]
            mlo, mhi = m["median_ci95"]
            median_ci = f"[{mlo:.4g}, {mhi:.4g}]" if math.isfinite(mlo) else "too few scenarios"
            lines.append(f"| {name} | {m['mean_difference']:.4g} | [{lo:.4g}, {hi:.4g}] | "
                         f"{m['median_difference']:.4g} | {median_ci} | {m['wins_a']} | {m['wins_b']} | {m['ties']} |")
        lines += ["", f"![{key}](compare_{a}_vs_{b}.png)", ""]
    return "\n".join(lines)
