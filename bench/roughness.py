"""Roughness of the loss along a line in gain space, and work-precision, for RK4 and the implicit-kick integrator.

    python bench/roughness.py [--horizon 5] [--points 201] [--quick] [--markdown]

Line: K1 = gamma = s (the other gains the paper's) for s in 1 +- 1e-3 and 1 +- 1e-1, 201 points each, on paper-b
and paper-c; loss = mean over the two of ISE/ISE* + 0.3 fuel/fuel* + 0.2 TV/TV* (the tuner's default weights,
relative to the values at s = 1 by the same integrator). For each integrator and window: total variation /
range (1 for a monotone loss), the largest deviation from a least-squares quadratic / range, the number of slope
sign changes, and at s = 1 the exact derivative (forward mode) against central differences at h = 1e-3, 1e-4,
1e-5. An independent reference (the NumPy model by LSODA, tests/reference_model.py) gives the loss at 5 points
of the wide window.

Work-precision: max |p - p_ref| on the 0.01 s grid and the relative fuel error against LSODA (rtol 1e-10), and
the wall time per scenario of a batch (min of 3 runs, after compilation), for RK4, implicit-kick and Kvaerno5
over several steps / tolerances, on paper-c at the paper's gains and at K1 = gamma = 1. Kvaerno5 runs a batch
of 4 at the paper's gains only (at K1 = gamma = 1 it takes minutes per scenario); its time is per scenario too.
"""

from __future__ import annotations

import argparse
import time

from setup_devices import parse_and_configure  # bench/ is sys.path[0] when run as a script


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizon", type=float, default=5.0, help="s, of the line's simulations")
    ap.add_argument("--wp-horizon", type=float, default=2.0, help="s, of the work-precision runs")
    ap.add_argument("--points", type=int, default=201)
    ap.add_argument("--batch", type=int, default=512, help="work-precision batch (fixed-step integrators)")
    ap.add_argument("--quick", action="store_true", help="a smoke run: few points, short horizons")
    return parse_and_configure(ap)


ARGS = _parse()
if ARGS.quick:
    ARGS.horizon, ARGS.wp_horizon, ARGS.points, ARGS.batch = 0.5, 0.2, 21, 16

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import elppc_jax as ej  # noqa: E402
from markdown import write_section  # noqa: E402
from tests.reference_model import RefParams, solve_reference  # noqa: E402

CASES = ("paper-b", "paper-c")
WEIGHTS = (1.0, 0.3, 0.2)          # ISE, fuel, TV: the tuner's defaults (ObjectiveConfig)
INTEGRATORS = {"rk4": ej.RK4(), "implicit-kick": ej.ImplicitKick(1e-3)}
SCENARIOS = ej.stack_scenarios([ej.paper_case(c) for c in CASES])


def gains_at(s):
    return ej.paper_gains()._replace(K1=jnp.full(2, s), gamma=jnp.full(2, s))


def costs(s, integrator, horizon: float):
    """(ISE, fuel, TV) per case at K1 = gamma = s."""
    _, m = ej.simulate_batch(gains_at(s), SCENARIOS, config=ej.SimConfig(integrator, horizon=horizon))
    return jnp.stack([m.ise, m.fuel, m.tv_total])


