"""A persistent XLA compilation cache for jaxvl's solves, one folder per processor and JAX.

Every stage solve builds fresh closures (its program, its scene), so JAX's in-memory jit
cache never hits across solves and each one pays the XLA compile again: on a 2-core CPU
that is most of a short solve (49 s of a 2-iteration, two-stage solve; 12 s with this
cache warm). JAX's persistent cache is keyed on the lowered program, not on the Python
function, so a solve whose program, shapes and tool match an earlier one, in this process
or an earlier one, loads its executables instead of compiling them.

The command line turns it on (`jaxvl ...`; `JAXVL_COMPILE_CACHE=off` turns it off);
library users call `enable()`. It is never turned on by importing jaxvl.

The default folder is split by processor and JAX version: XLA compiles CPU code for the
processor it runs on, and a cache shared between machines (a network home) would
otherwise hold executables the other machine rejects.
"""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path

OFF = ("0", "off", "no", "false", "disabled")


def cpu_model() -> str:
    """The processor's name and its widest vector unit. XLA compiles CPU code for the
    processor it runs on, so the float rounding of a solve, and after enough iterations its
    whole trajectory, can differ between processors while staying bit for bit the same on
    one: results record it so that such a difference can be told from a code change."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    name = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")),
                platform.processor() or platform.machine())
    flags = next((ln.split(":", 1)[1].split() for ln in lines if ln.startswith("flags")), [])
    simd = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), None)
    return f"{name} ({simd})" if simd else name


def cache_root() -> Path:
    """`$JAXVL_CACHE_DIR`, else `$XDG_CACHE_HOME/jaxvl`, else `~/.cache/jaxvl`."""
    if os.environ.get("JAXVL_CACHE_DIR"):
        return Path(os.environ["JAXVL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxvl"


def default_dir() -> Path:
    """`<cache root>/xla/<processor>-jax<version>`, e.g. `.../xla/amd-epyc-avx2-jax0.10.2`."""
    import jax

    slug = re.sub(r"[^a-z0-9]+", "-", cpu_model().lower()).strip("-") or "cpu"
    return cache_root() / "xla" / f"{slug}-jax{jax.__version__}"


def enable(path: str | os.PathLike | None = None, min_compile_s: float = 0.5) -> Path | None:
    """Turn on JAX's persistent compilation cache and return its folder, or None.

    `path` defaults to `default_dir()`. Nothing changes (and the folder in use is returned)
    when a cache folder is already set, by an earlier call, by `JAX_COMPILATION_CACHE_DIR`
    or by the user's own `jax.config`; None when `JAXVL_COMPILE_CACHE` is off. Programs that
    compile in under `min_compile_s` are not stored (loading them would save nothing).
    Call it before the first compile: executables compiled earlier are not stored."""
    import jax

    if os.environ.get("JAXVL_COMPILE_CACHE", "").strip().lower() in OFF:
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    folder = Path(path) if path is not None else default_dir()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


def in_use() -> Path | None:
    """The persistent cache's folder, or None when it is off."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    return Path(current) if current else None
