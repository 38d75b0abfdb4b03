"""The tables of ``elppc simulate``'s config file: [simulation] (defaults from ``SimConfig`` and the integrators'
declared ``SETTINGS``), [gains] (``paper_gains()``) and [scenario...] (the built-in case). The [tune], [sweep] and
[falsify] tables are declared beside their readers; ``tuning.documents`` joins them into whole files."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Mapping

import numpy as np

from elppc_jax import CONTROLLER_NAMES, INTEGRATORS, PAPER_CASES, TWO_LINK, SimConfig, paper_case, paper_gains
from elppc_jax.integrators import options, time_models
from elppc_jax.sim_config import DTYPES

from .schema import NUMBER, INTEGER, STRING, TABLE, JOINTS, DEFAULT_CASE, Check, POSITIVE, FRACTION, POSITIVE_BOUNDED, \
    NON_NEGATIVE_BOUNDED, BOUNDED, Field, Table


# --------------------------------------------------------------------------------------------- [simulation]

_SIM = SimConfig()


def _integrator_settings() -> tuple[Field, ...]:
    """The [simulation] keys the integrators read (``AbstractIntegrator.SETTINGS``), in registry order: the
    first integrator that declares a key gives its default, unit, range and help; the help of ``dt`` lists each
    integrator's own default step."""
    out: dict[str, Field] = {}
    for cls in INTEGRATORS.values():
        for s in cls.SETTINGS:
            if s.key not in out:
                out[s.key] = Field(s.key, INTEGER if s.integer else NUMBER, getattr(cls(), s.attribute), s.unit,
                                   Check(s.ok, s.allowed), s.help)
    steps = ", ".join(f"{cls.name} {cls().dt:g}" for cls in INTEGRATORS.values()
                      if any(s.key == "dt" for s in cls.SETTINGS) and cls.option == cls.name)
    out["dt"] = replace(out["dt"], help=f"{out['dt'].help}; default per integrator: {steps}")
    return tuple(out.values())


_INTEGRATOR_FIELDS = _integrator_settings()

SIMULATION = Table((
    _INTEGRATOR_FIELDS[0],
    Field("horizon", NUMBER, _SIM.horizon, "s", POSITIVE, "simulated time T"),
    Field("sample_interval", NUMBER, _SIM.sample_interval, "s", POSITIVE,
          "output interval of the trajectories, a whole multiple of dt"),
    Field("dtype", STRING, _SIM.dtype, choices=DTYPES, help="floating-point type of the simulation"),
    Field("integrator", STRING, _SIM.integrator.option, choices=options(),
          help="; ".join(f"{cls.option}: {cls.summary}" for cls in INTEGRATORS.values() if cls.option == cls.name)),
    Field("time_model", STRING, _SIM.time_model, choices=time_models(),
          help="the paper's continuous loop, or a controller every controller_period with ZOH torque"),
    *_INTEGRATOR_FIELDS[1:],
    Field("controller", STRING, _SIM.controller, choices=CONTROLLER_NAMES,
          help="the control law: the paper's, the log-barrier PPC or the PD baseline"),
), help="how the loop is simulated")
"""The [simulation] table of ``elppc simulate``; [tune] and [sweep] take some of its keys."""


# ---------------------------------------------------------------------------------------- [gains], [scenario]


def _numbers_like(default: Any, name: str, unit: str, check: Check, help: str) -> Field:
    """A NUMBER field shaped like the built-in value ``default``: one number, or one per joint."""
    size = np.size(default)
    shape = None if np.ndim(default) == 0 else (JOINTS if size == TWO_LINK.n_joints and name != "mu_hat0" else size)
    return Field(name, NUMBER, np.asarray(default, dtype=np.float64), unit, check, help, shape=shape)


def _tree_table(tree: Any, notes: Mapping[str, tuple], help: str) -> Table:
    """A Table for the leaves of a Gains or Scenario NamedTuple (defaults: ``tree``'s values), with
    ``notes[name] = (unit, check, help)`` for leaves and ``(help, notes)`` for NamedTuple sub-tables."""
    out = []
    for name, value in zip(tree._fields, tree):
        note = notes[name]
        if hasattr(value, "_fields"):
            out.append(Field(name, TABLE, help=note[0], table=_tree_table(value, note[1], note[0])))
        else:
            out.append(_numbers_like(value, name, *note))
    return Table(tuple(out), help)


