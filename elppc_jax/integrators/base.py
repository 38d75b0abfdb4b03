"""The base every integrator derives from (as diffrax's solvers derive from ``AbstractSolver``): its settings,
the capabilities the application asks of it, and the two methods that do the work.

An integrator is a frozen dataclass whose fields are its settings (a step, tolerances). Its class variables and
methods answer every question a caller has about it, so that no caller asks for its type or name:

- what it is: ``name`` (its key in ``INTEGRATORS``), ``option`` (the value of the [simulation] ``integrator`` key
  and of ``--integrator``), ``time_model`` ("continuous": the paper's loop; "sampled": a controller with
  zero-order hold), ``adaptive`` (no fixed step), ``label`` (what it is called in reports), ``summary`` (one
  line of help), ``describe()`` (its label with its settings);
- how it runs: ``compiler_options`` (XLA options its programs need), ``shardable`` (may run under
  ``shard_map``), ``dt`` (its step, or first step), ``n_steps(horizon)``;
- how far it is trusted: ``trust_metrics`` (the names of the metrics it fills in), ``trust_flags(row)`` (which
  of them flag one scenario's metrics), ``gap_threshold`` (the fuel quadrature gap above which a result is
  suspect) and ``gap_tolerance`` (the rise of that gap the tuner accepts in a step);
- what it is checked against: ``finer(factor)`` (the same scheme at 1/factor of its step; None when adaptive)
  and ``reference(rtol, atol)`` (the accurate counterpart: the one definition of "validated" for every
  integrator and time model), ``alternative`` (the option to try where its trust flags fire) and
  ``fuel_gap_meaning`` (what its fuel quadrature gap measures, for warnings);
- how it is written down: ``SETTINGS`` (the [simulation] keys it reads, with unit, range and help),
  ``settings()`` (their values) and ``from_settings(values, given)`` (the integrator those values describe);
- the work: ``validate(config)`` (a ValueError naming the setting) and ``integrate(plant, controller, config,
  execution, gains, scenario, record) -> (Trajectory or None, Metrics)`` for one scenario, traceable.

Adding an integrator is one file with a subclass and one line in ``INTEGRATORS`` (``integrators/__init__.py``):
Python, TOML, the command line, the step check, the tuner, sweeps and falsify read it from there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Collection, Mapping, NamedTuple, Optional, Protocol

if TYPE_CHECKING:
    from ..controllers import Controller
    from ..execution import Execution
    from ..gains import Gains
    from ..metrics import Metrics
    from ..plant import Plant
    from ..scenario import Scenario
    from ..trajectory import Trajectory

CHATTER_THRESHOLD = 0.0
"""x2 sign-change fraction above which a fixed-step result is suspect: exactly 0 at the paper's gains."""


class RunLength(Protocol):
    """What an integrator reads of the run's settings (``SimConfig`` provides it)."""

    @property
    def horizon(self) -> float: ...

    @property
    def sample_interval(self) -> float: ...

    @property
    def dtype(self) -> str: ...

    @property
    def n_samples(self) -> int: ...


class Setting(NamedTuple):
    """One [simulation] key an integrator reads: its name, the integrator attribute it sets, the unit, the
    rule (``ok``) with its text ("allowed range is <allowed>"), one line of help, and whether it is an integer."""

    key: str
    attribute: str
    unit: str
    ok: Callable[[float], bool]
    allowed: str
    help: str
    integer: bool = False


POSITIVE_SECONDS = (lambda x: 0 < x < math.inf, "> 0 and finite")
STEP = Setting("dt", "dt", "s", *POSITIVE_SECONDS, "step of a fixed-step integrator (the first step of an "
               "adaptive one); starts near the envelope need a smaller one")
"""The key every integrator reads: its step (fixed-step) or first step (adaptive)."""


