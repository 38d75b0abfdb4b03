"""The tuner's second phase: a projected limited-memory BFGS direction in the log-parameters, on the host.

Once Adam has converged (``tuning.tune``), its step is short and no longer points downhill, while the loss still
falls along -H g (measured: docs/tuning.md). From then on the tuner searches along d = -H g, with H the BFGS
approximation of the inverse Hessian built from the last ``MEMORY`` accepted steps of both phases (so the second
phase starts with the curvature Adam's steps measured):

- bounds: a coordinate at a bound whose gradient points out of the box is held (its gradient and direction are
  zero); H is used on the rest (the projected quasi-Newton rule of Bertsekas, 1982);
- curvature: a pair (s, y) = (step, change of gradient) is kept only if s.y > ``CURVATURE_TOLERANCE`` |s| |y|
  (the barrier and the fuel penalty's kink can give s.y <= 0, which would make H indefinite);
- no pair yet, or d not a descent direction (g.d >= 0): d = -g scaled to ``FIRST_STEP`` in log-gains.

Dense n x n matrices: the tuner has tens of numbers at most (``ParameterSpec``), so H costs nothing next to one
simulation.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

CURVATURE_TOLERANCE = 1e-8
FIRST_STEP = 0.1          # length of a steepest-descent step in log-gains (a 10 % change of the gains)
MEMORY = 10               # curvature pairs kept (the most recent accepted ones), as L-BFGS-B's default


def held_coordinates(theta: np.ndarray, grad: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Boolean mask of the coordinates at a bound whose gradient points out of the box (descent would leave it)."""
    at_lo = theta <= lo + 1e-12 * np.maximum(1.0, np.abs(lo))
    at_hi = theta >= hi - 1e-12 * np.maximum(1.0, np.abs(hi))
    return (at_lo & (grad > 0)) | (at_hi & (grad < 0))


def direction(hessian_inverse: Optional[np.ndarray], grad: np.ndarray, held: np.ndarray) -> np.ndarray:
    """d = -H g on the free coordinates (zero on the held ones); -g scaled to ``FIRST_STEP`` where there is no H
    or -H g is not a descent direction."""
    g = np.where(held, 0.0, grad)
    if hessian_inverse is not None:
        d = np.where(held, 0.0, -hessian_inverse @ g)
        if float(g @ d) < 0:
            return d
    norm = float(np.linalg.norm(g))
    return -g * (FIRST_STEP / norm if norm > 0 else 1.0)


def keep_pair(pairs: tuple, s: np.ndarray, y: np.ndarray, memory: int = MEMORY) -> tuple:
    """``pairs`` with (s, y) appended if s.y > ``CURVATURE_TOLERANCE`` |s| |y|; the most recent ``memory`` kept."""
    if not float(s @ y) > CURVATURE_TOLERANCE * float(np.linalg.norm(s) * np.linalg.norm(y)):
        return pairs
    return (*pairs, (np.asarray(s, dtype=np.float64), np.asarray(y, dtype=np.float64)))[-memory:]


def inverse_hessian(pairs: tuple) -> Optional[np.ndarray]:
    """The BFGS inverse-Hessian approximation from the curvature pairs, oldest first (Nocedal and Wright, eq.
    6.17), started from (s.y / y.y) I of the newest pair (eq. 7.20); None without pairs."""
    if not pairs:
        return None
    s, y = pairs[-1]
    n = s.size
    H = np.eye(n) * (float(s @ y) / float(y @ y))
    for s, y in pairs:
        rho = 1.0 / float(s @ y)
        V = np.eye(n) - rho * np.outer(s, y)
        H = V @ H @ V.T + rho * np.outer(s, s)
    return H
