"""Euler-Lagrange plant interface, eq. (1)/(3): M(p) p'' + C(p, p') p' + G(p) = tau.

A ``Plant`` is static data (three pure functions and the number of joints); its numbers travel separately in
``PlantParams`` so that they can be batched, sampled and differentiated. ``TWO_LINK`` is the paper's closed form
(matrices at the bottom of section IV-A); ``lagrangian.planar_arm`` derives any n-link arm by autodiff.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax.numpy as jnp
from jax import Array

from .norms import joint_sum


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


def _two_link_mass(p: Array, params: PlantParams) -> Array:
    """M(p) of the paper's 2-link arm (section IV-A)."""
    m1, m2 = params.masses[0], params.masses[1]
    l1, l2 = params.lengths[0], params.lengths[1]
    c2 = jnp.cos(p[1])
    m12 = m2 * (l2 ** 2 + l1 * l2 * c2)
    m11 = (m1 + m2) * l1 ** 2 + m2 * l2 ** 2 + 2 * m2 * l1 * l2 * c2
    return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, m2 * l2 ** 2 + 0 * c2])])


def _two_link_coriolis(p: Array, pdot: Array, params: PlantParams) -> Array:
    """C(p, p') of the paper's 2-link arm (section IV-A)."""
    h = params.masses[1] * params.lengths[0] * params.lengths[1] * jnp.sin(p[1])
    return jnp.stack([jnp.stack([-h * pdot[1], -h * (pdot[0] + pdot[1])]),
                      jnp.stack([h * pdot[0], 0 * h])])


def _two_link_gravity(p: Array, params: PlantParams) -> Array:
    """G(p) of the paper's 2-link arm; angles from the downward vertical (section IV-A)."""
    m1, m2 = params.masses[0], params.masses[1]
    l1, l2 = params.lengths[0], params.lengths[1]
    s12 = m2 * params.g * l2 * jnp.sin(p[0] + p[1])
    return jnp.stack([(m1 + m2) * params.g * l1 * jnp.sin(p[0]) + s12, s12])


TWO_LINK = Plant("two-link", 2, _two_link_mass, _two_link_coriolis, _two_link_gravity)


def solve_mass(M: Array, rhs: Array) -> Array:
    """M^{-1} rhs; the closed-form inverse for n = 2 (a batched LU is much slower on CPU)."""
    if M.shape == (2, 2):
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        return jnp.stack([M[1, 1] * rhs[0] - M[0, 1] * rhs[1],
                          M[0, 0] * rhs[1] - M[1, 0] * rhs[0]]) / det
    return jnp.linalg.solve(M, rhs)


def acceleration(plant: Plant, p: Array, pdot: Array, tau: Array, params: PlantParams) -> Array:
    """p'' = M(p)^{-1} (tau - C(p, p') p' - G(p)), eq. (3) with tau = B u + u_b + tau_d."""
    # C p' as unrolled multiply-adds: a batched 2x2 matmul is a slow separate kernel on CPU.
    rhs = tau - joint_sum(plant.coriolis(p, pdot, params) * pdot) - plant.gravity(p, params)
    return solve_mass(plant.mass(p, params), rhs)
