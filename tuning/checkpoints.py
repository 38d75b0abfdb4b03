"""The one checkpoint format of the tuner and the worst-case search: a ``.npz`` holding the optimiser state's leaves
(``opt_<i>``), the run's own arrays, and a JSON ``meta`` that records, besides the run's fields, the format, the
jax and optax versions and the optimiser state's tree structure.

An optax state is restored from its leaves into the tree of a fresh state; an optax (or jax) that orders or names
a state's fields differently would restore it wrongly without an error. So a checkpoint written under other
versions, or whose optimiser tree differs from the one it is restored into, is refused (``OtherVersions``, a kind
of ``OtherSettings``: intact, never replaced by its previous generation), with a message naming both."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .digests import OtherSettings
from .outputs import atomic_open

FORMAT = 1
"""The layout of the file; raised when its keys change meaning."""

RESERVED = ("format", "jax", "optax", "opt_tree")
"""The keys of ``meta`` this module owns."""


class OtherVersions(OtherSettings):
    """A checkpoint written by another jax or optax version, another format, or for another optimiser tree."""


def versions() -> dict[str, Any]:
    """What a checkpoint written now records: the format and the jax and optax versions."""
    return {"format": FORMAT, "jax": jax.__version__, "optax": optax.__version__}


def _tree(opt_state: Any) -> str:
    return str(jax.tree.structure(opt_state))


def write_checkpoint(path: Path, opt_state: Any, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write atomically (``atomic_open``: a kill loses at most the iteration in progress). ``meta``: JSON data;
    its keys must not be ``RESERVED``, nor the arrays' names start with ``opt_``."""
    if set(meta) & set(RESERVED) or any(k.startswith("opt_") or k == "meta" for k in arrays):
        raise ValueError(f"checkpoint fields {sorted(set(meta) & set(RESERVED))} / {sorted(arrays)}: reserved names")
    leaves = {f"opt_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(opt_state))}
    payload: dict[str, Any] = {"meta": json.dumps({**meta, **versions(), "opt_tree": _tree(opt_state)}),
                               **arrays, **leaves}
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **payload)


def read_checkpoint(path: Path) -> tuple[list[np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    """(the optimiser state's leaves, the other arrays, ``meta``) of a checkpoint ``write_checkpoint`` wrote.
    ``OtherVersions`` if it was written by another format, jax or optax version; any other exception means the
    file is damaged."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        n_leaves = sum(1 for k in data.files if k.startswith("opt_"))
        leaves = [np.array(data[f"opt_{i}"]) for i in range(n_leaves)]
        arrays = {k: np.array(data[k]) for k in data.files if k != "meta" and not k.startswith("opt_")}
    if not isinstance(meta, dict):
        raise ValueError("its meta is not a table")
    written = {k: meta.get(k, "(not recorded)") for k in ("format", "jax", "optax")}
    if written != versions():
        differ = ", ".join(f"{k} {written[k]} (this is {v})" for k, v in versions().items() if written[k] != v)
        raise OtherVersions(f"{path}: written by another version of the software ({differ}); an optimiser state "
                            f"is not carried across versions: resume it with the versions that wrote it, or start "
                            f"afresh with another --out")
    return leaves, arrays, meta


def restore_opt_state(path: Path, template: Any, leaves: list[np.ndarray], meta: Mapping[str, Any]) -> Any:
    """The optimiser state of ``read_checkpoint``'s leaves, in the tree of ``template`` (a fresh state of the same
    optimiser). ``OtherVersions`` if the recorded tree or a leaf's shape differs from the template's."""
    treedef = jax.tree.structure(template)
    shapes = [np.shape(x) for x in jax.tree.leaves(template)]
    if meta.get("opt_tree") != _tree(template) or [np.shape(x) for x in leaves] != shapes:
        raise OtherVersions(f"{path}: its optimiser state has another structure than this run's optimiser "
                            f"({meta.get('opt_tree')} against {_tree(template)}); start afresh with another --out")
    return jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves])
