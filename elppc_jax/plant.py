"""Euler-Lagrange plant interface, eq. (1)/(3): M(p) p'' + C(p, p') p' + G(p) = tau.

A ``Plant`` is static data (three pure functions and the number of joints); its numbers travel separately in
``PlantParams`` so that they can be batched, sampled and differentiated. ``TWO_LINK`` is the paper's closed form
(matrices at the bottom of section IV-A); ``lagrangian.planar_arm`` derives any n-link arm by autodiff.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp
from jax import Array

from .fast_trig import sincos
from .joints import join, split
from .norms import PerJoint


class PlantParams(NamedTuple):
    """Point masses m_i at the link ends, link lengths l_i (both (n,)) and gravity g ()."""

    masses: Array
    lengths: Array
    g: Array


@dataclass(frozen=True)
class Plant:
    """M(p, params) (n, n), C(p, p', params) (n, n) and G(p, params) (n,) for an n-joint EL system."""

    name: str
    n_joints: int
    mass: Callable[[Array, PlantParams], Array]
    coriolis: Callable[[Array, Array, PlantParams], Array]
    gravity: Callable[[Array, PlantParams], Array]
    dynamics_per_joint: Optional[Callable] = None   # matrix-free ``Dynamics`` from per-joint p, p' (``dynamics``)


class Dynamics(NamedTuple):
    """M(p) as a tuple of its rows (each a tuple of n entries) and the bias C(p, p') p' + G(p) per joint: what
    every use of eq. (3) needs (p'' = M^-1 (tau - bias); the implicit kick solves with M + h B K)."""

    mass: tuple
    bias: tuple


class TwoLinkTerms(NamedTuple):
    """The entries of M, C, G of the paper's 2-link arm at one configuration (section IV-A), each a scalar (or a
    batch of them): M = [[m11, m12], [m12, m22]], C = [[-h p2', -h (p1' + p2')], [h p1', 0]], G = (g1, g2)."""

    m11: Array
    m12: Array
    m22: Array
    h: Array
    g1: Array
    g2: Array


def two_link_terms(p1: Array, p2: Array, params: PlantParams) -> TwoLinkTerms:
    """M, C, G entries of the paper's 2-link arm; angles from the downward vertical. One sin/cos per angle
    (sin(p1 + p2) by the addition formula), vectorised (``fast_trig``)."""
    m1, m2 = params.masses[0], params.masses[1]
    l1, l2 = params.lengths[0], params.lengths[1]
    (s1, c1), (s2, c2) = sincos(p1), sincos(p2)
    s12 = m2 * params.g * l2 * (s1 * c2 + c1 * s2)
    return TwoLinkTerms(m11=(m1 + m2) * l1 ** 2 + m2 * l2 ** 2 + 2 * m2 * l1 * l2 * c2,
                        m12=m2 * (l2 ** 2 + l1 * l2 * c2), m22=m2 * l2 ** 2 + 0 * c2, h=m2 * l1 * l2 * s2,
                        g1=(m1 + m2) * params.g * l1 * s1 + s12, g2=s12)


def _two_link_mass(p: Array, params: PlantParams) -> Array:
    """M(p) of the paper's 2-link arm (section IV-A)."""
    e = two_link_terms(p[0], p[1], params)
    return jnp.stack([jnp.stack([e.m11, e.m12]), jnp.stack([e.m12, e.m22])])


def _two_link_coriolis(p: Array, pdot: Array, params: PlantParams) -> Array:
    """C(p, p') of the paper's 2-link arm (section IV-A)."""
    h = two_link_terms(p[0], p[1], params).h
    return jnp.stack([jnp.stack([-h * pdot[1], -h * (pdot[0] + pdot[1])]),
                      jnp.stack([h * pdot[0], 0 * h])])


def _two_link_gravity(p: Array, params: PlantParams) -> Array:
    """G(p) of the paper's 2-link arm; angles from the downward vertical (section IV-A)."""
    e = two_link_terms(p[0], p[1], params)
    return jnp.stack([e.g1, e.g2])


def two_link_dynamics(p, pdot, params: PlantParams) -> Dynamics:
    """M and C p' + G of the paper's 2-link arm with every vector given per joint (sequences of two scalars or
    batches), from ``two_link_terms`` without building any matrix."""
    e = two_link_terms(p[0], p[1], params)
    bias = (-e.h * pdot[1] * pdot[0] + -e.h * (pdot[0] + pdot[1]) * pdot[1] + e.g1,
            e.h * pdot[0] * pdot[0] + 0 * e.h * pdot[1] + e.g2)
    return Dynamics(((e.m11, e.m12), (e.m12, e.m22)), bias)


TWO_LINK = Plant("two-link", 2, _two_link_mass, _two_link_coriolis, _two_link_gravity, two_link_dynamics)


def solve_2x2(m00: Array, m01: Array, m10: Array, m11: Array, r0: Array, r1: Array) -> tuple[Array, Array]:
    """[[m00, m01], [m10, m11]]^{-1} (r0, r1) by the closed-form inverse, entry by entry."""
    det = m00 * m11 - m01 * m10
    return (m11 * r0 - m01 * r1) / det, (m00 * r1 - m10 * r0) / det


def dynamics(plant: Plant, p: PerJoint, pdot: PerJoint, params: PlantParams) -> Dynamics:
    """M(p) and C(p, p') p' + G(p) per joint: the plant's matrix-free closed form where it has one, else from its
    M, C and G."""
    if plant.dynamics_per_joint is not None:
        return plant.dynamics_per_joint(p, pdot, params)
    p, pdot, params = jnp.stack(p), jnp.stack(pdot), join(params)
    M = plant.mass(p, params)
    bias = jnp.sum(plant.coriolis(p, pdot, params) * pdot, axis=-1) + plant.gravity(p, params)
    n = plant.n_joints
    return Dynamics(tuple(tuple(M[i, j] for j in range(n)) for i in range(n)), tuple(split(bias)))


def solve(rows: tuple, rhs: PerJoint) -> tuple:
    """A^{-1} rhs for A given as a tuple of rows (per joint): the closed-form inverse for n = 2 (a batched LU is
    much slower on CPU), else ``jnp.linalg.solve``."""
    if len(rows) == 2:
        return solve_2x2(rows[0][0], rows[0][1], rows[1][0], rows[1][1], rhs[0], rhs[1])
    A = jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)
    return tuple(jnp.moveaxis(jnp.linalg.solve(A, jnp.stack(rhs, axis=-1)[..., None])[..., 0], -1, 0))


def acceleration(plant: Plant, p: PerJoint, pdot: PerJoint, tau: PerJoint, params: PlantParams) -> tuple:
    """p'' = M(p)^{-1} (tau - C(p, p') p' - G(p)), eq. (3) with tau = B u + u_b + tau_d, per joint (tuples of
    per-joint values; (n,) arrays work too)."""
    d = dynamics(plant, p, pdot, params)
    return solve(d.mass, tuple(tau[i] - d.bias[i] for i in range(plant.n_joints)))
