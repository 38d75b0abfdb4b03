"""The suite runs as the CLI does: XLA_FLAGS set before jax is first used (2 host devices, so that the sharded
paths are exercised on any machine; the CLI's vector width, collective timeout, single-threaded Eigen pool and
multi-output fusion), float64 on. The CPU backend is started here, while those flags are in the environment (it
reads them once, when first used; test_cli's tests remove XLA_FLAGS from the environment). The CLI's persistent
compilation cache is off (every test compiles what it runs, and nothing is written to the user's cache);
test_cli checks the cache in a subprocess of its own.

Every compiled XLA program keeps memory mappings of its own until it is freed, and Linux refuses a process more
than vm.max_map_count (65530) of them: one pytest process running the whole slow suite crashed inside XLA's
``backend_compile_and_load`` at its 45th test, most likely for that reason. So the compiled programs are freed
after each test module (``free_compiled_programs``); docs/numerics.md, "XLA host flags", has the measurements."""

import gc
import os

import pytest

os.environ["ELPPC_CACHE_DIR"] = "off"

from tuning.host import set_host_xla_flags

set_host_xla_flags(os.environ, 2)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.devices()   # starts the CPU backend with the flags above


@pytest.fixture(autouse=True, scope="module")
def free_compiled_programs():
    """After each test module, drop JAX's caches of compiled programs (and their memory mappings)."""
    yield
    jax.clear_caches()
    gc.collect()
