"""The one schema of every TOML table of the ``elppc`` commands, and the one reader and error path built from it.

A table is a ``Table`` of ``Field`` records: name, kind, default, unit, allowed values or range, one-line help.
``read(table, data, path)`` checks a parsed TOML table against it and returns the given keys converted (missing
keys are left out: each consumer applies its own base, e.g. the built-in case or a dataclass's defaults);
``defaults(table)`` gives every default; ``annotated_toml(table, values)`` writes values back as TOML with a
``# unit; allowed range; help`` comment on each key. Every error is a ValueError naming ``table.field``:

    unknown key 'iteratons' in table [tune]; did you mean 'iterations'?
    tune.objective.w_ise = 'x': expected a number
    simulation.dt = -0.001: allowed range is > 0 and finite
    simulation.dtype = 'float16': unknown dtype; allowed values are float64, float32
    gains.K1 = 0 (joint 2): allowed range is > 0 and finite

NaN fails every range check; infinity only passes where a field says so (a fault onset, a fuel budget). Rules
between fields (sample_interval a multiple of dt, alpha0 > alpha_inf, b_low <= B, ...) are checked by the
consumers with the same ``<field> = <value>: ...`` form.

Where the tables are declared: [simulation], [gains] and [scenario] (with its sub-tables) in ``tuning.tables``,
defaults read from ``SimConfig`` and its integrators, ``paper_gains()`` and ``paper_case("paper-a")``; the others
built from the settings dataclasses' fields (``option``: kind, check, unit, help and default declared once, the
dataclass applying the same check): the scenario distribution in ``tuning.sampling``
(``DISTRIBUTION_TABLE``), [sweep] in ``tuning.sweep``
(``SWEEP_TABLE``), [tune] with [tune.bounds], [tune.objective] and [tune.train] in ``tuning.tune_config``
(``TUNE_TABLE``). ``documents.document(command)`` is the whole file of ``elppc simulate | tune | sweep``,
``documents.show(command)`` its annotated defaults (``elppc config --show COMMAND``) and ``load(command, data)`` the
command's own reader.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from elppc_jax import TWO_LINK

NUMBER = "number"      # a float; ``shape`` None: one number, JOINTS or k: that many (one number broadcasts)
INTEGER = "integer"
BOOLEAN = "boolean"
STRING = "string"      # ``choices``, if given, are the allowed values
RANGE = "range"        # [low, high], low <= high; the check applies to each end
NUMBERS = "numbers"    # a list of numbers, the check applies to each
NAMES = "names"        # a list of strings out of ``choices``
TABLE = "table"        # a sub-table, ``table`` its schema
JOINTS = "joints"

COMMANDS = ("simulate", "tune", "sweep", "falsify")
DEFAULT_CASE = "paper-a"


@dataclass(frozen=True)
class Check:
    """A rule on one number: ``ok(x)`` is true for allowed values; ``text`` says the rule (error messages and
    comments: "allowed range is <text>")."""

    ok: Callable[[float], bool]
    text: str


POSITIVE = Check(lambda x: 0 < x < math.inf, "> 0 and finite")
NON_NEGATIVE = Check(lambda x: 0 <= x < math.inf, ">= 0 and finite")
FINITE = Check(math.isfinite, "finite")
FRACTION = Check(lambda x: 0 < x <= 1, "(0, 1]")
OPEN_UNIT = Check(lambda x: 0 < x < 1, "(0, 1)")
COUNT = Check(lambda x: x >= 0, "an integer >= 0")
LIMIT, LIMIT_TEXT = 1e6, "1e6"   # bound of the physical numbers of a config (gains, scenario): beyond it results
                                 # overflow
POSITIVE_BOUNDED = Check(lambda x: 0 < x <= LIMIT, f"> 0 and <= {LIMIT_TEXT}")
NON_NEGATIVE_BOUNDED = Check(lambda x: 0 <= x <= LIMIT, f">= 0 and <= {LIMIT_TEXT}")
BOUNDED = Check(lambda x: -LIMIT <= x <= LIMIT, f"in [-{LIMIT_TEXT}, {LIMIT_TEXT}]")
AT_LEAST_ONE = Check(lambda x: x >= 1, "an integer >= 1")


@dataclass(frozen=True, eq=False)
class Field:
    """One key of a table. ``check`` applies to every number of the value (each joint, each end of a range, each
    element of a list); ``choices`` are the allowed strings of STRING and NAMES."""

    name: str
    kind: str
    default: Any = None
    unit: str = ""
    check: Optional[Check] = None
    help: str = ""
    choices: tuple[str, ...] = ()
    shape: Union[None, int, str] = None
    table: Optional["Table"] = None

    @property
    def allowed(self) -> str:
        """The allowed values or range, in words ('' if any value of the kind is allowed)."""
        if self.choices:
            return ("each of " if self.kind == NAMES else "one of ") + ", ".join(self.choices)
        return self.check.text if self.check else ""

    def comment(self) -> str:
        """``unit; allowed range; help`` (empty parts left out; per-joint fields say so after the range)."""
        joints = "per joint" if self.shape == JOINTS else ""
        return "; ".join(part for part in (self.unit, self.allowed, joints, self.help) if part)


@dataclass(frozen=True, eq=False)
class Table:
    """The fields of one TOML table, in the order they are shown."""

    fields: tuple[Field, ...]
    help: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def __getitem__(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def select(self, names: Sequence[str], defaults: Optional[Mapping[str, Any]] = None) -> tuple[Field, ...]:
        """The fields ``names`` (in that order), with their defaults replaced by ``defaults`` where given."""
        defaults = defaults or {}
        return tuple(replace(self[n], default=defaults[n]) if n in defaults else self[n] for n in names)


def declare(kind: str, check: Optional[Check] = None, unit: str = "", help: str = "", **extra: Any) -> Field:
    """A field without name and default, for ``from_dataclass``."""
    return Field("", kind, None, unit, check, help, **extra)


OPTION = "schema"
"""The metadata key under which a dataclass field declared by ``option`` keeps its schema ``Field``."""


def option(default: Any = MISSING, kind: Optional[str] = None, check: Optional[Check] = None, unit: str = "",
           help: str = "", *, default_factory: Any = MISSING, **extra: Any) -> Any:
    """A dataclass field declared once with its schema: kind (None: from the default), check, unit, help and
    ``declare``'s extras. The TOML table is built from it (``from_dataclass``) and the dataclass checks a value
    given from Python by the same rule (``check_options`` in its ``__post_init__``)."""
    kind = kind or _kind_of(default)
    if kind is None:
        raise TypeError(f"option(default={default!r}): give its kind")
    return field(default=default, default_factory=default_factory,
                 metadata={OPTION: declare(kind, check, unit, help, **extra)})


def check_options(obj: Any, prefix: str) -> None:
    """Check every field of the dataclass ``obj`` declared by ``option`` with the reader's own ``convert``, so
    that a value from Python fails as it would in a TOML file (``<prefix>.<field> = <value>: allowed range is
    ...``), and store the converted value (a float for an integer, a tuple for a list). A field whose default is
    None may hold None (not given)."""
    for f in fields(obj):
        note = f.metadata.get(OPTION)
        value = getattr(obj, f.name)
        if note is None or note.kind == TABLE or (value is None and f.default is None):
            continue
        name = f"{prefix}.{f.name}" if prefix else f.name
        object.__setattr__(obj, f.name, convert(replace(note, name=f.name), value, name))


def built(cls: type, values: Mapping[str, Any], path: str, prefix: str = "") -> Any:
    """``cls(**values)``, its errors' ``prefix.`` (how the dataclass names its own fields) replaced by ``path.``
    (the table the reader found them in); with no ``prefix`` (a dataclass that names its fields bare), ``path.``
    put in front."""
    try:
        return cls(**values)
    except ValueError as err:
        message = str(err)
        if not prefix:
            message = f"{path}.{message}"
        elif message.startswith(prefix + "."):
            message = path + message[len(prefix):]
        raise ValueError(message) from None


def from_dataclass(instance: Any, skip: Sequence[str] = ()) -> tuple[Field, ...]:
    """The table fields of the dataclass fields of ``instance`` declared by ``option`` (in declaration order,
    except ``skip``), each with the instance's value as its default (tests/test_schema.py requires a declaration
    for every field of a settings dataclass but its sub-configs)."""
    return tuple(replace(f.metadata[OPTION], name=f.name, default=getattr(instance, f.name))
                 for f in fields(instance) if f.name not in skip and OPTION in f.metadata)


def _kind_of(value: Any) -> Optional[str]:
    if isinstance(value, bool):
        return BOOLEAN
    if isinstance(value, numbers.Integral):
        return INTEGER
    if isinstance(value, numbers.Real):
        return NUMBER
    if isinstance(value, str):
        return STRING
    if isinstance(value, tuple) and all(_is_number(v) for v in value):
        return NUMBERS
    return None


# ------------------------------------------------------------------------------------------------- the reader


def check_keys(table: Mapping[str, Any], allowed: Sequence[str], path: str) -> None:
    """Raise ValueError for the first key of ``table`` not in ``allowed``, suggesting the closest valid key."""
    lowered = {key.lower(): key for key in allowed}
    for key in table:
        if key in allowed:
            continue
        close = difflib.get_close_matches(key.lower(), list(lowered), n=1, cutoff=0.5)
        hint = f"did you mean {lowered[close[0]]!r}?" if close else f"valid keys: {', '.join(allowed)}"
        where = f"table [{path}]" if path else "the top level"
        raise ValueError(f"unknown key {key!r} in {where}; {hint}")


SHOWN_CHARS = 100
"""An error message quotes at most about this many characters of a value (then says how long it is)."""


def shown(value: Any, limit: int = SHOWN_CHARS) -> str:
    """A value as error messages show it: numbers with %g, strings quoted, lists bracketed; a longer text is cut
    at ``limit`` characters, saying how many there were (a huge array or string is never echoed whole)."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        text = str(int(value)) if abs(int(value)) < 10 ** limit else f"an integer of {len(str(int(value)))} digits"
        return text
    if isinstance(value, numbers.Real):
        return f"{float(value):g}"
    if isinstance(value, (list, tuple, np.ndarray)):
        parts, size = [], 0
        for v in value:
            parts.append(shown(v, limit))
            size += len(parts[-1]) + 2
            if size > limit:
                return "[" + ", ".join(parts) + f", ... ({len(value)} values)]"
        return "[" + ", ".join(parts) + "]"
    if isinstance(value, Mapping):
        return "a table"
    text = repr(value)
    return text if len(text) <= limit + 2 else f"{text[:limit]}... ({len(text) - 2} characters)"


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def number(value: Any, name: str) -> float:
    """``value`` as a float (an integer is one; a boolean or a string is not)."""
    if not _is_number(value):
        raise ValueError(f"{name} = {shown(value)}: expected a number")
    return float(value)


