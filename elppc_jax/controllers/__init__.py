"""The controllers of the comparison harness, by name; each is a ``Controller`` value (its law, of the common
signature ``ControllerLaw``, and what the integrators ask of it)."""

from __future__ import annotations

from ._base import Controller, ControllerLaw, ControllerOutput, ControllerState, ImplicitGain, LawInputs, \
    linear_gain, stateless_output
from .log_ppc import log_ppc_law
from .paper import paper_implicit_gain, paper_law, virtual_control
from .pd_gravity import pd_gravity_law

PAPER = Controller("paper", paper_law, paper_implicit_gain,
                   summary="the paper's adaptive fault-tolerant BLF controller, eqs. (15), (28)-(30)")
LOG_PPC = Controller("log-ppc", log_ppc_law,
                     summary="Bechlioulis & Rovithakis (2008) log-transformation PPC, same envelope")
PD = Controller("pd", pd_gravity_law, ends_at_crossing=False,      # PD ignores the envelope: defined outside it
                summary="PD with gravity compensation")

CONTROLLERS: dict[str, Controller] = {c.name: c for c in (PAPER, LOG_PPC, PD)}
"""Every controller by the name of the [simulation] ``controller`` key and of ``--controller``."""
CONTROLLER_NAMES = tuple(CONTROLLERS)


def controller(name: str) -> Controller:
    """The controller registered under ``name``; a ValueError naming the allowed names otherwise."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller = {name!r}: expected one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


__all__ = ["CONTROLLERS", "CONTROLLER_NAMES", "Controller", "ControllerLaw", "ControllerOutput", "ControllerState",
           "ImplicitGain", "LawInputs", "LOG_PPC", "PAPER", "PD", "controller", "linear_gain", "log_ppc_law",
           "paper_law", "pd_gravity_law", "stateless_output", "virtual_control"]
