"""Atomic, resumable result files.

Everything a solve writes goes through `atomic_write_*`: the data is written to a
temporary file in the same directory, flushed and fsync'ed, then renamed over the
target (`jaxvl.atomic`), so a run killed at any moment leaves either the old file or the
new one, never a torn one, with the permissions a plain write would give it. Checkpoints of a long optimisation use the same path, so a
killed run resumes from its last checkpoint.

A file that cannot be read back all the same (cut short by a copy, edited by hand, left
with a merge's conflict markers) raises `UnreadableFileError`, which names the file and
what is wrong with it. The solver never deletes such a file: `set_aside` renames it to
`<name>.unreadable` (`.unreadable-2`, ... when that is taken) and the work it stood for
is done again.

`exclusive(dir)` keeps a second solve out of a results directory while one is writing it
(an advisory `flock` on `dir/.jaxvl.lock`, released by the system when the process ends,
however it ends, so a killed run never leaves a stale lock).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import time
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from jaxvl import atomic
from jaxvl.atomic import set_aside  # noqa: F401 - part of this module's interface


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic.write_bytes(path, data)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # jax array
        return _jsonable(np.asarray(obj))
    return obj


def json_text(obj: Any) -> str:
    """obj as the indented, key-sorted JSON that atomic_write_json writes (non-finite
    floats become null), so what a writer would write can be compared with a file."""
    return json.dumps(_jsonable(obj), indent=2, sort_keys=True) + "\n"


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write obj as indented JSON (non-finite floats become null) atomically."""
    _atomic_bytes(Path(path), json_text(obj).encode())


def atomic_write_npz(path: Path, **arrays: Any) -> None:
    """Write arrays to a compressed .npz atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    _atomic_bytes(Path(path), buf.getvalue())


class UnreadableFileError(ValueError):
    """A stored result file that exists but cannot be read: `path` and `reason`."""

    def __init__(self, path: Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path}: {reason}")


def read_json(path: Path) -> Any:
    """The JSON in `path`; `UnreadableFileError` when it is not valid JSON (a missing file
    stays a FileNotFoundError)."""
    try:
        with open(path, "rb") as f:
            return json.loads(f.read().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise UnreadableFileError(path, f"not UTF-8 text ({e.reason} at byte {e.start})") \
            from None
    except json.JSONDecodeError as e:
        raise UnreadableFileError(path, f"not valid JSON ({e.msg.removesuffix(' at')} at line {e.lineno}, "
                                        f"column {e.colno})") from None


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of the .npz `path`; `UnreadableFileError` when it is not a readable .npz
    (cut short, not a zip, a damaged member, or an array that needs pickle)."""
    try:
        what = atomic.not_a_zip(path)
        if what is not None:
            raise UnreadableFileError(path, f"not a readable .npz archive ({what})")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (FileNotFoundError, UnreadableFileError):
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError, KeyError) as e:
        raise UnreadableFileError(path, f"not a readable .npz archive "
                                        f"({type(e).__name__}: {e})") from None




LOCK_NAME = ".jaxvl.lock"


class ResultsInUseError(RuntimeError):
    """Another process holds a results directory (`exclusive`)."""


@contextlib.contextmanager
def exclusive(directory: Path):
    """Hold `directory` for this process while the block runs; `ResultsInUseError` at once
    (no waiting) when another process holds it. The lock file names the holder (process id,
    host, start time) for the message. Where `fcntl` is missing (Windows) nothing is locked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on the platforms the tests run on
        yield
        return
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / LOCK_NAME, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise ResultsInUseError(
                f"{directory} is being written by {holder}; wait for that solve to end, or "
                f"give this one another results directory (--out)") from None
        except OSError as e:  # a file system without locks (some network mounts)
            import warnings

            warnings.warn(f"{directory}: cannot lock it ({e.strerror}); solving without the "
                          "guard against a second solve in the same directory", stacklevel=3)
            yield
            return
        try:
            f.seek(0)
            f.truncate()
            f.write(f"process {os.getpid()} on {os.uname().nodename}, since "
                    f"{time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            f.flush()
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def held_by(directory: Path) -> str | None:
    """Who holds `directory` (`exclusive`) right now, as its lock file names them, or None
    when no process does (or the lock cannot be tested)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        return None
    lock = Path(directory) / LOCK_NAME
    if not lock.is_file():
        return None
    try:
        with open(lock) as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return f.read().strip() or "another process"
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return None
    return None


def stage_processors(summary: dict) -> list[str | None]:
    """The processor each stage of a stored summary was solved on (None: not recorded).
    A stage records its own since 2026-12-25; one stored before falls back to the
    summary's, which names the processor of the last run that solved a stage, so it is
    right for a chain solved in one run and may be wrong for one whose earlier stages a
    later run read back."""
    whole = (summary.get("machine") or {}).get("cpu")
    return [(st["machine"] or {}).get("cpu") if isinstance(st.get("machine"), dict)
            else whole for st in summary.get("stages") or []]


def _stage_span(ks: list[int]) -> str:
    """Stage numbers (0-based) in words, counted from 1: "stage 2", "stages 1-2", "stages
    1 and 3"."""
    ks = [k + 1 for k in ks]
    if len(ks) == 1:
        return f"stage {ks[0]}"
    if ks == list(range(ks[0], ks[-1] + 1)):
        return f"stages {ks[0]}-{ks[-1]}"
    return "stages " + ", ".join(map(str, ks[:-1])) + f" and {ks[-1]}"


def result_processor(summary: dict) -> str | None:
    """The processor a stored result was solved on, or, for a chain whose stages were
    solved on different ones, each with its stages ("A for stages 1-2; B for stage 3"):
    XLA's CPU code, and with it a long solve's trajectory, differs between processors, so a
    replay is bit for bit only on the processor of every stage. None: not recorded."""
    cpus = stage_processors(summary)
    if not cpus:
        return (summary.get("machine") or {}).get("cpu")
    if len(set(cpus)) == 1:
        return cpus[0]
    order = list(dict.fromkeys(cpus))
    return "; ".join(f"{c or 'a processor not recorded'} for "
                     f"{_stage_span([k for k, x in enumerate(cpus) if x == c])}"
                     for c in order)
