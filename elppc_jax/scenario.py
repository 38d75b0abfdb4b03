"""Scenario pytree: everything about one closed-loop run that is not a controller gain.

Batches are the same pytree with a leading axis on every leaf (``stack_scenarios``). The paper's three cases of
section IV are built in as ``paper-a`` (stabilisation, no faults), ``paper-b`` (stabilisation with the faults of
eq. 50) and ``paper-c`` (tracking eq. 51 with those faults).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import numpy as np

from .faults import AdditiveFault, FaultSchedule
from .friction import LuGreParams
from .plant import PlantParams
from .reference import Reference


class Scenario(NamedTuple):
    """Initial state p(0), p'(0) (n,), reference, fault schedule, plant and friction parameters."""

    p0: np.ndarray
    pdot0: np.ndarray
    reference: Reference
    faults: FaultSchedule
    plant: PlantParams
    friction: LuGreParams


def _full(n: int, value: float) -> np.ndarray:
    return np.full(n, value, dtype=np.float64)


def no_additive_fault(n: int) -> AdditiveFault:
    return AdditiveFault(*(_full(n, 0.0) for _ in range(4)))


def no_faults(n: int) -> FaultSchedule:
    """B = I, u_b = 0, b_underline = 1 throughout (section IV-B-1)."""
    one = np.float64(1.0)
    return FaultSchedule(np.float64(np.inf), _full(n, 1.0), _full(n, 1.0), one, one,
                         no_additive_fault(n), no_additive_fault(n))


def paper_faults(n: int = 2) -> FaultSchedule:
    """Eq. (50): B = I, u_b = 2 sin t - 1 before t = 10; B = diag(0.3, 0.2), u_b = cos t + 2 after;
    b_underline = 1 before, 0.1 after. u_b acts on every joint."""
    B_after = np.array([0.3, 0.2]) if n == 2 else _full(n, 0.3)
    return FaultSchedule(
        onset=np.float64(10.0), B_before=_full(n, 1.0), B_after=B_after,
        b_low_before=np.float64(1.0), b_low_after=np.float64(0.1),
        additive_before=AdditiveFault(_full(n, -1.0), _full(n, 2.0), _full(n, 1.0), _full(n, 0.0)),
        additive_after=AdditiveFault(_full(n, 2.0), _full(n, 1.0), _full(n, 1.0), _full(n, np.pi / 2)))


def paper_plant() -> PlantParams:
    """m1 = 0.5, m2 = 1.5 kg, l1 = 1.0, l2 = 0.8 m, g = 9.8 (section IV-B)."""
    return PlantParams(np.array([0.5, 1.5]), np.array([1.0, 0.8]), np.float64(9.8))


def paper_friction(n: int = 2) -> LuGreParams:
    """chi0 = 280, chi1 = 1, chi2 = 0.017, Fc = 0.22, Fs = 0.39, ps = 0.1 per joint (eq. 49)."""
    return LuGreParams(_full(n, 280.0), _full(n, 1.0), _full(n, 0.017), _full(n, 0.22), _full(n, 0.39),
                       _full(n, 0.1))


def set_point(values: Sequence[float]) -> Reference:
    n = len(values)
    return Reference(np.asarray(values, dtype=np.float64), _full(n, 0.0), _full(n, 0.0), _full(n, 0.0))


def paper_tracking_reference() -> Reference:
    """Eq. (51): p_d = [sin(0.5 t), cos(0.5 t)]."""
    return Reference(_full(2, 0.0), _full(2, 1.0), _full(2, 0.5), np.array([0.0, np.pi / 2]))


def paper_case(name: str) -> Scenario:
    """The built-in cases of section IV; all start at p(0) = [2, -2], p'(0) = 0."""
    p0, pdot0 = np.array([2.0, -2.0]), np.zeros(2)
    cases = {
        "paper-a": lambda: Scenario(p0, pdot0, set_point([0.0, 0.0]), no_faults(2), paper_plant(), paper_friction()),
        "paper-b": lambda: Scenario(p0, pdot0, set_point([0.0, 0.0]), paper_faults(), paper_plant(), paper_friction()),
        "paper-c": lambda: Scenario(p0, pdot0, paper_tracking_reference(), paper_faults(), paper_plant(),
                                    paper_friction()),
    }
    if name not in cases:
        raise ValueError(f"case: unknown case {name!r}; allowed: {', '.join(sorted(cases))}")
    return cases[name]()


PAPER_CASES = ("paper-a", "paper-b", "paper-c")


def stack_scenarios(scenarios: Sequence[Scenario]) -> Scenario:
    """Batch of scenarios: every leaf gets a leading axis."""
    return jax.tree.map(lambda *leaves: np.stack([np.asarray(x) for x in leaves]), *scenarios)


def concatenate_batches(*batches: Scenario) -> Scenario:
    """One batch of the rows of ``batches``, in order (every leaf concatenated along its leading axis)."""
    return jax.tree.map(lambda *leaves: np.concatenate([np.asarray(x) for x in leaves]), *batches)


def scenario_at(batch: Scenario, index: int) -> Scenario:
    """Row ``index`` of a batch."""
    return jax.tree.map(lambda x: np.asarray(x)[index], batch)


def batch_size(batch: Scenario) -> int:
    return int(np.shape(batch.p0)[0])
