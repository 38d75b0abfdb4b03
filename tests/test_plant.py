"""Plant checks: Properties 1 and 2 of the paper on random states and parameters, the generic Euler-Lagrange plant
against the paper's closed form, G = dU/dp, energy conservation of the unforced frictionless arm (and RK4's order
on it), and the n-joint controller closing the loop on a 3-link arm."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import elppc_jax as ej
from elppc_jax.scenario import no_faults, paper_friction, set_point

N_STATES = 20
G_EARTH = 9.8

# Nominal values: the paper's arm (section IV-B) and a 3-link extension of it.
NOMINAL = {2: ([0.5, 1.5], [1.0, 0.8]), 3: ([0.5, 1.5, 1.0], [1.0, 0.8, 0.6])}

PLANTS = [pytest.param(ej.TWO_LINK, id="two-link-closed-form"),
          pytest.param(ej.planar_arm(2), id="planar-2"),
          pytest.param(ej.planar_arm(3), id="planar-3")]


def random_cases(n: int, seed: int):
    """N_STATES (p, p', params) stacked on a leading axis: p in [-pi, pi], p' in [-3, 3], masses and lengths
    +-20 % of nominal; and a (N_STATES, 3, n) block of random test vectors q."""
    rng = np.random.default_rng(seed)
    m0, l0 = (np.array(x) for x in NOMINAL[n])
    params = ej.PlantParams(jnp.asarray(m0 * rng.uniform(0.8, 1.2, (N_STATES, n))),
                            jnp.asarray(l0 * rng.uniform(0.8, 1.2, (N_STATES, n))),
                            jnp.full(N_STATES, G_EARTH))
    p = jnp.asarray(rng.uniform(-np.pi, np.pi, (N_STATES, n)))
    pdot = jnp.asarray(rng.uniform(-3, 3, (N_STATES, n)))
    return p, pdot, params, rng.normal(size=(N_STATES, 3, n))


def batched(fn):
    """jit(vmap(fn)) over the leading (state) axis of every argument."""
    return jax.jit(jax.vmap(fn))


def closed_form_potential(p, params):
    """U = sum_i m_i g y_i for the 2-link arm, angles from the downward vertical (written independently)."""
    m1, m2 = params.masses[..., 0], params.masses[..., 1]
    l1, l2 = params.lengths[..., 0], params.lengths[..., 1]
    y1 = -l1 * np.cos(p[..., 0])
    y2 = y1 - l2 * np.cos(p[..., 0] + p[..., 1])
    return params.g * (m1 * y1 + m2 * y2)


def chain_potential(p, params):
    """U = sum_i m_i g y_i for an n-link chain, y_i = -sum_{k <= i} l_k cos(p_1 + ... + p_k)."""
    y = -jnp.cumsum(params.lengths * jnp.cos(jnp.cumsum(p)))
    return params.g * jnp.sum(params.masses * y)


@pytest.mark.parametrize("plant", PLANTS)
def test_property2_mass_matrix_symmetric_positive_definite(plant):
    p, _, params, _ = random_cases(plant.n_joints, seed=1)
    M = np.asarray(batched(plant.mass)(p, params))
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=0, atol=1e-13)
    eig = np.linalg.eigvalsh(M)
    assert eig.min() > 0, eig.min(axis=1)


@pytest.mark.parametrize("plant", PLANTS)
def test_property1_mdot_minus_2c_skew_symmetric(plant):
    """M' = d/dt M(p(t)) = dM/dp . p' by forward-mode autodiff; S = M' - 2C satisfies S + S^T = 0, q^T S q = 0."""

    def skew_part(p, pdot, params):
        Mdot = jax.jvp(lambda q: plant.mass(q, params), (p,), (pdot,))[1]
        return Mdot - 2 * plant.coriolis(p, pdot, params)

    p, pdot, params, q = random_cases(plant.n_joints, seed=2)
    S = np.asarray(batched(skew_part)(p, pdot, params))
    scale = 1 + np.abs(S).max()
    assert np.abs(S).max() > 1e-3                                # not trivially zero
    np.testing.assert_allclose(S + np.swapaxes(S, 1, 2), 0, atol=1e-12 * scale)
    quad = np.einsum("bki,bij,bkj->bk", q, S, q)
    assert np.all(np.abs(quad) < 1e-12 * scale * np.sum(q * q, axis=-1))


@pytest.mark.parametrize("plant", PLANTS)
def test_coriolis_vector_from_energy(plant):
    """C(p, p') p' = M' p' - 1/2 d/dp (p'^T M(p) p'): the Euler-Lagrange equations fix the vector C p' (not the
    factorisation C), independently of how C is built. Property 1 alone does not pin C down (C^T satisfies it
    too, since M' is symmetric); this check does."""

    def both(p, pdot, params):
        Mdot = jax.jvp(lambda q: plant.mass(q, params), (p,), (pdot,))[1]
        dT_dp = jax.grad(lambda q: 0.5 * pdot @ plant.mass(q, params) @ pdot)(p)
        return plant.coriolis(p, pdot, params) @ pdot, Mdot @ pdot - dT_dp

    a, b = batched(both)(*random_cases(plant.n_joints, seed=3)[:3])
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-11)


