"""The controllers of the comparison harness, by name; each is a ``ControllerLaw`` (same signature)."""

from __future__ import annotations

from ._base import ControllerLaw, ControllerOutput, ControllerState, ImplicitGain, linear_gain, stateless_output
from .log_ppc import log_ppc_law
from .paper import paper_implicit_gain, paper_law, virtual_control
from .pd_gravity import pd_gravity_law

CONTROLLERS: dict[str, ControllerLaw] = {
    "paper": paper_law,                  # the paper's adaptive fault-tolerant BLF controller, eqs. (15), (28)-(30)
    "log-ppc": log_ppc_law,              # Bechlioulis & Rovithakis (2008) log-transformation PPC, same envelope
    "pd": pd_gravity_law,                # PD with gravity compensation
}
CONTROLLER_NAMES = tuple(CONTROLLERS)


IMPLICIT_GAINS = {paper_law: paper_implicit_gain, log_ppc_law: linear_gain, pd_gravity_law: linear_gain}
"""Each law's ``ImplicitGain`` (what the implicit-kick integrator solves for implicitly), by law."""


def implicit_gain(law: ControllerLaw):
    """The ``ImplicitGain`` function of ``law``: (output, state, gains, b_underline) -> ImplicitGain. A law not
    registered in ``IMPLICIT_GAINS`` gets ``linear_gain`` (its -K2 x2 implicit, the rest explicit)."""
    return IMPLICIT_GAINS.get(law, linear_gain)


DEFINED_OUTSIDE_ENVELOPE = frozenset({pd_gravity_law})
"""Laws that stay defined when |p_e,i| >= alpha_i (PD ignores the envelope); the others have a barrier (the
paper's BLF, eq. 15; log-PPC's artanh), undefined there, so a crossing ends their run."""


def ends_at_crossing(law: ControllerLaw) -> bool:
    """Whether a run of ``law`` ends where the error crosses the envelope (``elppc_jax.metrics.init_carry``):
    True unless the law is in ``DEFINED_OUTSIDE_ENVELOPE``, whose runs go on to the horizon, so that their margin
    and costs are the whole run's."""
    return law not in DEFINED_OUTSIDE_ENVELOPE


def controller_law(name: str) -> ControllerLaw:
    """The law registered under ``name``; a ValueError naming the allowed names otherwise."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller = {name!r}: expected one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


__all__ = ["CONTROLLERS", "CONTROLLER_NAMES", "ControllerLaw", "ControllerOutput", "ControllerState",
           "DEFINED_OUTSIDE_ENVELOPE", "IMPLICIT_GAINS", "ImplicitGain", "controller_law", "ends_at_crossing",
           "implicit_gain", "linear_gain", "log_ppc_law", "paper_law", "pd_gravity_law", "stateless_output",
           "virtual_control"]
