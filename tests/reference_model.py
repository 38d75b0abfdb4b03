"""Independent NumPy implementation of the paper's closed loop (written from the paper and docs/model.md, sharing no
code with elppc_jax), integrated by scipy's stiff solvers with a restart at the fault onset. Test and benchmark
reference only.

State (n = 2): p(2), p'(2), w(2), z1(2), z2(2), mu_hat(2), costs(3) = ISE, IAE, fuel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class RefParams:
    K1: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1]))
    K2: np.ndarray = field(default_factory=lambda: np.array([100.0, 100.0]))
    gamma: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.3]))
    sigma0: float = 1e-3
    alpha0: float = 4.0
    alpha_inf: float = 0.1
    c0: float = 50.0
    c1: float = 1.0
    c2: float = 2.0
    m1: float = 0.5
    m2: float = 1.5
    l1: float = 1.0
    l2: float = 0.8
    g: float = 9.8
    chi0: float = 280.0
    chi1: float = 1.0
    chi2: float = 0.017
    Fc: float = 0.22
    Fs: float = 0.39
    ps: float = 0.1
    faults: bool = True
    tracking: bool = False
    onset: float = 10.0
    p0: np.ndarray = field(default_factory=lambda: np.array([2.0, -2.0]))
    controller: str = "paper"          # or "log-ppc", "pd" (the comparison baselines; no internal states)


def _fault(t: float, after: bool, P: RefParams):
    """Eq. (50): (B, u_b, b_underline)."""
    if not P.faults:
        return np.ones(2), 0.0, 1.0
    if after:
        return np.array([0.3, 0.2]), math.cos(t) + 2.0, 0.1
    return np.ones(2), 2.0 * math.sin(t) - 1.0, 1.0


def rhs(t: float, x: np.ndarray, P: RefParams, after: bool) -> np.ndarray:
    p, pd_, w, z1, z2, mu = x[0:2], x[2:4], x[4:6], x[6:8], x[8:10], x[10:12]
    if P.tracking:
        ref = np.array([math.sin(0.5 * t), math.cos(0.5 * t)])
        ref_dot = np.array([0.5 * math.cos(0.5 * t), -0.5 * math.sin(0.5 * t)])
    else:
        ref, ref_dot = np.zeros(2), np.zeros(2)
    ex = np.exp(-P.gamma * t)
    alpha = (P.alpha0 - P.alpha_inf) * ex + P.alpha_inf
    alpha_dot = -P.gamma * (P.alpha0 - P.alpha_inf) * ex
    e = p - ref
    x1 = e / alpha
    v = -P.K1 * e + ref_dot + alpha_dot / alpha * e - 2 * x1 / ((1 - x1 ** 2) ** 2 * alpha)   # (15)
    x2 = pd_ - v
    nx2 = np.linalg.norm(x2)
    theta = np.linalg.norm(pd_) * np.linalg.norm(v) + np.linalg.norm(z2) + 1
    B, ub, blow = _fault(t, after, P)
    u = (-P.K2 * x2 - x2 / (4 * blow) - mu[0] * theta ** 2 * x2 / (theta * nx2 + P.sigma0)
         - mu[1] * x2 / (nx2 + P.sigma0))                                                      # (28)
    mu_dot = np.array([-mu[0] + theta ** 2 * nx2 ** 2 / (theta * nx2 + P.sigma0),
                       -mu[1] + nx2 ** 2 / (nx2 + P.sigma0)])                                 # (29)
    z1_dot = z2
    z2_dot = -P.c0 ** 2 * (P.c1 * (z1 - v) + P.c2 * z2 / P.c0)                                  # (30)
    if P.controller != "paper":
        mu_dot, z1_dot, z2_dot = np.zeros(2), np.zeros(2), np.zeros(2)
        u = _baseline_torque(p, pd_, ref, ref_dot, alpha, alpha_dot, P)
    rho = P.Fc + (P.Fs - P.Fc) * np.exp(-np.abs(pd_) / P.ps)
    w_dot = pd_ - P.chi0 * np.abs(pd_) * w / rho
    tau_d = -P.chi0 * w - P.chi1 * w_dot - P.chi2 * pd_                                        # (49)
    c2, s2 = math.cos(p[1]), math.sin(p[1])
    m1, m2, l1, l2, g = P.m1, P.m2, P.l1, P.l2, P.g
    M = np.array([[(m1 + m2) * l1 ** 2 + m2 * l2 ** 2 + 2 * m2 * l1 * l2 * c2, m2 * (l2 ** 2 + l1 * l2 * c2)],
                  [m2 * (l2 ** 2 + l1 * l2 * c2), m2 * l2 ** 2]])
    h = m2 * l1 * l2 * s2
    C = np.array([[-h * pd_[1], -h * (pd_[0] + pd_[1])], [h * pd_[0], 0.0]])
    G = np.array([(m1 + m2) * g * l1 * math.sin(p[0]) + m2 * g * l2 * math.sin(p[0] + p[1]),
                  m2 * g * l2 * math.sin(p[0] + p[1])])
    pdd = np.linalg.solve(M, B * u + ub + tau_d - C @ pd_ - G)
    costs = [np.sum(e ** 2), np.sum(np.abs(e)), np.sum(u ** 2)]
    return np.concatenate([pd_, pdd, w_dot, z1_dot, z2_dot, mu_dot, costs])


def _gravity(p: np.ndarray, P: RefParams) -> np.ndarray:
    return np.array([(P.m1 + P.m2) * P.g * P.l1 * math.sin(p[0]) + P.m2 * P.g * P.l2 * math.sin(p[0] + p[1]),
                     P.m2 * P.g * P.l2 * math.sin(p[0] + p[1])])


def _baseline_torque(p, pdot, ref, ref_dot, alpha, alpha_dot, P: RefParams) -> np.ndarray:
    """Log-transformation PPC (Bechlioulis-Rovithakis, backstepping on eps = artanh(e / alpha)) or PD + gravity."""
    e = p - ref
    if P.controller == "pd":
        return _gravity(p, P) - P.K2 * (pdot - ref_dot + P.K1 * e)
    x1 = e / alpha
    eps = 0.5 * np.log((1 + x1) / (1 - x1))
    v = ref_dot + alpha_dot / alpha * e - P.K1 * alpha * eps * (1 - x1 ** 2)
    return -P.K2 * (pdot - v) - eps / ((1 - x1 ** 2) * alpha)


def initial_state(P: RefParams) -> np.ndarray:
    ref0 = np.array([0.0, 1.0]) if P.tracking else np.zeros(2)
    ref_dot0 = np.array([0.5, 0.0]) if P.tracking else np.zeros(2)
    e = P.p0 - ref0
    x1 = e / P.alpha0
    alpha_dot = -P.gamma * (P.alpha0 - P.alpha_inf)
    v0 = -P.K1 * e + ref_dot0 + alpha_dot / P.alpha0 * e - 2 * x1 / ((1 - x1 ** 2) ** 2 * P.alpha0)
    return np.concatenate([P.p0, np.zeros(2), np.zeros(2), v0, np.zeros(2), np.ones(2), np.zeros(3)])


def solve_reference(P: RefParams, t_eval: np.ndarray, method: str = "LSODA", rtol: float = 1e-10,
                    atol: float = 1e-12) -> np.ndarray:
    """States at t_eval (which must lie in [0, T]); the integration restarts exactly at the onset."""
    from scipy.integrate import solve_ivp

    T = float(t_eval[-1])
    x0 = initial_state(P)
    onset = P.onset if P.faults else np.inf
    pieces = [(0.0, min(onset, T), False)] + ([(onset, T, True)] if onset < T else [])
    out = np.empty((len(t_eval), x0.size))
    for t_a, t_b, after in pieces:
        mask = (t_eval >= t_a) & ((t_eval < t_b) | (t_b == T))
        sol = solve_ivp(rhs, (t_a, t_b), x0, method=method, rtol=rtol, atol=atol, args=(P, after),
                        t_eval=t_eval[mask], dense_output=False)
        if not sol.success:
            raise RuntimeError(sol.message)
        out[mask] = sol.y.T
        x0 = solve_ivp(rhs, (t_a, t_b), x0, method=method, rtol=rtol, atol=atol, args=(P, after),
                       t_eval=[t_b]).y[:, -1] if t_b < T else x0
    return out


def rk4_numpy(P: RefParams, dt: float, T: float) -> np.ndarray:
    """Plain NumPy RK4 loop (one scenario, onset on the grid); the benchmark's slow baseline."""
    n = int(round(T / dt))
    x = initial_state(P)
    onset = P.onset if P.faults else np.inf
    for k in range(n):
        t = k * dt
        after = t >= onset - 1e-12
        k1 = rhs(t, x, P, after)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1, P, after)
        k3 = rhs(t + dt / 2, x + dt / 2 * k2, P, after)
        k4 = rhs(t + dt, x + dt * k3, P, after)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