def _checked(f: Field, x: float, name: str, value: Any, where: str = "") -> None:
    if f.check is not None and not f.check.ok(x):
        raise ValueError(f"{name} = {shown(value)}{where}: allowed range is {f.check.text}")


def _is_list(value: Any) -> bool:
    return isinstance(value, (list, tuple, np.ndarray))


def _number_value(f: Field, value: Any, name: str, joints: int) -> Any:
    if isinstance(value, Mapping):
        raise ValueError(f"{name}: expected a value, got a table")
    if f.shape is None:
        if _is_list(value):
            raise ValueError(f"{name} = {shown(value)}: expected a single number, got a list of {len(value)}")
        x = number(value, name)
        _checked(f, x, name, x)
        return x
    length = joints if f.shape == JOINTS else int(f.shape)
    if not _is_list(value):
        x = number(value, name)
        _checked(f, x, name, x)
        return np.full(length, x)
    if len(value) != length:
        what = " (one per joint)" if f.shape == JOINTS else ""
        raise ValueError(f"{name} = {shown(value)}: expected {length} values{what} or a single number for all, "
                         f"got a list of {len(value)}")
    out = np.empty(length)
    for j, v in enumerate(value):
        where = f" (joint {j + 1})" if f.shape == JOINTS else f" (element {j + 1})"
        if not _is_number(v):
            raise ValueError(f"{name} = {shown(value)}: expected a number, got {shown(v)}{where}")
        out[j] = float(v)
        _checked(f, out[j], name, out[j], where)
    return out


