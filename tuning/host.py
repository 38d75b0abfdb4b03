"""The host's XLA settings and JAX's persistent compilation cache, in one place for the CLI, the benches, the
notebook and the tests. ``set_host_xla_flags`` must run before jax is first used (XLA reads ``XLA_FLAGS`` once,
when its CPU backend starts); docs/numerics.md ("Host XLA flags") gives what each flag does and its measured
effect."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Optional

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"
"""One host device per CPU core: the batch is sharded over them (``elppc_jax.batching``)."""
VECTOR_WIDTH_FLAG = "--xla_cpu_prefer_vector_width"
VECTOR_WIDTH = 512
"""Vectorise for 512-bit registers where the CPU has them (ignored elsewhere); results bitwise identical."""
COLLECTIVE_TIMEOUT_FLAG = "--xla_cpu_collective_call_terminate_timeout_seconds"
COLLECTIVE_TIMEOUT = 600
"""Seconds a host device waits for the others at a collective before XLA ends the process (default 40)."""
MULTI_THREAD_EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
MULTI_THREAD_EIGEN = "false"
"""XLA:CPU's intra-op thread pool, unused by the simulator, off (an intermittent hang was traced to it)."""
BACKEND_OPTIONS_FLAG = "--xla_backend_extra_options"
MULTI_OUTPUT_FUSION = "xla_cpu_use_multi_output_fusion"
"""XLA:CPU's multi-output fusion (a backend option, not a flag of its own): the fusion pass stops copying shared
producers into every kernel. Results equal to rounding, not bitwise."""


_FLAG = re.compile(r"--(xla_[a-z0-9_]+)(=\S*)?")


def check_xla_flags(flags: str) -> None:
    """ValueError naming XLA_FLAGS unless every word of ``flags`` is an XLA flag ``--xla_<name>[=value]``, and the
    device count, if given, an integer >= 1 (XLA itself ends the process with a usage dump or an abort on a
    malformed flag; a misspelled ``--xla_`` name still reaches XLA, which names it)."""
    for word in flags.split():
        match = _FLAG.fullmatch(word)
        if match is None:
            raise ValueError(f"XLA_FLAGS: {word[:100]!r} is not an XLA flag; allowed are words --xla_<name>[=value] "
                             f"(unset XLA_FLAGS for the defaults)")
        if word.startswith(DEVICE_COUNT_FLAG + "="):
            value = word.split("=", 1)[1]
            if not (value.isdigit() and int(value) >= 1):
                raise ValueError(f"XLA_FLAGS: {DEVICE_COUNT_FLAG} = {value[:100]!r}: allowed range is an integer "
                                 f">= 1 (host devices)")


def start_backend() -> None:
    """Start JAX's backend now, so that a broken environment (JAX_PLATFORMS naming a platform that is not there,
    XLA_FLAGS it refuses) is one ValueError naming the variable, not a traceback in the middle of a command."""
    import jax

    try:
        jax.devices()
    except (RuntimeError, AssertionError, ValueError) as err:
        platforms = os.environ.get("JAX_PLATFORMS")
        where = f"JAX_PLATFORMS = {platforms!r}" if platforms else "the JAX backend"
        raise ValueError(f"{where}: cannot start ({' '.join(str(err).split())[:200] or type(err).__name__}); "
                         f"unset JAX_PLATFORMS or name a platform this machine has (cpu)") from None


def set_host_xla_flags(environ=os.environ, count: Optional[int] = None) -> None:
    """Append to XLA_FLAGS the device count (``count`` or one per core), the vector width, the collective
    timeout, the Eigen pool off and multi-output fusion, each unless the user set that flag. ValueError naming
    XLA_FLAGS if what the user set is malformed (``check_xla_flags``)."""
    flags = environ.get("XLA_FLAGS", "")
    check_xla_flags(flags)
    for flag, value in ((DEVICE_COUNT_FLAG, count or os.cpu_count() or 1), (VECTOR_WIDTH_FLAG, VECTOR_WIDTH),
                        (COLLECTIVE_TIMEOUT_FLAG, COLLECTIVE_TIMEOUT), (MULTI_THREAD_EIGEN_FLAG, MULTI_THREAD_EIGEN),
                        (BACKEND_OPTIONS_FLAG, MULTI_OUTPUT_FUSION)):
        if flag not in flags:
            flags = f"{flags} {flag}={value}"
    environ["XLA_FLAGS"] = flags.strip()


CACHE_DIR_ENV = "ELPPC_CACHE_DIR"
CACHE_MIN_COMPILE_SECONDS = 0.5
"""Programs that compile faster than this are not written to the compilation cache (JAX's default is 1 s)."""


def compilation_cache_dir(environ=os.environ) -> Optional[Path]:
    """Where ``elppc`` keeps its compiled XLA programs between runs: ``$ELPPC_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/elppc-jax/xla``, else ``~/.cache/elppc-jax/xla``; None (no cache) when ELPPC_CACHE_DIR is
    empty or "off"."""
    value = environ.get(CACHE_DIR_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off") else Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "elppc-jax" / "xla"


def enable_compilation_cache(environ=os.environ) -> tuple[Optional[Path], Optional[str]]:
    """Turn on JAX's persistent compilation cache in ``compilation_cache_dir``: a repeated run loads its compiled
    programs instead of compiling them. JAX keys each entry by the program, the jax/XLA versions, the backend and
    XLA_FLAGS. Returns (the folder or None, a warning when the folder cannot be created: the run then goes on
    without the cache)."""
    path = compilation_cache_dir(environ)
    if path is None:
        return None, None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return None, f"warning: compilation cache off: cannot create {path} ({err.strerror or err})"
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)
    return path, None


def start_host(device_count: Optional[int] = None, x64: bool = True, cache: bool = False) -> Optional[str]:
    """For scripts (benches, notebook): set the host flags, import jax, turn on float64 (``x64``) and, with
    ``cache``, the compilation cache; returns the cache warning, if any. Call before anything uses jax."""
    set_host_xla_flags(os.environ, device_count)
    import jax

    jax.config.update("jax_enable_x64", x64)
    return enable_compilation_cache()[1] if cache else None
