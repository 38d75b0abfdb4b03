"""Seeded random scenario distributions, for the tuner's training and held-out sets and for Monte Carlo sweeps.

A ``ScenarioDistribution`` says where every sampled field of a ``Scenario`` comes from; its defaults are the
tuner's default training distribution. In TOML it is a ``[sweep]`` or ``[tune.train]`` style table whose keys
are the field names below (``distribution_from_table``), with sub-tables ``reference``, ``additive_before`` and
``additive_after``::

    [sweep]
    base_case = "paper-b"        # the fields that are not sampled (B_before, g, nominal plant and LuGre values)
    p0_fraction = 0.6            # p0_i - p_d,i(0) uniform in +-0.6 alpha0_i
    pdot0 = [0.0, 0.0]           # a range [low, high] in rad/s; low == high fixes the field
    onset = [5.0, 15.0]
    B_after = [0.15, 1.0]
    mass_spread = 0.2            # relative: m_i = nominal_i (1 + U(-0.2, 0.2))
    [sweep.reference]
    sinusoid_probability = 0.5
    amplitude = [0.0, 1.0]
    [sweep.additive_after]
    constant = [-2.0, 2.0]

Ranges are ``(low, high)`` pairs, sampled uniformly and independently per joint; relative spreads are one
number r >= 0 (factor uniform in [1 - r, 1 + r]). Scenario k of a seed is drawn from its own generator
``np.random.default_rng([seed, k])`` with a fixed number of draws in a fixed order, so it is the same whatever
the number of scenarios, the chunking, the ordering or the device count, and fixing one field does not change
the others (tests/test_sampling.py).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from elppc_jax import PAPER_CASES, AdditiveFault, Gains, Reference, Scenario, paper_case
from elppc_jax.validation import validate_scenarios

from .schema import NUMBER, OPTION, RANGE, STRING, TABLE, Check, Field, Table, built, check_options, option, read

Range = tuple[float, float]

P0_FRACTION_MAX = 0.85
"""Starts closer to the envelope than this need a smaller dt than the default 5e-4 s (docs/numerics.md, "Step
size"), so ``p0_fraction`` must stay below it."""


FINITE_RANGE = Check(math.isfinite, "finite")
NON_NEGATIVE_RANGE = Check(lambda x: 0 <= x < math.inf, ">= 0 and finite")
SPREAD = Check(lambda x: 0 <= x < 1, "0 <= spread < 1 (a relative +- range)")
PROBABILITY = Check(lambda x: 0 <= x <= 1, "[0, 1]")
EFFECTIVENESS = Check(lambda x: 0 < x <= 1, "(0, 1]")


@dataclass(frozen=True)
class ReferenceDistribution:
    """Reference family per scenario: a sinusoid with probability ``sinusoid_probability``, else a set-point.

    A set-point has its offset from ``setpoint`` (amplitude, frequency and phase 0); a sinusoid has its offset
    from ``sinusoid_offset`` and amplitude (rad), frequency (rad/s) and phase from their ranges.
    """

    sinusoid_probability: float = option(0.5, NUMBER, PROBABILITY,
                                         help="probability of a sinusoidal reference (else a set-point)")
    setpoint: Range = option((-1.0, 1.0), RANGE, FINITE_RANGE, "rad", help="offset of a set-point reference")
    sinusoid_offset: Range = option((0.0, 0.0), RANGE, FINITE_RANGE, "rad", help="offset of a sinusoid")
    amplitude: Range = option((0.0, 1.0), RANGE, NON_NEGATIVE_RANGE, "rad", help="amplitude of a sinusoid")
    frequency: Range = option((0.2, 0.8), RANGE, NON_NEGATIVE_RANGE, "rad/s", help="frequency of a sinusoid")
    phase: Range = option((0.0, 2 * math.pi), RANGE, FINITE_RANGE, "rad", help="phase of a sinusoid")

    def __post_init__(self) -> None:
        check_options(self, "")


@dataclass(frozen=True)
class AdditiveFaultDistribution:
    """u_b,i = constant + amplitude sin(frequency t + phase), each uniform per joint (Nm, Nm, rad/s, rad)."""

    constant: Range = option((-2.0, 2.0), RANGE, FINITE_RANGE, "N m")
    amplitude: Range = option((0.0, 2.0), RANGE, NON_NEGATIVE_RANGE, "N m")
    frequency: Range = option((0.5, 2.0), RANGE, NON_NEGATIVE_RANGE, "rad/s")
    phase: Range = option((0.0, 2 * math.pi), RANGE, FINITE_RANGE, "rad")

    def __post_init__(self) -> None:
        check_options(self, "")


_NESTED = {"reference": ReferenceDistribution, "additive_before": AdditiveFaultDistribution,
           "additive_after": AdditiveFaultDistribution}


@dataclass(frozen=True)
class ScenarioDistribution:
    """Where each sampled field of a Scenario comes from (defaults: the tuner's default training distribution).

    p0_fraction: p0_i = p_d,i(0) + U(-f, f) alpha0_i; 0 <= f < 0.85 (``P0_FRACTION_MAX``: closer starts need a
    smaller dt). pdot0 (rad/s), onset (s; [inf, inf] = never) and B_after are ranges; b_low_before/after are the
    fixed bounds the controller is told and must not exceed B (b_low_after <= B_after low, b_low_before <= the
    base case's B_before). Masses, lengths and every LuGre parameter are the base case's times
    (1 + U(-spread, spread)). Fields not listed (B_before, g) are the base case's.
    """

    base_case: str = option("paper-b", STRING, choices=PAPER_CASES, help="the fields that are not sampled "
                            "(B_before, g, nominal plant and LuGre values)")
    p0_fraction: float = option(0.6, NUMBER, Check(lambda x: 0 <= x < P0_FRACTION_MAX,
                                                   f"0 <= p0_fraction < {P0_FRACTION_MAX}"),
                                help="p0_i = p_d,i(0) + U(-f, f) alpha0_i")
    pdot0: Range = option((0.0, 0.0), RANGE, FINITE_RANGE, "rad/s",
                          help="initial joint velocities; low == high fixes the field")
    reference: ReferenceDistribution = field(default_factory=ReferenceDistribution)
    onset: Range = option((5.0, 15.0), RANGE, Check(lambda x: not math.isnan(x), "a time in seconds, or [inf, inf] "
                                                    "for never"), "s", help="fault time t_f")
    B_after: Range = option((0.15, 1.0), RANGE, EFFECTIVENESS,
                            help="actuator effectiveness from t_f on, uniform per joint")
    b_low_before: float = option(1.0, NUMBER, EFFECTIVENESS, help="bound of B known to the controller before t_f, "
                                 "<= the base case's B_before")
    b_low_after: float = option(0.1, NUMBER, EFFECTIVENESS, help="bound of B known to the controller from t_f on, "
                                "<= the low end of B_after")
    additive_before: AdditiveFaultDistribution = field(default_factory=AdditiveFaultDistribution)
    additive_after: AdditiveFaultDistribution = field(default_factory=AdditiveFaultDistribution)
    mass_spread: float = option(0.2, NUMBER, SPREAD, help="m_i = nominal_i (1 + U(-r, r))")
    length_spread: float = option(0.2, NUMBER, SPREAD, help="l_i = nominal_i (1 + U(-r, r))")
    friction_spread: float = option(0.0, NUMBER, SPREAD,
                                    help="every LuGre parameter of every joint: nominal (1 + U(-r, r))")

    def __post_init__(self) -> None:
        for name, cls in _NESTED.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name}: expected a {cls.__name__}, got {getattr(self, name)!r}")
        check_options(self, "")
        if self.b_low_after > self.B_after[0]:
            raise ValueError(f"b_low_after = {self.b_low_after:g}: allowed range is <= the low end of B_after "
                             f"({self.B_after[0]:g}), since the controller's bound must not exceed B")
        B_before = float(np.min(paper_case(self.base_case).faults.B_before))
        if self.b_low_before > B_before:
            raise ValueError(f"b_low_before = {self.b_low_before:g}: allowed range is <= B_before of "
                             f"{self.base_case} ({B_before:g})")