def test_generic_el_plant_equals_paper_closed_form():
    generic = ej.planar_arm(2)

    def both(p, pdot, params):
        return ((generic.mass(p, params), generic.coriolis(p, pdot, params), generic.gravity(p, params)),
                (ej.TWO_LINK.mass(p, params), ej.TWO_LINK.coriolis(p, pdot, params), ej.TWO_LINK.gravity(p, params)))

    ours, closed = batched(both)(*random_cases(2, seed=4)[:3])
    for name, a, b in zip("MCG", ours, closed):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12, err_msg=name)


def test_paper_matrices_at_nominal_values():
    """Entries of M, C, G at one state, from the formulas printed at the bottom of section IV-A (by hand)."""
    m1, m2, l1, l2, g = 0.5, 1.5, 1.0, 0.8, 9.8
    params = ej.PlantParams(jnp.array([m1, m2]), jnp.array([l1, l2]), jnp.float64(g))
    p, pdot = np.array([0.3, -1.1]), np.array([0.7, -0.4])
    c2, s2 = np.cos(p[1]), np.sin(p[1])
    h = m2 * l1 * l2 * s2
    M = [[(m1 + m2) * l1 ** 2 + m2 * l2 ** 2 + 2 * m2 * l1 * l2 * c2, m2 * (l2 ** 2 + l1 * l2 * c2)],
         [m2 * (l2 ** 2 + l1 * l2 * c2), m2 * l2 ** 2]]
    C = [[-h * pdot[1], -h * pdot[1] - h * pdot[0]], [h * pdot[0], 0.0]]
    G = [(m1 + m2) * g * l1 * np.sin(p[0]) + m2 * g * l2 * np.sin(p[0] + p[1]), m2 * g * l2 * np.sin(p[0] + p[1])]
    np.testing.assert_allclose(np.asarray(ej.TWO_LINK.mass(jnp.asarray(p), params)), M, rtol=1e-14)
    np.testing.assert_allclose(np.asarray(ej.TWO_LINK.coriolis(jnp.asarray(p), jnp.asarray(pdot), params)), C,
                               rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(np.asarray(ej.TWO_LINK.gravity(jnp.asarray(p), params)), G, rtol=1e-14)


def test_gravity_is_gradient_of_potential_finite_difference():
    """G(p) of the closed form == central difference of U = sum m_i g y_i (written in this file), error O(eps^2)."""
    eps = 1e-5
    p, _, params, _ = random_cases(2, seed=5)
    G = np.asarray(batched(ej.TWO_LINK.gravity)(p, params))
    prm = jax.tree.map(np.asarray, params)
    p = np.asarray(p)
    for e in np.eye(2):
        fd = (closed_form_potential(p + eps * e, prm) - closed_form_potential(p - eps * e, prm)) / (2 * eps)
        np.testing.assert_allclose(G @ e, fd, rtol=0, atol=1e-8)


def test_gravity_is_gradient_of_potential_three_link():
    p, _, params, _ = random_cases(3, seed=6)
    np.testing.assert_allclose(np.asarray(batched(ej.planar_arm(3).gravity)(p, params)),
                               np.asarray(batched(jax.grad(chain_potential))(p, params)), rtol=0, atol=1e-12)


def test_chain_potential_matches_closed_form():
    """The two independent potentials used in this file agree (n = 2)."""
    p, _, params, _ = random_cases(2, seed=7)
    np.testing.assert_allclose(np.asarray(jax.vmap(chain_potential)(p, params)),
                               closed_form_potential(np.asarray(p), jax.tree.map(np.asarray, params)),
                               rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("plant", PLANTS)
def test_acceleration_solves_equation_of_motion(plant):
    """p'' = acceleration(...) satisfies M p'' + C p' + G = tau (eq. 3) for random tau; n = 2 uses the closed-form
    inverse of M, n = 3 a linear solve."""

    def residual(p, pdot, params, tau):
        pddot = jnp.stack(ej.acceleration(plant, p, pdot, tau, params))
        return (plant.mass(p, params) @ pddot + plant.coriolis(p, pdot, params) @ pdot
                + plant.gravity(p, params) - tau)

    p, pdot, params, q = random_cases(plant.n_joints, seed=8)
    tau = jnp.asarray(10 * q[:, 0])
    np.testing.assert_allclose(np.asarray(batched(residual)(p, pdot, params, tau)), 0, atol=1e-11)


def test_hanging_position_is_stable_equilibrium():
    """p = 0 (hanging) gives G = 0 and dG/dp positive definite (angles measured from the downward vertical)."""
    params = ej.PlantParams(jnp.array([0.5, 1.5]), jnp.array([1.0, 0.8]), jnp.float64(G_EARTH))
    np.testing.assert_allclose(np.asarray(ej.TWO_LINK.gravity(jnp.zeros(2), params)), 0, atol=1e-15)
    K = np.asarray(jax.jacfwd(ej.TWO_LINK.gravity)(jnp.zeros(2), params))
    assert np.linalg.eigvalsh(0.5 * (K + K.T)).min() > 0


# --- energy conservation of the unforced, frictionless arm -------------------------------------------------

T_ENERGY = 3.0


def _energy_drift(plant, x0, params, dt, potential):
    """max_t |E(t) - E(0)| / (E(0) - U_min) along RK4 of p'' = M^{-1}(-C p' - G), E = 1/2 p'^T M p' + U.

    U_min = U(0) (hanging at rest), so the denominator is the energy above the stable equilibrium."""
    n_steps = int(round(T_ENERGY / dt))

    def rates(t, x, prm):
        p, pdot = x
        return (pdot, jnp.stack(ej.acceleration(plant, p, pdot, jnp.zeros_like(p), prm))), None

    def energy(x):
        p, pdot = x
        return 0.5 * pdot @ plant.mass(p, params) @ pdot + potential(p, params)

    def body(x, k):
        x_new, _ = ej.rk4_step(rates, k * dt, x, dt, params)
        return x_new, energy(x_new)

    _, E = jax.jit(lambda x: lax.scan(body, x, jnp.arange(n_steps, dtype=jnp.float64)))(x0)
    E0 = float(energy(x0))
    U_min = float(potential(jnp.zeros_like(x0[0]), params))
    assert E0 - U_min > 1.0                                     # a non-trivial motion
    return np.max(np.abs(np.asarray(E) - E0)) / (E0 - U_min)


@pytest.mark.parametrize("plant,x0,masses,lengths", [
    pytest.param(ej.TWO_LINK, ([1.5, -1.0], [2.0, -3.0]), [0.5, 1.5], [1.0, 0.8], id="two-link"),
    pytest.param(ej.planar_arm(3), ([1.0, -0.8, 0.5], [1.0, -2.0, 2.5]), [0.5, 1.5, 1.0], [1.0, 0.8, 0.6],
                 id="planar-3"),
])
def test_energy_conserved_and_drift_is_fourth_order(plant, x0, masses, lengths):
    """Bound: with |p'| up to ~6 rad/s the fastest rate of this motion is omega ~ 10 1/s, so omega dt = 1e-2 at
    dt = 1e-3. RK4's local truncation error is ~ (omega dt)^5 / 5! ~ 1e-12 relative per step; accumulated over
    3000 steps it stays below ~ 3e-9, so a relative drift of 1e-8 leaves a margin of ~3 and still catches any
    first- or second-order defect (those would give >= 1e-6). Halving dt must divide the drift by ~16."""
    params = ej.PlantParams(jnp.array(masses), jnp.array(lengths), jnp.float64(G_EARTH))
    x0 = (jnp.array(x0[0]), jnp.array(x0[1]))
    drift = {dt: _energy_drift(plant, x0, params, dt, chain_potential) for dt in (1e-3, 5e-4)}
    assert drift[1e-3] < 1e-8, drift
    ratio = drift[1e-3] / drift[5e-4]
    assert 12 < ratio < 20, drift


# --- the n-joint controller on a 3-link arm -----------------------------------------------------------------

P0_3 = [1.0, -0.8, 0.5]


def three_link_scenario() -> ej.Scenario:
    masses, lengths = NOMINAL[3]
    return ej.Scenario(np.array(P0_3), np.zeros(3), set_point([0.0, 0.0, 0.0]), no_faults(3),
                       ej.PlantParams(np.array(masses), np.array(lengths), np.float64(G_EARTH)), paper_friction(3))


def test_paper_controller_stabilises_three_link_arm():
    """Eq. (15), (28)-(30) are written for any n: the 3-link arm under the paper's gains stays inside the envelope
    alpha(t) = 3.9 exp(-0.3 t) + 0.1 at every output sample (checked here independently of the metrics) and
    settles well before 10 s."""
    horizon = 10.0
    res = ej.simulate(ej.paper_gains(3), three_link_scenario(), ej.SimConfig(ej.RK4(5e-4), horizon=horizon),
                      plant=ej.planar_arm(3))
    m, tr = res.metrics, res.trajectory
    assert not bool(m.violated) and bool(m.finite)
    assert float(m.margin) > 0
    assert np.isinf(float(m.violation_time))
    t, pe = np.asarray(tr.t), np.asarray(tr.pe)
    assert np.all(np.isfinite(pe))
    alpha = 3.9 * np.exp(-0.3 * t) + 0.1
    assert np.all(np.abs(pe) < alpha[:, None])
    np.testing.assert_allclose(pe[0], P0_3, rtol=1e-12)
    # settles: small final error and velocity, and the 0.02 rad settling time is finite and before the end
    assert np.max(np.abs(pe[-1])) < 1e-3
    assert np.max(np.abs(np.asarray(tr.pdot)[-1])) < 1e-2
    assert float(m.settling_time_002) < 0.8 * horizon
    # the error envelope shrinks: the error over the last second is far below its initial value
    assert np.max(np.abs(pe[t > horizon - 1])) < 1e-2 * np.max(np.abs(P0_3))


@pytest.mark.slow
def test_three_link_run_is_converged_in_dt():
    """Halving dt (5e-4 -> 2.5e-4) leaves the 3-link trajectory unchanged to 1e-7 rad, so the stabilisation test
    above is about the controller, not the integrator (the stiffest mode, K2 / lambda_min(M) ~ 2000 1/s, has
    h lambda ~ 1 at dt = 5e-4, inside RK4's stability region)."""
    runs = [ej.simulate(ej.paper_gains(3), three_link_scenario(),
                        ej.SimConfig(ej.RK4(dt), horizon=10.0),
                        plant=ej.planar_arm(3)).trajectory for dt in (5e-4, 2.5e-4)]
    np.testing.assert_allclose(np.asarray(runs[0].t), np.asarray(runs[1].t), atol=1e-12)
    np.testing.assert_allclose(np.asarray(runs[0].p), np.asarray(runs[1].p), rtol=0, atol=1e-7)
