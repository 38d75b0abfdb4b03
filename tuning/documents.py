"""Whole config files of every command: ``document(command)`` (the schema of the file), ``show(command)`` (its
defaults as annotated TOML, ``elppc config --show``) and ``load(command, data)`` (the file through the command's
own reader). Above the readers in ``tuning``'s layers: it imports each command's table and reader."""

from __future__ import annotations

from typing import Any, Callable, Mapping

from .config import experiment_from_dict
from .falsify_config import FALSIFY_TABLE, falsify_run_from_table
from .schema import COMMANDS, TABLE, Field, Table, annotated_toml, check_keys, defaults, shown
from .sweep import SWEEP_TABLE, sweep_config_from_table
from .tables import SIMULATE
from .tune_config import TUNE_TABLE, tune_run_from_table

READERS: Mapping[str, Callable[[dict], Any]] = {"tune": tune_run_from_table, "sweep": sweep_config_from_table,
                                                "falsify": falsify_run_from_table}
"""The reader of the one table of each command's config file besides simulate's."""


def document(command: str) -> Table:
    """The schema of a whole config file of ``elppc <command>`` (simulate, tune or sweep)."""
    if command == "simulate":
        return SIMULATE
    if command == "tune":
        return Table((Field("tune", TABLE, help=TUNE_TABLE.help, table=TUNE_TABLE),), "a config file of elppc tune")
    if command == "sweep":
        return Table((Field("sweep", TABLE, help=SWEEP_TABLE.help, table=SWEEP_TABLE),),
                     "a config file of elppc sweep")
    if command == "falsify":
        return Table((Field("falsify", TABLE, help=FALSIFY_TABLE.help, table=FALSIFY_TABLE),),
                     "a config file of elppc falsify")
    raise ValueError(f"command = {command!r}: allowed values are {', '.join(COMMANDS)}")


def show(command: str) -> str:
    """The defaults of ``elppc <command>``'s config file as annotated TOML; ``load`` reads it to the defaults."""
    return annotated_toml(document(command), defaults(document(command)), header=(
        f"Every key of an elppc {command} config with its default: unit; allowed range; help.\n"
        f"Any key may be left out (it keeps this default); unknown keys are errors."))


def load(command: str, data: Mapping[str, Any], source: str = "config") -> Any:
    """A parsed config file of ``elppc <command>`` through that command's reader: an ``Experiment``
    (simulate), a ``TuneRunConfig`` (tune), a ``SweepConfig`` (sweep) or a ``FalsifyRunConfig`` (falsify)."""
    if command == "simulate":
        return experiment_from_dict(data, source)
    (key,) = document(command).names
    try:
        check_keys(data, (key,), "")
        table = data.get(key, {})
        if not isinstance(table, Mapping):
            raise ValueError(f"{key} = {shown(table)}: expected a table [{key}]")
        return READERS[command](dict(table))
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None