DISTRIBUTION_KEYS = tuple(f.name for f in fields(ScenarioDistribution))
"""The keys of a [sweep] / [tune.train] table that describe the distribution (callers split off their own)."""


# ----------------------------------------------------------------------------------------------- TOML tables

_NESTED_HELP = {
    "reference": "reference family: a sinusoid with probability sinusoid_probability, else a set-point",
    "additive_before": "additive fault before t_f: u_b,i = constant + amplitude sin(frequency t + phase)",
    "additive_after": "additive fault from t_f on: u_b,i = constant + amplitude sin(frequency t + phase)",
}
_TABLE_HELP = "a scenario distribution: ranges [low, high] drawn uniformly per joint, spreads relative"


def _distribution_table(cls: type) -> Table:
    """The schema of a distribution dataclass: its fields as declared (``option``), a sub-table for each nested
    distribution."""
    instance, out = cls(), []
    for f in fields(cls):
        default = getattr(instance, f.name)
        if is_dataclass(default):
            out.append(Field(f.name, TABLE, help=_NESTED_HELP[f.name], table=_distribution_table(type(default))))
        else:
            out.append(replace(f.metadata[OPTION], name=f.name, default=default))
    return Table(tuple(out), _TABLE_HELP)


DISTRIBUTION_TABLE = _distribution_table(ScenarioDistribution)
"""The keys of a scenario distribution ([tune.train]; also the distribution keys of [sweep])."""