def _range_value(f: Field, value: Any, name: str) -> tuple[float, float]:
    if not _is_list(value) or len(value) != 2:
        raise ValueError(f"{name} = {shown(value)}: expected a range [low, high] of 2 numbers")
    for v in value:
        if not _is_number(v):
            raise ValueError(f"{name} = {shown(value)}: expected a number at each end, got {shown(v)}")
    low, high = float(value[0]), float(value[1])
    for x in (low, high):
        _checked(f, x, name, (low, high))
    if not low <= high:
        raise ValueError(f"{name} = [{low:g}, {high:g}]: low must be <= high")
    if not math.isfinite(high - low) and low != high:
        raise ValueError(f"{name} = [{low:g}, {high:g}]: an infinite range must have low == high")
    return low, high


def convert(f: Field, value: Any, name: str, joints: int = TWO_LINK.n_joints) -> Any:
    """``value`` (a parsed TOML value) checked against ``f`` and converted: float, int, str, np.ndarray (shaped
    numbers), tuple (ranges and lists) or dict (sub-tables). ``name`` is the dotted name errors give."""
    if f.kind == TABLE:
        return read(f.table, value, name, joints)
    if f.kind == NUMBER:
        return _number_value(f, value, name, joints)
    if f.kind == INTEGER:
        if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} = {shown(value)}: expected an integer")
        _checked(f, int(value), name, value)
        return int(value)
    if f.kind == BOOLEAN:
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} = {shown(value)}: expected true or false")
        return bool(value)
    if f.kind == STRING:
        if not isinstance(value, str):
            raise ValueError(f"{name} = {shown(value)}: expected a string")
        if f.choices and value not in f.choices:
            raise ValueError(f"{name} = {value!r}: unknown {f.name}; allowed values are {', '.join(f.choices)}")
        return value
    if f.kind == RANGE:
        return _range_value(f, value, name)
    if f.kind == NUMBERS:
        if not _is_list(value):
            raise ValueError(f"{name} = {shown(value)}: expected a list of numbers")
        out = tuple(number(v, name) for v in value)
        for x in out:
            _checked(f, x, name, list(out))
        return out
    if f.kind == NAMES:
        if not _is_list(value) or not all(isinstance(v, str) for v in value):
            raise ValueError(f"{name} = {shown(value)}: expected a list of names")
        bad = [v for v in value if v not in f.choices]
        if bad:
            raise ValueError(f"{name} = {shown(value)}: allowed values are {', '.join(f.choices)} "
                             f"(not {bad[0]!r})")
        return tuple(value)
    raise TypeError(f"unknown field kind {f.kind!r}")


