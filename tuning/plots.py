"""Figures of one closed-loop run, in the spirit of the paper's Figs. 2-13 (matplotlib only).

Every ``*_figure`` function takes numpy arrays (``t`` of shape (N,), per-joint signals of shape (N, n)) and returns
a ``matplotlib.figure.Figure`` drawn on an Agg canvas (no pyplot, no global backend state); ``save_figure`` writes
one to a path. The prescribed-performance envelope (eq. 5) is always drawn as a shaded band. Samples after a run
left the envelope are NaN and show as gaps.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from .outputs import atomic_open

BAND_COLOUR = "tab:green"
SIGNAL_COLOUR = "tab:blue"
SECOND_COLOUR = "tab:red"
ONSET_COLOUR = "0.35"
VIOLATION_COLOUR = "tab:red"


def _figure(n_rows: int, n_cols: int, title: str, window: Sequence[float], width: float = 10.5,
            row_height: float = 2.4):
    """A constrained-layout figure on an Agg canvas with an (n_rows, n_cols) grid of axes sharing the time axis
    ``window`` = (t_start, t_end)."""
    fig = Figure(figsize=(width, 0.9 + row_height * n_rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n_rows, n_cols, sharex=True, squeeze=False)
    fig.suptitle(title, fontsize="large")
    axes[0, 0].set_xlim(float(window[0]), float(window[-1]))
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    return fig, axes


def _style(ax: Axes, ylabel: str, onset: float, outside: bool = True) -> None:
    """Grid, y label, a dotted line at the fault onset when it is inside the plotted time range, and a legend
    (to the right of the panel, clear of the data, unless ``outside`` is False)."""
    lo, hi = ax.get_xlim()
    if math.isfinite(onset) and lo <= onset <= hi:
        ax.axvline(onset, color=ONSET_COLOUR, linestyle=":", linewidth=1.2, label=f"fault onset t = {onset:g} s")
        ax.set_xlim(lo, hi)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if outside:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)
    else:
        ax.legend(loc="best", fontsize="small", framealpha=0.85)


def _joint_rows(signals: np.ndarray) -> range:
    return range(np.shape(signals)[1])


def angles_figure(t: np.ndarray, p: np.ndarray, pd: np.ndarray, alpha: np.ndarray, onset: float = math.inf,
                  title: str = "Joint angles") -> Figure:
    """p_i(t) and p_d,i(t) with the band p_d,i +- alpha_i inside which p_i must stay (eqs. 4-5)."""
    fig, axes = _figure(pd.shape[1], 1, title, t)
    for i in _joint_rows(pd):
        ax = axes[i, 0]
        ax.fill_between(t, pd[:, i] - alpha[:, i], pd[:, i] + alpha[:, i], color=BAND_COLOUR, alpha=0.18,
                        linewidth=0, label=r"envelope $p_d \pm \alpha$")
        ax.plot(t, pd[:, i], color="k", linestyle="--", linewidth=1.0, label=f"$p_{{d,{i + 1}}}$")
        ax.plot(t, p[:, i], color=SIGNAL_COLOUR, linewidth=1.4, label=f"$p_{i + 1}$")
        _style(ax, f"$p_{i + 1}$ [rad]", onset)
    return fig


def errors_figure(t: np.ndarray, pe: np.ndarray, alpha: np.ndarray, onset: float = math.inf,
                  title: str = "Tracking errors against the envelope", tolerance: float = 0.05) -> Figure:
    """|p_e,i(t)| below alpha_i(t) on a logarithmic axis: the gap between the two is the envelope margin. The
    dashed line is the settling ``tolerance`` of the metrics (rad)."""
    fig, axes = _figure(pe.shape[1], 1, title, t)
    err = np.abs(pe)
    floor = 10.0 ** math.floor(math.log10(max(np.nanmin(np.where(err > 0, err, np.inf)), 1e-12)))
    floor = max(floor, 1e-8)
    for i in _joint_rows(pe):
        ax = axes[i, 0]
        ax.fill_between(t, floor, alpha[:, i], color=BAND_COLOUR, alpha=0.18, linewidth=0,
                        label=r"inside the envelope $|p_e| < \alpha$")
        ax.plot(t, alpha[:, i], color=BAND_COLOUR, linewidth=1.2, label=rf"$\alpha_{i + 1}$")
        ax.axhline(tolerance, color="0.45", linestyle="--", linewidth=0.9, label=f"{tolerance:g} rad (settling)")
        ax.plot(t, np.maximum(err[:, i], floor), color=SIGNAL_COLOUR, linewidth=1.0,
                label=f"$|p_{{e,{i + 1}}}|$")
        ax.set_yscale("log")
        ax.set_ylim(floor, 2 * float(np.nanmax(alpha[:, i])))
        _style(ax, f"$|p_{{e,{i + 1}}}|$ [rad]", onset)
    return fig


def velocities_figure(t: np.ndarray, pdot: np.ndarray, onset: float = math.inf,
                      title: str = "Joint velocities") -> Figure:
    """p'_i(t), one panel per joint."""
    fig, axes = _figure(pdot.shape[1], 1, title, t, row_height=2.0)
    for i in _joint_rows(pdot):
        axes[i, 0].plot(t, pdot[:, i], color=SIGNAL_COLOUR, linewidth=1.2, label=f"$\\dot p_{i + 1}$")
        _style(axes[i, 0], f"$\\dot p_{i + 1}$ [rad/s]", onset)
    return fig