def distribution_from_values(values: Mapping[str, Any], path: str = "sweep") -> ScenarioDistribution:
    """ScenarioDistribution from a table already read against ``DISTRIBUTION_TABLE`` (``schema.read``)."""
    values = dict(values)
    for name, cls in _NESTED.items():
        if name in values:
            values[name] = built(cls, values[name], f"{path}.{name}")
    return built(ScenarioDistribution, values, path)


def distribution_from_table(table: Mapping[str, Any], path: str = "sweep") -> ScenarioDistribution:
    """ScenarioDistribution from a parsed TOML table; missing keys keep the defaults.

    Unknown keys, ranges that are not [low, high] with low <= high, and values outside a field's allowed range
    are ValueErrors naming ``path.field`` (e.g. ``sweep.onset``), the value and the rule.
    """
    return distribution_from_values(read(DISTRIBUTION_TABLE, table, path), path)


def distribution_to_table(dist: ScenarioDistribution) -> dict[str, Any]:
    """The inverse of ``distribution_from_table`` (ranges as lists), e.g. for a run's resolved config."""
    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return list(value) if isinstance(value, tuple) else value
    return plain(asdict(dist))


# -------------------------------------------------------------------------------------------------- sampling


def draw_layout(n: int) -> tuple[tuple[str, int], ...]:
    """The unit draws of one scenario for n joints, in order: (field, count). Changing this layout changes every
    sampled scenario."""
    return (("p0", n), ("pdot0", n), ("family", 1), ("setpoint", n), ("sinusoid_offset", n), ("amplitude", n),
            ("frequency", n), ("phase", n), ("onset", 1), ("B_after", n),
            *((f"additive_before.{k}", n) for k in ("constant", "amplitude", "frequency", "phase")),
            *((f"additive_after.{k}", n) for k in ("constant", "amplitude", "frequency", "phase")),
            ("masses", n), ("lengths", n), ("friction", 6 * n))


def draw_columns(n: int) -> dict[str, int]:
    """The first column of each field of ``draw_layout`` in the (N, ``n_draws(n)``) unit draws."""
    starts, column = {}, 0
    for name, count in draw_layout(n):
        starts[name] = column
        column += count
    return starts


