"""The per-joint form of the simulator's vectors: an (n,) array as a tuple of its n per-joint values.

The fast path of the RK4 scan (``per_joint``) carries every per-joint vector this way, so that under vmap each is
one (B,)-long row and nothing is stacked inside the steps (why: ``per_joint``). Code written for the per-joint
form indexes joints with ``x[i]`` and ``len(x)``, which works on (n,) arrays as well, so one implementation serves
both forms (e.g. the paper's controller, ``controller.paper_law_per_joint``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def split(tree):
    """Every array leaf with a leading axis as a tuple of its rows; 0-d leaves unchanged."""
    return jax.tree.map(lambda a: tuple(a[i] for i in range(a.shape[0])) if jnp.ndim(a) else a, tree)


def join(tree):
    """Inverse of ``split``: every tuple of rows stacked back into an array; other leaves unchanged."""
    return jax.tree.map(lambda x: jnp.stack(x) if type(x) is tuple else x, tree, is_leaf=lambda x: type(x) is tuple)
