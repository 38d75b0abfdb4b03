"""Component checks against analytic results: LuGre steady state (Stribeck curve, eq. 49), the tracking
differentiator's frequency response (eq. 30) and its zero-order-hold discretisation, the controller output at
t = 0 computed by hand (eqs. 5, 7, 12, 15, 28) and the adaptive laws' exponential solution (eq. 29)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from jax import lax

import elppc_jax as ej
from elppc_jax.joints import join
from elppc_jax.differentiator import td_rates, td_zoh_matrices

# Eq. (49) constants (section IV-B), written here rather than imported.
CHI0, CHI1, CHI2, FC, FS, PS = 280.0, 1.0, 0.017, 0.22, 0.39, 0.1
# Tracking-differentiator constants (docs/model.md, our choices).
C0, C1, C2 = 50.0, 1.0, 2.0


def _paper_at(t, p, pdot, pd, pd_dot, b_low, state, gains):
    """The paper's law at time t (the envelope of eq. 5 at t), outputs stacked into (n,) arrays."""
    alpha, alpha_dot = ej.envelope(t, gains.alpha0, gains.alpha_inf, gains.gamma)
    out, rates = ej.paper_law(ej.LawInputs(p, pdot, pd, pd_dot, alpha, alpha_dot, b_low, lambda: jnp.zeros_like(p)),
                              state, gains)
    return join(out), join(rates)


def friction_params(n: int) -> ej.LuGreParams:
    return ej.LuGreParams(*(jnp.full(n, x) for x in (CHI0, CHI1, CHI2, FC, FS, PS)))


def stribeck_curve(v):
    """-(rho(v) sign(v) + chi2 v) with rho = Fc + (Fs - Fc) exp(-|v| / ps), the paper's first-power form."""
    v = np.asarray(v, dtype=float)
    rho = FC + (FS - FC) * np.exp(-np.abs(v) / PS)
    return -(rho * np.sign(v) + CHI2 * v)


def _rk4_scan(f, x0, h, n_steps, *args):
    def body(x, k):
        return ej.rk4_step(f, k * h, x, h, *args)[0], None
    return lax.scan(body, x0, jnp.arange(n_steps, dtype=jnp.float64))[0]


# --- LuGre friction, eq. (49) --------------------------------------------------------------------------------

VELOCITIES = np.concatenate([-np.geomspace(0.01, 3.0, 9), np.geomspace(0.01, 3.0, 9)])


def test_lugre_bristle_ode_reaches_stribeck_curve():
    """At constant v the bristle ODE w' = v - chi0 |v| w / rho(v) is linear with rate k = chi0 |v| / rho(v); RK4 with
    k h = 0.1 over 400 steps (k T = 40) from w = 0 reaches the steady state, where tau_d is the Stribeck curve."""
    f = friction_params(VELOCITIES.size)
    v = jnp.asarray(VELOCITIES)
    rho = FC + (FS - FC) * np.exp(-np.abs(VELOCITIES) / PS)
    h = jnp.asarray(0.1 * rho / (CHI0 * np.abs(VELOCITIES)))
    # per-joint step sizes: integrate each joint's bristle state with its own h (vmap over joints)
    rate = lambda t, w, vi, hi, fi: (ej.lugre(vi, w, fi)[0], None)  # noqa: E731

    def one(vi, hi, fi):
        def body(w, k):
            return ej.rk4_step(rate, k * hi, w, hi, vi, hi, fi)[0], None
        return lax.scan(body, jnp.float64(0.0), jnp.arange(400))[0]

    w = jax.jit(jax.vmap(one))(v, h, f)
    w_dot, tau = ej.lugre(v, w, f)
    np.testing.assert_allclose(np.asarray(w), rho * np.sign(VELOCITIES) / CHI0, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(w_dot), 0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tau), stribeck_curve(VELOCITIES), rtol=1e-11)
    np.testing.assert_allclose(np.asarray(ej.steady_state_friction(v, f)), stribeck_curve(VELOCITIES), rtol=1e-14)


def test_lugre_transient_matches_exponential_solution():
    """w(t) = w_ss (1 - exp(-k t)) at constant v; tau_d = -chi0 w - chi1 w' - chi2 v along it."""
    v, t_end, n = 0.5, 0.01, 200
    f = friction_params(1)
    rho = FC + (FS - FC) * math.exp(-v / PS)
    k = CHI0 * v / rho
    w = _rk4_scan(lambda t, w: (ej.lugre(jnp.array([v]), w, f)[0], None), jnp.zeros(1), t_end / n, n)
    w_exact = rho / CHI0 * (1 - math.exp(-k * t_end))
    np.testing.assert_allclose(float(w[0]), w_exact, rtol=1e-9)
    w_dot_exact = v - k * w_exact
    _, tau = ej.lugre(jnp.array([v]), jnp.array([w_exact]), f)
    np.testing.assert_allclose(float(tau[0]), -CHI0 * w_exact - CHI1 * w_dot_exact - CHI2 * v, rtol=1e-13)