def n_draws(n: int) -> int:
    """Unit draws per scenario for n joints (``draw_layout``)."""
    return sum(count for _, count in draw_layout(n))


class _Columns:
    """The columns of unit draws ``u`` (N, width), numpy or jax, handed out field by field in ``draw_layout``
    order (each ``take`` names its field, so the map and the layout cannot drift apart)."""

    def __init__(self, u: Any, n: int):
        self._u = u
        self._layout = iter(draw_layout(n))
        self._next = 0

    def take(self, name: str, *shape: int) -> Any:
        """The next field's block of draws, shaped (N, *shape)."""
        size = int(np.prod(shape, dtype=int))
        expected = next(self._layout, (None, 0))
        if expected != (name, size):
            raise RuntimeError(f"sampling: took {name} ({size}) where draw_layout has {expected}")
        block = self._u[:, self._next:self._next + size]
        self._next += size
        return block.reshape(-1, *shape)


def unit_draws(seed: int, indices: Sequence[int], n: int) -> np.ndarray:
    """(len(indices), n_draws(n)) uniform [0, 1) numbers: row k from ``np.random.default_rng([seed, k])``."""
    return np.stack([np.random.default_rng([seed, k]).random(n_draws(n)) for k in indices])


def _array_module(u: Any) -> Any:
    return jnp if isinstance(u, jax.Array) else np


def _uniform(u: Any, bounds: Range) -> Any:
    """low + (high - low) u; exactly low when low == high (also for an infinite fixed value)."""
    low, high = bounds
    if low == high:
        return u * 0.0 + low
    return low + (high - low) * u


def _relative(u: Any, nominal: np.ndarray, spread: float) -> Any:
    """nominal (1 + U(-spread, spread)); exactly nominal when spread = 0."""
    return nominal * (1.0 + _uniform(u, (-spread, spread)))


def _sample_reference(draws: _Columns, ref: ReferenceDistribution, n: int, xp: Any) -> Reference:
    sinusoid = draws.take("family", 1) < ref.sinusoid_probability
    setpoint = _uniform(draws.take("setpoint", n), ref.setpoint)
    wave = Reference(*(_uniform(draws.take(name, n), getattr(ref, name)) for name in
                       ("sinusoid_offset", "amplitude", "frequency", "phase")))
    return Reference(xp.where(sinusoid, wave.offset, setpoint),
                     *(xp.where(sinusoid, value, 0.0) for value in wave[1:]))


def _sample_additive(draws: _Columns, dist: AdditiveFaultDistribution, n: int, which: str) -> AdditiveFault:
    return AdditiveFault(*(_uniform(draws.take(f"{which}.{name}", n), getattr(dist, name)) for name in
                           ("constant", "amplitude", "frequency", "phase")))


def _tiled(tree: Any, count: int) -> Any:
    """Every leaf of ``tree`` repeated along a new leading axis of length ``count``."""
    return jax.tree.map(lambda x: np.repeat(np.asarray(x, dtype=np.float64)[None], count, axis=0), tree)


def _check_seed_and_indices(seed: int, indices: Sequence[int]) -> list[int]:
    for name, value in [("seed", seed), *((f"indices[{i}]", k) for i, k in enumerate(indices))]:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} = {value!r}: allowed range is an integer >= 0")
    if not len(indices):
        raise ValueError("indices: expected at least one scenario index")
    return [int(k) for k in indices]


