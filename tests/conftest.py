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


def pytest_collection_modifyitems(config, items):
    """Files with more `slow` tests first (a stable sort: a file's tests keep their order).

    Under `--dist loadfile` a worker takes the next file whenever it is down to two
    pending tests, and xdist by default queues files by their number of tests, which puts
    the few long solves of the solver's files last; one worker then ends on a long file
    while the other idles. Longest first is the usual remedy (LPT scheduling); `make test`
    passes `--no-loadscope-reorder` so that xdist keeps this order. `-m "not slow"` leaves
    the marked tests (over ~20 s each on a 2-core CPU) out of a quick run.
    """
    slow = {}
    for it in items:
        slow[it.path] = slow.get(it.path, 0) + (it.get_closest_marker("slow") is not None)
    first = {}
    for i, it in enumerate(items):
        first.setdefault(it.path, i)
    items[:] = sorted(items, key=lambda it: (-slow[it.path], first[it.path]))