def test_stribeck_curve_limits_and_sign():
    f = friction_params(1)

    def steady_tau(v):
        """tau_d from ej.lugre at the analytic steady state w = rho sign(v) / chi0 (w' = 0)."""
        v = jnp.array([v])
        w = ej.stribeck(v, f) * jnp.sign(v) / f.chi0
        w_dot, tau = ej.lugre(v, w, f)
        assert abs(float(w_dot[0])) < 1e-12
        return float(tau[0])

    # v -> 0+: |tau| -> Fs (static friction); v -> 0-: tau -> +Fs
    np.testing.assert_allclose(steady_tau(1e-9), -FS, rtol=1e-7)
    np.testing.assert_allclose(steady_tau(-1e-9), FS, rtol=1e-7)
    # large v (exp(-30) ~ 1e-13): Coulomb + viscous
    for v in (3.0, 5.0):
        np.testing.assert_allclose(steady_tau(v), -(FC + CHI2 * v), rtol=1e-11)
        np.testing.assert_allclose(steady_tau(-v), FC + CHI2 * v, rtol=1e-11)
    # at v = 2 ps the paper's first-power form gives rho = Fc + (Fs - Fc) e^-2 (exp(-(v/ps)^2) would give e^-4)
    np.testing.assert_allclose(steady_tau(2 * PS), -(FC + (FS - FC) * math.exp(-2) + CHI2 * 2 * PS), rtol=1e-13)
    # friction opposes motion, and the curve dips (Stribeck effect) before the viscous term takes over
    taus = np.array([steady_tau(v) for v in VELOCITIES])
    assert np.all(taus * VELOCITIES < 0)
    pos = VELOCITIES > 0
    mags = np.abs(taus[pos])
    assert mags.argmin() not in (0, mags.size - 1)


# --- tracking differentiator, eq. (30) ------------------------------------------------------------------------

def td_transfer(s):
    """Z2 / V = s c0^2 c1 / (s^2 + c0 c2 s + c0^2 c1) (Laplace transform of eq. 30)."""
    return s * C0 ** 2 * C1 / (s ** 2 + C0 * C2 * s + C0 ** 2 * C1)


@pytest.mark.parametrize("omega", [0.5, 2.0])
def test_td_frequency_response(omega):
    """v = sin(w t): after the transient (double pole at -50 1/s, gone by t = 1 s) z2 = Re H sin + Im H cos with
    H = H(i w); the least-squares fit of z2 on [1 s, 1 s + 2 periods] recovers |H| and arg H."""
    dt = 5e-4
    period = 2 * math.pi / omega
    t_start = 1.0
    n = int(round((t_start + 2 * period) / dt))
    c0, c1, c2 = (jnp.float64(x) for x in (C0, C1, C2))

    def rates(t, z):
        z1_dot, z2_dot = td_rates(z[0], z[1], jnp.sin(omega * t), c0, c1, c2)
        return jnp.stack([z1_dot, z2_dot]), None

    def body(z, k):
        z_new, _ = ej.rk4_step(rates, k * dt, z, dt)
        return z_new, z_new[1]

    _, z2 = jax.jit(lambda z: lax.scan(body, z, jnp.arange(n, dtype=jnp.float64)))(jnp.zeros(2))
    t = dt * np.arange(1, n + 1)
    keep = t >= t_start
    t, z2 = t[keep], np.asarray(z2)[keep]
    basis = np.stack([np.sin(omega * t), np.cos(omega * t)], axis=1)
    (a, b), *_ = np.linalg.lstsq(basis, z2, rcond=None)
    H = td_transfer(1j * omega)
    np.testing.assert_allclose(math.hypot(a, b), abs(H), rtol=1e-8)
    np.testing.assert_allclose(math.atan2(b, a), np.angle(H), atol=1e-8)
    # the fit is the whole signal (no residual transient)
    np.testing.assert_allclose(z2, basis @ [a, b], atol=1e-8)
    # z2 estimates v' = w cos(w t) with error amplitude |H - i w| <= w^2 c2 / (c0 c1) (mostly a phase lag c2 w / c0)
    err = np.max(np.abs(z2 - omega * np.cos(omega * t)))
    np.testing.assert_allclose(err, abs(H - 1j * omega), rtol=1e-4)
    assert err <= omega ** 2 * C2 / (C0 * C1)