def _torque_panel(ax: Axes, t: np.ndarray, u: np.ndarray, u_actual: np.ndarray, i: int, onset: float,
                  outside: bool = True) -> None:
    ax.plot(t, u[:, i], color=SIGNAL_COLOUR, linewidth=1.0, label=f"commanded $u_{i + 1}$ (28)")
    ax.plot(t, u_actual[:, i], color=SECOND_COLOUR, linewidth=1.0, linestyle="--",
            label=f"actual $B_{i + 1} u_{i + 1} + u_{{b,{i + 1}}}$ (2)")
    _style(ax, f"$u_{i + 1}$ [N m]", onset, outside)


def _clip_spike(ax: Axes, t: np.ndarray, signals: np.ndarray, keep: float = 1.0) -> None:
    """Fit the y range to the central ``100 - 2 keep`` % of the samples when a short spike (the start-up
    transient of u) would otherwise flatten the rest, and note the clipped peak beside the panel."""
    values = signals[np.isfinite(signals)]
    if not values.size:
        return
    lo, hi = (float(v) for v in np.percentile(values, [keep, 100 - keep]))
    pad = 0.15 * max(hi - lo, 1e-6)
    lo, hi = lo - pad, hi + pad
    peak_at = int(np.nanargmax(np.abs(np.where(np.isfinite(signals), signals, 0.0)).max(axis=1)))
    peak = float(np.max(np.abs(signals[peak_at])))
    if peak > hi + (hi - lo) or -peak < lo - (hi - lo):
        ax.set_ylim(lo, hi)
        ax.text(1.02, 0.02, f"y range clipped:\n|u| peaks at {peak:.0f} N m\nat t = {t[peak_at]:.2f} s",
                transform=ax.transAxes, fontsize="small", va="bottom", color="0.3")


def torques_figure(t: np.ndarray, u: np.ndarray, u_actual: np.ndarray, onset: float = math.inf,
                   title: str = "Joint torques") -> Figure:
    """Commanded torque u (eq. 28) and the torque the faulty actuator delivers, B u + u_b (eq. 2).

    A start-up spike much larger than the rest of the run is clipped (with a note), so that the fault response
    stays readable."""
    fig, axes = _figure(u.shape[1], 1, title, t)
    for i in _joint_rows(u):
        _torque_panel(axes[i, 0], t, u, u_actual, i, onset)
        _clip_spike(axes[i, 0], t, np.stack([u[:, i], u_actual[:, i]], axis=1))
    return fig


