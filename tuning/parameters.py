"""Which gains are tuned, and how: log-parameters theta = log(x) (positivity), projected onto log-bounds after
every step (projected gradient descent), so that no iterate leaves the box a user accepts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import jax.numpy as jnp
import numpy as np
from jax import Array

from elppc_jax import TUNABLE_FIELDS, Gains

# gamma >= 0.3, the default requirement's own rate: the controller's envelope then lies inside the requirement's,
# so its barrier (eq. 15) guards the requirement on every scenario, not only the sampled ones (docs/tuning.md).
# The differentiator's bounds keep its poles (roots of s^2 + c0 c2 s + c0^2 c1, eq. 30) within |lambda| dt < 1.2
# at the tuner's dt 2e-3, inside the explicit midpoint rule's stability interval [-2, 0].
DEFAULT_BOUNDS: Mapping[str, tuple[float, float]] = {
    "K1": (0.01, 5.0), "K2": (1.0, 1000.0), "gamma": (0.3, 3.0), "sigma0": (1e-4, 0.1),
    "c0": (10.0, 150.0), "c1": (0.25, 4.0), "c2": (0.5, 4.0), "mu_hat0": (0.01, 10.0)}
DEFAULT_FREE = ("K1", "K2", "gamma", "sigma0")
"""The gains tuned unless ``free`` says otherwise: the paper's design gains (7 numbers on two joints)."""


@dataclass(frozen=True)
class ParameterSpec:
    """Free fields (a subset of ``TUNABLE_FIELDS``, by default ``DEFAULT_FREE``; the rest stay at the base gains)
    and their bounds."""

    free: tuple[str, ...] = DEFAULT_FREE
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_BOUNDS))

    def __post_init__(self):
        object.__setattr__(self, "bounds", {**DEFAULT_BOUNDS, **self.bounds})
        if not self.free:
            raise ValueError(f"tune.free = []: name at least one of {', '.join(TUNABLE_FIELDS)}")
        if len(set(self.free)) != len(self.free):
            raise ValueError(f"tune.free = {list(self.free)}: each field at most once")
        for name in self.free:
            if name not in TUNABLE_FIELDS:
                raise ValueError(f"tune.free: unknown field {name!r}; allowed: {', '.join(TUNABLE_FIELDS)}")
        for name, (lo, hi) in self.bounds.items():
            if name not in TUNABLE_FIELDS:
                raise ValueError(f"tune.bounds: unknown field {name!r}; allowed: {', '.join(TUNABLE_FIELDS)}")
            if not (0 < lo < hi and np.isfinite(hi)):
                raise ValueError(f"tune.bounds.{name} = [{lo}, {hi}]: allowed range is 0 < low < high < inf")

    def sizes(self, gains: Gains) -> list[int]:
        return [int(np.size(getattr(gains, name))) for name in self.free]

    def flatten(self, gains: Gains) -> np.ndarray:
        """theta = log of the free fields, concatenated."""
        for name in self.free:
            lo, hi = self.bounds[name]
            value = np.asarray(getattr(gains, name), dtype=np.float64)
            if np.any(value < lo) or np.any(value > hi):
                raise ValueError(f"tune.bounds.{name} = [{lo:g}, {hi:g}]: excludes the initial gains.{name} = "
                                 f"{value.tolist()}; the tuning starts there, so the box must hold it")
        return np.concatenate([np.log(np.ravel(getattr(gains, name))) for name in self.free])

    def unflatten(self, theta: Array, base: Gains) -> Gains:
        """Gains with the free fields exp(theta) and the rest from ``base``."""
        out, start = {}, 0
        for name, size in zip(self.free, self.sizes(base)):
            shape = np.shape(getattr(base, name))
            out[name] = jnp.exp(theta[start:start + size]).reshape(shape)
            start += size
        return base._replace(**out)

    def log_bounds(self, base: Gains) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of theta, one entry per tuned number."""
        lo = np.concatenate([np.full(s, np.log(self.bounds[n][0])) for n, s in zip(self.free, self.sizes(base))])
        hi = np.concatenate([np.full(s, np.log(self.bounds[n][1])) for n, s in zip(self.free, self.sizes(base))])
        return lo, hi

    def project(self, theta: np.ndarray, base: Gains) -> np.ndarray:
        """theta clipped to the log-bounds."""
        return np.clip(theta, *self.log_bounds(base))

    def labels(self, base: Gains) -> list[str]:
        return [f"{n}[{i}]" if s > 1 else n for n, s in zip(self.free, self.sizes(base)) for i in range(s)]