def line(integrator, horizon: float, s_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Costs (3, cases) at every s (one vmapped program) and at s = 1."""
    batched = jax.jit(jax.vmap(lambda s: costs(s, integrator, horizon)))
    return np.asarray(batched(jnp.asarray(s_values))), np.asarray(batched(jnp.ones(1)))[0]


def loss_of(c: np.ndarray, centre: np.ndarray) -> np.ndarray:
    return np.mean(sum(w * c[..., k, :] / centre[k] for k, w in enumerate(WEIGHTS)), axis=-1)


def roughness(s: np.ndarray, loss: np.ndarray) -> tuple[float, float, int]:
    """(total variation / range, max deviation from a quadratic fit / range, slope sign changes)."""
    span = np.ptp(loss) or 1e-300
    fit = np.polyval(np.polyfit(s - 1, loss, 2), s - 1)
    slope = np.sign(np.diff(loss))
    return float(np.sum(np.abs(np.diff(loss))) / span), float(np.max(np.abs(loss - fit)) / span), \
        int(np.sum(slope[1:] * slope[:-1] < 0))


def derivatives(integrator, horizon: float, centre: np.ndarray) -> tuple[float, list[float]]:
    """d loss / d s at s = 1 exactly (forward mode) and by central differences at h = 1e-3, 1e-4, 1e-5."""
    scale = jnp.asarray(centre)
    f = jax.jit(lambda s: jnp.mean(sum(w * costs(s, integrator, horizon)[k] / scale[k]
                                        for k, w in enumerate(WEIGHTS))))
    exact = float(jax.jacfwd(f)(1.0))
    return exact, [float((f(1.0 + h) - f(1.0 - h)) / (2 * h)) for h in (1e-3, 1e-4, 1e-5)]


def reference_costs(s_values, horizon: float) -> np.ndarray:
    """(ISE, fuel) per case by LSODA on the NumPy model at each s: (points, 2, cases)."""
    t = np.round(np.arange(0, horizon + 1e-9, 0.01), 10)
    out = []
    for s in s_values:
        rows = []
        for case in CASES:
            x = solve_reference(RefParams(faults=True, tracking=(case == "paper-c"), K1=np.full(2, s),
                                          gamma=np.full(2, s)), t)
            rows.append((x[-1, 12], x[-1, 14]))
        out.append(np.array(rows).T)
    return np.array(out)


def fmt(x: float) -> str:
    return f"{x:.3g}"


def roughness_tables() -> list[str]:
    lines = ["Loss along K1 = gamma = s (paper-b and paper-c, horizon "
             f"{ARGS.horizon:g} s, {ARGS.points} points per window; RK4 at dt {ej.RK4().dt:g}, implicit-kick at "
             f"{INTEGRATORS['implicit-kick'].dt:g}):", "",
             "| integrator | window | TV / range | quadratic misfit / range | slope sign changes |",
             "|---|---|---|---|---|"]
    centres = {}
    for name, integrator in INTEGRATORS.items():
        for width in (1e-3, 1e-1):
            s = np.linspace(1 - width, 1 + width, ARGS.points)
            c, centre = line(integrator, ARGS.horizon, s)
            centres[name] = centre
            tv, misfit, changes = roughness(s, loss_of(c, centre))
            lines.append(f"| {name} | +-{width:g} | {tv:.4g} | {misfit:.3g} | {changes} |")
            print(lines[-1], flush=True)
    lines += ["", "Derivative of the loss at s = 1: exact (forward mode) and central differences:", "",
              "| integrator | exact | h = 1e-3 | h = 1e-4 | h = 1e-5 |", "|---|---|---|---|---|"]
    for name, integrator in INTEGRATORS.items():
        exact, central = derivatives(integrator, ARGS.horizon, centres[name])
        lines.append(f"| {name} | {exact:.6g} | " + " | ".join(f"{c:.6g}" for c in central) + " |")
        print(lines[-1], flush=True)
    s_ref = np.linspace(0.9, 1.1, 5)
    ref = reference_costs(s_ref, ARGS.horizon)               # (points, 2 [ise, fuel], cases)
    lines += ["", "ISE + 0.3 fuel (relative to s = 1, mean over the cases) at 5 points of the wide window, "
              "against LSODA:", "", "| s | LSODA | " + " | ".join(INTEGRATORS) + " |",
              "|---|---|" + "---|" * len(INTEGRATORS)]
    part = lambda c, centre: np.mean(c[..., 0, :] / centre[0] + 0.3 * c[..., 1, :] / centre[1], axis=-1)  # noqa: E731
    values = {}
    for name, integrator in INTEGRATORS.items():
        c, centre = line(integrator, ARGS.horizon, s_ref)
        values[name] = part(c[:, :2], centre[:2])
    ref_centre = reference_costs([1.0], ARGS.horizon)[0]
    ref_values = part(ref, ref_centre)
    for k, s in enumerate(s_ref):
        lines.append(f"| {s:.2f} | {ref_values[k]:.6f} | " + " | ".join(f"{values[n][k]:.6f}" for n in INTEGRATORS)
                     + " |")
    return lines


def timed(f) -> float:
    f()
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - start)
    return best


def work_precision() -> list[str]:
    horizon = ARGS.wp_horizon
    t = np.round(np.arange(0, horizon + 1e-9, 0.01), 10)
    lines = [f"Work-precision on paper-c, horizon {horizon:g} s: error against LSODA (rtol 1e-10) and wall time "
             f"per scenario (batch {ARGS.batch}; Kvaerno5 batch 4), min of 3 runs after compilation:", "",
             "| gains | integrator | step / tolerance | max abs p error (rad) | fuel error (rel) | s per scenario |",
             "|---|---|---|---|---|---|"]
    methods = [("rk4", f"dt {dt:g}", ej.RK4(dt)) for dt in (1e-3, 5e-4, 2.5e-4)] + \
              [("implicit-kick", f"dt {dt:g}", ej.ImplicitKick(dt)) for dt in (5e-3, 2e-3, 1e-3, 5e-4)] + \
              [("kvaerno5", f"rtol {rtol:g}", ej.Kvaerno5(rtol=rtol, atol=rtol * 1e-2)) for rtol in (1e-5, 1e-7)]
    for label, K in (("paper", None), ("K1 = gamma = 1", 1.0)):
        gains = ej.paper_gains() if K is None else gains_at(K)
        ref = solve_reference(RefParams(faults=True, tracking=True, K1=np.asarray(gains.K1),
                                        gamma=np.asarray(gains.gamma)), t)
        for name, setting, integrator in methods:
            if name == "kvaerno5" and K is not None:
                continue       # minutes per scenario at these gains (docs/numerics.md); LSODA is the reference
            batch = 4 if name == "kvaerno5" else ARGS.batch
            scen = ej.stack_scenarios([ej.paper_case("paper-c")] * batch)
            config = ej.SimConfig(integrator, horizon=horizon)
            r = ej.simulate(gains, ej.stack_scenarios([ej.paper_case("paper-c")]), config)
            fuel_err = float(abs(float(r.metrics.fuel[0]) / ref[-1, 14] - 1))
            if bool(r.metrics.violated[0]):     # outputs after the crossing are NaN: say so, not "nan"
                p_text = f"left the envelope at t = {float(r.metrics.violation_time[0]):.3g} s"
            else:
                p_text = fmt(float(np.max(np.abs(np.asarray(r.trajectory.p[0]) - ref[:, 0:2]))))
            seconds = timed(lambda: ej.simulate(gains, scen, config, record=False).metrics.ise.block_until_ready())
            lines.append(f"| {label} | {name} | {setting} | {p_text} | {fmt(fuel_err)} | {seconds / batch:.3g} |")
            print(lines[-1], flush=True)
    return lines


def main() -> None:
    lines = roughness_tables() + [""] + work_precision()
    print("\n".join(lines))
    if ARGS.markdown:
        write_section("roughness", "Roughness of the loss and work-precision (bench/roughness.py)", lines)


if __name__ == "__main__":
    main()