def adaptive_figure(t: np.ndarray, mu_hat: np.ndarray, onset: float = math.inf,
                    title: str = r"Adaptive parameters $\hat\mu_1$, $\hat\mu_2$ (29)") -> Figure:
    """The two adaptive estimates mu1_hat(t), mu2_hat(t) of eq. (29), one panel each (their scales differ)."""
    fig, axes = _figure(2, 1, title, t, row_height=2.0)
    for k in range(2):
        axes[k, 0].plot(t, mu_hat[:, k], color=(SIGNAL_COLOUR, SECOND_COLOUR)[k], linewidth=1.2,
                        label=rf"$\hat\mu_{k + 1}$")
        _style(axes[k, 0], rf"$\hat\mu_{k + 1}$", onset)
    return fig


def _fit_to_error(ax: Axes, pe: np.ndarray, alpha: np.ndarray) -> None:
    """Fit the y range to the error when the envelope is much wider, and say where the band edge is."""
    finite = pe[np.isfinite(pe)]
    if not finite.size:
        return
    half = 1.6 * max(float(np.max(np.abs(finite))), 1e-6)
    edge = float(np.nanmin(alpha))
    if half < 0.5 * edge:
        ax.set_ylim(-half, half)
        ax.text(0.99, 0.03, rf"band edges $\pm\alpha$ off scale: $\alpha \geq$ {edge:.3g} rad here",
                transform=ax.transAxes, fontsize="x-small", color="0.3", ha="right")


def fault_zoom_figure(t: np.ndarray, pe: np.ndarray, alpha: np.ndarray, u: np.ndarray, u_actual: np.ndarray,
                      onset: float, window: Sequence[float] = (9.5, 12.0),
                      title: str = "Around the fault onset", band_label: str = r"envelope $\pm\alpha$") -> Figure:
    """Zoom on [window]: p_e,i inside the band +-alpha_i (top row; ``band_label``: what the band is, e.g. the
    requirement bound) and the torques (bottom row), per joint."""
    n = pe.shape[1]
    inside = (t >= window[0]) & (t <= window[1])
    tz = t[inside]
    fig, axes = _figure(2, n, title, window, width=5.0 * n, row_height=2.8)
    for i in range(n):
        ax = axes[0, i]
        ax.fill_between(tz, -alpha[inside, i], alpha[inside, i], color=BAND_COLOUR, alpha=0.18, linewidth=0,
                        label=band_label)
        ax.plot(tz, pe[inside, i], color=SIGNAL_COLOUR, linewidth=1.2, label=f"$p_{{e,{i + 1}}}$")
        ax.set_title(f"joint {i + 1}", fontsize="medium")
        _fit_to_error(ax, pe[inside, i], alpha[inside, i])
        _style(ax, f"$p_{{e,{i + 1}}}$ [rad]", onset, outside=False)
        _torque_panel(axes[1, i], tz, u[inside], u_actual[inside], i, onset, outside=False)
    return fig


def mark_violation(fig: Figure, violation_time: float, diverged: bool = False) -> Figure:
    """Mark on every panel of ``fig`` the time at which the run left the envelope (or diverged) and stopped: the
    simulator writes NaN for every later sample, so the curves end there."""
    what = "diverged" if diverged else "envelope crossed"
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        ax.axvline(violation_time, color=VIOLATION_COLOUR, linewidth=1.5)
        ax.set_xlim(lo, hi)
        ax.text(0.01, 0.97, f"{what} at t = {violation_time:.4g} s: run stopped, later samples are NaN",
                transform=ax.transAxes, va="top", fontsize="small", color=VIOLATION_COLOUR,
                bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": VIOLATION_COLOUR})
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 130) -> Path:
    """Write ``fig`` to ``path`` (the format from its suffix, PNG by default) and return the path. The file is
    written under a temporary name and renamed (``tuning.outputs.atomic_open``: never through a link), so that
    ``path`` is never a partial image."""
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    return path


