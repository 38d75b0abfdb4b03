"""Controller design numbers: the tunable gains and the fixed envelope / differentiator constants."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jax import Array


class Gains(NamedTuple):
    """Every number of the controller, as arrays (never closed-over Python floats).

    Tunable: K1, K2 (n,) of eqs. (15), (28); gamma (n,) the envelope rate of eq. (5); sigma0 () of eqs. (28)-(29).
    Fixed by the requirement: alpha0, alpha_inf (n,) of eq. (5). Tracking differentiator (30): c0, c1, c2 ().
    mu_hat0 (2,): the initial adaptive estimates (mu1_hat(0), mu2_hat(0)).
    """

    K1: Array
    K2: Array
    gamma: Array
    sigma0: Array
    alpha0: Array
    alpha_inf: Array
    c0: Array
    c1: Array
    c2: Array
    mu_hat0: Array


TUNABLE_FIELDS = ("K1", "K2", "gamma", "sigma0", "c0", "c1", "c2", "mu_hat0")
"""Fields a tuner may change (alpha0 and alpha_inf are the requirement's, not design choices)."""


def paper_gains(n_joints: int = 2) -> Gains:
    """Section IV-B: K1 = 0.1, K2 = 100, gamma = 0.3, sigma0 = 0.001, alpha0 = 4, alpha_inf = 0.1, mu_hat(0) = 1;
    TD constants c0 = 50, c1 = 1, c2 = 2 (our choice, docs/model.md)."""
    full = lambda value: np.full(n_joints, value, dtype=np.float64)  # noqa: E731
    return Gains(K1=full(0.1), K2=full(100.0), gamma=full(0.3), sigma0=np.float64(1e-3),
                 alpha0=full(4.0), alpha_inf=full(0.1), c0=np.float64(50.0), c1=np.float64(1.0),
                 c2=np.float64(2.0), mu_hat0=np.ones(2))
