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

from .objective import ObjectiveConfig
from .parameters import ParameterSpec
from .requirements import METRICS
from .sampling import ScenarioDistribution
from .schema import AT_LEAST_ONE, BOOLEAN, COUNT, INTEGER, NON_NEGATIVE, NUMBER, NUMBERS, OPEN_UNIT, POSITIVE, STRING, \
    Check, check_options, option

GRADIENT_MODES = ("auto", "forward", "reverse")
TUNE_DT = 2e-3            # s, the implicit-kick step of the search (validated by Kvaerno5; docs/tuning.md)


@dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run needs besides the scenario sets."""

    sim: SimConfig = field(default_factory=lambda: SimConfig(ImplicitKick(TUNE_DT), horizon=20.0))
    spec: ParameterSpec = field(default_factory=ParameterSpec)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    iterations: int = option(30, INTEGER, COUNT, help="maximum optimiser iterations")
    learning_rate: float = option(0.3, NUMBER, POSITIVE,
                                  help="Adam's initial step on log(gains), cosine-decayed to 0.1x")
    clip_norm: float = option(1.0, NUMBER, POSITIVE, help="global norm the gradient is clipped to")
    tolerance: float = option(1e-4, NUMBER, NON_NEGATIVE,
                              help="relative loss change below which an Adam iteration is stable")
    patience: int = option(3, INTEGER, COUNT, help="stable iterations in a row that end the run (converged)")
    max_rejections: int = option(5, INTEGER, COUNT, help="rejected steps in a row before the run stalls")
    gradient_mode: str = option("auto", STRING, choices=GRADIENT_MODES,
                                help="auto: forward (jacfwd) for few parameters and scenarios, else reverse")
    explode_factor: float = option(1e3, NUMBER, POSITIVE, help="a gradient norm above this x the running median is "
                                   "not trusted (its direction only is used)")
    trust_tolerance: float = option(1e-4, NUMBER, NON_NEGATIVE, help="rise of RK4's x2 chatter fraction over the "
                                    "start that rejects a step")
    gap_tolerance: Optional[float] = option(None, NUMBER, NON_NEGATIVE, help="rise of the fuel quadrature gap over "
                                            "the start that rejects a step (default: the integrator's, 0.05 for "
                                            "implicit-kick, 1e-3 for rk4)")
    ascent_tolerance: float = option(0.01, NUMBER, NON_NEGATIVE,
                                     help="relative loss rise over the best accepted that rejects a step")
    chaos_factor: float = option(100.0, NUMBER, POSITIVE, help="a candidate whose gradient norm exceeds this x the "
                                 "running median is rejected")
    line_search: tuple = option((2.0, 1.0, 0.5, 0.25, 0.125, 0.0625), NUMBERS,
                                Check(lambda x: 0 < x <= 4, "(0, 4], distinct"),
                                help="step factors tried at once; [] = one candidate, halved on rejection")
    quasi_newton: bool = option(True, BOOLEAN, help="once Adam has converged, go on along projected L-BFGS "
                                "directions until that converges too")
    quasi_newton_tolerance: float = option(1e-6, NUMBER, NON_NEGATIVE, help="the same as tolerance for an L-BFGS "
                                           "iteration (finer: its steps are not Adam's normalised ones)")

    def __post_init__(self):
        if self.gap_tolerance is None:
            object.__setattr__(self, "gap_tolerance", self.sim.integrator.gap_tolerance)
        check_options(self, "tune")
        if len(set(self.line_search)) != len(self.line_search):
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

    rounds: int = option(0, INTEGER, COUNT, help="tuning rounds, each after a worst-case search (0: plain tuning; "
                         "--adversarial K sets 2 when 0)")
    add: int = option(4, INTEGER, AT_LEAST_ONE,
                      help="worst scenarios each search adds as constraint scenarios (--adversarial K)")
    starts: int = option(32, INTEGER, AT_LEAST_ONE, help="starts of each search")
    iterations: int = option(10, INTEGER, COUNT, help="projected Adam steps of each search")
    learning_rate: float = option(0.05, NUMBER, POSITIVE,
                                  help="the search's step, a fraction of each coordinate's range")
    seed: int = option(2, INTEGER, COUNT, help="seed of the searches' starts, != heldout_seed")
    objective: str = option("margin", STRING, choices=("margin",) + METRICS, help="what the searches look for: the "
                            "worst requirement margin, or the worst value of a requirement metric (then held no "
                            "worse on each found scenario)")

    def __post_init__(self):
        check_options(self, "tune.adversarial")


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
    n_train_random: int = option(61, INTEGER, COUNT, help="random training scenarios besides the paper's three cases")
    train_seed: int = option(0, INTEGER, COUNT, help="seed of the training and trust-probe scenarios")
    n_heldout: int = option(1000, INTEGER, AT_LEAST_ONE, help="held-out scenarios")
    heldout_seed: int = option(1, INTEGER, COUNT, help="seed of the held-out scenarios, != train_seed")
    n_trust_probe: int = option(64, INTEGER, COUNT, help="further training-seed scenarios on which every step must "
                                "keep RK4's trust")
    n_accurate: int = option(64, INTEGER, COUNT,
                             help="most held-out scenarios RK4 does not trust re-checked by Kvaerno5")
    n_accurate_sample: int = option(8, INTEGER, COUNT, help="seeded sample of the other held-out scenarios re-checked")
    validation_tolerance: float = option(0.01, NUMBER, POSITIVE, help="relative change of mean ISE, fuel or margin "
                                         "under Kvaerno5 above which the result is not validated")
    accurate_rtol: float = option(1e-6, NUMBER, OPEN_UNIT, help="relative tolerance of the Kvaerno5 check")
    accurate_atol: float = option(1e-8, NUMBER, POSITIVE, help="absolute tolerance of the Kvaerno5 check")

    def __post_init__(self):
        check_options(self, "tune")
        if self.adversarial.rounds and self.adversarial.seed == self.heldout_seed:
            raise ValueError(f"tune.adversarial.seed = {self.adversarial.seed}: must differ from tune.heldout_seed "
                             f"(the search would start from the held-out scenarios)")
        if self.train_seed == self.heldout_seed:
            raise ValueError(f"tune.heldout_seed = {self.heldout_seed}: must differ from tune.train_seed (the "
                             f"held-out set would repeat the training set)")
