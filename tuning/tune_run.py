"""The work behind ``elppc tune``: default scenario sets, the run directory (resolved config, history.csv,
checkpoint, gains.toml, report.md, figures), held-out validation with the fast and the accurate integrator."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from elppc_jax import PAPER_CASES, Gains, Scenario, paper_case, paper_gains, simulate, stack_scenarios
from .plots import before_after_errors_figure, save_figure, tuning_history_figure
from elppc_jax.scenario import concatenate_batches

from .adversarial import robust_tune
from .objective import requirement_bound, requirement_envelope, requirement_margins
from .requirements import exact_metrics
from .signoff import cost_change, markdown_table, requirement_rows, resample_indices, violation_statement
from .outputs import atomic_open, failure_warning, write_atomic
from .sampling import overlapping_rows, sample_scenarios
from .report import tune_report, violation_bound
from .summaries import TuneSummary
from .toml_dump import gains_toml
from .tune import HISTORY_FIELDS, tune
from .tune_settings import TuneConfig, TuneRunConfig

Progress = Callable[[str], None]


def scenario_sets(run: TuneRunConfig, gains: Gains) -> tuple[Scenario, Scenario]:
    """(training, held-out) batches; refuses a held-out set that shares a scenario with the training set."""
    paper = [paper_case(c) for c in PAPER_CASES]
    train = stack_scenarios(paper)
    if run.n_train_random:
        sampled = sample_scenarios(run.distribution, run.train_seed, range(run.n_train_random), gains)
        train = concatenate_batches(train, sampled)
    heldout = sample_scenarios(run.distribution, run.heldout_seed, range(run.n_heldout), gains)
    _refuse_overlap(train, heldout, "training")
    return train, heldout


def _refuse_overlap(training_side: Scenario, heldout: Scenario, name: str) -> None:
    overlap = overlapping_rows(training_side, heldout)
    if overlap:
        raise ValueError(f"tune: held-out scenarios {overlap[:10]} also appear in the {name} set; use another "
                         f"heldout_seed")


def trust_probe_set(run: TuneRunConfig, gains: Gains, heldout: Scenario) -> Optional[Scenario]:
    """The ``n_trust_probe`` scenarios of the training seed after the training ones (None if 0); refuses overlap
    with the held-out set."""
    if run.n_trust_probe == 0:
        return None
    first = run.n_train_random
    probe = sample_scenarios(run.distribution, run.train_seed, range(first, first + run.n_trust_probe), gains)
    _refuse_overlap(probe, heldout, "trust-probe")
    return probe


def set_summary(gains: Gains, scenarios: Scenario, run: TuneRunConfig, accurate: bool = False) -> dict:
    """Tracking cost, fuel, TV, peak torque, hard requirement margin and violations of ``gains`` on a set;
    ``accurate``: by the tuner's integrator's accurate counterpart at the run's tolerances (``reference``:
    Kvaerno5 for the continuous loop, more plant substeps for the sampled-data loop)."""
    sim = run.tune.sim
    if accurate:
        sim = replace(sim, integrator=sim.integrator.reference(run.accurate_rtol, run.accurate_atol))
    res = simulate(gains, scenarios, sim, record=True)
    m = res.metrics
    g = np.asarray(requirement_margins(res.trajectory, run.tune.objective))
    per_margin = g.min(axis=(1, 2))
    crossed = np.asarray(m.violated) | ~np.asarray(m.finite)
    per_margin = np.where(crossed, -1.0, per_margin)
    obj = run.tune.objective
    exact = exact_metrics(res.trajectory, m, np.asarray(requirement_bound(res.trajectory, obj)), obj.requirements)
    return dict(exact=exact, ise=float(np.mean(m.ise)), fuel=float(np.mean(m.fuel)), tv=float(np.mean(m.tv_total)),
                peak_u=float(np.max(m.peak_u)), hard_margin=float(per_margin.min()),
                violations=int(np.sum(per_margin <= 0)),
                chattering=int(np.sum(np.asarray(m.x2_sign_change_fraction) > 0)),
                per_ise=np.asarray(m.ise), per_fuel=np.asarray(m.fuel), per_margin=per_margin,
                per_trust=np.asarray(m.x2_sign_change_fraction), per_gap=np.asarray(m.fuel_quadrature_gap),
                trajectory=res.trajectory)


def _write_history(path: Path, history: list[dict]) -> None:
    with atomic_open(path) as fh:
        writer = csv.DictWriter(fh, fieldnames=HISTORY_FIELDS)
        writer.writeheader()
        # "" where a run checkpointed before a field existed lacks it
        writer.writerows([{k: row.get(k, "") for k in HISTORY_FIELDS} for row in history])


def progress_line(row: dict) -> str:
    status = "feasible" if row["feasible"] else "INFEASIBLE"
    grad = "" if row["grad_trusted"] else " (gradient not trusted: direction only)"
    rej = f", {row['rejected']} trial step(s) rejected: {row['reasons']}" if row["rejected"] else ""
    return (f"it {row['iteration']:3d} {row['phase']:4s}  loss {row['loss']:.5g}  cost {row['cost']:.4g}  "
            f"ISE {row['ise']:.4g}  fuel {row['fuel']:.4g}  margin {row['hard_margin']:.4f} {status}  "
            f"|grad| {row['grad_norm']:.3g}{grad}{rej}  {row['seconds']:.1f} s/it  ETA {row['eta']:.0f} s")


def _relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def accurate_check(gains: Gains, heldout: Scenario, after: dict, run: TuneRunConfig) -> dict:
    """Kvaerno5 against RK4 on the held-out set, stratified. Checked: every scenario on which RK4 is not trusted
    (x2 chatters, or a fuel quadrature gap above the CLI's warning threshold; most chattering first, then the
    largest gaps, up to ``n_accurate``) and a seeded random sample of ``n_accurate_sample`` of the others,
    which stands for all of them. Estimated: the relative change of the set's mean ISE and mean fuel (checked
    differences, plus the sample's scaled to the unchecked rest) and of its hard margin (checked margins
    replaced by Kvaerno5's) - what the tuning result claims; validated when all three are within
    ``validation_tolerance``. Also reported, not decisive: the largest change of ISE + fuel on one scenario
    (single scenarios move far more than the set's means; docs/tuning.md)."""
    if run.n_accurate == 0 and run.n_accurate_sample == 0:
        return dict(checked=0, sampled=0, validated=False,
                    not_done="switched off (n_accurate = n_accurate_sample = 0)")
    trust = after["per_trust"]
    suspect = (trust > 0) | (after["per_gap"] > run.tune.sim.integrator.gap_threshold)
    order = np.lexsort((-after["per_gap"], -trust))       # most chattering first, then the largest gaps
    checked = order[suspect[order]][:run.n_accurate]
    rest = np.setdiff1d(np.arange(trust.size), checked)
    rng = np.random.default_rng(run.heldout_seed)
    sample = np.sort(rng.choice(rest, min(run.n_accurate_sample, rest.size), replace=False)) if rest.size else rest
    chosen = np.concatenate([checked, sample]).astype(int)
    if chosen.size == 0:
        return dict(checked=0, sampled=0, untrusted=int(np.sum(suspect)), validated=False,
                    not_done="no held-out scenario to check (none is flagged and n_accurate_sample = 0)")
    accurate = set_summary(gains, jax.tree.map(lambda x: np.asarray(x)[chosen], heldout), run, accurate=True)
    weight = np.concatenate([np.ones(checked.size), np.full(sample.size, rest.size / max(sample.size, 1))])

    def set_change(key: str) -> float:
        diff = accurate["per_" + key] - after["per_" + key][chosen]
        return float(np.sum(weight * diff) / max(abs(float(np.sum(after["per_" + key]))), 1e-12))

    margins = after["per_margin"].copy()
    margins[chosen] = accurate["per_margin"]
    hard_fast, hard_accurate = float(after["per_margin"].min()), float(margins.min())
    change_margin = abs(hard_fast - hard_accurate) / max(abs(hard_accurate), 1e-12)
    fast_cost = after["per_ise"][chosen] + after["per_fuel"][chosen]
    slow_cost = accurate["per_ise"] + accurate["per_fuel"]
    per_scenario = np.abs(fast_cost - slow_cost) / np.maximum(np.abs(slow_cost), 1e-12)
    change_ise, change_fuel = set_change("ise"), set_change("fuel")
    tol = run.validation_tolerance
    return dict(checked=int(checked.size), sampled=int(sample.size), untrusted=int(np.sum(suspect)),
                indices=chosen.tolist(), change_ise=change_ise, change_fuel=change_fuel, change_margin=change_margin,
                max_change_scenario=float(per_scenario.max()), worst_scenario=int(chosen[np.argmax(per_scenario)]),
                validated=bool(abs(change_ise) <= tol and abs(change_fuel) <= tol and change_margin <= tol))


def _figures(run: TuneRunConfig, hist: list[dict], rows: dict, out_dir: Path) -> None:
    """history.png and worst_heldout.png."""
    if hist:
        arr = lambda k: np.array([r[k] for r in hist], dtype=float)  # noqa: E731
        save_figure(tuning_history_figure(arr("iteration"), arr("loss"), arr("hard_margin"), arr("rejected")),
                    out_dir / "history.png")
    worst = int(np.argmin(rows[("held-out", "tuned")]["per_margin"]))
    before, after = rows[("held-out", "initial")]["trajectory"], rows[("held-out", "tuned")]["trajectory"]
    t = np.asarray(after.t[worst])
    bound = (1 - run.tune.objective.margin) * np.asarray(requirement_envelope(jnp.asarray(t), run.tune.objective))
    save_figure(before_after_errors_figure(t, np.asarray(before.pe[worst]), np.asarray(after.pe[worst]),
                                           np.repeat(bound[:, None], 2, axis=1),
                                           f"worst held-out scenario {worst}: before and after tuning"),
                out_dir / "worst_heldout.png")


def sign_off(run: TuneRunConfig, rows: dict, check: dict, elapsed: float) -> dict:
    """The held-out statement of a tuning result (``tuning.signoff``): ISE and fuel changes of the means and
    every requirement at its statement levels, paired against the initial gains with 95 % intervals, the violation
    rate's exact bound; what ``summary.json`` holds under ``heldout`` and ``requirements``."""
    before, after = rows[("held-out", "initial")], rows[("held-out", "tuned")]
    index = resample_indices(run.n_heldout, run.heldout_seed)
    ise, fuel = cost_change(before["per_ise"], after["per_ise"], index), \
        cost_change(before["per_fuel"], after["per_fuel"], index)
    constraints = run.tune.objective.requirements.constraints
    requirement = requirement_rows(before["exact"], after["exact"], constraints, index)
    violations = violation_statement(after["violations"], run.n_heldout)
    heldout = dict(n=run.n_heldout, seed=run.heldout_seed, ise_change=ise["change"], ise_change_ci=ise["ci"],
                   fuel_change=fuel["change"], fuel_change_ci=fuel["ci"], violations=violations["violations"],
                   violation_bound=violations["bound"])
    return dict(heldout=heldout, requirements=[r.as_dict() for r in requirement],
                passed=all(r.passed for r in requirement), validated=bool(check["validated"]), seconds=elapsed,
                table=markdown_table(requirement, constraints))


def accurate_verdict(check: dict) -> str:
    """'validated', 'NOT validated' or 'not done: <why>' (``accurate_check``'s outcome in a few words)."""
    if "not_done" in check:
        return f"not done: {check['not_done']}"
    return "validated" if check["validated"] else "NOT validated"


def envelope_warning(tune: TuneConfig) -> str:
    """A warning if gamma may be tuned below the requirement's rate (``tune.bounds.gamma``'s low end <
    ``objective.requirement_gamma``) on a joint: the controller's own envelope may then be looser than the
    requirement, which only the sampled scenarios check. '' otherwise."""
    if "gamma" not in tune.spec.free:
        return ""
    low, rate = tune.spec.bounds["gamma"][0], tune.objective.requirement_gamma
    if low < rate:
        return (f"warning: tune.bounds.gamma allows {low:g} < objective.requirement_gamma = {rate:g}: the "
                "controller's envelope may end up looser than the requirement, which then holds only where "
                f"scenarios were sampled; set tune.bounds.gamma = [{rate:g}, ...] to keep it inside")
    return ""


def check_start(run: TuneRunConfig) -> None:
    """What ``run_tune`` would refuse only after the run folder is written, refused before: initial gains outside
    the bounds, held-out scenarios shared with the training or trust-probe set (ValueErrors naming the field)."""
    base = paper_gains()
    run.tune.spec.flatten(base)
    _, heldout = scenario_sets(run, base)
    trust_probe_set(run, base, heldout)


def run_tune(run: TuneRunConfig, out_dir: Path, progress: Progress = print,
             start_gains: Optional[Gains] = None) -> TuneSummary:
    """Tune, validate and write the run directory; an existing checkpoint in ``out_dir`` is resumed.
    ``start_gains``: where the optimiser starts (default the initial gains, the paper's; ``tune.tune``); every
    statement stays paired against the initial gains."""
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    base = paper_gains()
    train, heldout = scenario_sets(run, base)
    probe = trust_probe_set(run, base, heldout)
    write_atomic(out_dir / "config.json", json.dumps(asdict(run), indent=2, default=str))
    ckpt = out_dir / "checkpoint.npz"
    warning = envelope_warning(run.tune)
    if warning:
        progress(warning)
    if ckpt.exists():
        progress(f"resuming from {ckpt}")
    progress(f"tuning {', '.join(run.tune.spec.free)} on {train.p0.shape[0]} training scenarios "
             f"({run.tune.sim.horizon:g} s each), up to {run.tune.iterations} iterations ...")
    history: list[dict] = []

    def on_iteration(row: dict) -> None:
        history.append(row)
        progress(progress_line(row))

    if run.adversarial.rounds:
        result, adversarial = robust_tune(run.adversarial, run.tune, train, base, run.distribution, out_dir, progress,
                                          on_iteration, probe, run.accurate_rtol, run.accurate_atol)
        write_atomic(out_dir / "adversarial.json", json.dumps(adversarial, indent=2))
    else:
        result, adversarial = tune(run.tune, train, base, progress=on_iteration, checkpoint=ckpt,
                                   trust_probe=probe, start_gains=start_gains), None
    _write_history(out_dir / "history.csv", result.history)
    write_atomic(out_dir / "gains.toml",
                 gains_toml(result.gains, "Tuned by `elppc tune`; load with `elppc simulate --gains gains.toml`"))
    progress(f"tuning {result.status}; validating on {run.n_heldout} held-out scenarios ...")
    rows = {}
    for set_name, scen in (("training", train), ("held-out", heldout)):
        for which, gains in (("initial", result.initial_gains), ("tuned", result.gains)):
            rows[(set_name, which)] = set_summary(gains, scen, run)
    check = accurate_check(result.gains, heldout, rows[("held-out", "tuned")], run)
    elapsed = time.perf_counter() - start
    statement = sign_off(run, rows, check, elapsed)
    summary = TuneSummary(status=result.status, iterations=len(result.history), accurate_check=accurate_verdict(check),
                          **{k: v for k, v in statement.items() if k != "table"})
    write_atomic(out_dir / "summary.json", json.dumps(summary.to_json(), indent=2))
    write_atomic(out_dir / "report.md", tune_report(run, result, rows, check, elapsed, adversarial, statement))
    hist = result.history
    try:
        _figures(run, hist, rows, out_dir)
    except Exception as err:  # noqa: BLE001 - a figure must never lose the report and gains already written
        progress(failure_warning("the tuning figures", err, "report.md"))
    h = summary.heldout
    failed = summary.failed_requirements
    progress(f"held-out ({h['n']} scenarios): ISE {100 * h['ise_change']:+.1f} % "
             f"[{100 * h['ise_change_ci'][0]:+.1f}, {100 * h['ise_change_ci'][1]:+.1f}], fuel "
             f"{100 * h['fuel_change']:+.1f} %, {h['violations']} violations "
             f"({violation_bound(h['violations'], run.n_heldout)}); requirements: "
             + (f"all {len(summary.requirements)} pass" if not failed
                else f"{len(failed)} fail: {', '.join(failed)}")
             + f"; accurate check: {accurate_verdict(check)}")
    if not check["validated"] and "not_done" not in check:
        progress(f"warning: the accurate integrator disagrees with {run.tune.sim.integrator.name} on the tuned gains "
                 "beyond the tolerance; "
                 "the result may be a discretisation artefact (see report.md)")
    progress(f"wrote {out_dir}/report.md, summary.json, gains.toml, history.csv, history.png, worst_heldout.png "
             f"({elapsed:.0f} s)")
    return summary
