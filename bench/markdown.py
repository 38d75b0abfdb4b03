"""docs/benchmarks.md is written by the benches themselves (``--markdown``): one section per bench, replaced in
place between its markers, dated, with the command and the machine; never edited by hand."""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = """# Benchmarks

Written by the benches (`make bench-docs`, or `python bench/<name>.py --markdown`); each section is replaced
when its bench runs again. Ratios are against baselines measured in the same process (the machines are shared and
noisy); every speed is given with the accuracy it was reached at.
"""


def machine() -> str:
    import jax

    return (f"{os.cpu_count()} CPU cores ({platform.machine()}), {jax.device_count()} {jax.devices()[0].platform} "
            f"device(s), jax {jax.__version__}, Python {platform.python_version()}")


def write_section(name: str, title: str, lines: list[str]) -> None:
    """Replace (or append) the section ``name`` of docs/benchmarks.md with ``lines`` under ``title``."""
    command = "python " + " ".join(["bench/" + Path(sys.argv[0]).name] + [a for a in sys.argv[1:] if a != "--markdown"])
    body = [f"<!-- bench:{name} -->", f"## {title}", "",
            f"`{command}`, {datetime.date.today().isoformat()}, {machine()}.", "", *lines, f"<!-- /bench:{name} -->"]
    text = PATH.read_text() if PATH.exists() else HEADER
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    if start in text and end in text:
        before, rest = text.split(start, 1)
        after = rest.split(end, 1)[1]
        text = before + "\n".join(body) + after
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(body) + "\n"
    PATH.parent.mkdir(parents=True, exist_ok=True)
    PATH.write_text(text)
    print(f"wrote section '{name}' of {PATH}")