@pytest.mark.parametrize("Ts", [1e-3, 2e-2])
def test_td_zoh_matches_expm_and_fine_rk4(Ts):
    Phi, Gamma = td_zoh_matrices(jnp.float64(C0), jnp.float64(C1), jnp.float64(C2), Ts)
    A = np.array([[0.0, 1.0], [-C0 ** 2 * C1, -C0 * C2]])
    b = np.array([0.0, C0 ** 2 * C1])
    # Van Loan: expm([[A, b], [0, 0]] Ts) = [[Phi, Gamma], [0, 1]], with Gamma = int_0^Ts exp(A s) ds b
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2] = A, b
    E = scipy.linalg.expm(aug * Ts)
    np.testing.assert_allclose(np.asarray(Phi), scipy.linalg.expm(A * Ts), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(Phi), E[:2, :2], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(Gamma), E[:2, 2], rtol=1e-11, atol=1e-14)
    # one period of eq. (30) with v held, by fine RK4, from a random state
    rng = np.random.default_rng(11)
    z0, v = rng.normal(size=2), float(rng.normal())
    c = (jnp.float64(C0), jnp.float64(C1), jnp.float64(C2))
    rates = lambda t, z: (jnp.stack(td_rates(z[0], z[1], jnp.float64(v), *c)), None)  # noqa: E731
    z1 = _rk4_scan(rates, jnp.asarray(z0), Ts / 2000, 2000)
    np.testing.assert_allclose(np.asarray(z1), np.asarray(Phi) @ z0 + np.asarray(Gamma) * v, rtol=1e-11,
                               atol=1e-12)
    # DC gain: a held v is a fixed point (z1 = v, z2 = 0)
    np.testing.assert_allclose(np.asarray(Phi) @ [v, 0.0] + np.asarray(Gamma) * v, [v, 0.0], atol=1e-11)


# --- controller output at t = 0, by hand ---------------------------------------------------------------------

K1, K2, SIGMA0, ALPHA0, ALPHA_INF, GAMMA = 0.1, 100.0, 1e-3, 4.0, 0.1, 0.3


def hand_controller(t, p, pdot, pd, pd_dot, z2, mu, b_low):
    """Eqs. (5), (7), (15), (12), theta, (28), (29) with plain Python floats, joint by joint."""
    n = len(p)
    alpha = (ALPHA0 - ALPHA_INF) * math.exp(-GAMMA * t) + ALPHA_INF
    alpha_dot = -GAMMA * (ALPHA0 - ALPHA_INF) * math.exp(-GAMMA * t)
    e = [p[i] - pd[i] for i in range(n)]
    x1 = [e[i] / alpha for i in range(n)]
    v = [-K1 * e[i] + pd_dot[i] + alpha_dot / alpha * e[i] - 2 * x1[i] / ((1 - x1[i] ** 2) ** 2 * alpha)
         for i in range(n)]
    x2 = [pdot[i] - v[i] for i in range(n)]
    norm = lambda x: math.sqrt(sum(xi * xi for xi in x))  # noqa: E731
    theta = norm(pdot) * norm(v) + norm(z2) + 1
    nx2 = norm(x2)
    u = [-K2 * x2[i] - x2[i] / (4 * b_low) - mu[0] * theta ** 2 * x2[i] / (theta * nx2 + SIGMA0)
         - mu[1] * x2[i] / (nx2 + SIGMA0) for i in range(n)]
    drive = [theta ** 2 * nx2 ** 2 / (theta * nx2 + SIGMA0), nx2 ** 2 / (nx2 + SIGMA0)]
    return dict(alpha=alpha, alpha_dot=alpha_dot, e=e, x1=x1, v=v, x2=x2, theta=theta, u=u, drive=drive)


CASES_T0 = {
    # p_d(0), p_d'(0): set-point 0 (paper-a); eq. (51) p_d = [sin 0.5t, cos 0.5t] (paper-c)
    "paper-a": ([0.0, 0.0], [0.0, 0.0]),
    "paper-c": ([0.0, 1.0], [0.5, 0.0]),
}