_GAINS_NOTES = {
    "K1": ("", POSITIVE_BOUNDED, "virtual control gain, eq. (15)"),
    "K2": ("", POSITIVE_BOUNDED, "torque gain, eq. (28)"),
    "gamma": ("1/s", POSITIVE_BOUNDED,
              "envelope rate, eq. (5): alpha = (alpha0 - alpha_inf) exp(-gamma t) + alpha_inf"),
    "sigma0": ("", POSITIVE_BOUNDED, "smoothing of the near-sign terms of eqs. (28)-(29)"),
    "alpha0": ("rad", POSITIVE_BOUNDED, "envelope at t = 0; > alpha_inf and > |p(0) - p_d(0)| on every joint"),
    "alpha_inf": ("rad", POSITIVE_BOUNDED, "envelope as t -> infinity"),
    "c0": ("", POSITIVE_BOUNDED, "tracking differentiator, eq. (30)"),
    "c1": ("", POSITIVE_BOUNDED, "tracking differentiator, eq. (30)"),
    "c2": ("", POSITIVE_BOUNDED, "tracking differentiator, eq. (30)"),
    "mu_hat0": ("", NON_NEGATIVE_BOUNDED, "mu1_hat(0), mu2_hat(0) of the adaptive laws, eq. (29)"),
}

_WAVE = {"constant": ("N m", BOUNDED, "u_b,i = constant + amplitude sin(frequency t + phase)"),
         "amplitude": ("N m", BOUNDED, ""), "frequency": ("rad/s", BOUNDED, ""), "phase": ("rad", BOUNDED, "")}

_SCENARIO_NOTES = {
    "p0": ("rad", BOUNDED, "initial joint angles, from the downward vertical"),
    "pdot0": ("rad/s", BOUNDED, "initial joint velocities"),
    "reference": ("p_d,i(t) = offset + amplitude sin(frequency t + phase), eq. (51)", {
        "offset": ("rad", BOUNDED, ""), "amplitude": ("rad", BOUNDED, ""), "frequency": ("rad/s", BOUNDED, ""),
        "phase": ("rad", BOUNDED, "")}),
    "faults": ("eq. (50): u_actual = B u + u_b, switching once at onset", {
        "onset": ("s", Check(lambda x: not math.isnan(x), "a time, or inf for never"), "fault time t_f"),
        "B_before": ("", FRACTION, "actuator effectiveness before t_f, >= b_low_before"),
        "B_after": ("", FRACTION, "actuator effectiveness from t_f on, >= b_low_after"),
        "b_low_before": ("", FRACTION, "lower bound of B known to the controller before t_f"),
        "b_low_after": ("", FRACTION, "lower bound of B known to the controller from t_f on"),
        "additive_before": ("additive fault before t_f", _WAVE),
        "additive_after": ("additive fault from t_f on", _WAVE)}),
    "plant": ("point masses at the link ends (section IV-B)", {
        "masses": ("kg", POSITIVE_BOUNDED, "m1, m2"), "lengths": ("m", POSITIVE_BOUNDED, "l1, l2"),
        "g": ("m/s^2", NON_NEGATIVE_BOUNDED, "gravity")}),
    "friction": ("LuGre joint friction, eq. (49)", {
        "chi0": ("N m/rad", POSITIVE_BOUNDED, "bristle stiffness"),
        "chi1": ("N m s/rad", NON_NEGATIVE_BOUNDED, "bristle damping"),
        "chi2": ("N m s/rad", NON_NEGATIVE_BOUNDED, "viscous coefficient"),
        "Fc": ("N m", POSITIVE_BOUNDED, "Coulomb level"),
        "Fs": ("N m", POSITIVE_BOUNDED, "static level, >= Fc (a lower one is warned about: no Stribeck dip)"),
        "ps": ("rad/s", POSITIVE_BOUNDED, "Stribeck velocity")}),
}

GAINS = _tree_table(paper_gains(TWO_LINK.n_joints), _GAINS_NOTES,
                    "controller gains (defaults: the paper's, section IV-B)")
"""The [gains] table: the fields of ``Gains``; per-joint fields take one number per joint or one for all."""

SCENARIO = _tree_table(paper_case(DEFAULT_CASE), _SCENARIO_NOTES,
                       f"the scenario (defaults: those of `case`, shown for {DEFAULT_CASE})")
"""The [scenario] table and its sub-tables: the fields of ``Scenario``."""

SIMULATE = Table((
    Field("case", STRING, DEFAULT_CASE, choices=PAPER_CASES, help="the built-in case the tables below override"),
    Field("simulation", TABLE, help=SIMULATION.help, table=SIMULATION),
    Field("gains", TABLE, help=GAINS.help, table=GAINS),
    Field("scenario", TABLE, help=SCENARIO.help, table=SCENARIO),
), help="a config file of elppc simulate")
