"""sin and cos of one angle from one shared range reduction, in plain arithmetic that XLA vectorises (XLA:CPU
evaluates float64 ``sin``/``cos`` by scalar library calls; docs/numerics.md, "Fast sin/cos").

The angle is reduced to r in [-pi/4, pi/4] by k = round(2 x / pi) with pi/2 split in three parts (Cody-Waite;
exact for |k| < 2^20, i.e. |x| < 1.6e6 rad), and sin r, cos r are fdlibm's minimax polynomials (error below 1
ulp on that interval); the quadrant k mod 4 picks the signs. float32 inputs get the same scheme with cephes'
float32 constants and polynomials. Accuracy against ``jnp.sin``/``jnp.cos``, asserted by
tests/test_closed_loop.py: within 4.5e-16 absolute for |x| <= 100 in float64, 1.2e-7 in float32. Derivatives are
exact by construction (custom JVP: sin' = cos, cos' = -sin).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

# pi/2 = PIO2_1 + PIO2_2 + PIO2_3 (fdlibm e_rem_pio2.c): PIO2_1 and PIO2_2 have 33 significant bits, so
# k * PIO2_1 and k * PIO2_2 are exact for |k| < 2^20.
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
# float32 (cephes sinf.c / cosf.c; pi/2 in three parts, the first two short enough for exact products)
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_S_F32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C_F32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)
# fdlibm k_sin.c / k_cos.c
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _horner(z: Array, coefficients: tuple[float, ...]) -> Array:
    total = jnp.full_like(z, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        total = total * z + c
    return total


def _sincos_reduced(x: Array, pio2: tuple[float, float, float], s_poly: tuple[float, ...],
                    c_poly: tuple[float, ...]) -> tuple[Array, Array]:
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * pio2[0]) - k * pio2[1]) - k * pio2[2]
    z = r * r
    s = r + r * z * _horner(z, s_poly)
    c = 1.0 - 0.5 * z + z * z * _horner(z, c_poly)
    quadrant = jnp.where(jnp.isfinite(k), k, 0.0).astype(jnp.int32) & 3
    swap = (quadrant & 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where((quadrant & 2) == 2, -sin, sin)
    cos = jnp.where(((quadrant + 1) & 2) == 2, -cos, cos)
    return sin, cos


@jax.custom_jvp
def sincos(x: Array) -> tuple[Array, Array]:
    """(sin x, cos x) elementwise, as vectorisable arithmetic for float64 and float32 (module docstring)."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float64:
        return _sincos_reduced(x, (_PIO2_1, _PIO2_2, _PIO2_3), _S, _C)
    if x.dtype == jnp.float32:
        return _sincos_reduced(x, _PIO2_F32, _S_F32, _C_F32)
    return jnp.sin(x), jnp.cos(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x: Array) -> Array:
    return sincos(x)[0]


def cos(x: Array) -> Array:
    return sincos(x)[1]
