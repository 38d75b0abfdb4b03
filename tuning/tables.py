"""The declared tables of every command's config file: [simulation], [gains] and [scenario...] of ``elppc
simulate`` (defaults from ``SimConfig`` and its integrators, ``paper_gains()`` and the built-in case), and, by
name, the [tune] and [sweep] tables declared beside their readers; ``document``, ``show`` and ``load`` of a whole
file (``elppc config --show``)."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from elppc_jax import CONTROLLER_NAMES, PAPER_CASES, RK4, TWO_LINK, Kvaerno5, Sampled, SimConfig, paper_case, paper_gains
from elppc_jax.sim_config import DTYPES

from .schema import NUMBER, INTEGER, STRING, TABLE, JOINTS, COMMANDS, DEFAULT_CASE, Check, POSITIVE, NON_NEGATIVE, FINITE, FRACTION, OPEN_UNIT, AT_LEAST_ONE, POSITIVE_BOUNDED, NON_NEGATIVE_BOUNDED, BOUNDED, Field, Table, check_keys, shown, defaults, annotated_toml


# --------------------------------------------------------------------------------------------- [simulation]

_SIM, _RK4, _SAMPLED, _KVAERNO5 = SimConfig(), RK4(), Sampled(), Kvaerno5()

SIMULATION = Table((
    Field("dt", NUMBER, _RK4.dt, "s", POSITIVE, "RK4 step (the first step of kvaerno5; implicit-kick's default is "
          "1e-3); starts near the envelope need a smaller one"),
    Field("horizon", NUMBER, _SIM.horizon, "s", POSITIVE, "simulated time T"),
    Field("sample_interval", NUMBER, _SIM.sample_interval, "s", POSITIVE,
          "output interval of the trajectories, a whole multiple of dt"),
    Field("dtype", STRING, _SIM.dtype, choices=DTYPES, help="floating-point type of the simulation"),
    Field("integrator", STRING, _SIM.integrator.name, choices=("rk4", "implicit-kick", "kvaerno5"),
          help="fixed-step RK4 (fast), implicit-kick (fixed step, implicit in the torque: no chatter at stiff "
          "gains) or diffrax Kvaerno5 (implicit, adaptive, accurate)"),
    Field("time_model", STRING, _SIM.time_model, choices=("continuous", "sampled"),
          help="the paper's continuous loop, or a controller every controller_period with ZOH torque"),
    Field("controller_period", NUMBER, _SAMPLED.period, "s", POSITIVE,
          "Ts of the sampled time model, a whole multiple of dt"),
    Field("rtol", NUMBER, _KVAERNO5.rtol, "", OPEN_UNIT, "relative tolerance of kvaerno5"),
    Field("atol", NUMBER, _KVAERNO5.atol, "", POSITIVE, "absolute tolerance of kvaerno5"),
    Field("max_adaptive_steps", INTEGER, _KVAERNO5.max_steps, "", AT_LEAST_ONE, "step budget of kvaerno5"),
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


# ------------------------------------------------------------------------------------------------- commands


def document(command: str) -> Table:
    """The schema of a whole config file of ``elppc <command>`` (simulate, tune or sweep)."""
    if command == "simulate":
        return SIMULATE
    if command == "tune":
        from .tune_config import TUNE_TABLE

        return Table((Field("tune", TABLE, help=TUNE_TABLE.help, table=TUNE_TABLE),), "a config file of elppc tune")
    if command == "sweep":
        from .sweep import SWEEP_TABLE

        return Table((Field("sweep", TABLE, help=SWEEP_TABLE.help, table=SWEEP_TABLE),),
                     "a config file of elppc sweep")
    if command == "falsify":
        from .falsify_config import FALSIFY_TABLE

        return Table((Field("falsify", TABLE, help=FALSIFY_TABLE.help, table=FALSIFY_TABLE),),
                     "a config file of elppc falsify")
    raise ValueError(f"command = {command!r}: allowed values are {', '.join(COMMANDS)}")


def show(command: str) -> str:
    """The defaults of ``elppc <command>``'s config file as annotated TOML; ``load`` reads it to the defaults."""
    return annotated_toml(document(command), defaults(document(command)), header=(
        f"Every key of an elppc {command} config with its default: unit; allowed range; help.\n"
        f"Any key may be left out (it keeps this default); unknown keys are errors."))


def load(command: str, data: Mapping[str, Any], source: str = "config") -> Any:
    """A parsed config file of ``elppc <command>`` through that command's reader: an ``Experiment``
    (simulate), a ``TuneRunConfig`` (tune), a ``SweepConfig`` (sweep) or a ``FalsifyRunConfig`` (falsify)."""
    if command == "simulate":
        from .config import experiment_from_dict

        return experiment_from_dict(data, source)
    (key,) = document(command).names
    try:
        check_keys(data, (key,), "")
        table = data.get(key, {})
        if not isinstance(table, Mapping):
            raise ValueError(f"{key} = {shown(table)}: expected a table [{key}]")
        if command == "tune":
            from .tune_config import tune_run_from_table as reader
        elif command == "falsify":
            from .falsify_config import falsify_run_from_table as reader
        else:
            from .sweep import sweep_config_from_table as reader
        return reader(dict(table))
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None
