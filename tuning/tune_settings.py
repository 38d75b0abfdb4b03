"""The settings of a tuning run, at the bottom of ``tuning``'s layers (they import no computation): ``TuneConfig``
(the optimiser and its acceptance rules, the simulation it tunes on), ``AdversarialConfig`` (robust tuning's
rounds) and ``TuneRunConfig`` (the scenario sets and the validation around a run). The [tune] reader
(``tuning.tune_config``) builds them; the tuner (``tuning.tune``), robust tuning (``tuning.adversarial``) and the
run (``tuning.tune_run``) take them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from elppc_jax import ImplicitKick, SimConfig

from .checks import is_count, require
from .objective import ObjectiveConfig
from .parameters import ParameterSpec
from .requirements import METRICS
from .sampling import ScenarioDistribution

GRADIENT_MODES = ("auto", "forward", "reverse")
TUNE_DT = 2e-3            # s, the implicit-kick step of the search (validated by Kvaerno5; docs/tuning.md)


@dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run needs besides the scenario sets."""

    sim: SimConfig = field(default_factory=lambda: SimConfig(ImplicitKick(TUNE_DT), horizon=20.0))
    spec: ParameterSpec = field(default_factory=ParameterSpec)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    iterations: int = 30
    learning_rate: float = 0.3
    clip_norm: float = 1.0
    tolerance: float = 1e-4
    patience: int = 3
    max_rejections: int = 5
    gradient_mode: str = "auto"
    explode_factor: float = 1e3
    trust_tolerance: float = 1e-4
    gap_tolerance: Optional[float] = None     # None: the integrator's own (``gap_tolerance``)
    ascent_tolerance: float = 0.01
    chaos_factor: float = 100.0
    line_search: tuple = (2.0, 1.0, 0.5, 0.25, 0.125, 0.0625)
    quasi_newton: bool = True
    quasi_newton_tolerance: float = 1e-6

    def __post_init__(self):
        if self.gap_tolerance is None:
            object.__setattr__(self, "gap_tolerance", self.sim.integrator.gap_tolerance)
        if self.gradient_mode not in GRADIENT_MODES:
            raise ValueError(f"tune.gradient_mode = {self.gradient_mode!r}: allowed: {', '.join(GRADIENT_MODES)}")
        require(self, "tune", ("iterations", "max_rejections", "patience"), is_count, "an integer >= 0")
        require(self, "tune", ("learning_rate", "clip_norm", "explode_factor", "chaos_factor"), lambda v: v > 0,
                "> 0")
        require(self, "tune", ("trust_tolerance", "gap_tolerance", "ascent_tolerance", "tolerance",
                               "quasi_newton_tolerance"), lambda v: v >= 0, ">= 0")
        if not isinstance(self.quasi_newton, bool):
            raise ValueError(f"tune.quasi_newton = {self.quasi_newton!r}: allowed values are true and false")
        object.__setattr__(self, "line_search", tuple(float(f) for f in self.line_search))
        if any(not (0 < f <= 4) for f in self.line_search) or len(set(self.line_search)) != len(self.line_search):
            raise ValueError(f"tune.line_search = {list(self.line_search)}: distinct step factors in (0, 4] "
                             "(or empty: one candidate per value-and-gradient, halved on rejection)")

    @property
    def trust_tolerances(self) -> np.ndarray:
        """Tolerances of the two trust metrics (x2 chatter fraction, fuel quadrature gap), see ``worse_trust``."""
        return np.array([self.trust_tolerance, self.gap_tolerance])


@dataclass(frozen=True)
class AdversarialConfig:
    """``rounds`` tuning rounds (0: plain tuning), each after a search of ``starts`` starts x ``iterations`` steps
    (learning rate ``learning_rate``, starts from the stream ``seed``) that adds its ``add`` worst points for
    ``objective``: the requirement margin (default) or one of the tuner's requirement metrics (the found
    scenarios then hold that metric no worse than the initial gains, each; ``RequirementSettings.on_constraints``)."""

    rounds: int = 0
    add: int = 4
    starts: int = 32
    iterations: int = 10
    learning_rate: float = 0.05
    seed: int = 2
    objective: str = "margin"

    def __post_init__(self):
        if self.objective not in ("margin",) + METRICS:
            raise ValueError(f"tune.adversarial.objective = {self.objective!r}: allowed values are margin, "
                             f"{', '.join(METRICS)}")
        require(self, "tune.adversarial", ("rounds", "seed"), is_count, "an integer >= 0")
        require(self, "tune.adversarial", ("add", "starts"), lambda v: is_count(v) and v >= 1, "an integer >= 1")
        require(self, "tune.adversarial", ("iterations",), is_count, "an integer >= 0")
        require(self, "tune.adversarial", ("learning_rate",), lambda v: 0 < v < float("inf"), "> 0 and finite")


@dataclass(frozen=True)
class TuneRunConfig:
    """A tuning run: the optimiser settings and the seeded training and held-out sets. The training set is the
    paper's three cases plus ``n_train_random`` scenarios drawn with ``train_seed``; the held-out set is
    ``n_heldout`` scenarios drawn with ``heldout_seed`` (never seen by the optimiser). The held-out result is
    checked against Kvaerno5 at ``accurate_rtol``/``accurate_atol`` (``accurate_check``: every held-out scenario
    RK4 does not trust, up to ``n_accurate``, and a seeded sample of ``n_accurate_sample`` of the others); an
    estimated relative change of the set's mean ISE, mean fuel or hard margin above ``validation_tolerance``
    marks the result as not validated.
    ``n_trust_probe`` further scenarios from the training seed (indices after the training ones) are simulated,
    metrics only, at every candidate step, and a step on which RK4 is less trusted on any of them than at the
    start (either trust metric), or that loses the requirement on one of them, is rejected (docs/tuning.md)."""

    tune: TuneConfig = field(default_factory=TuneConfig)
    distribution: ScenarioDistribution = field(default_factory=ScenarioDistribution)
    adversarial: AdversarialConfig = field(default_factory=AdversarialConfig)
    n_train_random: int = 61
    train_seed: int = 0
    n_heldout: int = 1000
    heldout_seed: int = 1
    n_trust_probe: int = 64
    n_accurate: int = 64
    n_accurate_sample: int = 8
    validation_tolerance: float = 0.01
    accurate_rtol: float = 1e-6
    accurate_atol: float = 1e-8

    def __post_init__(self):
        require(self, "tune", ("n_train_random", "n_heldout", "n_accurate", "n_accurate_sample", "train_seed",
                               "heldout_seed", "n_trust_probe"),
                is_count, "an integer >= 0")
        if self.n_heldout < 1:
            raise ValueError("tune.n_heldout = 0: allowed range is >= 1")
        require(self, "tune", ("accurate_rtol",), lambda v: 0 < v < 1, "(0, 1)")      # as the [tune] schema
        require(self, "tune", ("accurate_atol", "validation_tolerance"), lambda v: v > 0, "> 0")
        if self.adversarial.rounds and self.adversarial.seed == self.heldout_seed:
            raise ValueError(f"tune.adversarial.seed = {self.adversarial.seed}: must differ from tune.heldout_seed "
                             f"(the search would start from the held-out scenarios)")
        if self.train_seed == self.heldout_seed:
            raise ValueError(f"tune.heldout_seed = {self.heldout_seed}: must differ from tune.train_seed (the "
                             f"held-out set would repeat the training set)")
