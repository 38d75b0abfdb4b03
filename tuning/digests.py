"""SHA-256 digests of what a run folder holds: of a file (``file_sha256``) and of the settings a result was
computed under (``settings_digest``: configs, gains, scenario batches), recorded with every sweep chunk and every
checkpoint so that a resume never continues a result under other settings than the ones it was computed with."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


class OtherSettings(ValueError):
    """A saved result (chunk, checkpoint) was computed under other settings than the run that would continue it:
    not damage to recover from, a refusal."""


def file_sha256(path: Path) -> str:
    """The SHA-256 (hex) of the file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _number(x: float) -> Any:
    return x if math.isfinite(x) else repr(x)      # JSON has no inf / nan


def canonical(value: Any) -> Any:
    """``value`` as plain JSON data, the same in every process: dataclasses and named tuples as their fields
    (with the class name), arrays as nested lists with their dtype, other objects as class name and attributes.
    A type it cannot take apart is a TypeError (its repr could hold a memory address)."""
    if value is None or isinstance(value, (bool, str, int)):
        return value
    if isinstance(value, float):
        return _number(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"class": type(value).__name__,
                **{f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return {"class": type(value).__name__, **{k: canonical(getattr(value, k)) for k in value._fields}}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, range):
        return ["range", value.start, value.stop, value.step]
    if hasattr(value, "__array__") or isinstance(value, np.generic):
        array = np.asarray(value)
        return {"dtype": str(array.dtype), "shape": list(array.shape),
                "values": [_number(float(v)) if array.dtype.kind == "f" else v.item() for v in array.ravel()]}
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    if hasattr(value, "__dict__"):
        return {"class": type(value).__name__, **{k: canonical(v) for k, v in sorted(vars(value).items())}}
    raise TypeError(f"settings_digest: cannot take apart a {type(value).__name__}")


def settings_digest(*values: Any) -> str:
    """The SHA-256 (hex) of ``values`` in canonical form (``canonical``): equal settings give equal digests in
    every process and on every host."""
    text = json.dumps([canonical(v) for v in values], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