@dataclass(frozen=True)
class AbstractIntegrator:
    """The base of every integrator (module docstring). Subclasses set the class variables, the fields of their
    settings, and implement ``validate`` and ``integrate``; the defaults below are those of a fixed-step scheme
    without trust metrics."""

    name: ClassVar[str]
    option: ClassVar[str]
    time_model: ClassVar[str]
    label: ClassVar[str]
    summary: ClassVar[str]
    adaptive: ClassVar[bool] = False
    compiler_options: ClassVar[Optional[dict]] = None
    shardable: ClassVar[bool] = True
    trust_metrics: ClassVar[tuple[str, ...]] = ()
    gap_threshold: ClassVar[float] = math.inf
    gap_tolerance: ClassVar[float] = 1e-3
    alternative: ClassVar[Optional[str]] = None
    fuel_gap_meaning: ClassVar[str] = "the fuel quadrature gap is"
    SETTINGS: ClassVar[tuple[Setting, ...]] = (STEP,)

    @property
    def dt(self) -> float:
        """The step (s), or the first step of an adaptive integrator."""
        raise NotImplementedError

    def n_steps(self, horizon: float) -> int:
        """Nominal steps of ``dt`` over ``horizon`` seconds, at least 1 (an adaptive integrator's: it only
        normalises metrics; ``FixedStep`` counts its real steps)."""
        return max(1, int(round(horizon / self.dt)))

    def validate(self, config: RunLength) -> None:
        """ValueError naming the setting if this integrator cannot run ``config``."""
        raise NotImplementedError

    def integrate(self, plant: "Plant", controller: "Controller", config: RunLength, execution: "Execution",
                  gains: "Gains", scenario: "Scenario", record: bool) -> tuple[Optional["Trajectory"], "Metrics"]:
        """One scenario over [0, T]: (trajectory on the output grid, or None without ``record``; metrics)."""
        raise NotImplementedError

    # ---------------------------------------------------------------------------------------------- checks

    def finer(self, factor: int = 2) -> Optional["AbstractIntegrator"]:
        """The same scheme at 1/``factor`` of its step; None for an adaptive integrator."""
        raise NotImplementedError

    def reference(self, rtol: float, atol: float) -> "AbstractIntegrator":
        """The accurate counterpart at relative / absolute tolerances ``rtol`` / ``atol``: what a result of this
        integrator is validated against."""
        raise NotImplementedError

    def trust_flags(self, row: Mapping[str, Any]) -> list[str]:
        """The trust metrics (of ``trust_metrics``) that flag the scenario metrics ``row`` (a mapping from
        metric name to value; a missing or None value does not flag): the x2 sign-change fraction above
        ``CHATTER_THRESHOLD``, the fuel quadrature gap above ``gap_threshold``."""
        limits = {"x2_sign_change_fraction": CHATTER_THRESHOLD, "fuel_quadrature_gap": self.gap_threshold}
        return [name for name in self.trust_metrics if row.get(name) is not None and row[name] > limits[name]]

    def describe(self) -> str:
        """One line for reports, e.g. ``fixed-step RK4 at dt = 0.0005 s``."""
        return f"{self.label} at dt = {self.dt:g} s"

    @property
    def step_text(self) -> str:
        """The setting that sets its accuracy, e.g. ``dt = 0.0005 s``."""
        return f"dt = {self.dt:g} s"

    # -------------------------------------------------------------------------------------------- settings

    def settings(self) -> dict[str, Any]:
        """The values of its [simulation] keys (``SETTINGS``)."""
        return {s.key: getattr(self, s.attribute) for s in self.SETTINGS}

    @classmethod
    def from_settings(cls, values: Mapping[str, Any], given: Collection[str] = (),
                      where: str = "simulation") -> "AbstractIntegrator":
        """The integrator of ``values`` (every key of ``SETTINGS`` present, already range-checked); ``given``:
        the keys the user set (an integrator may use its own default for a key left out). ValueError naming
        ``<where>.<key>`` where the values do not fit together."""
        defaults = cls()  # type: ignore[call-arg]
        return cls(**{s.attribute: values[s.key] if s.key in given else getattr(defaults, s.attribute)
                      for s in cls.SETTINGS})  # type: ignore[call-arg]

