"""The controllers of the comparison harness, by name; each is a ``ControllerLaw`` (same signature)."""

from __future__ import annotations

from .controller import ControllerLaw, paper_controller_law, paper_law_per_joint
from .log_ppc import log_ppc_law
from .pd_gravity import pd_gravity_law

CONTROLLERS: dict[str, ControllerLaw] = {
    "paper": paper_controller_law,       # the paper's adaptive fault-tolerant BLF controller, eqs. (15), (28)-(30)
    "log-ppc": log_ppc_law,              # Bechlioulis & Rovithakis (2008) log-transformation PPC, same envelope
    "pd": pd_gravity_law,                # PD with gravity compensation
}
CONTROLLER_NAMES = tuple(CONTROLLERS)
# Laws with a native per-joint form (the fast path, per_joint.py); the others run through their vector form.
PER_JOINT_LAWS: dict[str, ControllerLaw] = {"paper": paper_law_per_joint}


def controller_law(name: str) -> ControllerLaw:
    """The law registered under ``name``; a ValueError naming the allowed names otherwise."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller = {name!r}: expected one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]
