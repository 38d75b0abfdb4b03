"""Generic Euler-Lagrange plant from kinetic and potential energy by autodiff.

Given T(p, p', params) = 1/2 p'^T M(p) p' and U(p, params):
M = d^2 T / dp'^2, C_kj = sum_i Gamma_ijk p'_i with the Christoffel symbols
Gamma_ijk = 1/2 (dM_kj/dp_i + dM_ki/dp_j - dM_ij/dp_k), and G = dU/dp. With this C, M' - 2C is skew-symmetric
(Property 1), as for the paper's closed form.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import jax
import jax.numpy as jnp
from jax import Array

from .plant import Plant, PlantParams

Kinetic = Callable[[Array, Array, PlantParams], Array]
Potential = Callable[[Array, PlantParams], Array]


def lagrangian_plant(name: str, n_joints: int, kinetic: Kinetic, potential: Potential) -> Plant:
    """A ``Plant`` whose M, C, G are derived from T and U by jax autodiff."""

    def mass(p: Array, params: PlantParams) -> Array:
        return jax.hessian(kinetic, argnums=1)(p, jnp.zeros_like(p), params)

    def coriolis(p: Array, pdot: Array, params: PlantParams) -> Array:
        dM = jax.jacfwd(mass)(p, params)          # dM[k, j, i] = dM_kj / dp_i
        christoffel = 0.5 * (dM + jnp.transpose(dM, (0, 2, 1)) - jnp.transpose(dM, (2, 1, 0)))
        # christoffel[k, j, i] = 1/2 (dM_kj/dp_i + dM_ki/dp_j - dM_ij/dp_k)
        return christoffel @ pdot

    def gravity(p: Array, params: PlantParams) -> Array:
        return jax.grad(potential)(p, params)

    return Plant(name, n_joints, mass, coriolis, gravity)


def _link_end_positions(p: Array, params: PlantParams) -> tuple[Array, Array]:
    """(x_i, y_i) of each point mass; absolute angles are cumulative sums, measured from the downward vertical."""
    absolute = jnp.cumsum(p)
    return (jnp.cumsum(params.lengths * jnp.sin(absolute)),
            -jnp.cumsum(params.lengths * jnp.cos(absolute)))


def planar_kinetic(p: Array, pdot: Array, params: PlantParams) -> Array:
    """T = 1/2 sum_i m_i |d/dt (x_i, y_i)|^2 for point masses at the link ends."""
    vx, vy = jax.jvp(lambda q: _link_end_positions(q, params), (p,), (pdot,))[1]
    return 0.5 * jnp.sum(params.masses * (vx ** 2 + vy ** 2))


def planar_potential(p: Array, params: PlantParams) -> Array:
    """U = sum_i m_i g y_i."""
    return jnp.sum(params.masses * params.g * _link_end_positions(p, params)[1])


@lru_cache(maxsize=None)
def planar_arm(n_joints: int) -> Plant:
    """n-link planar arm with point masses at the link ends (n = 2 is the paper's arm). Cached: same object,
    so jit sees the same static argument and does not recompile."""
    return lagrangian_plant(f"planar-{n_joints}", n_joints, planar_kinetic, planar_potential)
