"""Strict JAX settings for every test: silent rank promotion is an error.

The tests share one persistent compilation cache (`jaxvl.compile_cache`), fresh for each
run: many tests solve the same small programs, and a hit loads the executable instead of
compiling it again. It is set through the environment so that the CLI and notebook
subprocesses share it too; it is removed when the run ends.
"""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _xla_cache = tempfile.mkdtemp(prefix="jaxvl-test-xla-")
    atexit.register(shutil.rmtree, _xla_cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _xla_cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax

jax.config.update("jax_numpy_rank_promotion", "raise")