@pytest.mark.parametrize("case", sorted(CASES_T0))
def test_controller_output_at_t0_by_hand(case):
    p0, pdot0 = [2.0, -2.0], [0.0, 0.0]
    pd, pd_dot = CASES_T0[case]
    ref = hand_controller(0.0, p0, pdot0, pd, pd_dot, [0.0, 0.0], [1.0, 1.0], 1.0)
    assert ref["alpha"] == 4.0 and abs(ref["alpha_dot"] + 1.17) < 1e-15
    assert ref["theta"] == 1.0                     # p' = 0 and z2 = 0
    assert ref["x2"] == [-vi for vi in ref["v"]]   # x2 = -v when p' = 0

    gains = jax.tree.map(jnp.asarray, ej.paper_gains(2))
    state = ej.ControllerState(jnp.asarray(ref["v"]), jnp.zeros(2), jnp.ones(2))
    out, rates = _paper_at(jnp.float64(0.0), jnp.asarray(p0), jnp.asarray(pdot0), jnp.asarray(pd),
                                     jnp.asarray(pd_dot), jnp.float64(1.0), state, gains)
    np.testing.assert_allclose(np.asarray(out.alpha), ref["alpha"], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(out.p_e), ref["e"], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(out.v), ref["v"], rtol=1e-13)
    np.testing.assert_allclose(np.asarray(out.x2), ref["x2"], rtol=1e-13)
    np.testing.assert_allclose(float(out.theta), ref["theta"], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(out.u), ref["u"], rtol=1e-13)
    np.testing.assert_allclose(np.asarray(out.adaptive_input), ref["drive"], rtol=1e-13)
    # state rates: z1(0) = v(0), z2(0) = 0 is a rest point of (30); mu_hat' = -mu_hat + drive (29)
    np.testing.assert_allclose(np.asarray(rates.z1), 0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(rates.z2), 0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(rates.mu_hat), np.array(ref["drive"]) - 1, rtol=1e-13)

    # the recorded trajectory of the full simulation starts with the same commanded torque
    res = ej.simulate(ej.paper_gains(2), ej.paper_case(case),
                      ej.SimConfig(ej.RK4(5e-4), horizon=0.01, sample_interval=0.01))
    tr = res.trajectory
    assert float(tr.t[0]) == 0.0
    np.testing.assert_allclose(np.asarray(tr.u[0]), ref["u"], rtol=1e-13)
    np.testing.assert_allclose(np.asarray(tr.alpha[0]), ref["alpha"], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(tr.z1[0]), ref["v"], rtol=1e-13)
    np.testing.assert_allclose(np.asarray(tr.mu_hat[0]), 1.0, rtol=0)
    # paper-c has the additive fault of eq. (50) from t = 0: u_b(0) = 2 sin 0 - 1 = -1, B = I
    u_b0 = -1.0 if case == "paper-c" else 0.0
    np.testing.assert_allclose(np.asarray(tr.u_actual[0]), np.array(ref["u"]) + u_b0, rtol=1e-13)


# --- adaptive laws, eq. (29) -------------------------------------------------------------------------------

def test_adaptive_laws_converge_exponentially_to_driving_term():
    """With p, p', z2 and t frozen, x2 and theta are fixed, so (29) is mu' = -mu + d with constant d: the solution
    is mu(t) = d + (mu(0) - d) exp(-t). Integrate the controller's own mu_hat rate and compare."""
    rng = np.random.default_rng(5)
    t0 = 0.7
    p, pdot = [0.4, -0.3], list(rng.uniform(-1, 1, 2))
    pd, pd_dot, z2 = [0.1, 0.2], [0.05, -0.1], list(rng.uniform(-1, 1, 2))
    mu0 = np.array([1.0, 1.0])
    ref = hand_controller(t0, p, pdot, pd, pd_dot, z2, list(mu0), 1.0)
    d = np.array(ref["drive"])
    nx2 = math.hypot(*ref["x2"])
    # the driving terms and their limits: d1 -> theta ||x2||, d2 -> ||x2|| as sigma0 -> 0, both below them
    assert d[0] < ref["theta"] * nx2 and d[1] < nx2
    np.testing.assert_allclose(d, [ref["theta"] * nx2, nx2], rtol=SIGMA0 / nx2)

    gains = jax.tree.map(jnp.asarray, ej.paper_gains(2))
    args = tuple(jnp.asarray(x) for x in (p, pdot, pd, pd_dot))

    def rate(t, mu):
        state = ej.ControllerState(jnp.zeros(2), jnp.asarray(z2), mu)
        _, rates = _paper_at(jnp.float64(t0), *args, jnp.float64(1.0), state, gains)
        return rates.mu_hat, None

    h, n = 0.01, 800

    def body(mu, k):
        mu_new, _ = ej.rk4_step(rate, k * h, mu, h)
        return mu_new, mu_new

    _, path = jax.jit(lambda m: lax.scan(body, m, jnp.arange(n, dtype=jnp.float64)))(jnp.asarray(mu0))
    t = h * np.arange(1, n + 1)
    exact = d + (mu0 - d) * np.exp(-t)[:, None]
    np.testing.assert_allclose(np.asarray(path), exact, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(path)[-1], d, rtol=1e-3)   # e^-8 ~ 3e-4 of the way left