def tuning_history_figure(iterations: np.ndarray, loss: np.ndarray, hard_margin: np.ndarray,
                          rejected: np.ndarray) -> Figure:
    """Loss and hard requirement margin per tuning iteration; iterations with rejected trial steps marked."""
    fig = Figure(figsize=(8.5, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_loss, ax_margin = fig.subplots(2, 1, sharex=True)
    fig.suptitle("Gain tuning history", fontsize="large")
    ax_loss.plot(iterations, loss, "o-", color=SIGNAL_COLOUR, ms=3, label="loss (cost + barrier)")
    hit = rejected > 0
    ax_loss.plot(iterations[hit], loss[hit], "x", color=VIOLATION_COLOUR, ms=7, label="trial step(s) rejected")
    ax_loss.set_ylabel("loss")
    ax_loss.legend(fontsize="small")
    ax_margin.plot(iterations, hard_margin, "o-", color=BAND_COLOUR, ms=3)
    ax_margin.axhline(0.0, color=VIOLATION_COLOUR, lw=1, ls="--", label="requirement boundary")
    ax_margin.set_ylabel("hard margin")
    ax_margin.set_xlabel("iteration")
    ax_margin.legend(fontsize="small")
    for ax in (ax_loss, ax_margin):
        ax.grid(alpha=0.3)
    return fig


def margin_histogram_figure(margins: np.ndarray, title: str, bound: float | None = None,
                            confidence: float = 0.95) -> Figure:
    """Histogram of the per-scenario envelope margins of a sweep (min over time and joints of
    1 - |p_e| / alpha; <= 0: the envelope was crossed), the crossing at 0 and the smallest margin marked;
    ``bound``: the one-sided upper confidence bound of the violation rate, quoted in the legend."""
    values = np.asarray(margins, float)
    finite = values[np.isfinite(values)]
    fig = Figure(figsize=(7.5, 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    fig.suptitle(title, fontsize="large")
    if finite.size:
        ax.hist(finite, bins=min(60, max(10, finite.size // 20)), color=SIGNAL_COLOUR, alpha=0.8)
        ax.axvline(float(finite.min()), color="0.3", ls=":", lw=1.2, label=f"smallest {finite.min():.3g}")
    crossed = int(np.sum(~np.isfinite(values) | (values <= 0)))
    rate = "" if bound is None else f"; rate <= {bound:.2g} at {100 * confidence:g} %"
    ax.axvline(0.0, color=VIOLATION_COLOUR, lw=1.5, label=f"envelope crossed: {crossed} of {values.size}{rate}")
    ax.set_xlabel(r"envelope margin $\min_{t,i}\,(1 - |p_{e,i}| / \alpha_i)$")
    ax.set_ylabel("scenarios")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return fig


COMPARISON_COLOURS = ("0.45", SIGNAL_COLOUR, "tab:orange", "tab:purple", "tab:brown")


def compared_errors_figure(t: np.ndarray, errors: dict[str, np.ndarray], bound: np.ndarray, title: str,
                           bound_label: str = r"inside the envelope $|p_e| < \alpha$") -> Figure:
    """|p_e,i(t)| of several runs (``errors``: label -> (N, n)) against one bound (N, n), on a log axis."""
    first = next(iter(errors.values()))
    fig, axes = _figure(first.shape[1], 1, title, t)
    for i in _joint_rows(first):
        ax = axes[i, 0]
        ax.fill_between(t, 1e-8, bound[:, i], color=BAND_COLOUR, alpha=0.18, lw=0, label=bound_label)
        ax.plot(t, bound[:, i], color=BAND_COLOUR, lw=1.2)
        for (label, pe), colour in zip(errors.items(), COMPARISON_COLOURS):
            ax.plot(t, np.abs(pe[:, i]), color=colour, lw=1.2, label=label)
        finite = np.abs(np.concatenate([pe[:, i] for pe in errors.values()]))
        finite = finite[np.isfinite(finite) & (finite > 0)]
        ax.set_yscale("log")
        ax.set_ylim(max(float(finite.min()) if finite.size else 1e-6, 1e-7), float(np.nanmax(bound[:, i])) * 1.5)
        ax.set_ylabel(f"$|p_{{e,{i + 1}}}|$ [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
    return fig


def compared_torques_figure(t: np.ndarray, torques: dict[str, np.ndarray], onset: float = math.inf,
                            title: str = "Commanded torques") -> Figure:
    """u_i(t) of several runs (``torques``: label -> (N, n)); the start-up spike is clipped off the axis."""
    first = next(iter(torques.values()))
    fig, axes = _figure(first.shape[1], 1, title, t)
    for i in _joint_rows(first):
        ax = axes[i, 0]
        for (label, u), colour in zip(torques.items(), COMPARISON_COLOURS):
            ax.plot(t, u[:, i], color=colour, lw=1.0, label=label)
        _clip_spike(ax, t, np.stack([u[:, i] for u in torques.values()], axis=1))
        _style(ax, f"$u_{i + 1}$ [N m]", onset)
    return fig


def before_after_errors_figure(t: np.ndarray, pe_before: np.ndarray, pe_after: np.ndarray, bound: np.ndarray,
                               title: str) -> Figure:
    """|p_e,i(t)| with the initial and the tuned gains against the requirement bound (1 - m) alpha_req(t)."""
    return compared_errors_figure(t, {"initial gains": pe_before, "tuned gains": pe_after}, bound, title,
                                  "allowed |p_e| (requirement)")


def paired_metrics_figure(a: dict[str, np.ndarray], b: dict[str, np.ndarray], label_a: str, label_b: str,
                          metrics: Sequence[tuple[str, str, bool]] = (("ise", "ISE [rad$^2$ s]", True),
                                                                      ("fuel", r"fuel [N$^2$ m$^2$ s]", True),
                                                                      ("margin", "envelope margin", False))) -> Figure:
    """Scenario-by-scenario scatter of metrics under two candidates (columns keyed by metric name, rows
    matched by ``index``), with the diagonal: points below it favour B for costs, above it for the margin."""
    common, ia, ib = np.intersect1d(a["index"], b["index"], return_indices=True)
    fig = Figure(figsize=(4.2 * len(metrics), 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    fig.suptitle(f"{label_a} vs {label_b}: {common.size} paired scenarios (below the diagonal: lower under "
                 f"{label_b})", fontsize="large")
    for ax, (name, axis_label, log) in zip(axes, metrics):
        x, y = np.asarray(a[name], float)[ia], np.asarray(b[name], float)[ib]
        ok = np.isfinite(x) & np.isfinite(y) & ((x > 0) & (y > 0) if log else True)
        ax.scatter(x[ok], y[ok], s=6, alpha=0.5, color=SIGNAL_COLOUR, linewidths=0)
        if ok.any():
            lo, hi = float(min(x[ok].min(), y[ok].min())), float(max(x[ok].max(), y[ok].max()))
            ax.plot([lo, hi], [lo, hi], color="0.3", lw=1, ls="--", label="equal")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(f"{axis_label}, {label_a}")
        ax.set_ylabel(f"{axis_label}, {label_b}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
    return fig


def front_figure(fuel: np.ndarray, fuel_ci: np.ndarray, ise: np.ndarray, ise_ci: np.ndarray, labels: Sequence[str],
                 validated: Sequence[bool], title: str) -> Figure:
    """The trade-off front: held-out change of mean ISE against that of mean fuel (%, paired against the initial
    gains, drawn at the origin), each point with its 95 % intervals (``*_ci``: (points, 2), relative) and its
    label (its budget); a point not validated by the accurate integrator is drawn hollow."""
    fig = Figure(figsize=(7.5, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    fig.suptitle(title, fontsize="large")
    x, y = 100 * np.asarray(fuel, float), 100 * np.asarray(ise, float)
    xerr = np.abs(100 * np.asarray(fuel_ci, float).T - x)
    yerr = np.abs(100 * np.asarray(ise_ci, float).T - y)
    ax.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="-", color=SIGNAL_COLOUR, ecolor="0.6", lw=1.2, capsize=3)
    for xi, yi, label, ok in zip(x, y, labels, validated):
        ax.plot(xi, yi, "o", ms=7, color=SIGNAL_COLOUR, mfc=SIGNAL_COLOUR if ok else "white")
        ax.annotate(label, (xi, yi), textcoords="offset points", xytext=(6, 6), fontsize="small")
    ax.plot(0.0, 0.0, "s", ms=8, color="0.3", label="initial gains (the paper's)")
    ax.set_xlabel("mean fuel on the held-out set, change against the initial gains [%]")
    ax.set_ylabel("mean ISE on the held-out set, change [%]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return fig
