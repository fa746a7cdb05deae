"""Test-session set-up: float64, and one persistent XLA compilation cache for the whole run.

The cache is shared by the xdist workers and by the processes the tests start (the CLI, the
notebooks' kernels), which compile many of the same programs: the paper loop's simulation and
loss under every test that builds them. XLA's cache is keyed by the compiled program itself, so
a hit gives the very executable a fresh compile would (results unchanged) without compiling.
The folder is made by the first process of a run (the xdist controller), inherited through the
environment, and removed at the end; a ``JAX_COMPILATION_CACHE_DIR`` already set is used as is.
"""

import os
import shutil
import tempfile

import jax

_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="jaxdelay-tests-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE
# the programs the tests share compile in 0.2-10 s; the default 1 s floor would skip most
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs",
    float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
)
jax.config.update("jax_enable_x64", True)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
