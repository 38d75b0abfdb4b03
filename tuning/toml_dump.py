"""Write an Experiment back as a TOML config that ``tuning.config.load_config`` reads to the same objects.

Runs save the resolved config beside their outputs (``config.toml``), so that every result can be rerun exactly.
"""

from __future__ import annotations

import json
from typing import Any, Iterator, NamedTuple

import numpy as np

from elppc_jax import Gains, SimConfig

from .config import Experiment, simulation_settings


def _value(value: Any) -> str:
    """A TOML literal: string, integer, float (repr round-trips; inf and nan are TOML too) or array of floats."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return repr(float(arr))
    return "[" + ", ".join(repr(float(x)) for x in arr) + "]"


def _tables(tree: NamedTuple, path: str) -> Iterator[str]:
    """``[path]`` with the leaves of ``tree``, then one sub-table per NamedTuple field."""
    leaves = [(k, v) for k, v in zip(tree._fields, tree) if not hasattr(v, "_fields")]
    yield f"\n[{path}]"
    yield from (f"{key} = {_value(value)}" for key, value in leaves)
    for key, value in zip(tree._fields, tree):
        if hasattr(value, "_fields"):
            yield from _tables(value, f"{path}.{key}")


def simulation_table(sim: SimConfig) -> dict[str, Any]:
    """The [simulation] keys of a SimConfig."""
    return simulation_settings(sim)


def dump_experiment(exp: Experiment, header: str = "") -> str:
    """The full TOML text of ``exp`` (every field spelled out, no ``case``)."""
    lines = [f"# {line}" for line in header.splitlines()]
    lines.append("\n[simulation]")
    lines += [f"{key} = {_value(value)}" for key, value in simulation_table(exp.sim).items()]
    lines += _tables(exp.gains, "gains")
    lines += _tables(exp.scenario, "scenario")
    return "\n".join(lines).lstrip("\n") + "\n"


def gains_toml(gains: Gains, header: str) -> str:
    """A gains file (only a [gains] table, every field) that ``tuning.config.load_gains`` reads back exactly."""
    lines = [f"# {line}" for line in header.splitlines()] + ["[gains]"]
    lines += [f"{name} = {_value(value)}" for name, value in zip(gains._fields, gains)]
    return "\n".join(lines) + "\n"