def scenarios_from_unit(dist: ScenarioDistribution, u: Any, gains: Gains) -> Scenario:
    """The scenarios of the unit draws ``u`` (N, ``n_draws(n)``) in [0, 1]: the map the sampler applies to its
    random draws, and the search space of a worst-case search (every point of the unit cube is a scenario of the
    distribution's support). Numpy in, numpy out; a jax array in gives a traceable, differentiable batch (the
    reference family, draw ``u < sinusoid_probability``, is a discrete choice with zero derivative; the fault
    onset enters the simulation as a switch in time, also with zero derivative). Not validated (see
    ``sample_scenarios``)."""
    xp = _array_module(u)
    base = paper_case(dist.base_case)
    n, count = len(base.p0), int(u.shape[0])
    alpha0 = xp.asarray(gains.alpha0, dtype=u.dtype) if xp is not np else np.asarray(gains.alpha0, np.float64)
    if np.shape(alpha0) != (n,):
        raise ValueError(f"gains.alpha0: expected one value per joint for {n} joints, got shape {np.shape(alpha0)}")
    if u.shape[1:] != (n_draws(n),):
        raise ValueError(f"unit draws: expected shape (N, {n_draws(n)}) for {n} joints, got {tuple(u.shape)}")
    draws = _Columns(u, n)
    start = draws.take("p0", n)
    pdot0 = _uniform(draws.take("pdot0", n), dist.pdot0)
    reference = _sample_reference(draws, dist.reference, n, xp)
    pd0 = reference.offset + reference.amplitude * xp.sin(reference.phase)
    p0 = pd0 + _uniform(start, (-dist.p0_fraction, dist.p0_fraction)) * alpha0
    fixed = _tiled(base, count)
    faults = fixed.faults._replace(
        onset=_uniform(draws.take("onset"), dist.onset), B_after=_uniform(draws.take("B_after", n), dist.B_after),
        b_low_before=np.full(count, dist.b_low_before), b_low_after=np.full(count, dist.b_low_after),
        additive_before=_sample_additive(draws, dist.additive_before, n, "additive_before"),
        additive_after=_sample_additive(draws, dist.additive_after, n, "additive_after"))
    plant = fixed.plant._replace(masses=_relative(draws.take("masses", n), fixed.plant.masses, dist.mass_spread),
                                 lengths=_relative(draws.take("lengths", n), fixed.plant.lengths,
                                                   dist.length_spread))
    lugre = draws.take("friction", len(fixed.friction), n)
    friction = type(fixed.friction)(*(_relative(lugre[:, k], nominal, dist.friction_spread)
                                      for k, nominal in enumerate(fixed.friction)))
    return Scenario(p0, pdot0, reference, faults, plant, friction)


def sample_scenarios(dist: ScenarioDistribution, seed: int, indices: Sequence[int], gains: Gains) -> Scenario:
    """The scenarios ``indices`` of the stream ``seed`` of ``dist``, as a batch (leading axis len(indices)):
    ``scenarios_from_unit`` of ``unit_draws``.

    Scenario k depends only on (dist, seed, k, gains.alpha0): the same whatever the other indices. ``gains``
    gives alpha0, the envelope that p0 is drawn in. Float64 numpy leaves; the batch passes ``validate_inputs``.
    """
    indices = _check_seed_and_indices(seed, indices)
    n = len(paper_case(dist.base_case).p0)
    batch = scenarios_from_unit(dist, unit_draws(seed, indices, n), gains)
    validate_scenarios(batch, n, gains)
    return batch


# ------------------------------------------------------------------------------------------------- overlaps


def scenario_fingerprints(batch: Scenario) -> list[bytes]:
    """One digest per scenario row (position k = row k): equal rows, and only those, have equal digests
    (-0.0 and 0.0 count as equal). ``set(...)`` of it for set operations."""
    leaves = [np.asarray(x, dtype=np.float64) for x in jax.tree.leaves(batch)]
    rows = np.concatenate([x.reshape(x.shape[0], -1) for x in leaves], axis=1) + 0.0
    return [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in rows]


def overlapping_rows(reference_set: Scenario, candidate: Scenario) -> list[int]:
    """Indices of the rows of ``candidate`` identical to some row of ``reference_set``, e.g. held-out scenarios
    that also appear in the training set (a caller refuses the held-out set when this is not empty)."""
    seen = set(scenario_fingerprints(reference_set))
    return [k for k, digest in enumerate(scenario_fingerprints(candidate)) if digest in seen]
