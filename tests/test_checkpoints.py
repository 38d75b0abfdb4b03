"""The one checkpoint format (tuning/checkpoints.py): an optax state round-trips bit for bit, and a checkpoint of
another jax or optax version, another format or another optimiser tree is refused with a message naming both,
never restored and never replaced by its previous generation (the tuner's and the search's resume)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tuning.checkpoints import OtherVersions, read_checkpoint, restore_opt_state, versions, write_checkpoint

ADAM = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(0.1))


def _adam_state(n: int = 3):
    params = jnp.arange(n, dtype=jnp.float64)
    state = ADAM.init(params)
    _, state = ADAM.update(jnp.linspace(-1.0, 2.0, n), state, params)     # non-trivial moments
    return state


def _rewrite_meta(path: Path, **changes) -> None:
    """The checkpoint as another version of the software would have written it (only ``meta`` changed)."""
    with np.load(path, allow_pickle=False) as data:
        contents = {k: np.array(data[k]) for k in data.files}
    meta = {**json.loads(str(contents.pop("meta"))), **changes}
    meta = {k: v for k, v in meta.items() if v is not None}          # None: the key left out
    with open(path, "wb") as fh:
        np.savez(fh, meta=json.dumps(meta), **contents)


def test_an_optax_state_round_trips_bit_for_bit(tmp_path):
    state = _adam_state()
    write_checkpoint(tmp_path / "c.npz", state, {"theta": np.ones(3)}, {"iteration": 4})
    leaves, arrays, meta = read_checkpoint(tmp_path / "c.npz")
    restored = restore_opt_state(tmp_path / "c.npz", ADAM.init(jnp.zeros(3)), leaves, meta)
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert meta["iteration"] == 4 and meta["jax"] == jax.__version__ and meta["optax"] == optax.__version__
    np.testing.assert_array_equal(arrays["theta"], np.ones(3))


@pytest.mark.parametrize("key, value", [("optax", "0.0.1"), ("jax", "0.1.0"), ("format", 0), ("optax", None)])
def test_a_checkpoint_of_other_versions_is_refused_naming_them(key, value, tmp_path):
    path = tmp_path / "c.npz"
    write_checkpoint(path, _adam_state(), {}, {})
    _rewrite_meta(path, **{key: value})
    written = "(not recorded)" if value is None else value
    with pytest.raises(OtherVersions, match=re.escape(f"{key} {written} (this is {versions()[key]})")):
        read_checkpoint(path)


def test_another_optimiser_tree_is_refused(tmp_path):
    path = tmp_path / "c.npz"
    write_checkpoint(path, _adam_state(), {}, {})
    leaves, _, meta = read_checkpoint(path)
    sgd = optax.sgd(0.1, momentum=0.9).init(jnp.zeros(3))
    with pytest.raises(OtherVersions, match="another structure"):
        restore_opt_state(path, sgd, leaves, meta)
    with pytest.raises(OtherVersions, match="another structure"):            # same tree, other shapes
        restore_opt_state(path, ADAM.init(jnp.zeros(4)), leaves, meta)


def test_the_tuners_resume_refuses_another_optax_and_keeps_both_files(tmp_path):
    """A checkpoint of another optax is a refusal, not damage: the previous generation (also intact) is not
    copied over it."""
    from tests.test_resume_damage import _save
    from tuning.commands import _verified_checkpoint

    ckpt = tmp_path / "checkpoint.npz"
    _save(ckpt, 1)
    _save(ckpt, 2)
    _rewrite_meta(ckpt, optax="0.0.1")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(ValueError, match=r"checkpoint.npz: written by another version .*optax 0.0.1"):
        _verified_checkpoint(tmp_path, print)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_the_searchs_resume_refuses_another_jax(tmp_path):
    from tuning.falsify import FalsifyConfig, initial_state, resume_state, save_state

    fresh = initial_state(FalsifyConfig(starts=3), 2)
    path = tmp_path / "checkpoint.npz"
    save_state(path, fresh._replace(iteration=1, history=[{"iteration": 0}, {"iteration": 1}]))
    assert resume_state(path, fresh).iteration == 1
    _rewrite_meta(path, jax="0.1.0")
    with pytest.raises(OtherVersions, match=rf"jax 0.1.0 \(this is {jax.__version__}\)"):
        resume_state(path, fresh)