def read(table: Table, data: Any, path: str, joints: int = TWO_LINK.n_joints) -> dict[str, Any]:
    """The keys given in ``data`` checked against ``table`` and converted (``convert``), sub-tables as dicts;
    keys not given are left out. ``path`` names the table in errors ("" for the top level of a file)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{path} = {shown(data)}: expected a table [{path}]")
    check_keys(data, table.names, path)
    return {key: convert(table[key], value, f"{path}.{key}" if path else key, joints) for key, value in data.items()}


def defaults(table: Table) -> dict[str, Any]:
    """Every key of ``table`` with its default (sub-tables as dicts)."""
    return {f.name: defaults(f.table) if f.kind == TABLE else f.default for f in table.fields}


# ------------------------------------------------------------------------------------------------- TOML text


def literal(value: Any) -> str:
    """A TOML literal: string, integer, float (repr round-trips; inf and nan are TOML too) or array."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return literal(value.item())
    if _is_list(value):
        return "[" + ", ".join(literal(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)) + "]"
    raise TypeError(f"no TOML literal for {value!r}")


def annotated_toml(table: Table, values: Mapping[str, Any], path: str = "", header: str = "") -> str:
    """``values`` (keys of ``table``; sub-tables as dicts) as TOML text in the order of the schema, each key with
    a ``# unit; allowed range; help`` comment and each table header with its help. ``path`` is the table's name
    ("" for the top level of a file)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines += _table_lines(table, values, path)
    return "\n".join(lines).lstrip("\n") + "\n"


def _commented(text: str, comment: str, width: int) -> str:
    return f"{text:<{width}}  # {comment}" if comment else text


def _table_lines(table: Table, values: Mapping[str, Any], path: str, help: str = "") -> list[str]:
    lines = []
    if path:
        lines += ["", _commented(f"[{path}]", help or table.help, 0)]
    plain = [f for f in table.fields if f.kind != TABLE and f.name in values]
    items = [(f"{f.name} = {literal(values[f.name])}", f.comment()) for f in plain]
    width = min(max((len(text) for text, _ in items), default=0), 40)
    lines += [_commented(text, comment, width) for text, comment in items]
    for f in table.fields:
        if f.kind == TABLE and f.name in values:
            lines += _table_lines(f.table, values[f.name], f"{path}.{f.name}" if path else f.name, f.help)
    return lines
